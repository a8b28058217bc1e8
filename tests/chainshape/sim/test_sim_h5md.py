"""The simulator's H5MD files: the H5MD 1.1 structure checked with h5py (always), and read back
by the tools users have (MDAnalysis, pyh5md; skipped with a message where not installed)."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from chainshape.sim import config_from_dict
from chainshape.sim.h5md import default_author, read_h5md_positions
from chainshape.sim.run import run_simulation
from labframe.cli import run_cli

NM_PER_UM = 1000.0


def _cli(argv):
    return run_cli("chainshape", "test", ["chainshape.sim._cli"], argv)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A small run (3 beads, frames at 0, 40, 80), L = 2 um so that the nm scale is tested."""
    out = tmp_path_factory.mktemp("h5md") / "run"
    cfg = config_from_dict(
        {
            "nx": 21,
            "ny": 15,
            "length_unit_um": 2.0,
            "n_steps": 80,
            "energy_every": 40,
            "trajectory_every": 40,
            "dipole_coupling": 50.0,
            "chains": [{"n_beads": 3}],
        }
    )
    res = run_simulation(cfg, out, progress=False, make_plots=False, author="Ada Lovelace")
    return res, out


def _fixed_string(attrs, name):
    """The value of a fixed-length string attribute (fails for variable-length ones)."""
    tid = attrs.get_id(name).get_type()
    assert isinstance(tid, h5py.h5t.TypeStringID), name
    assert not tid.is_variable_str(), f"{name} is a variable-length string"
    v = attrs[name]
    return v.decode() if isinstance(v, bytes) else str(v)


def _time_dependent(g, n_frames):
    """An H5MD time-dependent element: step (int), time (float, no unit), value."""
    assert set(g) >= {"step", "time", "value"}
    assert g["step"].dtype.kind == "i"
    assert g["time"].dtype.kind == "f"
    assert g["step"].shape == g["time"].shape == (n_frames,)
    assert g["value"].shape[0] == n_frames
    # the reduced time unit tau has no lab value: no unit attribute at all
    assert "unit" not in g["time"].attrs


def test_h5md_structure_is_spec_exact(run):
    res, out = run
    s = res.system
    with h5py.File(out / "trajectory.h5", "r") as f:
        h = f["h5md"]
        assert h.attrs["version"].tolist() == [1, 1]
        assert h.attrs["version"].dtype.kind == "i"
        assert _fixed_string(h["author"].attrs, "name") == "Ada Lovelace"
        assert _fixed_string(h["creator"].attrs, "name") == "softgel-toolkit chainshape.sim"
        assert _fixed_string(h["creator"].attrs, "version")
        units = h["modules/units"]
        assert units.attrs["version"].tolist() == [1, 0]
        assert _fixed_string(units.attrs, "system") == "SI"
        for name, n in (("beads", s.n_bodies), ("mesh", s.n_sites)):
            g = f[f"particles/{name}"]
            box = g["box"]
            assert int(box.attrs["dimension"]) == 3
            bnd = box.attrs["boundary"]
            assert bnd.dtype.kind == "S"  # fixed-length strings
            assert [b.decode() for b in bnd] == ["none"] * 3
            _time_dependent(box["edges"], 3)
            _time_dependent(g["position"], 3)
            assert g["position/value"].shape == (3, n, 3)
            assert g["position/step"][...].tolist() == [0, 40, 80]
            np.testing.assert_allclose(g["position/time"][...], [0.0, 0.04, 0.08])
        _time_dependent(f["observables/field_angle"], 3)
        # every unit attribute is one that the H5MD units module and MDAnalysis read
        units_seen = set()

        def visit(name, obj):
            if "unit" in obj.attrs:
                units_seen.add(obj.attrs["unit"])

        f.visititems(visit)
        assert units_seen == {"nm", "rad"}
        assert "tau" in f["parameters"].attrs["unit_note"].decode()
        assert json.loads(f["parameters"].attrs["unit_system"])["length_unit_um"] == 2.0
        # lengths in nm: x_nm = x_L * 1000 * length_unit_um, z = 0
        mesh = f["particles/mesh/position/value"][-1]
        np.testing.assert_allclose(mesh[:, :2], s.positions * 2.0 * NM_PER_UM, rtol=1e-15)
        assert not mesh[:, 2].any()
        beads = f["particles/beads/position/value"][-1]
        np.testing.assert_allclose(beads[:, :2], s.body_positions * 2.0 * NM_PER_UM, rtol=1e-15)
    step, _, xy = read_h5md_positions(out / "trajectory.h5")
    assert step.tolist() == [0, 40, 80]
    np.testing.assert_allclose(xy[-1], s.positions, rtol=1e-14)
    with h5py.File(out / "final_state.h5", "r") as f:
        assert _fixed_string(f["h5md/author"].attrs, "name") == "Ada Lovelace"
        v = f["particles/mesh/velocity"]
        _time_dependent(v, 1)
        assert "unit" not in v["value"].attrs  # L/tau: no lab value
        np.testing.assert_allclose(v["value"][0, :, :2], s.velocities * 2.0 * NM_PER_UM)


