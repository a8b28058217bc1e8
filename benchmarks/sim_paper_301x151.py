"""The paper's two outcomes (issue 10, point 6) on a 301 x 151 mesh at the calibrated 216.4 mT
moment: stiff layer -> buckling with an interior undulation, soft layer -> breakup.

Builds both runs from the bundled ``paper_216mT_small.json`` (lab units, its knobs and G'
mapping) with ``--nx`` x ``--ny`` sites and one chain of ``--beads`` beads across the field,
times a short warm-up first (ns per site-step, one thread), runs ``--steps`` steps (field
ramp over the first ``--ramp``), and prints per run the shape class, pieces, overlaps,
deflection, the undulation's wavelength (chains.csv: 2 x the mean distance between sign
changes of the deflection) and the energy drift of the last 20 %. The wavelength is compared
with 2 pi (C_b / C_d)^(1/4) of the minimal model when ``--cbcd FILE`` (the JSON of
:func:`chainshape.sim.chainmech.measure_chain_stiffness`) is given. Outputs (mesh.png etc.)
go to ``--out``/stiff and ``--out``/soft.

Usage::

    python benchmarks/sim_paper_301x151.py --out /tmp/p301 [--only stiff] [--steps 45000]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--nx", type=int, default=301)
    ap.add_argument("--ny", type=int, default=151)
    ap.add_argument("--beads", type=int, default=40)
    ap.add_argument("--steps", type=int, default=45000)
    ap.add_argument("--ramp", type=int, default=30000)
    ap.add_argument("--only", choices=["stiff", "soft"], default=None)
    ap.add_argument("--config", default=None, help="lab-unit config (default the example)")
    ap.add_argument("--cbcd", default=None, help="C_b, C_d JSON (chainmech)")
    a = ap.parse_args(argv)
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    from chainshape.sim._cli import example_configs
    from chainshape.sim.config import ChainSpec, load_config
    from chainshape.sim.integrate import Workspace, advance
    from chainshape.sim.regime import assess_config
    from chainshape.sim.run import run_simulation
    from chainshape.sim.system import SimulationError, build_system

    path = a.config or next(p for p in example_configs() if p.name == "paper_216mT_small.json")
    base = load_config(path)
    cbcd = json.loads(Path(a.cbcd).read_text()) if a.cbcd else None
    rc = 0
    for layer in ("stiff", "soft"):
        if a.only and layer != a.only:
            continue
        cfg = dataclasses.replace(
            base,
            nx=a.nx,
            ny=a.ny,
            boundary_layer=layer,
            chains=[ChainSpec(a.beads, 0.0, 0.0, 0.0)],
            n_steps=a.steps,
            field_schedule=[{"step": 0, "strength": 0.0}, {"step": a.ramp, "strength": 1.0}],
            trajectory_every=0,
            checkpoint_every=0,
            energy_every=500,
        )
        print(f"{layer}: {assess_config(cfg).report()}", flush=True)
        s = build_system(cfg)
        ws = Workspace.for_system(s)
        advance(s, 20, workspace=ws)
        t0 = time.process_time()
        advance(s, 200, workspace=ws)
        ns = 1e9 * (time.process_time() - t0) / (200 * s.n_sites)
        print(
            f"  {s.n_sites} sites: {ns:.0f} ns/site-step (CPU, 1 thread) -> {a.steps} steps "
            f"~ {ns * 1e-9 * s.n_sites * a.steps / 60:.1f} min",
            flush=True,
        )
        t0 = time.perf_counter()
        try:
            res = run_simulation(cfg, a.out / layer, progress=False)
        except SimulationError as exc:
            print(f"  FAILED after {time.perf_counter() - t0:.0f} s: {exc}", flush=True)
            rc = 1
            continue
        rec = json.loads((a.out / layer / "record.json").read_text())["results"]
        ci, dr = rec["chain_integrity"], rec["energy_drift_last20"]
        ch = res.chains.iloc[0]
        d_um = cfg.bead_diameter * cfg.length_unit_um
        print(
            f"  done in {time.perf_counter() - t0:.0f} s: {ch.shape_class}, {int(ch.n_pieces)} "
            f"piece(s), max deflection {ch.max_deflection_um / d_um:.2f} d, max overlap "
            f"{100 * ci['max_overlap']:.2f} %, folded {ci['folded']}, wavelength "
            f"{ch.wavelength_um:.3g} um = {ch.wavelength_um / d_um:.3g} d; drift "
            f"{dr.get('relative_over_window', math.nan):.2e} over the last 20 % "
            f"(converged {dr['converged']})",
            flush=True,
        )
        if cbcd:
            lam = cbcd["wavelength_L"] * cfg.length_unit_um
            print(
                f"  minimal model: 2 pi (C_b / C_d)^(1/4) = {lam:.3g} um "
                f"(C_b = {cbcd['C_b_E_L']:.4g} kT um, C_d = {cbcd['C_d_E_per_L3']:.4g} kT/um^3);"
                f" measured / model = {ch.wavelength_um / lam:.3g}",
                flush=True,
            )
    return rc


if __name__ == "__main__":
    sys.exit(main())
