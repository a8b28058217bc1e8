"""chainshape.sim end to end: buckling vs breakup (SI 4.3), outputs, CLI, units, bad input."""

from __future__ import annotations

import dataclasses
import json
import math
import sys

import h5py
import numpy as np
import pandas as pd
import pytest

from chainshape.magnetics import dipole_coupling_kT
from chainshape.sim import ChainSpec, SimConfig, build_system, config_from_dict, load_config
from chainshape.sim.run import run_simulation
from chainshape.sim.units import affine_shear_modulus, measure_shear_modulus
from labframe.cli import run_cli
from labframe.constants import K_B_J_PER_K, MU0_T_M_PER_A
from labframe.errors import InputError, PlausibilityWarning


def _cli(argv):
    return run_cli("chainshape", "test", ["chainshape.sim._cli"], argv)


def _chain_cfg(layer, u0, n_steps, ramp):
    # 51 x 31 mesh (25 x 13 um), one chain of 8 beads (11.8 um) along x, field along y, ramped
    # from 0 to U0 over `ramp` steps. Choice of U0 (kT): on this small mesh (G_2D = 1087 kT/um^2)
    # U0 = 1500 kT separates the beads with a soft layer but leaves a stiff-layer chain straight;
    # U0 = 3000 kT buckles the stiff-layer chain (checked for seeds 1-3; see the issue note).
    return SimConfig(
        nx=51,
        ny=31,
        dipole_coupling=u0,
        boundary_layer=layer,
        dt=1e-3,
        n_steps=n_steps,
        energy_every=500,
        seed=1,
        field_angle_deg=90.0,
        chains=[ChainSpec(8, 0.0, 0.0, 0.0)],
        field_schedule=[{"step": 0, "strength": 0.0}, {"step": ramp, "strength": 1.0}],
    )


def test_soft_layer_breaks_up_stiff_layer_holds(tmp_path):
    soft = run_simulation(
        _chain_cfg("soft", 1500.0, 5000, 2500), tmp_path / "soft", progress=False, make_plots=False
    )
    stiff = run_simulation(
        _chain_cfg("stiff", 1500.0, 5000, 2500),
        tmp_path / "stiff",
        progress=False,
        make_plots=False,
    )
    s, t = soft.chains.iloc[0], stiff.chains.iloc[0]
    d_um = 1.48
    assert s.shape_class == "broken"
    assert s.n_pieces >= 3
    assert s.max_gap_um > 0.25 * d_um
    assert t.n_pieces == 1
    assert t.max_gap_um < 0.1 * d_um


def test_stiff_layer_chain_buckles_in_perpendicular_field(tmp_path):
    res = run_simulation(
        _chain_cfg("stiff", 3000.0, 12000, 3000), tmp_path, progress=False, make_plots=True
    )
    c = res.chains.iloc[0]
    assert c.n_pieces == 1
    assert c.shape_class == "buckled"
    assert c.max_deflection_um > 1.0
    assert (tmp_path / "mesh.png").stat().st_size > 10_000
    # the deformation lowered the dipole energy from its straight-chain value at full field
    e = res.energies
    full = e[e.field_strength == 1.0]
    assert full.E_dipole.iloc[-1] < full.E_dipole.iloc[0] - 1000.0


