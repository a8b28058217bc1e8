"""calib commands end to end: outputs, merge, report (rendered in headless Chromium), bad input."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pandas as pd
import pytest

from calib.cli import main
from calib.cli import main as calib_main
from calib.magnetization import langevin
from calib.synthetic import (
    chain_table,
    field_line_scan,
    magnetophoresis_tracks,
    percolation_table,
    separation_curve,
    vsm_curve,
)
from labframe.constants import K_B_J_PER_K, MU0_T_M_PER_A
from labframe.errors import PlausibilityWarning
from labframe.htmlreport import external_references, render_png

UNITS = {
    "saturation_magnetization": "A m^2/kg",
    "moment_mean": "A m^2",
    "moment_field": "mT",
    "moment_spread_rel": "1",
    "density": "kg/m^3",
    "G0": "Pa",
    "c_star": "wt%",
    "t": "1",
    "center_field": "mT",
    "homogeneity_ppm": "ppm",
    "bead_diameter": "um",
}


def _moment():
    H = 32.7e-3 / MU0_T_M_PER_A
    M = 20 * langevin(np.array([2e-19 * MU0_T_M_PER_A * H / (K_B_J_PER_K * 295)]))[0]
    return 4 / 3 * math.pi * (0.74e-6) ** 3 * 1700 * M


@pytest.fixture(scope="module")
def steps_dir(tmp_path_factory):
    """Run every calib step once on synthetic inputs; returns the base folder."""
    d = tmp_path_factory.mktemp("calib")
    vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1).to_csv(
        d / "vsm.csv", index=False
    )
    magnetophoresis_tracks(
        n_particles=40,
        moment_mean_Am2=_moment(),
        moment_spread_rel=0.2,
        viscosity_Pa_s=0.61,
        gradient_T_per_m=36.3,
        bead_diameter_um=1.48,
        frame_interval_s=1.0,
        n_frames=60,
        seed=2,
    ).to_csv(d / "tracks.csv", index=False)
    percolation_table(
        G0_Pa=600,
        c_star_wt_percent=2.74,
        t=1.9,
        c_wt_percent=[2.76, 2.78, 2.8, 2.85, 2.9, 3.0, 3.1, 3.25, 3.4, 3.6],
        rel_noise=0.1,
        seed=1,
    ).to_csv(d / "perc.csv", index=False)
    field_line_scan(
        B0_mT=216.4, curvature_per_mm2=-1e-3, x_mm=np.linspace(-5, 5, 41), noise_mT=0.02, seed=1
    ).to_csv(d / "line.csv", index=False)
    separation_curve(separation_mm=np.linspace(0, 30, 11)).to_csv(d / "sep.csv", index=False)
    chain_table(bead_diameter_um=1.48, bead_sd_um=0.13, n_chains=20, seed=1).to_csv(
        d / "chains.csv", index=False
    )
    cmds = [
        ["magnetization", str(d / "vsm.csv"), "-o", str(d / "mag")],
        ["diameter", str(d / "chains.csv"), "-o", str(d / "dia")],
        [
            "magnetophoresis",
            str(d / "tracks.csv"),
            "-o",
            str(d / "mp"),
            "--viscosity-Pa-s",
            "0.61",
            "--gradient-T-per-m",
            "36.3",
            "--field-mT",
            "32.7",
            "--bead-diameter-um",
            "1.48",
            "--magnetization",
            str(d / "mag"),
            "--gradient-axis",
            "x",
        ],
        [
            "percolation",
            str(d / "perc.csv"),
            "-o",
            str(d / "perc"),
            "--invert-G-storage-Pa",
            "0.78",
        ],
        ["field", str(d / "line.csv"), "-o", str(d / "fld"), "--region-mm", "1.414"],
        ["field", str(d / "sep.csv"), "-o", str(d / "sep")],
    ]
    for c in cmds:
        assert main(c) == 0, c
    return d


def test_each_step_writes_result_record_parameters(steps_dir):
    expected = {
        "mag": ["saturation_magnetization"],
        "dia": ["bead_diameter"],
        "mp": ["moment_mean", "moment_field", "moment_spread_rel", "density"],
        "perc": ["G0", "c_star", "t"],
        "fld": ["center_field", "homogeneity_ppm"],
        "sep": [],
    }
    for sub, keys in expected.items():
        res = json.loads((steps_dir / sub / "result.json").read_text())
        rec = json.loads((steps_dir / sub / "record.json").read_text())
        par = json.loads((steps_dir / sub / "parameters.json").read_text())
        assert isinstance(res["warnings"], list)
        for k in keys:
            assert set(res[k]) == {"value", "stderr", "unit"}
            assert res[k]["unit"] == UNITS[k]
            assert (
                par["quantities"][k]["provenance"]["input_sha256"]
                == rec["inputs"]["input"]["sha256"]
            )
        assert rec["command"].startswith("calib ")
        for fig in res["figures"]:
            assert (steps_dir / sub / fig).read_bytes()[:4] == b"\x89PNG"
    from calib.field import FieldCalibration

    cal = FieldCalibration.load(steps_dir / "sep")
    assert float(cal.field_at(0.0)) == pytest.approx(101.0, rel=1e-9)
    mp = json.loads((steps_dir / "mp" / "result.json").read_text())
    assert mp["density"]["value"] == pytest.approx(1700, rel=0.06)


@pytest.mark.chromium
def test_merge_and_report(steps_dir, chromium_binary):
    dirs = [str(steps_dir / s) for s in ("mag", "dia", "mp", "perc", "fld", "sep")]
    with pytest.warns(PlausibilityWarning, match="inconsistent"):
        assert (
            main(["params", "merge", "-o", str(steps_dir / "all"), *dirs, "--sample-id", "gel-A"])
            == 0
        )
    from calib.parameters import read_parameters

    ps = read_parameters(steps_dir / "all")
    assert set(UNITS) <= set(ps.quantities)
    m, s = ps.moment_at_field(32.7)
    assert m == pytest.approx(_moment(), rel=0.06)
    assert s > 0

    assert main(["report", "-o", str(steps_dir / "rep"), *dirs]) == 0
    page = (steps_dir / "rep" / "report.html").read_text()
    assert external_references(page) == []
    assert "http://" not in page
    assert "https://" not in page
    # every calibrated quantity is in the page with its unit, in one table row
    for k, unit in UNITS.items():
        row = re.search(rf"<tr><td>{re.escape(k)}</td>.*?</tr>", page)
        assert row, k
        assert f"<td>{unit}</td>" in row.group(0), (k, row.group(0))
    assert page.count("data:image/png;base64,") == 6
    # the diameter used for the density (1.48) differs from the calibrated one: warned
    assert 'class="warnings"' in page
    assert "inconsistent" in page
    r = render_png(
        steps_dir / "rep" / "report.html",
        steps_dir / "rep.png",
        chromium=chromium_binary,
        window_size=(1200, 2400),
    )
    assert r.ok, r.report()
    from PIL import Image  # matplotlib depends on pillow

    with Image.open(r.png_path) as im:
        assert im.size == (1200, 2400)
        # something was drawn: not a blank page
        assert np.unique(np.asarray(im.convert("L"))).size > 20


def test_warnings_reach_result_and_report(tmp_path, steps_dir):
    # the SI's literal gradient (3.63e-5 mT/um = 0.0363 T/m) must be flagged, not fixed
    out = tmp_path / "mp_si"
    with pytest.warns(PlausibilityWarning):  # several: each is checked in result.json below
        rc = main(
            [
                "magnetophoresis",
                str(steps_dir / "tracks.csv"),
                "-o",
                str(out),
                "--viscosity-Pa-s",
                "0.61",
                "--gradient-T-per-m",
                "0.0363",
                "--field-mT",
                "32.7",
                "--bead-diameter-um",
                "1.48",
                "--magnetization",
                str(steps_dir / "mag"),
            ]
        )
    assert rc == 0
    res = json.loads((out / "result.json").read_text())
    assert any("outside the usual" in w for w in res["warnings"])
    assert any("implausible" in w for w in res["warnings"])  # density ~1.7e6 kg/m^3
    assert main(["report", "-o", str(tmp_path / "rep"), str(out)]) == 0
    page = (tmp_path / "rep" / "report.html").read_text()
    assert "outside the usual" in page
    assert 'role="alert"' in page


@pytest.mark.parametrize(
    ("content", "args", "message"),
    [
        ("H_Gauss,M_Am2_per_kg\n0,0\n1,1\n2,2\n", ["magnetization"], "no field column"),
        ("H_kA_per_m,M_Am2_per_kg\n0,0\n1,1\n1,2\n2,3\n", ["magnetization"], "duplicated"),
        ("H_kA_per_m,M\n0,0\n1,1\n2,2\n3,3\n", ["magnetization"], "no unit"),
        (
            "c_wt_percent,G_storage_Pa\n2.8,0.1\n2.9,-1\n3.0,2\n3.1,3\n",
            ["percolation"],
            "non-positive",
        ),
        ("c_wt_percent,G_storage_Pa\n2.8,0.1\n2.9,1\n", ["percolation"], "at least 4"),
        ("x_mm,B_mT\n-1,10\n0,10.1\n1,10\n", ["field", "--region-mm", "0.5"], "region"),
        ("length_um,n_beads\n10,7.5\n12,8\n", ["diameter"], "bead count"),
        (
            "frame,particle,t_s,x_um\n0,0,0,1\n",
            [
                "magnetophoresis",
                "--viscosity-Pa-s",
                "0.61",
                "--gradient-T-per-m",
                "36",
                "--field-mT",
                "30",
                "--bead-diameter-um",
                "1.5",
            ],
            "y_um",
        ),
    ],
)
def test_bad_input_exit_2_and_nothing_written(tmp_path, capsys, content, args, message):
    f = tmp_path / "in.csv"
    f.write_text(content)
    out = tmp_path / "out"
    rc = main([args[0], str(f), "-o", str(out), *args[1:]])
    assert rc == 2
    err = capsys.readouterr().err
    assert message in err
    assert "in.csv" in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_help_mentions_units(capsys):
    for cmd in ("magnetization", "magnetophoresis", "percolation", "field", "diameter", "report"):
        with pytest.raises(SystemExit) as e:
            main([cmd, "--help"])
        assert e.value.code == 0
    out = capsys.readouterr().out
    for unit in ("Pa s", "T/m", "mT", "um", "kA/m", "emu/g", "wt%"):
        assert unit in out, unit


def test_report_of_a_non_step_folder_is_an_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["report", "-o", str(tmp_path / "rep"), str(tmp_path / "empty")]) == 2
    assert not (tmp_path / "rep").exists()
    _ = pd  # pandas is used by the fixture's generators


# ------------------------------------------------ from the acceptance (QA) round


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
