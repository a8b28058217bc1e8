"""Time step of the soft-layer breakup example: the same physical run at several dt.

    python benchmarks/sim_soft_layer_dt.py [DT ...]      # default 1e-3 2.5e-4 4e-5

Runs ``soft_breakup_small.json`` (51 x 31 mesh, 8 beads, U0 = 1500 kT ramped in over half the
run) for the same physical time, 10 tau (the field ramped over the first 5 tau), at each dt, and
prints per dt: the outcome (shape class, pieces, largest gap), the mean kinetic temperature over
the last 20 %, the largest bond strain u = (r - r0) / (r_max - r0) seen in the trajectory frames
(every 0.1 tau), and the local omega dt there: the stiffest rest frequency of the mesh times
sqrt((1 + u^2) / (1 - u^2)^2), the (S22) curvature ratio (an upper bound; Verlet is unstable at
omega dt >= 2). Figures quoted in the example's notes (1 thread, loaded 2-core machine):
dt = 1e-3: u = 0.974, omega dt 2.04; 2.5e-4: 0.954, 0.29; 4e-5: 0.98, 0.11; broken in all three.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import tempfile
import time
from importlib import resources
from pathlib import Path

import h5py
import numpy as np

from chainshape.sim import build_system, load_config
from chainshape.sim.integrate import check_time_step
from chainshape.sim.run import run_simulation

T_TOTAL_TAU, T_RAMP_TAU, T_FRAME_TAU = 10.0, 5.0, 0.1


def largest_bond_strain(system, traj: Path) -> float:
    with h5py.File(traj) as f:
        pos = f["particles/mesh/position/value"][..., :2] / (1000.0 * system.length_unit_um)
    umax = 0.0
    for kind in (0, 1):
        sel = system.bond_kind == kind
        if not sel.any():
            continue
        _, r0, rmin, rmax = system.bond_params[kind]
        b = system.bonds[sel]
        r = np.linalg.norm(pos[:, b[:, 0]] - pos[:, b[:, 1]], axis=-1)
        u = np.where(r > r0, (r - r0) / (rmax - r0), (r0 - r) / (r0 - rmin))
        umax = max(umax, float(u.max()))
    return umax


def main(dts: list[float]) -> dict:
    path = resources.files("chainshape.sim") / "examples" / "soft_breakup_small.json"
    base = load_config(Path(str(path)))
    out = {}
    for dt in dts:
        n = round(T_TOTAL_TAU / dt)
        every = max(1, round(T_FRAME_TAU / dt))
        cfg = dataclasses.replace(
            base,
            dt=dt,
            n_steps=n,
            field_schedule=[
                {"step": 0, "strength": 0.0},
                {"step": round(T_RAMP_TAU / dt), "strength": 1.0},
            ],
            energy_every=every,
            trajectory_every=every,
            checkpoint_every=0,
        )
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = run_simulation(cfg, tmp, progress=False, make_plots=False)
            wall = time.perf_counter() - t0
            u = largest_bond_strain(res.system, Path(tmp) / "trajectory.h5")
        omega_dt = check_time_step(build_system(cfg))["omega_dt"]
        e = res.energies
        c = res.chains.iloc[0]
        out[dt] = {
            "steps": n,
            "wall_s": round(wall, 1),
            "shape_class": c.shape_class,
            "n_pieces": int(c.n_pieces),
            "max_gap_um": round(float(c.max_gap_um), 3),
            "temperature_kT_last_20pct": round(
                float(e[e.step >= 0.8 * n].temperature_kT.mean()), 4
            ),
            "max_bond_strain": round(u, 3),
            "omega_dt_at_rest": round(omega_dt, 4),
            "omega_dt_at_max_strain": round(omega_dt * math.sqrt((1 + u**2) / (1 - u**2) ** 2), 3),
        }
        print(f"dt = {dt:g}: {json.dumps(out[dt])}", flush=True)
    return out


if __name__ == "__main__":
    main([float(a) for a in sys.argv[1:]] or [1e-3, 2.5e-4, 4e-5])
