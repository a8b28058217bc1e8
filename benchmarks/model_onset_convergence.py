"""Onset of the chain undulation: convergence with the number of beads, and solver speed.

Run:  python benchmarks/model_onset_convergence.py [--figures DIR]

Prints
1. the thresholds of the straight discrete chain (Hessian, :func:`finite_chain_onset`) for
   N = 25 ... 400 beads next to the infinite-lattice value, the continuum inextensible value
   (W^2 = 4 C_b C_d) and the SI's S20 value (W^2 = 16 C_b C_d);
2. the interior amplitude of the ansatz-free minimiser vs W^2 / (16 C_b C_d) for N = 50, 100,
   200 and the onset extrapolated from A^2 ~ (r - r*) above it;
3. the (S18) integrations of Fig. S10 (corrected, corrected with the length multiplier of the
   inextensible chain, and as printed);
4. the speed of the ansatz-free solver with the analytic gradient against the same L-BFGS-B
   with scipy's finite-difference gradient (the named peer), same starts, same machine.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
from scipy import optimize

from chainshape import model as M
from chainshape.model import energy as ME
from chainshape.model import equilibrium as MQ
from chainshape.model import onset as O

B = 2.53  # C_b / (W d^2): critical wavelength ~15 beads


def thresholds():
    lat = 1.0 / (16 * B * O.lattice_onset(B, 0.1)["c_critical"])
    print("1. thresholds of the straight chain, r = W^2 / (16 C_b C_d), b = C_b/(W d^2) = 2.53")
    print(f"   infinite lattice {lat:.5f}; continuum inextensible 0.25; SI S20 1.0")
    print("   N      r_interior  (r - r_lattice)/r_lattice   r_end")
    for n in (25, 50, 100, 200, 400):
        r = O.finite_chain_onset(n, B)
        print(
            f"   {n:4d}   {r['ratio_interior']:.5f}     {r['ratio_interior'] / lat - 1:+.4f}"
            f"                  {r['ratio_end']:.5f}"
        )


def minimiser_scan(fig_dir):
    print("2. interior RMS deflection (central half, units of d) of the minimiser")
    rs = np.array([0.15, 0.2, 0.22, 0.24, 0.26, 0.28, 0.3, 0.35, 0.5, 1.0])
    print("   N    " + " ".join(f"{r:6.2f}" for r in rs) + "   r* (A^2 ~ r - r*)")
    curves = {}
    for n in (50, 100, 200):
        amp = []
        for r in rs:
            sol = M.solve(M.ChainModel.dimensionless(B, 1 / (16 * B * r), n), n_starts=6)
            yb = 0.5 * (sol.y_um[1:] + sol.y_um[:-1])
            s = np.arange(n) + 0.5 - 0.5 * n
            amp.append(float(np.sqrt(np.mean(yb[np.abs(s) < n / 4] ** 2))))
        amp = np.array(amp)
        sel = (rs >= 0.26) & (rs <= 0.3)
        k, c0 = np.polyfit(rs[sel], amp[sel] ** 2, 1)
        curves[n] = amp
        print(f"   {n:3d}  " + " ".join(f"{a:6.3f}" for a in amp) + f"   {-c0 / k:.4f}")
    if fig_dir:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.6))
        for n, a in curves.items():
            ax.plot(rs, a, "o-", label=f"N = {n}")
        ax.axvline(0.25, ls="--", c="k", lw=0.8, label=r"$W^2 = 4 C_b C_d$")
        ax.axvline(1.0, ls=":", c="r", lw=0.8, label=r"$W^2 = 16 C_b C_d$ (S20)")
        ax.set_xlabel(r"$W^2 / (16 C_b C_d)$")
        ax.set_ylabel("interior RMS deflection / d")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(Path(fig_dir) / "onset_minimiser.png", dpi=120)
        plt.close(fig)


def fig_s10(fig_dir):
    print("3. (S18) from the centre, Fig. S10 cases (W = 1, C_b = 1/(4 pi^2), W^2/16CbCd = 1.9)")
    variants = {
        "corrected": {"corrected": True},
        "inextensible": {"corrected": True, "inextensible": True},
        "as printed": {"corrected": False},
    }
    titles = {
        "corrected": "(S18) corrected (SI: no length multiplier)",
        "inextensible": "corrected + length multiplier (inextensible)",
        "as printed": "(S18) as printed (y'^3)",
    }
    out = {}
    for tag, kw in variants.items():
        cases = O.figure_s10_cases(**kw)
        out[tag] = cases
        for k, c in cases.items():
            print(
                f"   {tag:12s} ({k}) y'(0) = {c.slope0:8.4f}, y'''(0) = {c.third0:9.3f}, "
                f"x_end = {c.x_end:.3f}, {'diverges' if c.diverged else 'bounded '}, "
                f"{c.extrema_x.size} extrema"
            )
    if fig_dir:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, axes = plt.subplots(1, 3, figsize=(13, 3.4), sharey=True)
        for ax, tag in zip(axes, variants, strict=True):
            for k, c in out[tag].items():
                ax.plot(c.x, c.y, label=f"({k}) y({c.x_peak})={c.y_peak}")
            ax.set_ylim(-0.6, 0.6)
            ax.set_xlabel("x")
            ax.set_title(titles[tag], fontsize=9)
        axes[0].set_ylabel("y")
        axes[0].legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(Path(fig_dir) / "fig_s10.png", dpi=120)
        plt.close(fig)


def speed():
    print("4. ansatz-free solver, 6 starts, no hops: analytic vs finite-difference gradient")
    for n in (50, 100, 200):
        mdl = M.ChainModel.dimensionless(B, 1 / (16 * B * 0.3), n)
        t0 = time.perf_counter()
        sol = M.solve(mdl, n_starts=6, n_hops=0)  # the same 6 starts as the peer
        t_an = time.perf_counter() - t0
        rng = np.random.default_rng(0)
        starts = MQ._discrete_starts(n, mdl.b, mdl.c, 6, rng, None)
        w = ME._centre_weights(n)
        bounds = [(-ME._THETA_MAX, ME._THETA_MAX)] * n + [(None, None)]

        def energy_only(z, b=mdl.b, c=mdl.c, w=w):
            return ME._chain_energy_grad(z, b, c, "paper", w)[0]

        t0 = time.perf_counter()
        best = math.inf
        for th in starts:
            res = optimize.minimize(
                energy_only,
                np.concatenate([th, [0.0]]),
                method="L-BFGS-B",
                bounds=bounds,
                options={"maxiter": 50_000, "ftol": 1e-15, "gtol": 1e-10, "maxcor": 30},
            )
            best = min(best, res.fun)
        t_fd = time.perf_counter() - t0
        e_an = sol.energy_J / mdl.energy_unit_J
        print(
            f"   N = {n:3d}: analytic {t_an:.3f} s, finite differences {t_fd:.3f} s "
            f"(x{t_fd / t_an:.1f}); energies {e_an:.8f} vs {best:.8f} (units W d)"
        )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--figures", help="folder for onset_minimiser.png and fig_s10.png")
    args = ap.parse_args()
    if args.figures:
        Path(args.figures).mkdir(parents=True, exist_ok=True)
    thresholds()
    minimiser_scan(args.figures)
    fig_s10(args.figures)
    speed()


if __name__ == "__main__":
    main()
