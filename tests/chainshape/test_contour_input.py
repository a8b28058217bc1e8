"""chainshape contour: inputs (files, axes, voxel sizes, z-scale), bad input, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import tifffile

from chainshape.contour import extract_chains
from chainshape.contour import microscopy as m
from labframe.cli import run_cli
from labframe.errors import InputError

VOX = (0.5, 0.2, 0.2)
SHAPE = (20, 128, 128)


def _cli(argv):
    """Run the contour command through the toolkit's CLI frame (exit code).

    Only the contour command module is registered, so this test does not depend on the other
    chainshape commands."""
    return run_cli("chainshape", "test", ["chainshape._cli_contour"], argv)


@pytest.fixture(scope="module")
def two_chains():
    chains = [
        m.straight_chain(6, center_um=(6, 4, 5), angle_deg=0),
        m.rotated_chain(7, psi_deg=15, center_um=(12, 14, 5)),
    ]
    return chains, m.render_stack(chains, shape=SHAPE, voxel_um=VOX, seed=21)


def test_z_scale_auto_calibrates_refractive_mismatch():
    # tilted chains imaged with z stretched by 1.25: the bead spacing gives z_scale = 0.8
    chains = [
        m.straight_chain(7, center_um=(8, 6, 4.5), angle_deg=10, elevation_deg=25),
        m.straight_chain(7, center_um=(14, 17, 4.5), angle_deg=-30, elevation_deg=-30),
    ]
    st = m.render_stack(chains, shape=(24, 128, 128), voxel_um=VOX, seed=2, apparent_z_factor=1.25)
    res = extract_chains(
        st, bead_diameter_um=1.48, voxel_um=VOX, z_scale="auto", field_direction=90
    )
    # 12 pairs with ~0.02 um localisation error in z: ~1.5 % on the factor
    assert res.parameters["z_scale"] == pytest.approx(0.8, rel=0.03)
    assert list(res.chains.n_beads) == [7, 7]
    np.testing.assert_allclose(res.chains.length_um, 7 * 1.48, rtol=0.02)
    # a given factor is applied to the z step
    res2 = extract_chains(st, bead_diameter_um=1.48, voxel_um=VOX, z_scale=0.8, field_direction=90)
    assert res2.voxel_um[0] == pytest.approx(0.4)
    np.testing.assert_allclose(res2.chains.length_um, 7 * 1.48, rtol=0.02)
    # in-plane chains carry no information on the z-scale: a clear error
    flat = m.render_stack([m.straight_chain(6, center_um=(8, 8, 5))], shape=SHAPE, voxel_um=VOX)
    with pytest.raises(InputError, match="cannot calibrate the z-scale"):
        extract_chains(flat, bead_diameter_um=1.48, voxel_um=VOX, z_scale="auto")


def test_empty_and_saturated_stacks(two_chains):
    bg = m.render_stack([], shape=SHAPE, voxel_um=VOX, seed=1)
    with pytest.raises(InputError, match="no signal above the noise"):
        extract_chains(bg, bead_diameter_um=1.48, voxel_um=VOX)
    with pytest.raises(InputError, match="no signal"):
        extract_chains(np.zeros(SHAPE), bead_diameter_um=1.48, voxel_um=VOX)
    sat = np.full(SHAPE, 65535, dtype=np.uint16)
    sat[:, :10] = 3
    with pytest.raises(InputError, match="saturated"):
        extract_chains(sat, bead_diameter_um=1.48, voxel_um=VOX)
    # partly saturated chains: found, with a warning
    chains, _ = two_chains
    st = m.render_stack(
        chains, shape=SHAPE, voxel_um=VOX, seed=3, signal_photons=400, dtype=np.uint8
    )
    res = extract_chains(st, bead_diameter_um=1.48, voxel_um=VOX, field_direction=90)
    assert len(res.chains) == 2
    assert any("saturated" in w for w in res.warnings)


def test_no_chains_only_single_beads():
    st = m.render_stack(
        [], shape=SHAPE, voxel_um=VOX, seed=4, extra_beads=[[6, 6, 5, 1.48], [18, 18, 5, 1.48]]
    )
    with pytest.raises(InputError, match=r"no chains found \(2 x single bead"):
        extract_chains(st, bead_diameter_um=1.48, voxel_um=VOX)


def test_axis_order_and_voxel_checks(two_chains):
    _, st = two_chains
    with pytest.raises(InputError, match=r"\(y, x, z\) order"):
        extract_chains(np.moveaxis(st, 0, -1), bead_diameter_um=1.48, voxel_um=VOX)
    with pytest.raises(InputError, match="voxel size unknown"):
        extract_chains(st, bead_diameter_um=1.48)
    with pytest.raises(InputError, match="z step"):
        extract_chains(st, bead_diameter_um=1.48, voxel_um=(None, 0.2, 0.2))
    with pytest.raises(InputError, match="axes"):
        extract_chains(st, bead_diameter_um=1.48, voxel_um=VOX, axes="TZYX")
    with pytest.raises(InputError, match="route"):
        extract_chains(st, bead_diameter_um=1.48, voxel_um=VOX, route="magic")
    # explicit axes accept an unusual shape (no heuristic)
    res = extract_chains(st, bead_diameter_um=1.48, voxel_um=VOX, axes="ZYX", field_direction=90)
    assert len(res.chains) == 2


def test_cli_writes_tables_overlay_record(tmp_path, two_chains):
    chains, st = two_chains
    f = tmp_path / "stack.tif"
    tifffile.imwrite(
        f,
        st,
        imagej=True,
        resolution=(5.0, 5.0),
        metadata={"spacing": 0.5, "unit": "um", "axes": "ZYX"},
    )
    out = tmp_path / "out"
    rc = _cli(
        ["contour", str(f), "--bead-diameter-um", "1.48", "-o", str(out), "--field-direction", "90"]
    )
    assert rc == 0
    for name in (
        "chains.csv",
        "contours.csv",
        "beads.csv",
        "rejected.csv",
        "overlay.png",
        "record.json",
    ):
        assert (out / name).is_file(), name
    ch = pd.read_csv(out / "chains.csv")
    assert list(ch.columns[:7]) == [
        "chain",
        "length_um",
        "n_beads",
        "psi_deg",
        "max_deflection_um",
        "wavelength_um",
        "shape_class",
    ]
    assert {"touches_border", "end_to_end_um", "amplitude_um"} <= set(ch.columns)
    assert sorted(ch.n_beads) == [6, 7]
    assert ch.loc[ch.n_beads == 7, "psi_deg"].iloc[0] == pytest.approx(15, abs=0.5)
    co = pd.read_csv(out / "contours.csv")
    assert list(co.columns[:5]) == ["chain", "s_um", "x_um", "y_um", "z_um"]
    rec = json.loads((out / "record.json").read_text())
    assert rec["command"] == "chainshape contour"
    # voxel size from the ImageJ metadata (pixel 1/5 um, spacing 0.5 um)
    assert rec["parameters"]["voxel_um"] == pytest.approx([0.5, 0.2, 0.2])
    assert "sha256" in rec["inputs"]["stack"]


def test_cli_bad_input_writes_nothing(tmp_path, capsys):
    f = tmp_path / "empty.tif"
    tifffile.imwrite(f, m.render_stack([], shape=(6, 64, 64), voxel_um=VOX, seed=0))
    out = tmp_path / "out"
    # no voxel metadata and none given: exit 2, one line naming the field
    assert _cli(["contour", str(f), "--bead-diameter-um", "1.48", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "empty.tif" in err
    assert not out.exists()
    # voxel given, but the stack is empty
    assert (
        _cli(
            [
                "contour",
                str(f),
                "--bead-diameter-um",
                "1.48",
                "-o",
                str(out),
                "--voxel-um",
                "0.5",
                "0.2",
                "0.2",
            ]
        )
        == 2
    )
    assert "no signal" in capsys.readouterr().err
    assert not out.exists()
    assert (
        _cli(
            ["contour", str(tmp_path / "missing.tif"), "--bead-diameter-um", "1.48", "-o", str(out)]
        )
        == 2
    )
    assert (
        _cli(
            [
                "contour",
                str(f),
                "--bead-diameter-um",
                "1.48",
                "-o",
                str(out),
                "--voxel-um",
                "0.5",
                "0.2",
                "0.2",
                "--z-scale",
                "abc",
            ]
        )
        == 2
    )
    assert not out.exists()


def test_time_series_file_through_cli(tmp_path):
    frames = [[m.rotated_chain(7, psi_deg=p, center_um=(10, 10, 5))] for p in (0, 8)]
    ts = m.render_time_series(frames, shape=(12, 96, 96), voxel_um=VOX, seed=5)
    f = tmp_path / "series.tif"
    tifffile.imwrite(
        f,
        ts.astype(np.uint16),
        imagej=True,
        resolution=(5.0, 5.0),
        metadata={"spacing": 0.5, "unit": "um", "axes": "TZYX", "finterval": 3.0},
    )
    out = tmp_path / "o"
    assert (
        _cli(
            [
                "contour",
                str(f),
                "--bead-diameter-um",
                "1.48",
                "-o",
                str(out),
                "--field-direction",
                "y",
            ]
        )
        == 0
    )
    ch = pd.read_csv(out / "chains.csv")
    assert list(ch.frame) == [0, 1]
    assert ch.chain.nunique() == 1
    np.testing.assert_allclose(ch.t_s, [0.0, 3.0])
    np.testing.assert_allclose(ch.psi_deg, [0.0, 8.0], atol=0.6)
    assert (out / "overlay_t0001.png").is_file()


def test_time_series_resumes_from_checkpoint(tmp_path, monkeypatch):
    import chainshape.contour.extract as contour

    frames = [[m.rotated_chain(6, psi_deg=p, center_um=(8, 8, 3))] for p in (0, 5, 10)]
    ts = m.render_time_series(frames, shape=(10, 80, 80), voxel_um=VOX, seed=7)
    ck = tmp_path / "ck"
    first = extract_chains(
        ts, bead_diameter_um=1.48, voxel_um=VOX, field_direction=90, checkpoint_dir=ck
    )
    assert sorted(p.name for p in ck.iterdir()) == [f"frame_{t:05d}.pkl" for t in range(3)]

    def boom(*a, **k):
        raise AssertionError("a checkpointed frame was recomputed")

    # same input and options: every frame comes from the checkpoint
    monkeypatch.setattr(contour, "_extract_frame", boom)
    again = extract_chains(
        ts, bead_diameter_um=1.48, voxel_um=VOX, field_direction=90, checkpoint_dir=ck
    )
    pd.testing.assert_frame_equal(first.chains, again.chains)
    pd.testing.assert_frame_equal(first.contours, again.contours)
    # the projections: made in the segmentation's pass, or from the pixels of a stored frame
    for res in (first, again):
        np.testing.assert_array_equal(res.projections, ts.max(axis=1))
        assert res.projections.dtype == ts.dtype
    # different options or pixels: the stored frames do not match and are recomputed
    with pytest.raises(AssertionError, match="recomputed"):
        extract_chains(
            ts, bead_diameter_um=1.48, voxel_um=VOX, field_direction=80, checkpoint_dir=ck
        )
    ts2 = ts.copy()
    ts2[1, 0, 0, 0] += 1
    monkeypatch.undo()
    calls = []
    real = contour._extract_frame
    monkeypatch.setattr(contour, "_extract_frame", lambda *a, **k: calls.append(1) or real(*a, **k))
    extract_chains(ts2, bead_diameter_um=1.48, voxel_um=VOX, field_direction=90, checkpoint_dir=ck)
    assert len(calls) == 1  # only the changed frame


def test_cli_resume_uses_and_then_removes_the_checkpoint(tmp_path, monkeypatch):
    import chainshape.contour.extract as contour

    frames = [[m.rotated_chain(6, psi_deg=p, center_um=(8, 8, 3))] for p in (0, 6)]
    ts = m.render_time_series(frames, shape=(10, 80, 80), voxel_um=VOX, seed=3)
    f = tmp_path / "series.tif"
    tifffile.imwrite(
        f,
        ts.astype(np.uint16),
        imagej=True,
        resolution=(5.0, 5.0),
        metadata={"spacing": 0.5, "unit": "um", "axes": "TZYX"},
    )
    out = tmp_path / "o"
    ck = out / ".contour-checkpoint"
    # an interrupted run left both frames in the checkpoint (same options as below)
    extract_chains(f, bead_diameter_um=1.48, field_direction="y", checkpoint_dir=ck)
    monkeypatch.setattr(contour, "_extract_frame", lambda *a, **k: pytest.fail("recomputed"))
    assert (
        _cli(
            [
                "contour",
                str(f),
                "--bead-diameter-um",
                "1.48",
                "-o",
                str(out),
                "--field-direction",
                "y",
                "--resume",
            ]
        )
        == 0
    )
    assert len(pd.read_csv(out / "chains.csv")) == 2
    assert not ck.exists()


def test_cli_ome_tiff_with_channels(tmp_path, capsys):
    chains = [m.straight_chain(6, center_um=(6, 4, 3), angle_deg=0)]
    st = m.render_stack(chains, shape=(10, 64, 64), voxel_um=VOX, seed=1)
    other = m.render_stack([], shape=(10, 64, 64), voxel_um=VOX, seed=2)
    f = tmp_path / "two_channels.ome.tif"
    tifffile.imwrite(
        f,
        np.stack([other, st], axis=1),
        ome=True,
        metadata={"axes": "ZCYX", "PhysicalSizeX": 0.2, "PhysicalSizeY": 0.2, "PhysicalSizeZ": 0.5},
    )
    out = tmp_path / "o"
    assert (
        _cli(["contour", str(f), "--bead-diameter-um", "1.48", "-o", str(out)]) == 2
    )  # which channel?
    assert "channel" in capsys.readouterr().err
    assert not out.exists()
    assert (
        _cli(
            [
                "contour",
                str(f),
                "--bead-diameter-um",
                "1.48",
                "-o",
                str(out),
                "--channel",
                "1",
                "--field-direction",
                "90",
            ]
        )
        == 0
    )
    ch = pd.read_csv(out / "chains.csv")
    assert list(ch.n_beads) == [6]
    rec = json.loads((out / "record.json").read_text())
    assert rec["parameters"]["voxel_um"] == pytest.approx([0.5, 0.2, 0.2])  # OME metadata


def test_bead_diameter_is_required_or_taken_from_a_calibration(tmp_path, two_chains, capsys):
    """No silent 1.48 um: the flag, or calib's bead_diameter, and the record says which."""
    from calib.parameters import ParameterSet, Quantity, make_provenance, write_parameters

    _, st = two_chains
    f = tmp_path / "stack.tif"
    tifffile.imwrite(
        f,
        st,
        imagej=True,
        resolution=(5.0, 5.0),
        metadata={"spacing": 0.5, "unit": "um", "axes": "ZYX"},
    )
    with pytest.raises(InputError, match="bead diameter is not given"):
        extract_chains(st, voxel_um=VOX)
    assert _cli(["contour", str(f), "-o", str(tmp_path / "none")]) == 2
    assert "--bead-diameter-um" in capsys.readouterr().err
    assert not (tmp_path / "none").exists()
    cal = tmp_path / "cal"
    cal.mkdir()
    write_parameters(
        cal / "parameters.json",
        ParameterSet(
            {"bead_diameter": Quantity(1.48, 0.05, "um", make_provenance("test", "by hand"))}
        ),
    )
    out = tmp_path / "out"
    assert _cli(["contour", str(f), "-o", str(out), "--parameters", str(cal)]) == 0
    rec = json.loads((out / "record.json").read_text())
    assert rec["parameters"]["bead_diameter_um"] == 1.48
    assert rec["parameters"]["bead_diameter_source"].endswith("parameters.json: bead_diameter")
    assert "parameters" in rec["inputs"]
    assert sorted(pd.read_csv(out / "chains.csv").n_beads) == [6, 7]
    # both: ambiguous, refused
    both = ["--parameters", str(cal), "--bead-diameter-um", "1.5"]
    assert _cli(["contour", str(f), "-o", str(tmp_path / "both"), *both]) == 2
    # a calibration without a bead diameter is named
    write_parameters(cal / "parameters.json", ParameterSet({}))
    assert _cli(["contour", str(f), "-o", str(tmp_path / "nod"), "--parameters", str(cal)]) == 2
    assert "bead_diameter" in capsys.readouterr().err
