"""Frames per second of locate + link on the bulk_water video: ``microrheo.track`` vs plain trackpy.

Run::

    python benchmarks/bench_track.py [--frames N] [--repeat R] [--processes P]

Needs ``bulk_water`` in ``$SOFTGEL_SHARED_DATA`` or ``../shared/data`` relative to the repository.
Both runs read the same lazy frames (the green channel of the PNGs) in the same process:

* peer: ``trackpy.batch(frames, 11, minmass=20, invert=True, processes=1)`` then
  ``trackpy.link(f, 5, memory=3)``;
* ours: ``microrheo.track.track`` with the walkthrough parameters (locating in ``P`` worker
  processes that read their frames themselves, linking in this process while they work, then the
  stub/appearance filters and drift, which the peer does not do).

Both are warmed up first (numba compiles trackpy's kernels once). The script checks that both
give the same feature and raw-trajectory counts and prints frames/s for each and the ratio.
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

from microrheo.io import open_frames  # noqa: E402
from microrheo.track import track  # noqa: E402

PIXEL_SIZE_UM = 100 / 285  # the published 0.3509 um/px
FRAME_INTERVAL_S = 1 / 24


class _RawFrames:
    """List-like view giving trackpy the frames in their own dtype (as pims would)."""

    def __init__(self, seq):
        self.seq = seq

    def __len__(self):
        return len(self.seq)

    def __getitem__(self, i):
        return self.seq.raw(i)

    def __iter__(self):
        for i in range(len(self.seq)):
            yield self.seq.raw(i)


def data_dir() -> Path:
    base = Path(os.environ.get("SOFTGEL_SHARED_DATA", REPO.parent / "shared" / "data"))
    d = base / "bulk_water"
    if not (d / "bulk_water_000.png").exists():
        sys.exit(f"bulk_water frames not found in {d} (set SOFTGEL_SHARED_DATA)")
    return d


def run_peer(seq):
    import trackpy as tp

    with np.errstate(divide="ignore", invalid="ignore"):  # trackpy's own 1/0 in its ep estimate
        f = tp.batch(_RawFrames(seq), 11, minmass=20, invert=True, processes=1)
    t = tp.link(f, 5, memory=3)
    return len(f), int(t["particle"].nunique())


def run_ours(seq, processes, min_length=25):
    res = track(
        seq,
        diameter_px=11,
        minmass=20,
        invert=True,
        search_range_um=5 * PIXEL_SIZE_UM,
        memory=3,
        min_length=min_length,
        min_mass=50,
        max_size_px=2.6,
        max_ecc=0.3,
        processes=processes,
    )
    return res.counts["n_features"], res.counts["n_raw_trajectories"]


def _busy(n: int) -> int:
    s = 0
    for i in range(n):
        s += i * i
    return s


def parallel_headroom(processes: int, n: int = 5_000_000) -> float:
    """Speed-up of a perfectly parallel pure-Python loop on ``processes`` processes, now.

    Other jobs on a shared machine lower it below ``processes``; it bounds what any
    multi-process run measured at the same time can reach.
    """
    import multiprocessing

    t0 = time.perf_counter()
    for _ in range(processes):
        _busy(n)
    serial = time.perf_counter() - t0
    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    t0 = time.perf_counter()
    with ctx.Pool(processes) as pool:
        pool.map(_busy, [n] * processes)
    return serial / (time.perf_counter() - t0)


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the locate workers)."""
    import resource

    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames to track (<= 300)")
    ap.add_argument("--repeat", type=int, default=1, help="timed repetitions (best is shown)")
    ap.add_argument("--processes", type=int, default=2, help="locate processes for ours")
    args = ap.parse_args(argv)

    import trackpy as tp

    tp.quiet()
    seq = open_frames(
        data_dir(), channel=1, pixel_size_um=PIXEL_SIZE_UM, frame_interval_s=FRAME_INTERVAL_S
    )[: args.frames]
    n = len(seq)
    print(
        f"bulk_water: {n} frames of {seq.frame_shape} px, cpu count {os.cpu_count()}, "
        f"load average before {os.getloadavg()[0]:.2f}"
    )
    run_peer(seq[:10])  # warm-up: numba compilation
    run_ours(seq[:10], args.processes, min_length=1)

    headroom_before = parallel_headroom(args.processes)
    best = {"peer": float("inf"), "ours": float("inf")}
    cpu = {}
    counts = {}
    for _ in range(args.repeat):
        for name, fn in (
            ("peer", lambda: run_peer(seq)),
            ("ours", lambda: run_ours(seq, args.processes)),
        ):
            c0 = _cpu_s()
            t0 = time.perf_counter()
            counts[name] = fn()
            wall = time.perf_counter() - t0
            if wall < best[name]:
                best[name] = wall
                cpu[name] = _cpu_s() - c0
    headroom_after = parallel_headroom(args.processes)
    assert counts["peer"] == counts["ours"], f"results differ: {counts}"
    fps_peer = n / best["peer"]
    fps_ours = n / best["ours"]
    print(f"features {counts['ours'][0]}, raw trajectories {counts['ours'][1]} (identical)")
    print(
        f"peer  trackpy.batch(processes=1) + trackpy.link : {best['peer']:7.2f} s wall "
        f"{cpu['peer']:6.2f} s cpu  {fps_peer:6.1f} frames/s"
    )
    print(
        f"ours  microrheo.track.track(processes={args.processes})        : "
        f"{best['ours']:7.2f} s wall {cpu['ours']:6.2f} s cpu  {fps_ours:6.1f} frames/s"
    )
    print(f"speed-up ours / peer: {fps_ours / fps_peer:.2f}x")
    print(
        f"parallel headroom now (ideal {args.processes}-process loop): "
        f"{headroom_before:.2f}x before, {headroom_after:.2f}x after; "
        f"load average {os.getloadavg()[0]:.2f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