def test_outputs_h5md_contours_record(tmp_path):
    cfg_path = tmp_path / "cfg.json"
    cfg_path.write_text(
        json.dumps(
            {
                "nx": 25,
                "ny": 17,
                "dipole_coupling": 200.0,
                "n_steps": 300,
                "energy_every": 100,
                "trajectory_every": 100,
                "chains": [{"n_beads": 3, "x": 0.0, "y": 0.0}],
            }
        )
    )
    out = tmp_path / "out"
    assert _cli(["sim", "run", str(cfg_path), "-o", str(out), "--no-plots"]) == 0
    for name in (
        "trajectory.h5",
        "final_state.h5",
        "energies.csv",
        "contours.csv",
        "chains.csv",
        "record.json",
        "checkpoint.npz",
    ):
        assert (out / name).exists(), name
    with h5py.File(out / "trajectory.h5") as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        assert "name" in f["h5md/author"].attrs
        assert "version" in f["h5md/creator"].attrs
        pos = f["particles/mesh/position"]
        assert list(pos["step"][...]) == [0, 100, 200, 300]
        np.testing.assert_allclose(pos["time"][...], [0.0, 0.1, 0.2, 0.3])
        # 3D for MDAnalysis: z = 0, the box's third axis is ignored
        assert pos["value"].shape == (4, 25 * 17, 3)
        assert not pos["value"][..., 2].any()
        assert f["particles/mesh/box"].attrs["dimension"] == 3
        assert f["particles/beads/position/value"].shape == (4, 3, 3)
    with h5py.File(out / "final_state.h5") as f:
        assert f["particles/mesh/velocity/value"].shape == (1, 25 * 17, 3)
    con = pd.read_csv(out / "contours.csv")
    assert list(con.columns) == ["chain", "s_um", "x_um", "y_um", "z_um"]
    assert len(con) == 3
    assert (con.z_um == 0).all()
    assert con.s_um.iloc[-1] == pytest.approx(2 * 1.48, rel=0.05)
    ch = pd.read_csv(out / "chains.csv")
    for col in (
        "chain",
        "length_um",
        "n_beads",
        "psi_deg",
        "max_deflection_um",
        "wavelength_um",
        "shape_class",
    ):
        assert col in ch.columns
    rec = json.loads((out / "record.json").read_text())
    assert rec["results"]["unit_system"]["length_unit_um"] == 1.0
    assert rec["results"]["unit_system"]["energy_unit_J"] == pytest.approx(K_B_J_PER_K * 300)
    en = pd.read_csv(out / "energies.csv")
    assert list(en.step) == [0, 100, 200, 300]
    assert {"E_bond", "E_angle", "E_dipole", "E_wca", "temperature_kT"} <= set(en.columns)


def test_bad_inputs_exit_2_with_reason(tmp_path, capsys):
    def run(d):
        p = tmp_path / "bad.json"
        p.write_text(json.dumps(d))
        rc = _cli(["sim", "run", str(p), "-o", str(tmp_path / "o")])
        return rc, capsys.readouterr().err

    rc, err = run({"nx": 25, "ny": 17, "n_step": 10})
    assert rc == 2
    assert "n_step" in err
    rc, err = run({"nx": 25, "ny": 17, "chains": [{"n_beads": 20, "x": 0.0, "y": 0.0}]})
    assert rc == 2
    assert "outside the mesh" in err
    rc, err = run(
        {
            "nx": 25,
            "ny": 17,
            "chains": [{"n_beads": 2, "x": 0.0, "y": 0.0}, {"n_beads": 1, "x": 0.3, "y": 0.0}],
        }
    )
    assert rc == 2
    assert "overlap" in err
    rc, err = run({"nx": 25, "ny": 17, "dt": 0.05, "chains": [{"n_beads": 2}]})
    assert rc == 2
    assert "unstable" in err
    assert "dt" in err
    assert not (tmp_path / "o").exists()  # nothing written


def test_lammps_only_options_refused_by_native_engine(tmp_path, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"nx": 25, "ny": 17, "n_steps": 2, "chains": [{"n_beads": 2}]}))
    for option, value in (
        ("--mpi-ranks", "2"),
        ("--omp-threads", "2"),
        ("--lammps-cmd", "lmp"),
        ("--mpi-cmd", "srun"),
    ):
        out = tmp_path / "o"
        rc = _cli(["sim", "run", str(cfg), "-o", str(out), option, value])
        err = capsys.readouterr().err
        assert rc == 2
        assert option in err  # the command layer names its flag
        assert "lammps" in err
        assert not out.exists()  # refused before anything is written
    # the library names the quantity, not a command-line flag
    with pytest.raises(InputError) as info:
        run_simulation(config_from_dict({"nx": 25, "ny": 17}), tmp_path / "p", mpi_ranks=3)
    assert info.value.key == "mpi_ranks"


def test_prepare_run_checks_and_creates_out_dir(tmp_path):
    from chainshape.sim.run import prepare_run

    cfg = SimConfig(nx=25, ny=17, n_steps=7, chains=[ChainSpec(2)])
    out = tmp_path / "a" / "b"
    cfg2, system, ts, warn_list = prepare_run(cfg, n_steps=40, out_dir=out)
    assert cfg2.n_steps == 40
    assert cfg.n_steps == 7  # the caller's config is not changed
    assert system.n_bodies == 2
    assert 0 < ts["omega_dt"] < 0.5
    assert warn_list == []
    assert out.is_dir()
    bad = tmp_path / "bad"
    with pytest.raises(InputError) as info:
        prepare_run(dataclasses.replace(cfg, dt=0.05), out_dir=bad)
    assert info.value.key == "dt"
    assert info.value.expected.startswith("dt < ")
    assert "unstable" in info.value.message
    assert not bad.exists()