def test_author_defaults_to_the_login_name(tmp_path):
    cfg = config_from_dict({"nx": 21, "ny": 15, "n_steps": 0})
    run_simulation(cfg, tmp_path, progress=False, make_plots=False)
    with h5py.File(tmp_path / "trajectory.h5", "r") as f:
        name = _fixed_string(f["h5md/author"].attrs, "name")
    assert name == default_author()
    assert name != "chainshape sim user"


def test_mdanalysis_reads_the_trajectory(run):
    try:
        from MDAnalysis.coordinates.H5MD import H5MDReader
    except ImportError as exc:
        pytest.skip(f"MDAnalysis is not installed ({exc}): pip install MDAnalysis")
    import MDAnalysis as mda

    res, out = run
    s = res.system
    # the reduced time unit has no lab value, so MDAnalysis is asked not to convert units
    r = H5MDReader(str(out / "trajectory.h5"), convert_units=False)
    assert r.units["length"] == "nm"
    assert r.n_atoms == s.n_bodies  # the first particles group: the beads
    assert r.n_frames == 3
    frames = [(ts.data["step"], ts.time, ts.positions.copy(), ts.dimensions) for ts in r]
    r.close()
    assert [f[0] for f in frames] == [0, 40, 80]
    step, time, pos, dims = frames[-1]
    assert time == pytest.approx(0.08)
    # float32 in MDAnalysis's Timestep: 1e-7 relative
    np.testing.assert_allclose(pos[:, :2], s.body_positions * 2.0 * NM_PER_UM, rtol=1e-6)
    np.testing.assert_array_equal(pos[:, 2], 0.0)
    extent = (s.positions.max(axis=0) - s.positions.min(axis=0)) * 2.0 * NM_PER_UM
    np.testing.assert_allclose(dims[:3], [*extent, 0.0], rtol=1e-6)
    u = mda.Universe.empty(s.n_bodies, trajectory=False)
    u.load_new(str(out / "trajectory.h5"), format="H5MD", convert_units=False)
    assert len(u.trajectory) == 3


def test_pyh5md_reads_the_trajectory(run):
    pyh5md = pytest.importorskip("pyh5md", reason="pyh5md is not installed: pip install pyh5md")
    res, out = run
    with pyh5md.File(str(out / "trajectory.h5"), "r") as f:
        pos = pyh5md.element(f["particles/mesh"], "position")
        assert pos.element_type == "TimeElement"
        assert pos.step[...].tolist() == [0, 40, 80]
        np.testing.assert_allclose(
            pos.value[-1][:, :2], res.system.positions * 2.0 * NM_PER_UM, rtol=1e-15
        )
        ang = pyh5md.element(f["observables"], "field_angle")
        assert ang.value.shape == (3,)


def test_config_without_chains_runs_and_writes_valid_h5md(tmp_path, capsys):
    # a valid config with no particles used to crash in the H5MD writer (zero-size chunks)
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"nx": 21, "ny": 15, "n_steps": 40, "trajectory_every": 20}))
    out = tmp_path / "out"
    assert _cli(["sim", "run", str(cfg), "-o", str(out), "--no-plots"]) == 0
    assert "0 particles" in capsys.readouterr().out
    assert not (out / "trajectory.partial.h5").exists()
    with h5py.File(out / "trajectory.h5", "r") as f:
        assert f["particles/beads/position/value"].shape == (3, 0, 3)
        assert f["particles/mesh/position/value"].shape == (3, 21 * 15, 3)
        assert f["particles/beads/orientation/value"].shape == (3, 0)
    with h5py.File(out / "final_state.h5", "r") as f:
        assert f["particles/beads/velocity/value"].shape == (1, 0, 3)
