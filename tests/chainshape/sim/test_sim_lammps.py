"""LAMMPS export of the chain-in-gel model: tables against the analytic (S22), and LAMMPS against
our NumPy reference on the same random configurations (energies per term, per-site forces before
the rigid-body reduction, body forces and torques).

The table tests run everywhere; the cross-checks need the optional ``lammps`` module
(``pip install "softgel-toolkit[lammps]"``) and skip with that message where it is absent.
"""

from __future__ import annotations

import math
import os
import re

import numpy as np
import pandas as pd
import pytest

from chainshape.sim import build_system, compute_energy_forces, config_from_dict
from chainshape.sim import lammps as L
from chainshape.sim.system import VIRTUAL, update_virtual_sites
from labframe.cli import run_cli
from labframe.errors import InputError, PlausibilityWarning


def s22(x, K, x0, xmin, xmax):
    """Independent oracle: (S22) energy and -dV/dx, written out branch by branch."""
    x = np.asarray(x, dtype=float)
    e = np.empty_like(x)
    f = np.empty_like(x)
    lo = x < x0
    for sel, delta in ((lo, x0 - xmin), (~lo, xmax - x0)):
        u = (x[sel] - x0) / delta
        e[sel] = -0.5 * K * delta**2 * np.log(1.0 - u**2)
        f[sel] = -K * (x[sel] - x0) / (1.0 - u**2)
    return e, f


def read_table(path, name):
    """Rows (index, x, E, F) of section ``name`` of a LAMMPS table file, and its N."""
    lines = path.read_text().splitlines()
    i = lines.index(name)
    header = lines[i + 1].split()
    n = int(header[header.index("N") + 1])
    rows = np.array([list(map(float, ln.split())) for ln in lines[i + 3 : i + 3 + n]])
    assert rows.shape == (n, 4)
    return rows, n


def small_config(**kw):
    base = {
        "nx": 31,
        "ny": 21,
        "chains": [{"n_beads": 3}],
        "dipole_coupling": 5.0,
        "field_angle_deg": 80.0,
    }
    base.update(kw)
    return config_from_dict(base)


# ----------------------------------------------------------------------------- tables (no LAMMPS)


@pytest.mark.parametrize("n_points", [1000, 100_000])
def test_bond_table_file_matches_analytic_s22(tmp_path, n_points):
    s = build_system(small_config(table_points=n_points))
    a = s.lattice_constant
    path = tmp_path / "bonds.table"
    L.write_bond_table(path, s)
    n_common = L.bond_table_length(s)
    for name, (K, rmin, rmax) in {
        "BULK": (45.0, 0.1 * a, 3 * a),
        "STIFF": (45_000.0, -2 * a, 4 * a),
    }.items():
        rows, n = read_table(path, name)
        assert n == n_common  # LAMMPS has one table length for every bond type
        r, e, f = rows[:, 1], rows[:, 2], rows[:, 3]
        h = (rmax - rmin) / n_points
        # our cell-centred nodes r_k = r_min + (k + 1/2) h are among the rows ...
        k = np.round((r - rmin) / h - 0.5)
        on_node = np.abs((r - rmin) / h - 0.5 - k) < 1e-6
        assert on_node.sum() >= n_points * (0.66 if name == "STIFF" else 1.0) - 1
        e_ref, f_ref = s22(r[on_node], K, a, rmin, rmax)
        # 1e-12: the file stores repr() floats; only rounding of x separates them
        np.testing.assert_allclose(e[on_node], e_ref, rtol=1e-9, atol=1e-12 * np.abs(e_ref).max())
        np.testing.assert_allclose(f[on_node], f_ref, rtol=1e-9, atol=1e-12 * np.abs(f_ref).max())
        # ... the ends stay half a spacing inside the singular limits, never below r = 0 ...
        assert r[0] >= 0.0
        assert r[-1] == pytest.approx(rmax - h / 2, rel=1e-12)
        assert np.all(np.isfinite(e))
        assert np.all(np.isfinite(f))
        if name == "BULK":
            assert r[0] == pytest.approx(rmin + h / 2, rel=1e-12)
        else:
            assert r[0] < h  # clipped at 0: the first of our nodes at r >= 0
        # ... and the rows in between lie on our linear interpolation (same arithmetic)
        mid = ~on_node
        if mid.any():
            i = np.flatnonzero(mid)
            i = i[(i > 0) & (i < len(r) - 1)]
            lin = np.interp(r[i], r[on_node], e[on_node])
            np.testing.assert_allclose(e[i], lin, rtol=1e-9, atol=1e-9)
        # equally spaced (LAMMPS re-samples the file onto N equal intervals)
        np.testing.assert_allclose(np.diff(r), (r[-1] - r[0]) / (n - 1), rtol=1e-6)


