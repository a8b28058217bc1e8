"""Speed and agreement of the contour fit's fast path against the reference path, and the
coverage of its uncertainties.

Seeded synthetic buckled chains (:func:`chainshape.model.fit.synthetic_buckled_contours`:
equilibrium shapes of the discrete chain, 24-32 beads, C_b/W and C_d/W varied around a visibly
buckled state, 0.05 um noise) are fitted one chain at a time with

* ``method="fast"``: Newton with the analytic Hessian, warm starts, implicit-function Jacobian;
* ``method="reference"``: today's path (L-BFGS-B, finite differences through re-minimisations).

Printed: fitting time per chain of each (one process, one BLAS thread each), the ratio, the
largest ``|difference| / stderr`` of the estimates (log-parameters), and the whole wall time of
:func:`fit_each_chain` with its default process pool divided by the number of chains.

``--coverage N``: fits N seeds of one chain with correlated noise (the noise smoothed along the
contour over one bead) and prints the fraction of 68 % intervals (estimate +- stderr, in the
log-parameters) that cover the truth, for the white-noise errors and for the correlation-
corrected ones, with the binomial standard error sqrt(0.68 * 0.32 / N).

Run: ``python benchmarks/bench_model_fit.py`` (``--n-chains 12``, ``--coverage 100 [--correlation-um 0]``,
``--skip-reference``).
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np
import pandas as pd

from chainshape.model.fit import fit_contours, fit_each_chain, synthetic_buckled_contours

D_UM = 1.0


def chains(n_chains: int, seed: int = 0) -> tuple[pd.DataFrame, list[tuple[float, float]]]:
    """``n_chains`` seeded buckled chains (ids 0..n-1) and their true (C_b/W, C_d/W)."""
    rng = np.random.default_rng(seed)
    frames, truth = [], []
    for i in range(n_chains):
        cb = float(2.0 * math.exp(rng.uniform(-0.4, 0.4)))
        cd = float(0.3 * math.exp(rng.uniform(-0.4, 0.4)))
        n = int(rng.integers(24, 33))
        df = synthetic_buckled_contours(
            cb, cd, [n], bead_diameter_um=D_UM, noise_um=0.05, seed=seed * 1000 + i
        )
        df["chain"] = i
        frames.append(df)
        truth.append((cb, cd))
    return pd.concat(frames, ignore_index=True), truth


def speed(n_chains: int, skip_reference: bool) -> None:
    contours, _ = chains(n_chains)
    per = {}
    for method in ("fast", "reference"):
        if method == "reference" and skip_reference:
            continue
        rows = []
        t0 = time.perf_counter()
        for cid, g in contours.groupby("chain"):
            f = fit_contours(g, bead_diameter_um=D_UM, method=method)
            rows.append(
                (cid, f.Cb_over_W_um2, f.Cb_over_W_stderr_um2, f.Cd_over_W_per_um2,
                 f.Cd_over_W_stderr_per_um2)
            )  # fmt: skip
        per[method] = ((time.perf_counter() - t0) / n_chains, rows)
        print(f"{method:>9}: {per[method][0]:.3f} s per chain (one process)")
    if "reference" in per:
        print(f"    ratio reference / fast: {per['reference'][0] / per['fast'][0]:.2f}")
        z = []
        for a, b in zip(per["fast"][1], per["reference"][1], strict=True):
            for k in (1, 3):
                z.append(abs(math.log(a[k] / b[k])) / (b[k + 1] / b[k]))
        print(f"    max |log difference| / stderr over {n_chains} chains x 2 parameters: "
              f"{max(z):.3g} (median {np.median(z):.3g})")  # fmt: skip
    t0 = time.perf_counter()
    table, _ = fit_each_chain(contours, bead_diameter_um=D_UM)
    wall = time.perf_counter() - t0
    print(
        f"fit_each_chain, default workers ({len(os.sched_getaffinity(0))} cores): "
        f"{wall / n_chains:.3f} s per chain (wall {wall:.1f} s for {n_chains} chains, "
        f"{int(table['success'].sum())} succeeded)"
    )
    print(f"load average: {os.getloadavg()}")


def coverage(n_seeds: int, corr_um: float = 1.0) -> dict:
    """Coverage of the 68 % intervals on ``n_seeds`` seeded chains with correlated noise."""
    cb, cd, n = 2.0, 0.3, 30
    hits = {"white": np.zeros(2), "corrected": np.zeros(2)}
    taus = []
    frames = []
    for s in range(n_seeds):
        df = synthetic_buckled_contours(
            cb, cd, [n], bead_diameter_um=D_UM, noise_um=0.05, noise_correlation_um=corr_um,
            seed=s,
        )  # fmt: skip
        df["chain"] = s
        frames.append(df)
    table, _ = fit_each_chain(pd.concat(frames, ignore_index=True), bead_diameter_um=D_UM)
    for _, row in table.iterrows():
        taus.append(row["residual_correlation_time"])
        for k, (val, true, col) in enumerate(
            ((row["Cb_over_W_um2"], cb, "Cb_over_W"), (row["Cd_over_W_per_um2"], cd, "Cd_over_W"))
        ):
            unit = "_um2" if k == 0 else "_per_um2"
            err = abs(math.log(val / true))
            hits["white"][k] += err <= row[f"{col}_stderr_white{unit}"] / val
            hits["corrected"][k] += err <= row[f"{col}_stderr{unit}"] / val
    se = math.sqrt(0.68 * 0.32 / n_seeds)
    out = {k: v / n_seeds for k, v in hits.items()}
    print(
        f"coverage of 68 % intervals, {n_seeds} seeds, noise 0.05 um correlated over "
        f"{corr_um} um (binomial SE {se:.3f}; median tau {np.median(taus):.2f}):"
    )
    for k, v in out.items():
        print(f"  {k:>9}: C_b/W {v[0]:.3f}, C_d/W {v[1]:.3f}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n-chains", type=int, default=12)
    ap.add_argument("--skip-reference", action="store_true")
    ap.add_argument("--coverage", type=int, default=0, help="seeds for the coverage study")
    ap.add_argument(
        "--correlation-um",
        type=float,
        default=1.0,
        help="correlation length of the coverage study's noise along the contour, um (0: white)",
    )
    args = ap.parse_args()
    if args.coverage:
        coverage(args.coverage, args.correlation_um)
    else:
        speed(args.n_chains, args.skip_reference)


if __name__ == "__main__":
    main()
