"""Acceptance tests: the commands as a lab uses them, with the files labs really have.

Each test here reproduces a defect found in acceptance testing (see the QA note): European or
Excel CSV exports, mistyped units (Celsius, mPa s, fractions instead of wt%), directories given
for files, truncated TIFFs, warnings that were printed twice or not at all.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from calib.cli import main as calib_main
from calib.synthetic import magnetophoresis_tracks, percolation_table, vsm_curve
from labframe.errors import InputError, PlausibilityWarning
from labframe.tables import read_csv_table


def _euro(df: pd.DataFrame) -> str:
    """The same table as a German/French Excel 'CSV (semicolon)' export: ; and decimal comma."""
    return df.to_csv(index=False, sep=";", decimal=",")


# --------------------------------------------------------------------------- table reader


def test_reader_takes_semicolon_decimal_comma_bom_and_tab(tmp_path):
    df = pd.DataFrame({"H_kA_per_m": [0.0, 15.25, -3.5e-3], "M_emu_per_g": [0.017, 5.97, 1.5e2]})
    euro = tmp_path / "euro.csv"
    euro.write_text(_euro(df), encoding="utf-8")
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + df.to_csv(index=False).encode())
    tab = tmp_path / "tab.tsv"
    tab.write_text(df.to_csv(index=False, sep="\t"))
    semi_point = tmp_path / "semi.csv"
    semi_point.write_text(df.to_csv(index=False, sep=";"))
    for p in (euro, bom, tab, semi_point):
        got = read_csv_table(p)
        assert list(got.columns) == ["H_kA_per_m", "M_emu_per_g"], p.name
        np.testing.assert_allclose(got.to_numpy(float), df.to_numpy(float), err_msg=p.name)


def test_reader_errors_name_the_problem(tmp_path):
    with pytest.raises(InputError, match="is a directory"):
        read_csv_table(tmp_path, key="TRACKS")
    hdr = tmp_path / "hdr.csv"
    hdr.write_text("frame,particle,t_s,x_um,y_um\n")
    with pytest.raises(InputError, match="header only"):
        read_csv_table(hdr)
    tif = tmp_path / "stack.csv"
    tif.write_bytes(b"II*\x00" + bytes(100))
    with pytest.raises(InputError, match="binary file"):
        read_csv_table(tif)


def test_calib_magnetization_on_a_european_export_equals_the_plain_csv(tmp_path, capsys):
    df = vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1)
    df = df.rename(columns={"M_Am2_per_kg": "M_emu_per_g"})
    (tmp_path / "plain.csv").write_text(df.to_csv(index=False))
    (tmp_path / "euro.csv").write_text(_euro(df))
    assert (
        calib_main(["magnetization", str(tmp_path / "plain.csv"), "-o", str(tmp_path / "a")]) == 0
    )
    assert calib_main(["magnetization", str(tmp_path / "euro.csv"), "-o", str(tmp_path / "b")]) == 0
    a = json.loads((tmp_path / "a" / "result.json").read_text())
    b = json.loads((tmp_path / "b" / "result.json").read_text())
    # same numbers parsed -> the same deterministic fit, to rounding of the CSV text
    assert b["saturation_magnetization"]["value"] == pytest.approx(
        a["saturation_magnetization"]["value"], rel=1e-9
    )
    assert 19.9 < a["saturation_magnetization"]["value"] < 20.1  # 1 emu/g = 1 A m^2/kg


def test_microrheo_msd_takes_a_semicolon_export(tmp_path, capsys):
    from microrheo.cli import main as micro_main
    from microrheo.synthetic import newtonian_trajectories

    tr = newtonian_trajectories(
        n_particles=12,
        n_frames=60,
        frame_interval_s=0.05,
        bead_radius_um=0.5,
        viscosity_Pa_s=1e-3,
        temperature_K=295.0,
        dims=2,
        seed=3,
    )
    (tmp_path / "t.csv").write_text(tr.to_csv(index=False))
    (tmp_path / "e.csv").write_text(_euro(tr))
    args = ["--dims", "2", "--localization-error-um", "none", "--error", "qian"]
    assert micro_main(["msd", str(tmp_path / "t.csv"), "-o", str(tmp_path / "a"), *args]) == 0
    assert micro_main(["msd", str(tmp_path / "e.csv"), "-o", str(tmp_path / "b"), *args]) == 0
    a = pd.read_csv(tmp_path / "a" / "msd.csv")
    b = pd.read_csv(tmp_path / "b" / "msd.csv")
    np.testing.assert_allclose(b["msd_um2"], a["msd_um2"], rtol=1e-9)


def test_a_directory_for_a_tracks_file_says_so(tmp_path, capsys):
    from microrheo.cli import main as micro_main

    rc = micro_main(["msd", str(tmp_path), "-o", str(tmp_path / "out"), "--dims", "2"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "is a directory" in err
    assert err.count("\n") == 1
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- mistyped units


def test_magnetization_at_25_K_warns_about_celsius(tmp_path):
    from calib.magnetization import analyze_magnetization

    df = vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1)
    p = tmp_path / "vsm.csv"
    df.to_csv(p, index=False)
    res = analyze_magnetization(p, temperature_K=25.0)
    assert any("Celsius" in w for w in res.warnings)


def test_percolation_concentrations_as_fractions_warn(tmp_path):
    from calib.percolation import fit_percolation

    c = np.array([2.76, 2.78, 2.80, 2.85, 2.90, 3.00, 3.10, 3.25, 3.40, 3.60])
    d = percolation_table(G0_Pa=600, c_star_wt_percent=2.74, t=1.9, c_wt_percent=c, seed=3)
    fit = fit_percolation(d.c_wt_percent / 100, d.G_storage_Pa, d.G_storage_err_Pa)
    assert any("wt%" in w and "fraction" in w for w in fit.warnings)
    ok = fit_percolation(d.c_wt_percent, d.G_storage_Pa, d.G_storage_err_Pa)
    assert not any("fraction" in w for w in ok.warnings)


def _mp_tracks():
    # SI-like magnetophoresis: 1.48 um beads, 0.61 Pa s, 36.3 T/m, m ~ 2.7e-14 A m^2
    return magnetophoresis_tracks(
        n_particles=20,
        moment_mean_Am2=2.7e-14,
        moment_spread_rel=0.2,
        viscosity_Pa_s=0.61,
        gradient_T_per_m=36.3,
        bead_diameter_um=1.48,
        frame_interval_s=1.0,
        n_frames=40,
        localization_sd_um=0.03,
        seed=2,
    )


def test_magnetophoresis_viscosity_in_mPa_s_gives_an_impossible_moment_warning():
    from calib.stokes import analyze_magnetophoresis

    kw = dict(gradient_T_per_m=36.3, field_mT=32.7, bead_diameter_um=1.48, gradient_axis="x")
    tr = _mp_tracks()
    bad = analyze_magnetophoresis(tr, viscosity_Pa_s=610.0, **kw)  # 610 mPa s typed as Pa s
    # m / V = 1.6e7 A/m, 30x pure magnetite's 4.8e5 A/m: impossible for any bead
    assert any("magnetite" in w for w in bad.warnings)
    good = analyze_magnetophoresis(tr, viscosity_Pa_s=0.61, **kw)
    assert not any("magnetite" in w for w in good.warnings)


def test_magnetophoresis_temperature_in_celsius_is_refused():
    from calib.stokes import analyze_magnetophoresis

    with pytest.raises(InputError, match="temperature_K"):
        analyze_magnetophoresis(
            _mp_tracks(),
            viscosity_Pa_s=0.61,
            gradient_T_per_m=36.3,
            field_mT=32.7,
            bead_diameter_um=1.48,
            gradient_axis="x",
            temperature_K=25.0,
        )


# --------------------------------------------------------------------------- chainshape contour


def test_contour_refuses_a_truncated_tiff_and_a_directory(tmp_path, capsys):
    import tifffile

    from chainshape.cli import main as cs_main

    rng = np.random.default_rng(0)
    stack = rng.poisson(5, (6, 32, 32)).astype(np.uint16)
    full = tmp_path / "full.ome.tif"
    tifffile.imwrite(
        full,
        stack,
        ome=True,
        metadata={"axes": "ZYX", "PhysicalSizeX": 0.2, "PhysicalSizeY": 0.2, "PhysicalSizeZ": 0.5},
    )
    raw = full.read_bytes()
    cut = tmp_path / "cut.ome.tif"
    cut.write_bytes(raw[: len(raw) // 2])  # an interrupted copy
    out = tmp_path / "out"
    assert cs_main(["contour", str(cut), "--bead-diameter-um", "1.48", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "truncated or corrupt TIFF" in err
    assert "cut.ome.tif" in err
    assert cs_main(["contour", str(tmp_path), "--bead-diameter-um", "1.48", "-o", str(out)]) == 2
    assert "is a directory" in capsys.readouterr().err
    assert not out.exists()


def test_contour_missing_voxel_size_names_the_voxel_option(tmp_path, capsys):
    import tifffile

    from chainshape.cli import main as cs_main

    p = tmp_path / "plain.tif"
    tifffile.imwrite(p, np.zeros((6, 16, 16), np.uint16), photometric="minisblack")
    assert (
        cs_main(["contour", str(p), "--bead-diameter-um", "1.48", "-o", str(tmp_path / "o")]) == 2
    )
    err = capsys.readouterr().err
    assert "--voxel-um" in err
    assert "--pixel-size-um" not in err


def test_microrheo_run_on_a_single_image_says_it_needs_a_time_series(tmp_path, capsys):
    import tifffile

    from microrheo.cli import main as micro_main

    p = tmp_path / "one.tif"
    tifffile.imwrite(p, np.zeros((32, 32), np.uint16))
    rc = micro_main(
        [
            "run",
            str(p),
            "-o",
            str(tmp_path / "o"),
            "--pixel-size-um",
            "0.2",
            "--frame-interval-s",
            "0.1",
            "--diameter-px",
            "7",
            "--dims",
            "2",
            "--bead-radius-um",
            "0.5",
            "--temperature-K",
            "295",
            "--method",
            "mason",
        ]
    )
    assert rc == 2
    assert "needs a time series" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- chainshape model fit


def _fit_tables(tmp_path, cdw_psi, cdw_contour):
    from chainshape.model import fit as F

    d, cbw, n = 1.5, 5.7, 26  # um, um^2 (W^2/16 C_b C_d = 0.55 at C_d/W = 0.02: buckled)
    buck = F.synthetic_buckled_contours(cbw, cdw_contour, [n], bead_diameter_um=d, seed=7)
    frames = [buck]
    rows = [dict(chain=0, length_um=n * d, n_beads=n, psi_deg=np.nan, shape_class="buckled")]
    L = np.arange(3, 15) * d
    psi = F.synthetic_psi_data(cdw_psi, L, noise_deg=1.0, seed=2)
    for i, (length, p) in enumerate(zip(L, psi, strict=True)):
        s = np.linspace(0, length, 10)
        c, sn = math.cos(math.radians(p)), math.sin(math.radians(p))
        frames.append(
            pd.DataFrame(
                {
                    "chain": 100 + i,
                    "s_um": s,
                    "x_um": (s - length / 2) * c,
                    "y_um": (s - length / 2) * sn,
                    "z_um": 0.0,
                }
            )
        )
        rows.append(
            dict(chain=100 + i, length_um=length, n_beads=3 + i, psi_deg=p, shape_class="rotated")
        )
    pd.concat(frames).to_csv(tmp_path / "contours.csv", index=False)
    pd.DataFrame(rows).to_csv(tmp_path / "chains.csv", index=False)


def test_model_fit_says_when_psi_and_contours_disagree(tmp_path, capsys):
    from chainshape.cli import main as cs_main

    _fit_tables(tmp_path, cdw_psi=0.02, cdw_contour=0.06)  # 3x apart: inconsistent data
    out = tmp_path / "fit"
    rc = cs_main(
        [
            "model",
            "fit",
            str(tmp_path / "contours.csv"),
            "--chains",
            str(tmp_path / "chains.csv"),
            "-o",
            str(out),
            "--bead-diameter-um",
            "1.5",
        ]
    )
    assert rc == 0
    res = json.loads((out / "result.json").read_text())
    assert res["psi_fit"]["Cd_over_W_per_um2"] == pytest.approx(0.02, rel=0.15)
    assert any("disagree" in w for w in res["warnings"])
    err = capsys.readouterr().err
    assert "warning:" in err
    assert "disagree" in err


def test_contour_fit_recovers_a_noise_free_model_chain_missed_by_the_best_grid_point():
    from chainshape.model import fit as F

    # 26 beads, C_b/W = 5.7 um^2, C_d/W = 0.02 /um^2: refining only the lowest-cost start point
    # ended in a local minimum 3 um RMS away (C_d/W = 0.0024); noise-free data must be exact
    b = F.synthetic_buckled_contours(5.7, 0.02, [26], bead_diameter_um=1.5, seed=7)
    f = F.fit_contours(b, n_beads={0: 26}, bead_diameter_um=1.5, lengths_um={0: 39.0})
    assert f.rms_residual_um < 1e-4
    assert f.Cb_over_W_um2 == pytest.approx(5.7, rel=1e-4)
    assert f.Cd_over_W_per_um2 == pytest.approx(0.02, rel=1e-4)


def test_model_solve_with_a_parameter_set_lacking_the_diameter_uses_the_given_one(tmp_path):
    """magnetization + magnetophoresis merged (no `calib diameter` yet) + --bead-diameter-um."""
    from chainshape.cli import main as cs_main
    from labframe.constants import MU0_T_M_PER_A

    prov = {
        "step": "test",
        "method": "hand",
        "input_file": None,
        "input_sha256": None,
        "date": "2026-01-01",
        "software_version": "test",
    }
    doc = {
        "schema": "softgel-toolkit/parameters/1",
        "created": "2026-01-01T00:00:00+00:00",
        "software_version": "test",
        "sample": {"id": None, "notes": None},
        "quantities": {
            "density": {"value": 1700.0, "stderr": 0.0, "unit": "kg/m^3", "provenance": prov}
        },
        "magnetization_curve": {
            "model": "langevin",
            "parameters": {"Ms_Am2_per_kg": 20.0, "a_m_per_A": 1e-4},
            "covariance": [[0.0, 0.0], [0.0, 0.0]],
            "temperature_K": 295.0,
            "parameter_order": ["Ms_Am2_per_kg", "a_m_per_A"],
        },
    }
    p = tmp_path / "parameters.json"
    p.write_text(json.dumps(doc))
    out = tmp_path / "solve"
    rc = cs_main(
        [
            "model",
            "solve",
            "-o",
            str(out),
            "--parameters",
            str(p),
            "--field-mT",
            "32.7",
            "--Cb-J-m",
            "1e-22",
            "--Cd-Pa",
            "1",
            "--n-beads",
            "6",
            "--bead-diameter-um",
            "1.48",
            "--n-starts",
            "2",
            "--n-hops",
            "0",
        ]
    )
    assert rc == 0
    res = json.loads((out / "result.json").read_text())
    x = 1e-4 * 32.7e-3 / MU0_T_M_PER_A
    m = 4 / 3 * math.pi * (0.74e-6) ** 3 * 1700.0 * 20.0 * (1 / math.tanh(x) - 1 / x)
    W = 3 * MU0_T_M_PER_A * m**2 / (4 * math.pi * (1.48e-6) ** 4)  # W = 3 mu0 m^2 / (4 pi d^4)
    assert res["W_J_per_m"] == pytest.approx(W, rel=1e-9)


def test_gser_on_an_over_subtracted_msd_says_why(tmp_path, capsys):
    """Noise features tracked (no --minmass): the static-error floor eats the whole MSD."""
    from microrheo.cli import main as micro_main

    lag = 0.002 * np.arange(1, 11)
    raw = 1e-3 + 1e-5 * np.arange(10)  # flat: localisation noise only
    floor = 2e-3  # 2 d sigma^2 estimated larger than every value
    pd.DataFrame(
        {"lag_s": lag, "msd_um2": raw - floor, "msd_sem_um2": 1e-5, "msd_uncorrected_um2": raw}
    ).to_csv(tmp_path / "msd.csv", index=False)
    rc = micro_main(
        ["gser", str(tmp_path / "msd.csv"), "-o", str(tmp_path / "g"), "--dims", "2",
         "--bead-radius-um", "0.75", "--temperature-K", "295", "--method", "mason"]
    )  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert "static-error floor" in err
    assert "--localization-error-um" in err


def test_model_fit_with_the_wrong_chain_table_names_it(tmp_path, capsys):
    from chainshape.cli import main as cs_main

    _fit_tables(tmp_path, cdw_psi=0.02, cdw_contour=0.02)
    tab = pd.read_csv(tmp_path / "chains.csv")
    tab["chain"] += 1000  # the chains.csv of another stack
    tab.to_csv(tmp_path / "other.csv", index=False)
    out = tmp_path / "fit"
    contours = str(tmp_path / "contours.csv")
    assert cs_main(["model", "fit", contours, "--chains", str(tmp_path / "other.csv"),
                    "-o", str(out)]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert "other.csv" in err
    assert "no chain id" in err
    # the contours file given as the chain table: no chain columns at all
    assert cs_main(["model", "fit", contours, "--chains", contours, "-o", str(out)]) == 2
    assert "none of the columns" in capsys.readouterr().err
    assert not out.exists()


def test_percolation_cli_prints_the_inverted_concentrations(tmp_path, capsys):
    c = np.array([2.76, 2.78, 2.80, 2.85, 2.90, 3.00, 3.10, 3.25, 3.40, 3.60])
    d = percolation_table(G0_Pa=600, c_star_wt_percent=2.74, t=1.9, c_wt_percent=c, seed=3)
    d.to_csv(tmp_path / "p.csv", index=False)
    rc = calib_main(["percolation", str(tmp_path / "p.csv"), "-o", str(tmp_path / "o"),
                     "--invert-G-storage-Pa", "1.0"])  # fmt: skip
    assert rc == 0
    res = json.loads((tmp_path / "o" / "result.json").read_text())
    inv = res["details"]["inverse"][0]
    # c = c* + (G / G0)^(1/t), the fit's own inverse
    c_exp = res["c_star"]["value"] + (1.0 / res["G0"]["value"]) ** (1 / res["t"]["value"])
    assert inv["c_wt_percent"] == pytest.approx(c_exp, rel=1e-9)
    assert f"c = {inv['c_wt_percent']:.5g}" in capsys.readouterr().out


def test_cli_warnings_are_one_line_once_and_still_recordable(tmp_path, capsys):
    from calib.synthetic import chain_table

    chain_table(bead_diameter_um=1.48, bead_sd_um=0.1, n_chains=5, seed=1).to_csv(
        tmp_path / "chains.csv", index=False
    )
    with pytest.warns(PlausibilityWarning, match="only 5 chains"):  # recorders still see it
        rc = calib_main(["diameter", str(tmp_path / "chains.csv"), "-o", str(tmp_path / "o")])
    assert rc == 0
    import subprocess
    import sys

    # on a terminal (a subprocess: pytest itself records every warning)
    cp = subprocess.run(
        [sys.executable, "-m", "calib", "diameter", str(tmp_path / "chains.csv"), "-o",
         str(tmp_path / "o2")],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert cp.returncode == 0
    text = cp.stdout + cp.stderr
    assert text.count("only 5 chains") == 1  # was printed twice: Python format + WARNING line
    line = next(ln for ln in text.splitlines() if "only 5 chains" in ln)
    assert line.startswith("calib diameter: warning:")
    assert ".py:" not in cp.stderr  # no source path / code line


def test_magnetophoresis_restores_the_drift_of_microrheo_run_tracks(tmp_path):
    """tracks.csv of `microrheo run` are drift-corrected like those of `microrheo track`."""
    from calib.stokes import read_tracks
    from labframe.records import atomic_write_json, build_record

    tr = _mp_tracks()
    drift = pd.DataFrame({"frame": np.arange(40), "t_s": np.arange(40.0)})
    drift["drift_x_um"] = 0.05 * drift["t_s"]  # the common magnetic drift, um
    drift["drift_y_um"] = 0.0
    corrected = tr.merge(drift[["frame", "drift_x_um"]], on="frame")
    corrected["x_um"] -= corrected.pop("drift_x_um")
    corrected.to_csv(tmp_path / "tracks.csv", index=False)
    drift.to_csv(tmp_path / "drift.csv", index=False)
    rec = build_record("microrheo run", parameters={"track": {"drift_correction": True}})
    atomic_write_json(tmp_path / "record.json", rec)
    notes: list[str] = []
    back = read_tracks(tmp_path / "tracks.csv", notes=notes)
    np.testing.assert_allclose(back["x_um"], tr["x_um"], atol=1e-9)
    assert notes
    (tmp_path / "drift.csv").unlink()
    with pytest.raises(InputError, match="drift.csv is missing"):
        read_tracks(tmp_path / "tracks.csv")


def test_magnetophoresis_with_the_wrong_gradient_axis_warns():
    from calib.stokes import analyze_magnetophoresis

    kw = dict(viscosity_Pa_s=0.61, gradient_T_per_m=36.3, field_mT=32.7, bead_diameter_um=1.48)
    tr = _mp_tracks()  # drift along +x
    bad = analyze_magnetophoresis(tr, gradient_axis="y", **kw)
    assert any("wrong --gradient-axis" in w for w in bad.warnings)
    good = analyze_magnetophoresis(tr, gradient_axis="x", **kw)
    assert not any("wrong --gradient-axis" in w for w in good.warnings)


def test_msd_of_pixel_tracks_says_pixels(tmp_path, capsys):
    from microrheo.cli import main as micro_main

    # a trackpy export: x, y in pixels, no x_um / y_um
    pd.DataFrame(
        {"frame": [0, 1, 2, 0, 1, 2], "particle": [0, 0, 0, 1, 1, 1],
         "x": [1.0, 1.2, 1.1, 5.0, 5.1, 5.3], "y": [2.0, 2.1, 2.2, 7.0, 7.2, 7.1]}
    ).to_csv(tmp_path / "tp.csv", index=False)  # fmt: skip
    rc = micro_main(["msd", str(tmp_path / "tp.csv"), "-o", str(tmp_path / "o"), "--dims", "2"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "x_um" in err
    assert "pixels" in err


def test_model_fit_ignores_psi_of_a_contour_run_without_field_direction(tmp_path, capsys):
    from chainshape.cli import main as cs_main
    from labframe.records import atomic_write_json, build_record

    _fit_tables(tmp_path, cdw_psi=0.02, cdw_contour=0.02)
    tab = pd.read_csv(tmp_path / "chains.csv")
    tab["psi_deg"] = np.where(tab["shape_class"] == "rotated", 0.1, np.nan)  # 0 by construction
    tab.to_csv(tmp_path / "chains.csv", index=False)
    rec = build_record(
        "chainshape contour", parameters={"field_direction": None, "undeformed_axis": None}
    )
    atomic_write_json(tmp_path / "record.json", rec)
    out = tmp_path / "fit"
    rc = cs_main(["model", "fit", str(tmp_path / "contours.csv"), "--chains",
                  str(tmp_path / "chains.csv"), "-o", str(out), "--field-angle-deg", "90",
                  "--fix-Cd-from-psi"])  # fmt: skip
    assert rc == 0
    res = json.loads((out / "result.json").read_text())
    assert any("0 by construction" in w for w in res["warnings"])
    # psi measured from the contours' end-to-end vectors (field along +y): C_d/W recovered
    assert res["psi_fit"]["Cd_over_W_per_um2"] == pytest.approx(0.02, rel=0.15)


def test_field_region_given_for_a_separation_curve_is_said_to_be_ignored(tmp_path):
    from calib.steps import run_field
    from calib.synthetic import separation_curve

    separation_curve(separation_mm=np.linspace(0, 30, 16), seed=6).to_csv(
        tmp_path / "sep.csv", index=False
    )
    with pytest.warns(PlausibilityWarning, match="ignored"):
        res = run_field(tmp_path / "sep.csv", tmp_path / "o", region_mm=2.0)
    assert any("ignored" in w for w in res["warnings"])


@pytest.mark.parametrize(
    ("option", "value"),
    [("--sampling-um", "0"), ("--straight-tolerance-um", "-1"), ("--threshold", "-5")],
)
def test_contour_refuses_nonsense_options_without_traceback(tmp_path, capsys, option, value):
    import tifffile

    from chainshape.cli import main as cs_main

    p = tmp_path / "s.tif"
    tifffile.imwrite(p, np.zeros((6, 16, 16), np.uint16), photometric="minisblack")
    # --sampling-um 0 was a ZeroDivisionError traceback
    rc = cs_main(["contour", str(p), "--bead-diameter-um", "1.48", "-o", str(tmp_path / "o"), "--voxel-um", "0.5", "0.2",
                  "0.2", option, value])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert option.lstrip("-").replace("-", "_") in err


def test_zero_bootstrap_resamples_are_refused_not_silently_replaced(tmp_path, capsys):
    """--n-bootstrap 0 ran with 2 resamples (msd) or gave empty bands and no stderr (gser)."""
    from microrheo.cli import main as micro_main
    from microrheo.synthetic import newtonian_trajectories

    tr = newtonian_trajectories(
        n_particles=12, n_frames=60, frame_interval_s=0.05, bead_radius_um=0.5,
        viscosity_Pa_s=1e-3, temperature_K=295.0, dims=2, seed=3,
    )  # fmt: skip
    tr.to_csv(tmp_path / "t.csv", index=False)
    assert micro_main(["msd", str(tmp_path / "t.csv"), "-o", str(tmp_path / "m"), "--dims", "2",
                       "--n-bootstrap", "0"]) == 2  # fmt: skip
    assert "n_bootstrap" in capsys.readouterr().err
    assert micro_main(["msd", str(tmp_path / "t.csv"), "-o", str(tmp_path / "m"), "--dims", "2",
                       "--n-bootstrap", "20"]) == 0  # fmt: skip
    rc = micro_main(["gser", str(tmp_path / "m" / "msd.csv"), "-o", str(tmp_path / "g"),
                     "--dims", "2", "--bead-radius-um", "0.5", "--temperature-K", "295",
                     "--method", "mason", "--n-bootstrap", "0"])  # fmt: skip
    assert rc == 2
    assert "n_bootstrap" in capsys.readouterr().err
    assert not (tmp_path / "g").exists()


def test_time_series_tables_model_fit_needs_a_frame_and_diameter_counts_chains_once(tmp_path):
    from calib.diameter import bead_diameter_from_chains
    from chainshape.cli import main as cs_main

    _fit_tables(tmp_path, cdw_psi=0.02, cdw_contour=0.02)
    c = pd.read_csv(tmp_path / "contours.csv")
    t = pd.read_csv(tmp_path / "chains.csv")
    # chainshape contour on a TZYX series: the same chain ids in every frame
    pd.concat([c.assign(frame=0), c.assign(frame=1)]).to_csv(tmp_path / "cs.csv", index=False)
    ts = pd.concat([t.assign(frame=0), t.assign(frame=1)])
    ts.to_csv(tmp_path / "ts.csv", index=False)
    args = ["model", "fit", str(tmp_path / "cs.csv"), "--chains", str(tmp_path / "ts.csv")]
    # was: "chain 0: repeated s_um values"
    assert cs_main([*args, "-o", str(tmp_path / "a")]) == 2
    assert cs_main([*args, "-o", str(tmp_path / "b"), "--frame", "1",
                    "--fix-Cd-from-psi"]) == 0  # fmt: skip
    res = json.loads((tmp_path / "b" / "result.json").read_text())
    assert res["psi_fit"]["n_chains"] == 12
    # calib diameter: 13 chains, not 26 measurements
    one = bead_diameter_from_chains(t)
    two = bead_diameter_from_chains(ts)
    assert two.n_chains == one.n_chains == 13
    assert two.stderr_um == pytest.approx(one.stderr_um, rel=1e-12)


def test_static_error_given_in_nm_as_um_is_refused(tmp_path, capsys):
    from microrheo.cli import main as micro_main
    from microrheo.synthetic import newtonian_trajectories

    tr = newtonian_trajectories(
        n_particles=12, n_frames=60, frame_interval_s=0.05, bead_radius_um=0.5,
        viscosity_Pa_s=1e-3, temperature_K=295.0, dims=2, seed=3,
    )  # fmt: skip
    tr.to_csv(tmp_path / "t.csv", index=False)
    # 15 meant as nm: 2 d sigma^2 = 900 um^2, far above every MSD; was written as msd.csv < 0
    rc = micro_main(["msd", str(tmp_path / "t.csv"), "-o", str(tmp_path / "m"), "--dims", "2",
                     "--localization-error-um", "15"])  # fmt: skip
    assert rc == 2
    assert "localization_error_um" in capsys.readouterr().err
    assert not (tmp_path / "m").exists()


def test_vsm_total_moment_column_gets_a_mass_hint(tmp_path, capsys):
    df = vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, seed=1)
    df.rename(columns={"M_Am2_per_kg": "M_emu"}).to_csv(tmp_path / "v.csv", index=False)
    assert calib_main(["magnetization", str(tmp_path / "v.csv"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "total moment" in err
    assert "mass" in err


def test_rerun_into_a_results_folder_is_said(tmp_path, capsys):
    from calib.synthetic import chain_table

    chain_table(bead_diameter_um=1.48, bead_sd_um=0.1, n_chains=25, seed=1).to_csv(
        tmp_path / "chains.csv", index=False
    )
    df = vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1)
    df.to_csv(tmp_path / "vsm.csv", index=False)
    out = str(tmp_path / "o")
    assert calib_main(["magnetization", str(tmp_path / "vsm.csv"), "-o", out]) == 0
    assert "already held" not in capsys.readouterr().err  # a fresh folder: nothing to say
    assert calib_main(["magnetization", str(tmp_path / "vsm.csv"), "-o", out]) == 0
    assert "already held results" in capsys.readouterr().err
    # another command into the same folder: its stale files are named
    assert calib_main(["diameter", str(tmp_path / "chains.csv"), "-o", out]) == 0
    err = capsys.readouterr().err
    assert "of 'calib magnetization'" in err
    assert "curve.csv" in err


# --------------------------------------------------------------------------- input layer follow-up


def test_contour_and_track_refuse_a_channel_that_does_not_exist(tmp_path, capsys):
    import tifffile

    from chainshape.cli import main as cs_main
    from microrheo.cli import main as mr_main

    stack = np.random.default_rng(0).poisson(5, (6, 32, 32)).astype(np.uint16)
    path = tmp_path / "one_channel.ome.tif"
    meta = {"axes": "ZYX", "PhysicalSizeX": 0.2, "PhysicalSizeY": 0.2, "PhysicalSizeZ": 0.5}
    tifffile.imwrite(path, stack, ome=True, metadata=meta)
    out = tmp_path / "out"
    assert (
        cs_main(
            ["contour", str(path), "--bead-diameter-um", "1.48", "-o", str(out), "--channel", "5"]
        )
        == 2
    )
    err = capsys.readouterr().err
    assert "one_channel.ome.tif" in err
    assert "channel 5 does not exist" in err
    assert "1 channel" in err
    video = tmp_path / "video.tif"
    tifffile.imwrite(video, stack, photometric="minisblack")
    argv = ["track", str(video), "-o", str(out), "--frame-interval-s", "0.1", "--diameter-px", "5"]
    assert mr_main([*argv, "--pixel-size-um", "0.2", "--channel", "5"]) == 2
    assert "channel 5 does not exist" in capsys.readouterr().err
    assert mr_main([*argv, "--pixel-size-um", "351"]) == 2
    assert "did you give nm? 351 nm = 0.351 um" in capsys.readouterr().err
    assert not out.exists()
