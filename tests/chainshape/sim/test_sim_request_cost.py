"""Issue 11 point 9: huge or degenerate simulation requests are checked before running, and
the percolation inversion flags (or refuses) extrapolations."""

from __future__ import annotations

import json

import pytest

from calib.cli import main as calib_main
from calib.synthetic import percolation_table
from chainshape.cli import main as cs_main
from chainshape.sim.cost import FASTEST_SITE_STEPS_PER_S, MAX_RUN_S, check_run_cost
from labframe.errors import InputError


@pytest.fixture
def small_config(tmp_path):
    p = tmp_path / "cfg.json"
    p.write_text(json.dumps({"nx": 21, "ny": 15, "n_steps": 10, "seed": 1}))
    return p


def test_an_absurd_step_count_is_refused_with_its_estimate(small_config, tmp_path, capsys):
    out = tmp_path / "run"
    rc = cs_main(["sim", "run", str(small_config), "-o", str(out), "--steps", "1e12"])
    err = capsys.readouterr().err
    assert rc == 2, err
    # 1e12 steps x 315 sites at 1 M site-steps/s: 3.15e8 s = about 10 years
    assert "1e+12 steps x 315 sites = 3.15e+14 site-steps" in err
    assert "years" in err
    assert "--steps" in err
    assert "ETA" not in err  # refused before the first step
    assert not out.exists()


@pytest.mark.parametrize("steps", ["0", "-5"])
def test_zero_or_negative_steps_is_an_error_not_nan(small_config, tmp_path, capsys, steps):
    rc = cs_main(["sim", "run", str(small_config), "-o", str(tmp_path / "r"), "--steps", steps])
    err = capsys.readouterr().err
    assert rc == 2
    assert "nothing to run" in err
    assert "nan" not in err


def test_a_feasible_run_prints_its_estimate_and_runs(small_config, tmp_path, capsys):
    rc = cs_main(["sim", "run", str(small_config), "-o", str(tmp_path / "r"), "--no-plots"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "10 steps x 315 sites" in cap.err
    assert "nan" not in cap.out


def test_the_refusal_bound_is_the_fastest_rate():
    sites = 1000
    # exactly at the bound: allowed; 1 % above: refused
    n_ok = int(MAX_RUN_S * FASTEST_SITE_STEPS_PER_S / sites)
    assert check_run_cost(n_ok, sites)["fastest_s"] <= MAX_RUN_S
    with pytest.raises(InputError, match="even at 50 M site-steps/s"):
        check_run_cost(int(n_ok * 1.01), sites)
    # more workers raise the bound proportionally
    assert check_run_cost(int(n_ok * 1.01), sites, workers=2)["fastest_s"] < MAX_RUN_S


@pytest.fixture
def perc_file(tmp_path):
    p = tmp_path / "perc.csv"
    percolation_table(
        G0_Pa=600,
        c_star_wt_percent=2.74,
        t=1.9,
        c_wt_percent=[2.76, 2.78, 2.8, 2.85, 2.9, 3.0, 3.1, 3.25, 3.4, 3.6],
        rel_noise=0.1,
        seed=1,
    ).to_csv(p, index=False)
    return p


def test_percolation_inversion_flags_and_refuses_extrapolation(perc_file, tmp_path, capsys):
    # G' of the table spans ~0.4-500 Pa
    out = tmp_path / "in"
    assert calib_main(["percolation", str(perc_file), "-o", str(out), "--invert-G-storage-Pa",
                       "50", "1500"]) == 0  # fmt: skip
    inv = json.loads((out / "result.json").read_text())["details"]["inverse"]
    assert inv[0]["extrapolated"] is False
    assert inv[0]["extrapolation_factor_rel"] == 1.0
    assert inv[1]["extrapolated"] is True
    assert 1.0 < inv[1]["extrapolation_factor_rel"] < 10.0
    res = json.loads((out / "result.json").read_text())
    assert any("extrapolation" in w for w in res["warnings"])
    # 1e6 Pa: three decades beyond the data (the 2693 wt%): refused, nothing written
    bad = tmp_path / "bad"
    rc = calib_main(["percolation", str(perc_file), "-o", str(bad), "--invert-G-storage-Pa", "1e6"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "outside the fitted range" in err
    assert not bad.exists()