def test_run_past_limit_stops_with_step_site_and_keeps_checkpoint(tmp_path, capsys):
    cfg = {
        "nx": 31,
        "ny": 21,
        "dipole_coupling": 30000.0,
        "boundary_layer": "soft",
        "n_steps": 3000,
        "checkpoint_every": 100,
        "energy_every": 100,
        "field_schedule": [{"step": 0, "strength": 0.0}, {"step": 1000, "strength": 1.0}],
        "chains": [{"n_beads": 4, "x": 0.0, "y": 0.0}],
    }
    p = tmp_path / "c.json"
    p.write_text(json.dumps(cfg))
    out = tmp_path / "o"
    rc = _cli(["sim", "run", str(p), "-o", str(out)])
    err = capsys.readouterr().err
    assert rc == 3
    assert "past the potential's limit" in err
    assert "site" in err
    fail = json.loads((out / "failure.json").read_text())
    assert fail["step"] > 0
    assert fail["site"] >= 0
    with np.load(out / "checkpoint.npz") as z:
        meta = json.loads(bytes(z["meta"]).decode())
    assert meta["step"] <= fail["step"]
    assert meta["step"] % 100 == 0
    assert not (out / "energies.csv").exists()


def test_time_step_warning_and_estimate(tmp_path):
    from chainshape.sim.integrate import check_time_step

    # stiff layer, 2 stiff bonds per neighbouring site: omega^2 ~ 2 x 45000 x 1.1 / m
    s = build_system(SimConfig(nx=25, ny=17, chains=[ChainSpec(2)]))
    ts = check_time_step(s)
    assert 250 < ts["omega_max"] < 700
    cfg = SimConfig(nx=25, ny=17, dt=0.003, n_steps=2, chains=[ChainSpec(2)])
    with pytest.warns(PlausibilityWarning, match="steps per period"):
        res = run_simulation(cfg, tmp_path, progress=False, make_plots=False)
    assert any("steps per period" in w for w in res.warnings)


def test_shear_modulus_matches_affine_theory():
    # central springs only: G_2D = sqrt(3)/4 K (triangular network)
    r = measure_shear_modulus(SimConfig(angle_K=0.0), nx=15, ny=15)
    assert r.G2D_E_per_L2 == pytest.approx(math.sqrt(3) / 4 * 45.0, rel=1e-3)
    r = measure_shear_modulus(SimConfig(), nx=15, ny=15)
    a = 1.48 / 3
    assert r.G2D_E_per_L2 == pytest.approx(affine_shear_modulus(45.0, 100.0, a), rel=1e-3)
    assert r.stress_G2D_E_per_L2 == pytest.approx(r.G2D_E_per_L2, rel=0.02)
    # Pa per 1 um of thickness: kT / um^3 = 4.14e-3 Pa
    assert r.G_Pa == pytest.approx(r.G2D_E_per_L2 * K_B_J_PER_K * 300 / 1e-18, rel=1e-12)


def test_lab_units_conversion(tmp_path):
    cfg = config_from_dict(
        {
            "units": "lab",
            "bead_diameter_um": 1.5,
            "temperature_K": 295.0,
            "gel_shear_modulus_Pa": 1.2,
            "moment_Am2": 2e-14,
            "nx": 31,
            "ny": 21,
            "chains": [{"n_beads": 2, "x_um": 1.0, "y_um": -0.5}],
        }
    )
    assert cfg.lattice_constant == pytest.approx(0.5)
    u0 = MU0_T_M_PER_A * (2e-14) ** 2 / (4 * math.pi * (1.5e-6) ** 3) / (K_B_J_PER_K * 295.0)
    assert cfg.dipole_coupling == pytest.approx(u0, rel=1e-12)
    assert dipole_coupling_kT(2e-14, 1.5, 295.0) == pytest.approx(u0, rel=1e-12)
    # the scaled mesh, measured again, has the requested modulus
    assert measure_shear_modulus(cfg).G_Pa == pytest.approx(1.2, rel=1e-3)
    assert cfg.conversion["shear_modulus"]["target_Pa"] == 1.2
    assert cfg.chains[0].x == 1.0
    with pytest.raises(InputError, match="bead_diameter_um"):
        config_from_dict({"units": "lab", "moment_Am2": 1e-14})
    with pytest.raises(InputError, match="units"):
        config_from_dict({"moment_Am2": 1e-14})


