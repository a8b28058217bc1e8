"""Every record the microrheo and calib commands write obeys the unit rule of record keys.

The commands run on synthetic data with known answers; the rule is
:func:`labframe.records.check_record_units` (stated in :mod:`labframe.records`).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from calib.cli import main as calib_main
from calib.magnetization import langevin
from calib.synthetic import (
    chain_table,
    field_grid_scan,
    field_line_scan,
    magnetophoresis_tracks,
    percolation_table,
    separation_curve,
    vsm_curve,
)
from labframe.constants import K_B_J_PER_K, MU0_T_M_PER_A
from labframe.errors import PlausibilityWarning
from labframe.records import check_record_units
from microrheo.cli import main as micro_main
from microrheo.synthetic import make_synthetic_video

RADIUS_UM = 0.5
T_K = 295.0


def _moment_Am2() -> float:
    H = 32.7e-3 / MU0_T_M_PER_A
    M = 20 * langevin(np.array([2e-19 * MU0_T_M_PER_A * H / (K_B_J_PER_K * T_K)]))[0]
    return 4 / 3 * math.pi * (0.74e-6) ** 3 * 1700 * M


def _calib_outputs(d):
    vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1).to_csv(
        d / "vsm.csv", index=False
    )
    magnetophoresis_tracks(
        n_particles=40,
        moment_mean_Am2=_moment_Am2(),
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
    g = np.linspace(-3, 3, 13)
    field_grid_scan(
        B0_mT=216.4, kx_per_mm2=-1e-3, ky_per_mm2=-2e-3, x_mm=g, y_mm=g, noise_mT=0.02, seed=1
    ).to_csv(d / "grid.csv", index=False)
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
        ["field", str(d / "grid.csv"), "-o", str(d / "grid"), "--region-mm2", "4"],
        ["field", str(d / "sep.csv"), "-o", str(d / "sep")],
    ]
    steps = ["mag", "dia", "mp", "perc", "fld", "grid", "sep"]
    cmds.append(["params", "merge", "-o", str(d / "merged"), *(str(d / s) for s in steps[:5])])
    cmds.append(["report", "-o", str(d / "report"), *(str(d / s) for s in steps)])
    for c in cmds:
        if c[:2] == ["params", "merge"]:
            # the synthetic chains give d = 1.47 +- 0.007 um, the magnetophoresis used 1.48 um
            with pytest.warns(PlausibilityWarning, match="density was calibrated with d = 1.48"):
                assert calib_main(c) == 0, c
        else:
            assert calib_main(c) == 0, c
    return [*steps, "merged", "report"]


def _microrheo_outputs(d):
    v = make_synthetic_video(
        d / "kv.tif",
        model="kelvin_voigt",
        G_Pa=1.0,
        viscosity_Pa_s=0.02,
        n_particles=12,
        n_frames=80,
        frame_interval_s=0.002,
        shape_px=(96, 96),
        static_error_um=0.01,
        seed=2,
    )
    track = ["--diameter-px", "9", "--minmass", "1000", "--search-range-um", "0.5",
             "--min-length", "30", "--processes", "1"]  # fmt: skip
    gser = ["--dims", "2", "--bead-radius-um", str(RADIUS_UM), "--temperature-K", str(T_K),
            "--method", "mason"]  # fmt: skip
    cmds = [
        ["track", str(v.path), "-o", str(d / "track"), *track],
        ["msd", str(d / "track" / "tracks.csv"), "-o", str(d / "msd"), "--dims", "2"],
        ["gser", str(d / "msd" / "msd.csv"), "-o", str(d / "gser"), *gser],
        ["run", str(v.path), "-o", str(d / "run"), *track, *gser],
    ]
    for c in cmds:
        assert micro_main(c) == 0, c
    return ["track", "msd", "gser", "run"]


@pytest.fixture(scope="module")
def command_outputs(tmp_path_factory):
    """Every microrheo and calib command run once on synthetic data: {folder name: path}."""
    d = tmp_path_factory.mktemp("records")
    names = _calib_outputs(d) + _microrheo_outputs(d)
    return {n: d / n for n in names}


def _records(folder):
    """The JSON records of an output folder (hidden staging or checkpoint files excluded)."""
    return sorted(p for p in folder.rglob("*.json") if not any(s.startswith(".") for s in p.parts))


def test_every_record_of_every_command_obeys_the_unit_rule(command_outputs):
    checked = {}
    for name, folder in command_outputs.items():
        for f in _records(folder):
            checked[f"{name}/{f.name}"] = check_record_units(json.loads(f.read_text()))
    # the test must have seen each kind of record, or it proves nothing
    for name in command_outputs:
        assert f"{name}/record.json" in checked
    for name in ("mag", "dia", "mp", "perc", "fld", "grid", "sep", "merged"):
        assert f"{name}/parameters.json" in checked
    for name in ("gser", "run"):
        assert f"{name}/summary.json" in checked
    assert {k: v for k, v in checked.items() if v} == {}


def test_parameters_json_values_are_quantities_with_units(command_outputs):
    """parameters.json keys carry no unit (chainshape reads them by name): rule 2 covers them."""
    q = json.loads((command_outputs["merged"] / "parameters.json").read_text())["quantities"]
    assert {"saturation_magnetization", "moment_mean", "density", "G0", "bead_diameter"} <= set(q)
    for key, entry in q.items():
        assert isinstance(entry["unit"], str), key
        assert entry["unit"], key
        assert isinstance(entry["value"], float), key