def test_angle_table_runs_0_to_180_degrees_with_force_per_degree(tmp_path):
    n_points = 2000
    s = build_system(small_config(table_points=n_points))
    path = tmp_path / "angles.table"
    L.write_angle_table(path, s)
    rows, n = read_table(path, L.ANGLE_TABLE_NAME)
    assert n == 2 * n_points + 1
    th, e, f = rows[:, 1], rows[:, 2], rows[:, 3]
    assert th[0] == 0.0
    assert th[-1] == 180.0
    h = math.pi / n_points
    # odd rows: our nodes (k + 1/2) h, analytic values; F is -dE/dtheta per DEGREE
    e_ref, f_rad = s22(np.radians(th[1::2]), 100.0, math.pi / 3, 0.0, math.pi)
    np.testing.assert_allclose(np.radians(th[1::2]), (np.arange(n_points) + 0.5) * h, rtol=1e-12)
    np.testing.assert_allclose(e[1::2], e_ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(f[1::2], f_rad * math.pi / 180.0, rtol=1e-9, atol=1e-12)
    # per degree, not per radian: the column is the finite difference of E per degree (the
    # 57.3x mistake fails this by far; 1e-3: central differences on a 0.045-degree grid)
    i = np.arange(10, n - 10)
    fd = -(e[i + 1] - e[i - 1]) / (th[i + 1] - th[i - 1])
    core = (th[i] > 10) & (th[i] < 170)
    np.testing.assert_allclose(f[i][core], fd[core], rtol=1e-3, atol=1e-6)
    # the singular ends store the finite values half a spacing inside
    assert np.isfinite(e).all()
    assert np.isfinite(f).all()
    assert e[0] == e[1]
    assert e[-1] == e[-2]
    # a typical angle: 70 degrees by linear interpolation of the file = analytic to
    # h^2 E'' / 8 ~ 2e-5 relative at this table size (h = 0.09 degrees)
    e70 = np.interp(70.0, th, e)
    assert e70 == pytest.approx(
        s22([math.radians(70.0)], 100.0, math.pi / 3, 0, math.pi)[0][0], rel=1e-4
    )


def _deck_variable(deck, name):
    """The expression of ``variable NAME equal EXPR`` in a deck."""
    for ln in deck.splitlines():
        if ln.startswith(f"variable {name} equal "):
            return ln.split(" equal ", 1)[1]
    raise AssertionError(f"no variable {name}")


def _eval_lammps(expr, **values):
    """Evaluate a LAMMPS equal-style expression of ternary, sqrt, cos, sin, PI, + - * /, < <=
    and v_ names (the subset the deck uses) with Python: an independent reading of what the deck says."""
    for k, v in values.items():
        expr = expr.replace(f"v_{k}", repr(float(v)))
    names = {"ternary": lambda c, a, b: a if c else b, "PI": math.pi}
    names.update(sqrt=math.sqrt, cos=math.cos, sin=math.sin)
    return eval(expr, names)  # noqa: S307


@pytest.mark.parametrize("interpolation", ["linear", "step"])
def test_deck_runs_a_field_ramp_as_a_lammps_loop(tmp_path, interpolation):
    # 201 segments of a ramp over 20100 steps: one loop, not 201 unrolled run lines
    sched = [
        {"step": 0, "angle_deg": 0.0, "strength": 0.0},
        {"step": 5000, "angle_deg": 30.0, "strength": 0.5},
        {"step": 5000, "angle_deg": 35.0, "strength": 0.6},
        {"step": 15000, "angle_deg": 90.0, "strength": 1.0},
    ]
    cfg = small_config(
        n_steps=20100, table_points=1000, field_schedule=sched, field_interpolation=interpolation
    )
    s = build_system(cfg)
    exp = L.write_lammps_files(s, tmp_path, config=cfg, n_steps=20100, field_update_every=100)
    deck = exp.input_file.read_text()
    runs = [ln for ln in deck.splitlines() if ln.startswith("run ")]
    assert runs == ["run 0 post no", "run ${fn}"]
    assert "variable fseg loop 201" in deck
    assert deck.count(f"set type {L.ATOM_TYPE_CENTRE} dipole") == 1
    assert deck.index("run 0") < deck.index(f"set type {L.ATOM_TYPE_CENTRE} dipole")
    assert "jump SELF field_segment" in deck
    assert "special_bonds lj/coul 1.0 1.0 1.0" in deck
    assert "thermo_modify norm no" in deck
    assert "# needs the LAMMPS packages MOLECULE" in deck
    # the loop's field at each segment start is the unrolled export's (field_at_step)
    from chainshape.sim.system import field_at_step

    u0d3 = 5.0 * s.bead_diameter**3
    for first in range(0, 20100, 100):
        ang = _eval_lammps(_deck_variable(deck, "fang"), fstep=first)
        st = _eval_lammps(_deck_variable(deck, "fstr"), fstep=first)
        a_ref, s_ref = field_at_step(cfg, first)
        # 1e-12: the same linear interpolation, written once as np.interp and once as ternaries
        assert math.radians(ang) == pytest.approx(a_ref, abs=1e-12), first
        assert st == pytest.approx(s_ref, abs=1e-12), first
        mux = _eval_lammps(_deck_variable(deck, "mux"), fstr=st, fang=ang)
        assert mux == pytest.approx(math.sqrt(u0d3 * s_ref) * math.cos(a_ref), abs=1e-12)
        n = _eval_lammps(_deck_variable(deck, "fn").replace("v_fstep", str(first)))
        assert n == min(100, 20100 - first)


def test_exported_loop_deck_runs_in_lammps_with_the_scheduled_dipoles(lammps_module, tmp_path):
    # 250 steps in segments of 100: 3 segments (100, 100, 50), the dipoles set at 0, 100, 200
    cfg = small_config(
        n_steps=250,
        table_points=1000,
        energy_every=50,
        field_schedule=[{"step": 0, "angle_deg": 0.0}, {"step": 300, "angle_deg": 90.0}],
    )
    s = build_system(cfg)
    exp = L.write_lammps_files(
        s, tmp_path, config=cfg, n_steps=250, energy_every=50, field_update_every=100
    )
    lmp = lammps_module.lammps(cmdargs=["-log", str(tmp_path / "log.lammps"), "-screen", "none"])
    cwd = os.getcwd()
    try:
        os.chdir(tmp_path)
        lmp.file(exp.input_file.name)
        step = int(lmp.get_thermo("step"))
        nlocal = lmp.extract_global("nlocal")
        ids = np.array(lmp.numpy.extract_atom("id")[:nlocal])
        mu = np.array(lmp.numpy.extract_atom("mu")[:nlocal, :2])
    finally:
        os.chdir(cwd)
        lmp.close()
    assert step == 250
    log = (tmp_path / "log.lammps").read_text()
    seen = re.findall(r"field segment from step (\d+): angle (\S+) deg", log)
    assert [int(a) for a, _ in seen] == [0, 100, 200]
    for (_, ang), deg in zip(seen, (0.0, 30.0, 60.0), strict=True):
        assert float(ang) == pytest.approx(deg, abs=1e-9)
    # the moments left on the particle centres are the last segment's: 60 degrees
    centre = np.isin(ids - 1, s.body_sites[:, 0])
    m = math.sqrt(5.0 * s.bead_diameter**3)
    np.testing.assert_allclose(
        mu[centre], [[m * math.cos(math.pi / 3), m * math.sin(math.pi / 3)]] * 3, rtol=1e-12
    )
    # fix print repeats a segment's first step (each run's setup prints it): read as ours does
    rows = L.read_lammps_energies(tmp_path / "energies.lammps.txt", s, cfg)
    assert [r["step"] for r in rows] == [0, 50, 100, 150, 200, 250]


def test_cli_export_lammps_writes_files_and_rejects_bad_input(tmp_path, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text('{"nx": 21, "ny": 15, "chains": [{"n_beads": 2}], "table_points": 1000}')
    out = tmp_path / "exp"
    rc = run_cli(
        "chainshape",
        "t",
        ["chainshape.sim._cli_lammps"],
        ["sim", "export-lammps", str(cfg), "-o", str(out)],
    )
    assert rc == 0
    for name in (
        "in.chainshape",
        "system.data",
        "bodies.txt",
        "bonds.table",
        "angles.table",
        "record.json",
        "README.txt",
    ):
        assert (out / name).is_file(), name
    data = (out / "system.data").read_text()
    assert "315 atoms" in data
    assert "2 bond types" in data
    rc = run_cli(
        "chainshape",
        "t",
        ["chainshape.sim._cli_lammps"],
        ["sim", "export-lammps", str(tmp_path / "missing.json"), "-o", str(tmp_path / "x")],
    )
    assert rc == 2
    assert "missing.json" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


# ----------------------------------------------------------------------------- LAMMPS cross-checks


@pytest.fixture(scope="module")
def lammps_module():
    try:
        return L.load_lammps()
    except L.LammpsUnavailableError as exc:
        pytest.skip(f"LAMMPS cross-check needs the lammps module: {exc}")


def random_system(seed, **kw):
    """Seeded random configuration: mesh noise, displaced and rotated rigid bodies."""
    s = build_system(small_config(**kw))
    rng = np.random.default_rng(seed)
    a = s.lattice_constant
    free = s.site_type == 0
    s.positions[free] += rng.normal(scale=0.05 * a, size=(free.sum(), 2))
    # 0.1 a: close enough that some bead pairs overlap the WCA range (r < d)
    s.body_positions += rng.normal(scale=0.1 * a, size=s.body_positions.shape)
    s.body_orientations += rng.normal(scale=0.2, size=s.n_bodies)
    update_virtual_sites(s)
    return s


def assert_same(lmp, ours, scale):
    # 1e-6 relative: both sum the same linear interpolations of the same tables in float64;
    # what separates them is summation order (~1e-13 here); atol for near-zero components
    np.testing.assert_allclose(lmp, ours, rtol=1e-6, atol=1e-6 * scale)


@pytest.mark.parametrize(("layer", "omp"), [("stiff", 1), ("soft", 2)])
def test_lammps_energies_and_forces_match_reference(lammps_module, layer, omp):
    s = random_system(7, boundary_layer=layer, table_points=10_000)
    ef = compute_energy_forces(s)
    ev = L.evaluate_lammps(s, omp_threads=omp)
    assert ef.energies["wca"] > 0  # the configuration exercises every term
    for term in ("bond", "angle", "dipole", "wca"):
        assert ev.energies[term] == pytest.approx(ef.energies[term], rel=1e-6, abs=1e-9), term
    ref = L.reference_atom_forces(s, ef)
    assert_same(ev.atom_forces, ref, np.abs(ref).max())
    assert_same(ev.body_forces, ef.body_forces, np.abs(ef.body_forces).max())
    assert_same(ev.body_torques, ef.body_torques, np.abs(ef.body_torques).max())


def test_lammps_dipoles_stay_along_field_while_bodies_turn(lammps_module):
    s = random_system(3, table_points=5000, field_angle_deg=30.0, dipole_coupling=50.0)
    ev = L.evaluate_lammps(s, n_steps=200)
    turned = np.abs(ev.final.body_orientations - s.body_orientations)
    assert turned.max() > 1e-3  # the bodies did rotate ...
    mu = math.sqrt(50.0 * s.bead_diameter**3)
    want = mu * np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0))])
    np.testing.assert_allclose(ev.dipoles, np.tile(want, (s.n_bodies, 1)), rtol=1e-12)  # ... the
    # moments did not; and the final state is consistent: the body sites are still rigid
    fin = ev.final
    off = fin.positions[fin.body_sites] - fin.body_positions[:, None, :]
    np.testing.assert_allclose(
        np.hypot(off[..., 0], off[..., 1])[:, 1:], s.lattice_constant, rtol=1e-9
    )
    assert np.all(fin.site_type[fin.body_sites] == VIRTUAL)


