"""Speed of ``microrheo.msd.compute_msd`` against trackpy's ``emsd`` on the same tracks.

Ragged random-walk tracks with gaps (linker memory), ``--particles`` particles of 50 to
``--max-length`` frames, 10 % of the frames missing. Timed, in the same run:

* peer: ``trackpy.emsd(tracks, 1, fps, max_lagtime=--lags)`` (all lags 1..N, gap-aware);
* ours, same lags: ``compute_msd(..., lag_frames=range(1, N + 1), localization_error_um=None,
  error="qian")`` (no bootstrap, same output as trackpy's to 1e-10);
* ours, default work: 40 log-spaced lags, static-error intercept and a 200-resample bootstrap.

Prints the best of ``--repeat`` wall times and the ratio peer / ours, and the largest relative
difference between the two ensemble MSDs.

Run: ``python benchmarks/bench_msd.py`` (``--quick``: 200 particles).
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np
import pandas as pd


def make_tracks(n_particles, max_length, seed=0):
    rng = np.random.default_rng(seed)
    parts = []
    for p in range(n_particles):
        n = int(rng.integers(50, max_length))
        f = np.arange(n) + int(rng.integers(0, 100))
        keep = rng.random(n) > 0.1
        keep[0] = keep[-1] = True
        xy = np.cumsum(rng.normal(0, 0.3, (n, 2)), axis=0) + rng.uniform(0, 500, 2)
        parts.append(
            pd.DataFrame({"particle": p, "frame": f[keep], "x": xy[keep, 0], "y": xy[keep, 1]})
        )
    df = pd.concat(parts, ignore_index=True)
    df["x_um"], df["y_um"] = df["x"], df["y"]
    df["t_s"] = df["frame"] / 24.0
    return df


def best(fn, repeat):
    times = []
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--particles", type=int, default=1000)
    ap.add_argument("--max-length", type=int, default=600)
    ap.add_argument("--lags", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.quick:
        args.particles = 200
    import trackpy as tp

    from microrheo.msd import compute_msd

    df = make_tracks(args.particles, args.max_length)
    print(f"{args.particles} particles, {len(df)} positions, lags 1..{args.lags}")

    def peer():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return tp.emsd(df[["particle", "frame", "x", "y"]], 1.0, 24.0, max_lagtime=args.lags)

    def ours_same():
        return compute_msd(
            df, dims=2, lag_frames=range(1, args.lags + 1), localization_error_um=None, error="qian"
        )

    def ours_default():
        return compute_msd(df, dims=2)

    t_peer, em = best(peer, args.repeat)
    t_same, res = best(ours_same, args.repeat)
    t_def, _ = best(ours_default, args.repeat)
    diff = np.max(np.abs(res.table["msd_um2"].to_numpy() / em.to_numpy() - 1))
    print(f"trackpy.emsd (peer)               {t_peer:8.3f} s")
    print(f"compute_msd, same lags            {t_same:8.3f} s   peer/ours = {t_peer / t_same:6.1f}")
    print(f"compute_msd, default (bootstrap)  {t_def:8.3f} s   peer/ours = {t_peer / t_def:6.1f}")
    print(f"max relative difference of the ensemble MSDs: {diff:.2e}")


if __name__ == "__main__":
    main()
