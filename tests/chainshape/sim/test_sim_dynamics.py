"""chainshape.sim dynamics: NVE drift, Langevin temperature, rigid-body diffusion, restart."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from chainshape.sim import ChainSpec, SimConfig, build_system
from chainshape.sim.integrate import Workspace, advance, energies
from chainshape.sim.run import run_simulation
from chainshape.sim.system import FREE


def _nve_fluctuation(dt, n_time):
    cfg = SimConfig(
        nx=25,
        ny=17,
        dipole_coupling=300.0,
        gamma=0.0,
        kT=0.0,
        dt=dt,
        potential_form="analytic",
        chains=[ChainSpec(3, -0.5, -0.8, 0.0), ChainSpec(1, 0.5, 1.3, 0.0)],
    )
    s = build_system(cfg)
    rng = np.random.default_rng(0)
    free = s.site_type == FREE
    s.velocities[free] = rng.normal(0, 1.0, (free.sum(), 2))
    s.body_velocities[:] = rng.normal(0, 0.1, (s.n_bodies, 2))
    s.body_angular_velocities[:] = rng.normal(0, 0.1, s.n_bodies)
    ws = Workspace.for_system(s)
    chunk = int(round(0.2 / dt))
    e = []
    for _ in range(n_time):
        ep = energies(s, workspace=ws)
        e.append(sum(ep.values()) + advance(s, chunk, workspace=ws))
    return np.array(e)


def test_nve_energy_conserved_and_second_order():
    e1 = _nve_fluctuation(1e-3, 40)
    e2 = _nve_fluctuation(5e-4, 40)
    f1 = np.abs(e1 - e1[0]).max() / e1[0]
    f2 = np.abs(e2 - e2[0]).max() / e2[0]
    # measured 8e-4 at dt = 1e-3 (kinetic energy ~ 680 kT): bound 3e-3
    assert f1 < 3e-3
    # velocity Verlet: energy error ~ dt^2 -> halving dt divides it by ~4
    assert 2.5 < f1 / f2 < 6.0
    # no systematic drift beyond the fluctuation over 8 tau
    assert abs(e1[-8:].mean() - e1[:8].mean()) / e1[0] < 5e-4


def test_langevin_temperature_of_mesh_sites():
    s = build_system(SimConfig(nx=20, ny=20, dt=0.002, seed=3))
    ws = Workspace.for_system(s)
    n_dof = 2 * int(np.sum(s.site_type == FREE))
    advance(s, 2000, workspace=ws)  # 4 tau >> m / gamma = 1 tau
    t = np.array([2 * advance(s, 20, workspace=ws) / n_dof for _ in range(1000)])
    # 1000 samples 0.04 tau apart; KE correlation time ~ 0.5 tau -> ~80 independent samples of
    # relative spread sqrt(2 / 648) = 5.5 %: standard error ~0.6 %, so 2 % is > 3 sigma
    assert t.mean() == pytest.approx(1.0, rel=0.02)


def test_free_rigid_bodies_diffuse_and_thermalise():
    """Non-interacting bodies: MSD = 2 d kT / gamma [t - tau_m (1 - exp(-t / tau_m))]."""
    chains = [ChainSpec(1, x, y) for x in np.arange(-7.5, 8, 3.0) for y in np.arange(-6.5, 7, 2.6)]
    cfg = SimConfig(
        nx=37,
        ny=37,
        dt=0.01,
        seed=5,
        particle_mass=1.0,
        particle_inertia=1.0,
        wca_epsilon=0.0,
        potential_form="analytic",
        chains=chains,
    )
    s = build_system(cfg)
    # switch the mesh off (zero stiffness, limits far away): free sites are an ideal gas
    s.bond_params[:] = [0.0, 0.0, -1e9, 1e9]
    s.angle_params[:] = [0.0, 0.0, -10.0, 10.0]
    ws = Workspace.for_system(s)
    advance(s, 300, workspace=ws)
    n_dof = 2 * int(np.sum(s.site_type == FREE)) + 3 * s.n_bodies
    xs, phis, temps = [s.body_positions.copy()], [s.body_orientations.copy()], []
    for _ in range(160):
        temps.append(2 * advance(s, 50, workspace=ws) / n_dof)
        xs.append(s.body_positions.copy())
        phis.append(s.body_orientations.copy())
    x, phi = np.array(xs), np.array(phis)
    # ~2600 dof x 160 samples: standard error well below 0.5 %
    assert np.mean(temps) == pytest.approx(1.0, rel=0.02)
    lag = 8  # 4 tau = 4 tau_m: "long times"
    t = lag * 0.5
    ou = t - 1.0 * (1 - math.exp(-t))
    msd = np.mean(np.sum((x[lag:] - x[:-lag]) ** 2, axis=-1))
    msd_rot = np.mean((phi[lag:] - phi[:-lag]) ** 2)
    # 36 bodies x 2 axes x ~20 windows: relative standard error ~4 % (rotation ~6 %); 3 sigma
    assert msd == pytest.approx(2 * 2 * cfg.kT / cfg.gamma * ou, rel=0.12)
    assert msd_rot == pytest.approx(2 * 1 * cfg.kT / cfg.gamma * ou, rel=0.18)


def _small_run_config(**kw):
    base = dict(
        nx=25,
        ny=17,
        dipole_coupling=400.0,
        dt=1e-3,
        n_steps=400,
        energy_every=50,
        trajectory_every=100,
        checkpoint_every=100,
        seed=11,
        field_angle_deg=80.0,
        chains=[ChainSpec(3, 0.0, 0.0, 0.0)],
        field_schedule=[{"step": 0, "strength": 0.0}, {"step": 200, "strength": 1.0}],
    )
    base.update(kw)
    return SimConfig(**base)


def test_restart_is_bit_identical(tmp_path):
    cfg = _small_run_config()
    ref = run_simulation(cfg, tmp_path / "ref", progress=False, make_plots=False)
    with pytest.raises(KeyboardInterrupt):
        run_simulation(
            cfg, tmp_path / "cut", progress=False, make_plots=False, _interrupt_after_steps=170
        )
    assert (tmp_path / "cut" / "checkpoint.npz").exists()
    assert not (tmp_path / "cut" / "energies.csv").exists()  # nothing published yet
    res = run_simulation(cfg, tmp_path / "cut", resume=True, progress=False, make_plots=False)
    assert res.system.step == ref.system.step == 400
    np.testing.assert_array_equal(res.system.positions, ref.system.positions)
    np.testing.assert_array_equal(res.system.velocities, ref.system.velocities)
    np.testing.assert_array_equal(res.system.body_orientations, ref.system.body_orientations)
    a = pd.read_csv(tmp_path / "ref" / "energies.csv")
    b = pd.read_csv(tmp_path / "cut" / "energies.csv")
    pd.testing.assert_frame_equal(a, b)
    import h5py

    with (
        h5py.File(tmp_path / "ref" / "trajectory.h5") as fa,
        h5py.File(tmp_path / "cut" / "trajectory.h5") as fb,
    ):
        np.testing.assert_array_equal(
            fa["particles/mesh/position/step"][...], fb["particles/mesh/position/step"][...]
        )
        np.testing.assert_array_equal(
            fa["particles/mesh/position/value"][...], fb["particles/mesh/position/value"][...]
        )


def test_resume_with_other_config_is_refused(tmp_path):
    from labframe.errors import InputError

    cfg = _small_run_config(n_steps=100)
    with pytest.raises(KeyboardInterrupt):
        run_simulation(cfg, tmp_path, progress=False, make_plots=False, _interrupt_after_steps=50)
    with pytest.raises(InputError, match="different config"):
        run_simulation(
            _small_run_config(n_steps=100, seed=12),
            tmp_path,
            resume=True,
            progress=False,
            make_plots=False,
        )


def test_sigint_writes_checkpoint_and_resume_completes(tmp_path):
    import os
    import signal
    import threading

    cfg = _small_run_config(
        n_steps=200_000, checkpoint_every=0, trajectory_every=0, energy_every=1000
    )
    timer = threading.Timer(1.0, lambda: os.kill(os.getpid(), signal.SIGINT))
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            run_simulation(cfg, tmp_path, progress=False, make_plots=False)
    finally:
        timer.cancel()
    with np.load(tmp_path / "checkpoint.npz") as z:
        import json

        step = json.loads(bytes(z["meta"]).decode())["step"]
    assert 0 < step < 200_000
    res = run_simulation(
        dataclasses_replace(cfg, n_steps=step + 100),
        tmp_path,
        resume=True,
        progress=False,
        make_plots=False,
    )
    assert res.system.step == step + 100


def dataclasses_replace(cfg, **kw):
    import dataclasses

    return dataclasses.replace(cfg, **kw)


def test_finished_run_can_be_extended(tmp_path):
    cfg = _small_run_config(n_steps=100, trajectory_every=50, checkpoint_every=0)
    run_simulation(cfg, tmp_path, progress=False, make_plots=False)
    res = run_simulation(cfg, tmp_path, resume=True, n_steps=150, progress=False, make_plots=False)
    assert res.system.step == 150
    ref = run_simulation(cfg, tmp_path / "ref", n_steps=150, progress=False, make_plots=False)
    np.testing.assert_array_equal(res.system.positions, ref.system.positions)
    import h5py

    with h5py.File(tmp_path / "trajectory.h5") as f:
        assert list(f["particles/mesh/position/step"][...]) == [0, 50, 100, 150]