def test_run_lammps_outputs_resume_and_mpi(lammps_module, tmp_path):
    cfg = small_config(
        n_steps=200, energy_every=50, trajectory_every=100, table_points=5000, dipole_coupling=20.0
    )
    s0 = build_system(cfg)
    e0 = compute_energy_forces(s0).energies
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        L.run_lammps(cfg, out, progress=False, make_plots=False, _interrupt_after_steps=100)
    assert (out / "checkpoint.npz").is_file()
    assert not (out / "energies.csv").exists()
    res = L.run_lammps(cfg, out, resume=True, progress=False, make_plots=False)
    assert res.system.step == 200
    assert res.steps_done == 100
    df = res.energies
    assert list(df.step) == [0, 50, 100, 150, 200]
    for term in ("bond", "angle", "dipole", "wca"):  # the first row is the initial state
        assert df[f"E_{term}"].iloc[0] == pytest.approx(e0[term], rel=1e-6, abs=1e-9)
    assert np.isfinite(df[["E_bond", "E_angle", "E_kinetic"]].to_numpy()).all()
    assert df.E_kinetic.iloc[-1] > 0
    for name in (
        "trajectory.h5",
        "final_state.h5",
        "contours.csv",
        "chains.csv",
        "record.json",
        "lammps/in.chainshape",
        "lammps/log.lammps",
    ):
        assert (out / name).is_file(), name
    assert len(res.contours) == 3
    # two MPI ranks: the same initial energies, a complete run
    out2 = tmp_path / "mpi"
    res2 = L.run_lammps(cfg, out2, mpi_ranks=2, progress=False, make_plots=False)
    assert res2.system.step == 200
    row0 = res2.energies.iloc[0]
    for term in ("bond", "angle", "dipole", "wca"):
        assert row0[f"E_{term}"] == pytest.approx(e0[term], rel=1e-6, abs=1e-9)


