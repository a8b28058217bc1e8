"""calib commands end to end: outputs, merge, report (rendered in headless Chromium), bad input."""

from __future__ import annotations

import json
import re

import jsonschema
import numpy as np
import pandas as pd
import pytest

from calib.cli import main
from calib.synthetic import (
    chain_table,
    vsm_curve,
)
from labframe.errors import PlausibilityWarning
from labframe.htmlreport import external_references, render_png
from labframe.jsonschemas import load_schema
from labframe.records import check_record_units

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


@pytest.fixture(scope="module")
def steps_dir(calib_inputs):
    """Run every calib step once on the synthetic inputs; returns the (input) folder."""
    d = calib_inputs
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
        ["field", str(d / "grid.csv"), "-o", str(d / "grid"), "--region-mm2", "4"],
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
def test_merge_and_report(steps_dir, chromium_binary, mp_moment_Am2):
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
    assert m == pytest.approx(mp_moment_Am2, rel=0.06)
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

    chain_table(bead_diameter_um=1.48, bead_sd_um=0.1, n_chains=5, seed=1).to_csv(
        tmp_path / "chains.csv", index=False
    )
    with pytest.warns(PlausibilityWarning, match="only 5 chains"):  # recorders still see it
        rc = main(["diameter", str(tmp_path / "chains.csv"), "-o", str(tmp_path / "o")])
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


def test_rerun_into_a_results_folder_needs_overwrite(tmp_path, capsys):
    chain_table(bead_diameter_um=1.48, bead_sd_um=0.1, n_chains=25, seed=1).to_csv(
        tmp_path / "chains.csv", index=False
    )
    df = vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1)
    df.to_csv(tmp_path / "vsm.csv", index=False)
    out = tmp_path / "o"
    assert main(["magnetization", str(tmp_path / "vsm.csv"), "-o", str(out)]) == 0
    assert "held results" not in capsys.readouterr().err  # a fresh folder: nothing to say
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    # a second run into the same folder is refused: one line, exit 2, nothing changed
    assert main(["magnetization", str(tmp_path / "vsm.csv"), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "--overwrite" in err[0]
    assert "'calib magnetization'" in err[0]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main(["magnetization", str(tmp_path / "vsm.csv"), "-o", str(out), "--overwrite"]) == 0
    assert "held results of 'calib magnetization'" in capsys.readouterr().err
    # another command into the same folder: the previous command's other files are removed
    assert main(["diameter", str(tmp_path / "chains.csv"), "--out", str(out), "--overwrite"]) == 0
    err = capsys.readouterr().err
    assert "of 'calib magnetization'" in err
    assert "curve.csv" in err
    assert "removed" in err
    assert not (out / "curve.csv").exists()
    rec = json.loads((out / "record.json").read_text())
    assert rec["command"] == "calib diameter"
    assert sorted(p.name for p in out.iterdir()) == sorted([*rec["outputs"], "record.json"])


# --------------------------------------------------------------------------- units in record keys


def _records(folder):
    """The JSON records of an output folder (hidden staging files excluded)."""
    return sorted(p for p in folder.rglob("*.json") if not any(s.startswith(".") for s in p.parts))


def test_every_record_of_every_calib_command_obeys_the_unit_rule(steps_dir, tmp_path):
    steps = ["mag", "dia", "mp", "perc", "fld", "grid", "sep"]
    # the synthetic chains give d = 1.47 +- 0.007 um, the magnetophoresis used 1.48 um
    with pytest.warns(PlausibilityWarning, match="density was calibrated with d = 1.48"):
        assert main(["params", "merge", "-o", str(tmp_path / "merged"),
                     *(str(steps_dir / s) for s in steps[:5])]) == 0  # fmt: skip
    assert (
        main(["report", "-o", str(tmp_path / "report"), *(str(steps_dir / s) for s in steps)]) == 0
    )
    folders = {s: steps_dir / s for s in steps} | {n: tmp_path / n for n in ("merged", "report")}
    checked = {
        f"{name}/{f.name}": check_record_units(json.loads(f.read_text()))
        for name, folder in folders.items()
        for f in _records(folder)
    }
    # every kind of record was seen, or the test proves nothing
    assert {f"{n}/record.json" for n in folders} <= set(checked)
    assert {f"{n}/result.json" for n in steps} <= set(checked)
    assert {f"{n}/parameters.json" for n in [*steps, "merged"]} <= set(checked)
    assert {k: v for k, v in checked.items() if v} == {}
    # and every record validates against its published JSON Schema (read by jsonschema itself)
    schemas = {
        "record.json": ("labframe", "record.schema.json"),
        "result.json": ("calib", "result.schema.json"),
        "parameters.json": ("calib", "parameters.schema.json"),
    }
    invalid = {}
    for name in checked:
        d = json.loads((folders[name.split("/")[0]] / name.split("/", 1)[1]).read_text())
        schema = load_schema(*schemas[name.rsplit("/", 1)[-1]])
        assert d["schema"] == schema["$id"], name
        errs = [e.message for e in jsonschema.Draft202012Validator(schema).iter_errors(d)]
        if errs:
            invalid[name] = errs
    assert invalid == {}
    # parameters.json keys carry no unit (chainshape reads them by name): rule 2 covers them
    merged = json.loads((tmp_path / "merged" / "parameters.json").read_text())["quantities"]
    assert {"saturation_magnetization", "moment_mean", "density", "G0", "bead_diameter"} <= set(
        merged
    )
    for key, entry in merged.items():
        assert isinstance(entry["unit"], str), key
        assert isinstance(entry["value"], float), key
