"""The lab's experiment in the simulator at full length: ``paper_216mT_small.json`` (stiff
layer: a buckled chain) and its soft-layer twin ``paper_216mT_soft_small.json`` (breakup).

Runs each bundled example for its full ``n_steps`` and prints, per run: wall time, ns per
site-step, the chain's shape class, pieces, deflection, largest bead overlap, hairpin check,
the energy drift over the last 20 % against the convergence threshold, the regime verdict,
and the mesh moduli from record.json. The CI test (tests/chainshape/sim/
test_sim_examples_216mT.py) runs the stiff one at a reduced step count.

Usage::

    python benchmarks/bench_paper_216mT.py [--out DIR] [--only stiff|soft]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

EXAMPLES = {"stiff": "paper_216mT_small.json", "soft": "paper_216mT_soft_small.json"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--only", choices=sorted(EXAMPLES), default=None)
    a = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from chainshape.sim._cli import example_configs
    from chainshape.sim.config import load_config
    from chainshape.sim.regime import assess_config
    from chainshape.sim.run import run_simulation
    from chainshape.sim.system import SimulationError

    out = a.out or Path(tempfile.mkdtemp(prefix="bench-216mT-"))
    paths = {p.name: p for p in example_configs()}
    rc = 0
    for layer, name in EXAMPLES.items():
        if a.only and layer != a.only:
            continue
        cfg = load_config(paths[name])
        print(f"{name}: {assess_config(cfg).report()}")
        t0 = time.perf_counter()
        try:
            res = run_simulation(cfg, out / layer, progress=False)
        except SimulationError as exc:
            print(f"  FAILED after {time.perf_counter() - t0:.0f} s: {exc}")
            rc = 1
            continue
        wall = time.perf_counter() - t0
        rec = json.loads((out / layer / "record.json").read_text())["results"]
        ci, dr, mod = rec["chain_integrity"], rec["energy_drift_last20"], rec["mesh_moduli"]
        n = res.system.n_sites * res.steps_done
        print(
            f"  {res.steps_done} steps on {cfg.nx} x {cfg.ny} in {wall:.0f} s "
            f"({1e9 * wall / n:.0f} ns/site-step incl. outputs)\n"
            f"  shape {ci['shape_class']}, {ci['n_pieces']} piece(s), deflection "
            f"{ci['max_deflection_d']:.2f} d, max overlap {100 * ci['max_overlap']:.2f} %, "
            f"folded {ci['folded']} (max turn {ci['max_turn_deg']:.0f} deg)\n"
            f"  energy drift over the last 20 %: {dr.get('relative_over_window', float('nan')):.2e}"
            f" relative ({dr.get('relative_per_tau', float('nan')):.2e} per tau; threshold "
            f"{dr['threshold_relative_over_window']:g}): converged {dr['converged']}\n"
            f"  mesh: G = {mod['shear_modulus_2D_kT_per_um2']['value']:.5g} kT/um^2, K = "
            f"{mod['area_modulus_2D_kT_per_um2']['value']:.5g} kT/um^2, nu = "
            f"{mod['poisson_ratio_2D']['value']:.3f}\n  outputs: {out / layer}"
        )
    return rc


if __name__ == "__main__":
    sys.exit(main())