def _config_file(tmp_path, **kw):
    """small_config() as a JSON file: 20 steps, energies every 10, 5000 table points."""
    import json

    raw = {
        "nx": 31,
        "ny": 21,
        "chains": [{"n_beads": 3}],
        "dipole_coupling": 5.0,
        "field_angle_deg": 80.0,
        "n_steps": 20,
        "energy_every": 10,
        "table_points": 5000,
        **kw,
    }
    path = tmp_path / "c.json"
    path.write_text(json.dumps(raw))
    return path


def test_sim_run_engine_lammps_forwards_mpi_ranks_and_omp_threads(lammps_module, tmp_path):
    import json

    cfg = _config_file(tmp_path, trajectory_every=10)
    e0 = compute_energy_forces(build_system(small_config(table_points=5000))).energies
    out = tmp_path / "run"
    argv = ["sim", "run", str(cfg), "-o", str(out), "--engine", "lammps", "--no-plots"]
    argv += ["--mpi-ranks", "2", "--omp-threads", "2"]
    assert run_cli("chainshape", "t", ["chainshape.sim._cli"], argv) == 0
    rec = json.loads((out / "record.json").read_text())
    assert rec["parameters"]["engine"] == "lammps"
    assert rec["parameters"]["mpi_ranks"] == 2
    assert rec["parameters"]["omp_threads"] == 2
    assert rec["results"]["step"] == 20
    assert not (out / "mesh.png").exists()  # --no-plots reaches run_lammps
    log = (out / "lammps" / "log.lammps").read_text()
    # LAMMPS's own log says how it ran: 2 MPI ranks x 2 OpenMP threads
    assert re.search(r"2 by 1 by 1 MPI processor grid", log)
    assert re.search(r"using 2 OpenMP thread", log)
    en = pd.read_csv(out / "energies.csv")
    assert list(en.step) == [0, 10, 20]
    for term in ("bond", "angle", "dipole", "wca"):  # the initial state, as our reference
        assert en[f"E_{term}"].iloc[0] == pytest.approx(e0[term], rel=1e-6, abs=1e-9)


