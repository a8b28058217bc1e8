"""Locate + link on the bulk_water video: ``microrheo.track`` vs trackpy at its best, one run.

Run::

    python benchmarks/bench_track.py [--frames N] [--repeat R] [--processes P] [--locate-only N]

Needs ``bulk_water`` in ``$SOFTGEL_SHARED_DATA`` or ``../shared/data`` relative to the repository.
All rows read the same frames, preloaded into memory (the green channel of the PNGs, uint8), on
the same ``P`` cores (default: all of them):

* peer, at its best: ``trackpy.batch(frames, 11, minmass=20, invert=True, processes=P,
  engine='numba')`` then ``trackpy.link(f, 5, memory=3)``;
* peer, one process (for reference): the same with ``processes=1``;
* ours: ``microrheo.track.track`` with the walkthrough parameters and its default engines
  (``"auto"``: the fused numba locate path in ``P`` threads, and our numba linker, which gives
  trackpy's trajectory ids, in the calling thread while they locate), then the stub/appearance
  filters and drift, which the peer rows do not do;
* ours with ``engine="trackpy"`` (trackpy's locate in ``P`` worker processes, our linker
  overlapped): the locate engine before the fused path, for reference.

Then linking alone, one thread, on the same located features (all frames): our linker
(``link_features``, ``link_engine="fast"``) against ``trackpy.link(f, 5, memory=3)``, with a
check that the trajectory ids are identical.

Everything is warmed up first (numba compiles once). Each row is timed ``R`` times and its best
(minimum) wall time is kept: on a shared machine the minimum is the least disturbed run. The
script checks that all rows give the same feature and raw-trajectory counts, and prints the
times, the speed ratios ``peer time / our time`` and the load average before and after.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402

from microrheo.io import FrameSequence, open_frames  # noqa: E402
from microrheo.track import track  # noqa: E402

PIXEL_SIZE_UM = 100 / 285  # the published 0.3509 um/px
FRAME_INTERVAL_S = 1 / 24
DIAMETER_PX, MINMASS, SEARCH_PX, MEMORY = 11, 20, 5, 3


class _MemoryReader:
    """Frames already in memory, served as a FrameSequence reader serves them from disk."""

    def __init__(self, frames: list[np.ndarray]):
        self.frames = frames

    def read(self, t: int) -> np.ndarray:
        return self.frames[t]

    def close(self) -> None:
        pass


def data_dir() -> Path:
    base = Path(os.environ.get("SOFTGEL_SHARED_DATA", REPO.parent / "shared" / "data"))
    d = base / "bulk_water"
    if not (d / "bulk_water_000.png").exists():
        sys.exit(f"bulk_water frames not found in {d} (set SOFTGEL_SHARED_DATA)")
    return d


def preload(n_frames: int) -> tuple[list[np.ndarray], FrameSequence]:
    """The first ``n_frames`` raw frames, and a FrameSequence over the same arrays."""
    seq = open_frames(
        data_dir(), channel=1, pixel_size_um=PIXEL_SIZE_UM, frame_interval_s=FRAME_INTERVAL_S
    )[:n_frames]
    frames = [seq.raw(i) for i in range(len(seq))]
    mem = FrameSequence(
        source=seq.source,
        reader=_MemoryReader(frames),
        n_frames=len(frames),
        frame_shape=seq.frame_shape,
        dtype=seq.dtype,
        pixel_size_um=seq.pixel_size_um,
        z_step_um=None,
        frame_interval_s=seq.frame_interval_s,
        channel=seq.channel,
        notes=[],
        calibration_origin=seq.calibration_origin,
    )
    return frames, mem


def run_peer(frames, processes: int) -> tuple[int, int]:
    import warnings

    import trackpy as tp

    with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # locate(invert=True) is pending deprecation; 1/0 in ep
        f = tp.batch(
            frames,
            DIAMETER_PX,
            minmass=MINMASS,
            invert=True,
            processes=processes,
            engine="numba",
        )
        t = tp.link(f, SEARCH_PX, memory=MEMORY)
    return len(f), int(t["particle"].nunique())


def run_ours(seq, processes: int, engine: str, min_length: int = 25) -> tuple[int, int]:
    res = track(
        seq,
        diameter_px=DIAMETER_PX,
        minmass=MINMASS,
        invert=True,
        search_range_um=SEARCH_PX * PIXEL_SIZE_UM,
        memory=MEMORY,
        min_length=min_length,
        min_mass=50,
        max_size_px=2.6,
        max_ecc=0.3,
        processes=processes,
        engine=engine,
    )
    ENGINES_RUN.add((engine, res.parameters["locate_engine"], res.parameters["link_engine"]))
    return res.counts["n_features"], res.counts["n_raw_trajectories"]


#: (locate engine asked, locate engine that ran, link engine that ran) of every ``run_ours`` call
ENGINES_RUN: set = set()


def link_row(frames, repeat: int) -> bool:
    """Link only, one thread, the same features: our linker vs ``trackpy.link`` (interleaved)."""
    import pandas as pd
    import trackpy as tp

    from microrheo._locate_fast import FastLocator
    from microrheo.track import link_features

    fast = FastLocator(DIAMETER_PX, frames[0].dtype, minmass=MINMASS, invert=True)
    parts = []
    for i, frame in enumerate(frames):
        f = fast(frame)
        f["frame"] = i
        parts.append(f)
    feats = pd.concat(parts, ignore_index=True)
    best_ours = best_tp = float("inf")
    for rep in range(repeat + 1):  # the first pass warms up (numba compiles), untimed
        t0 = time.perf_counter()
        ours = link_features(
            feats, search_range_um=SEARCH_PX, pixel_size_um=1.0, memory=MEMORY, link_engine="fast"
        )
        t1 = time.perf_counter()
        ref = tp.link(feats, SEARCH_PX, memory=MEMORY)
        t2 = time.perf_counter()
        if rep:
            best_ours, best_tp = min(best_ours, t1 - t0), min(best_tp, t2 - t1)
    same = np.array_equal(ours["particle"].to_numpy(), ref["particle"].to_numpy())
    print(
        f"link only, 1 thread, {len(feats)} features in {len(frames)} frames: our linker "
        f"{best_ours:.3f} s, trackpy.link {best_tp:.2f} s: {best_tp / best_ours:.1f}x; "
        f"trajectory ids {'identical' if same else 'DIFFER'}"
    )
    return same


def locate_rows(frames, repeat: int) -> None:
    """Locate only, one thread, per frame: the fused kernel vs ``trackpy.locate`` (interleaved)."""
    import warnings

    import trackpy as tp

    from microrheo._locate_fast import FastLocator

    fast = FastLocator(DIAMETER_PX, frames[0].dtype, minmass=MINMASS, invert=True)
    best_fast = best_tp = float("inf")
    for rep in range(repeat + 1):  # the first pass warms up (numba compiles both), untimed
        t_fast = t_tp = 0.0
        for f in frames:
            t0 = time.perf_counter()
            fast.locate_array(f)
            t_fast += time.perf_counter() - t0
            t0 = time.perf_counter()
            with np.errstate(divide="ignore", invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                tp.locate(f, DIAMETER_PX, minmass=MINMASS, invert=True, engine="numba")
            t_tp += time.perf_counter() - t0
        if rep:
            best_fast, best_tp = min(best_fast, t_fast), min(best_tp, t_tp)
    n = len(frames)
    print(
        f"locate only, 1 thread, {n} frames: fused kernel {1e3 * best_fast / n:.1f} ms/frame, "
        f"trackpy.locate {1e3 * best_tp / n:.1f} ms/frame: {best_tp / best_fast:.2f}x"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames to track (<= 300)")
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions (best is kept)")
    ap.add_argument(
        "--processes", type=int, default=os.cpu_count(), help="cores for every row (default all)"
    )
    ap.add_argument(
        "--locate-only",
        type=int,
        default=0,
        metavar="N",
        help="also time locating alone on the first N frames, one thread (default: skip)",
    )
    args = ap.parse_args(argv)
    p = args.processes
    load_start = os.getloadavg()

    import trackpy as tp

    tp.quiet()
    frames, mem = preload(args.frames)
    n = len(frames)
    print(
        f"bulk_water: {n} frames of {mem.frame_shape} px ({mem.dtype}), preloaded; "
        f"{p} cores used of {os.cpu_count()}; repeat {args.repeat} (best kept)"
    )
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in load_start)} (1, 5, 15 min)")

    rows = {
        "peer_best": (f"trackpy.batch(processes={p}, engine='numba') + link", "peer"),
        "peer_1": ("trackpy.batch(processes=1) + link", "peer"),
        "ours": (f"microrheo track(), default engine 'auto' (fast), {p} threads", "ours"),
        "ours_tp": (f"microrheo track(engine='trackpy'), {p} processes", "ours"),
    }
    calls = {
        "peer_best": lambda k: run_peer(frames[:k], p),
        "peer_1": lambda k: run_peer(frames[:k], 1),
        "ours": lambda k: run_ours(mem[:k], p, "auto", min_length=25 if k == n else 1),
        "ours_tp": lambda k: run_ours(mem[:k], p, "trackpy", min_length=25 if k == n else 1),
    }
    for fn in calls.values():  # warm-up: numba compilation, pools, imports
        fn(min(10, n))
    best = dict.fromkeys(calls, float("inf"))
    counts = {}
    for _ in range(args.repeat):
        for name, fn in calls.items():
            t0 = time.perf_counter()
            counts[name] = fn(n)
            best[name] = min(best[name], time.perf_counter() - t0)
    load_end = os.getloadavg()
    same = len(set(counts.values())) == 1
    print(
        f"features {counts['ours'][0]}, raw trajectories {counts['ours'][1]} "
        + ("(identical in every row)" if same else f"(DIFFER: {counts})")
    )
    print()
    print("| row | best wall s | frames/s | peer-best s / this s | peer-1 s / this s |")
    print("|---|---|---|---|---|")
    for name, (label, _) in rows.items():
        t = best[name]
        print(
            f"| {label} | {t:.2f} | {n / t:.1f} | {best['peer_best'] / t:.2f}x | "
            f"{best['peer_1'] / t:.2f}x |"
        )
    print()
    print(
        f"speed ratio, ours (default) vs trackpy at its best: "
        f"{best['peer_best'] / best['ours']:.2f}x (target >= 2x)"
    )
    same_links = link_row(frames, args.repeat)
    if args.locate_only:
        locate_rows(frames[: args.locate_only], args.repeat)
    print(
        "engines (locate asked -> ran, link ran): "
        + ", ".join(f"{a} -> {r}, {k}" for a, r, k in sorted(ENGINES_RUN))
    )
    print(f"load average at end: {' '.join(f'{x:.2f}' for x in load_end)} (1, 5, 15 min)")
    return 0 if same and same_links else 1


if __name__ == "__main__":
    raise SystemExit(main())