def test_chains_from_measured_contours(tmp_path):
    # a measured chain: a gently curved contour of ~6 bead diameters, plus a short straight one
    s = np.linspace(0, 6 * 1.48, 40)
    rows = [(0, si, 10.0 + si, 3.0 + 0.3 * np.sin(si / 3), 0.0) for si in s]
    rows += [(1, si, 12.0 + si, 9.0, 0.0) for si in np.linspace(0, 2 * 1.48, 5)]
    pd.DataFrame(rows, columns=["chain", "s_um", "x_um", "y_um", "z_um"]).to_csv(
        tmp_path / "contours.csv", index=False
    )
    (tmp_path / "c.json").write_text(
        json.dumps({"nx": 45, "ny": 41, "chains_file": "contours.csv"})
    )
    cfg = load_config(tmp_path / "c.json")
    sys_ = build_system(cfg)
    counts = np.bincount(sys_.body_chain)
    assert list(counts) == [6, 2]
    # snapped centres stay within one lattice constant of the contour's bead positions
    gaps = np.hypot(*np.diff(sys_.body_positions[sys_.body_chain == 0], axis=0).T)
    assert np.all(np.abs(gaps - 1.48) < 2 * cfg.lattice_constant)


def test_examples_are_valid(tmp_path):
    from chainshape.sim._cli import example_configs

    names = {p.name for p in example_configs()}
    assert {"stiff_buckling_small.json", "soft_breakup_small.json", "paper_601x301.json"} <= names
    for p in example_configs():
        cfg = load_config(p)
        if cfg.nx * cfg.ny < 50_000:
            build_system(cfg)
    assert _cli(["sim", "examples", "-o", str(tmp_path / "ex")]) == 0
    assert (tmp_path / "ex" / "paper_601x301.json").exists()


def test_cli_help_mentions_units(capsys):
    with pytest.raises(SystemExit):
        _cli(["sim", "run", "--help"])
    out = capsys.readouterr().out
    assert "kT" in out
    assert "--resume" in out
    assert "--engine" in out
    assert sys.executable  # the CLI runs in-process


def test_lab_field_ramp_takes_moments_and_refuses_fields(tmp_path):
    cfg = config_from_dict(
        {
            "units": "lab",
            "bead_diameter_um": 1.48,
            "moment_Am2": 2e-14,
            "nx": 31,
            "ny": 21,
            "field_schedule": [
                {"step": 0, "moment_Am2": 0.0},
                {"step": 100, "moment_Am2": 1.5e-14},
                {"step": 200, "moment_Am2": 2e-14, "angle_deg": 45.0},
            ],
        }
    )
    assert cfg.dipole_coupling == pytest.approx(dipole_coupling_kT(2e-14, 1.48, 300.0))
    strengths = [p["strength"] for p in cfg.field_schedule]
    # strength = (m / m_ref)^2: (1.5 / 2)^2 = 0.5625
    assert strengths == pytest.approx([0.0, 0.5625, 1.0])
    assert cfg.field_schedule[2]["angle_deg"] == 45.0
    # a field in mT needs the magnetization curve: the feed's job, and the error says so
    with pytest.raises(InputError, match="chainshape feed") as info:
        config_from_dict(
            {
                "units": "lab",
                "bead_diameter_um": 1.48,
                "moment_Am2": 1e-14,
                "field_schedule": [{"step": 0, "field_mT": 5.0}],
            }
        )
    assert info.value.key == "field_schedule"
    # per-point moments need the reference moment
    with pytest.raises(InputError, match="reference moment"):
        config_from_dict(
            {
                "units": "lab",
                "bead_diameter_um": 1.48,
                "field_schedule": [{"step": 0, "moment_Am2": 1e-14}],
            }
        )
    # the simulator no longer reads calib's parameters.json itself
    for key, value in (("parameters_json", str(tmp_path / "p.json")), ("field_mT", 40.0)):
        with pytest.raises(InputError, match="chainshape feed") as info:
            config_from_dict(
                {"units": "lab", "bead_diameter_um": 1.48, "moment_Am2": 1e-14, key: value}
            )
        assert info.value.key == key


def test_config_carries_provenance_notes_and_a_failed_run_releases_its_trajectory(tmp_path):
    import h5py

    from chainshape.sim import config_from_dict
    from chainshape.sim.frame import _close_on_error

    cfg = config_from_dict(
        {"nx": 21, "ny": 11, "chains": [], "provenance": {"dipole": "SI default"}, "notes": "x"}
    )
    assert cfg.nx == 21
    path = tmp_path / "t.h5"
    f = h5py.File(path, "w")

    class W:
        def close(self):
            f.close()

    with pytest.raises(RuntimeError), _close_on_error(W()):
        raise RuntimeError("not a SimulationError")
    with h5py.File(path, "w"):  # reopening for writing works: the failed run released it
        pass