def test_both_engines_refuse_the_same_unstable_time_step(lammps_module, tmp_path):
    # one prologue (run.prepare_run) for both engines: same error fields, nothing written
    from chainshape.sim.run import run_simulation

    cfg = small_config(dt=0.05, n_steps=5)
    errors = []
    for engine in ("native", "lammps"):
        out = tmp_path / engine
        with pytest.raises(InputError) as info:
            run_simulation(cfg, out, engine=engine, progress=False, make_plots=False)
        errors.append((info.value.message, info.value.key, info.value.expected))
        assert not out.exists()
    assert errors[0] == errors[1]
    assert errors[0][1] == "dt"
    # and the same coarse-time-step warning (omega dt ~ 0.9 at dt = 0.003, stiff layer)
    cfg = small_config(dt=0.003, n_steps=2, energy_every=1, table_points=5000)
    found = []
    for engine in ("native", "lammps"):
        with pytest.warns(PlausibilityWarning, match="steps per period"):
            res = run_simulation(
                cfg, tmp_path / f"w_{engine}", engine=engine, progress=False, make_plots=False
            )
        assert res.system.step == 2
        found.append([w for w in res.warnings if "steps per period" in w])
    assert len(found[0]) == 1
    assert found[0] == found[1]


def test_run_lammps_without_lammps_says_how_to_install(monkeypatch, tmp_path):
    # as on a machine without the optional module (the loader's cached verdict)
    msg = "the lammps Python module is not installed (No module named 'lammps'); "
    monkeypatch.setattr(L, "_LOADED", {"error": msg + L.INSTALL_HINT})
    assert not L.lammps_available()
    with pytest.raises(InputError, match=r"pip install .*lammps"):
        L.run_lammps(small_config(n_steps=10), tmp_path / "out")
    assert not (tmp_path / "out").exists()


