"""Issue 11 point 10: one plausibility rule (labframe.plausibility) for the bead diameter in
every command, and for the other quantities that repeated their own ranges.

1480 um (1.48 um given in nm) is outside the physical range: every command stops with exit 2
(or the library with InputError) naming the slip. 30 um is physical but outside the typical
0.1-20 um: every command goes on (exit 0) with a PlausibilityWarning naming the typical range.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

from calib.cli import main as calib_main
from calib.synthetic import chain_table
from chainshape.cli import main as cs_main
from chainshape.contour.extract import extract_chains
from chainshape.sim.config import config_from_dict
from labframe.errors import InputError, PlausibilityWarning
from labframe.plausibility import RANGES, check_plausible

BAD_UM = 1480.0  # a 1.48 um bead in nm
ODD_UM = 30.0  # physical, not typical


def _calib_diameter(tmp_path, d):
    chain_table(bead_diameter_um=d, bead_sd_um=0.0, n_chains=12, seed=1).to_csv(
        tmp_path / "chains.csv", index=False
    )
    return calib_main(["diameter", str(tmp_path / "chains.csv"), "-o", str(tmp_path / "out")])


def _calib_magnetophoresis(tmp_path, d, calib_inputs):
    args = ["magnetophoresis", str(calib_inputs / "tracks.csv"), "-o", str(tmp_path / "out")]
    args += ["--viscosity-Pa-s", "0.61", "--gradient-T-per-m", "36.3", "--field-mT", "32.7"]
    args += ["--bead-diameter-um", str(d), "--gradient-axis", "x"]
    return calib_main(args)


def _model_solve(tmp_path, d):
    args = ["model", "solve", "-o", str(tmp_path / "out"), "--W-J-per-m", "1e-12"]
    args += ["--Cb-J-m", "1e-22", "--Cd-Pa", "1", "--n-beads", "6"]
    args += ["--bead-diameter-um", str(d), "--n-starts", "1", "--n-hops", "0"]
    return cs_main(args)


def _sim_lab_units(tmp_path, d):
    cfg = {
        "units": "lab",
        "bead_diameter_um": d,
        "temperature_K": 295.0,
        "gel_shear_modulus_Pa": 1.2,
        "moment_Am2": 2e-14,
        "nx": 31,
        "ny": 21,
        "chains": [{"n_beads": 2, "x_um": 1.0, "y_um": -0.5}],
    }
    try:
        config_from_dict(cfg)
    except InputError as exc:
        print(exc)
        return 2
    return 0


COMMANDS = {
    "calib diameter": lambda tmp, d, ci: _calib_diameter(tmp, d),
    "calib magnetophoresis": _calib_magnetophoresis,
    "chainshape model solve": lambda tmp, d, ci: _model_solve(tmp, d),
    "sim lab units": lambda tmp, d, ci: _sim_lab_units(tmp, d),
}


@pytest.mark.parametrize("command", list(COMMANDS))
def test_a_bead_diameter_in_nm_stops_every_command(command, tmp_path, capsys, calib_inputs):
    rc = COMMANDS[command](tmp_path, BAD_UM, calib_inputs)
    err = capsys.readouterr()
    assert rc == 2, (command, err)
    text = err.out + err.err
    assert "physical range" in text
    assert "did you give nm? 1480 nm = 1.48 um" in text
    assert not (tmp_path / "out").exists()  # nothing partial


@pytest.mark.parametrize("command", list(COMMANDS))
def test_an_atypical_bead_diameter_warns_in_every_command(command, tmp_path, calib_inputs):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        rc = COMMANDS[command](tmp_path, ODD_UM, calib_inputs)
    assert rc == 0, command
    msgs = [str(w.message) for w in rec if issubclass(w.category, PlausibilityWarning)]
    assert any("typical micro-bead diameter range 0.1-20 um" in m for m in msgs), (command, msgs)


def test_the_contour_extractor_applies_the_same_rule():
    vol = np.zeros((4, 16, 16))
    with pytest.raises(InputError, match=r"did you give nm\? 1480 nm = 1.48 um"):
        extract_chains(vol, voxel_um=(0.5, 0.1, 0.1), bead_diameter_um=BAD_UM)


def test_the_recorded_warning_names_the_typical_range(tmp_path):
    assert _calib_diameter(tmp_path, ODD_UM) == 0
    res = json.loads((tmp_path / "out" / "result.json").read_text())
    assert any("typical micro-bead diameter" in w for w in res["warnings"])


@pytest.mark.parametrize(
    ("quantity", "value", "outcome", "text"),
    [
        ("temperature", 25.0, InputError, "did you give deg C? 25 deg C = 298.1 K"),
        ("temperature", 295.0, None, ""),
        ("bead_diameter", 0.005, InputError, "physical range"),
        ("bead_diameter", 0.015, PlausibilityWarning, "did you give mm? 0.015 mm = 15 um"),
        ("viscosity", 50.0, PlausibilityWarning, "did you give mPa s? 50 mPa s = 0.05 Pa s"),
        ("field", 0.03, PlausibilityWarning, "did you give T? 0.03 T = 30 mT"),
        ("field", -1.0, InputError, "physical range"),
        ("field", float("nan"), InputError, "physical range"),
    ],
)
def test_the_rule(quantity, value, outcome, text):
    if outcome is InputError:
        with pytest.raises(InputError, match=text.replace("?", r"\?")):
            check_plausible(quantity, value)
        return
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        notes: list = []
        assert check_plausible(quantity, value, notes=notes) == value
    if outcome is None:
        assert not rec
        assert not notes
    else:
        assert text in str(rec[0].message)
        assert notes == [str(rec[0].message)]
        assert rec[0].category is PlausibilityWarning
    assert set(RANGES) >= {"bead_diameter", "bead_radius", "viscosity", "temperature", "field"}