def _wrapper(path, marker, target, env_line=""):
    """A shell script standing in for a site's executable: records its arguments, runs target."""
    path.write_text(
        f'#!/bin/sh\n{env_line}\nprintf "%s\\n" "$@" >> "{marker}"\nexec "{target}" "$@"\n'
    )
    path.chmod(0o755)
    return path


def test_site_lammps_binary_and_launcher(lammps_module, tmp_path, monkeypatch):
    import json
    import shlex
    import sys
    from pathlib import Path

    wheel_lmp = Path(lammps_module.__file__).parent / "lmp"
    lib = L._mpich_lib_dir()
    # a "site" LAMMPS that needs its own library path, as a module system would set it
    env_line = f'export LD_LIBRARY_PATH="{lib}:$LD_LIBRARY_PATH"' if lib else ""
    site_lmp = _wrapper(tmp_path / "site lmp", tmp_path / "lmp.args", wheel_lmp, env_line)
    mpiexec = Path(sys.prefix) / "bin" / "mpiexec"
    if not mpiexec.exists():
        pytest.skip(f"no mpiexec at {mpiexec}")
    launcher = _wrapper(tmp_path / "site-mpirun", tmp_path / "mpi.args", mpiexec)
    cfg = _config_file(tmp_path)
    e0 = compute_energy_forces(build_system(small_config(table_points=5000))).energies
    # 1. the executable from the environment variable, serial: a subprocess run of it
    monkeypatch.setenv(L.LAMMPS_CMD_ENV, shlex.quote(str(site_lmp)))
    out = tmp_path / "serial"
    argv = ["sim", "run", str(cfg), "-o", str(out), "--engine", "lammps", "--no-plots"]
    assert run_cli("chainshape", "t", ["chainshape.sim._cli"], argv) == 0
    assert "-in\nin.chainshape\n" in (tmp_path / "lmp.args").read_text()
    rec = json.loads((out / "record.json").read_text())
    assert rec["parameters"]["lammps_command"] == [str(site_lmp)]
    assert rec["results"]["lammps_version"].startswith("LAMMPS (")
    assert rec["results"]["lammps_packages"] == ["MOLECULE", "DIPOLE", "RIGID"]
    en = pd.read_csv(out / "energies.csv")
    assert en["E_bond"].iloc[0] == pytest.approx(e0["bond"], rel=1e-6)
    # 2. options beat the environment: a launcher with a {ranks} placeholder, 2 ranks
    monkeypatch.setenv(L.LAMMPS_CMD_ENV, "/nonexistent/lmp")
    out = tmp_path / "mpi"
    argv = ["sim", "run-lammps", str(cfg), "-o", str(out), "--no-plots", "--no-progress"]
    argv += ["--lammps-cmd", shlex.quote(str(site_lmp)), "--mpi-ranks", "2"]
    argv += ["--mpi-cmd", f"{shlex.quote(str(launcher))} -n {{ranks}}"]
    assert run_cli("chainshape", "t", ["chainshape.sim._cli_lammps"], argv) == 0
    assert (tmp_path / "mpi.args").read_text().splitlines()[:3] == ["-n", "2", str(site_lmp)]
    log = (out / "lammps" / "log.lammps").read_text()
    assert re.search(r"2 by 1 by 1 MPI processor grid", log)
    # 3. a launcher that is not there: one clear error naming the flag, nothing written
    argv = ["sim", "run", str(cfg), "-o", str(tmp_path / "x"), "--engine", "lammps"]
    argv += ["--lammps-cmd", str(site_lmp), "--mpi-cmd", "/nonexistent/srun"]
    assert run_cli("chainshape", "t", ["chainshape.sim._cli"], argv) == 2


def test_table_warnings_are_exactly_the_refined_nodes(lammps_module, tmp_path):
    # LAMMPS flags a node whose force is not between the secant slopes of E to its neighbours.
    # The export refines each table onto one common length by inserting nodes on the linear
    # interpolant of E and of F separately (as the model interpolates): those, and only those,
    # are flagged. The deck says so; this checks the count: N - n per table.
    cfg = small_config(table_points=1000)
    s = build_system(cfg)
    exp = L.write_lammps_files(s, tmp_path, config=cfg, n_steps=0)
    assert "inconsistent with -dE/dr" in exp.input_file.read_text()
    lmp = lammps_module.lammps(cmdargs=["-log", str(tmp_path / "log.lammps"), "-screen", "none"])
    cwd = os.getcwd()
    try:
        os.chdir(tmp_path)
        lmp.file(exp.input_file.name)
    finally:
        os.chdir(cwd)
        lmp.close()
    log = (tmp_path / "log.lammps").read_text()
    flagged = [
        (int(a), int(b))
        for a, b in re.findall(r"WARNING: (\d+) of (\d+) force values in table", log)
    ]
    n_nodes = [len(L.bond_table_rows(t)[0]) for t in s.bond_tables]  # 1000 and 667 (clipped)
    n_common = L.bond_table_length(s)
    assert flagged == [(n_common - n, n_common) for n in n_nodes]
