"""Issue 11 point 9: huge or degenerate simulation requests are checked before running (the
percolation inversion's extrapolation check: tests/calib/test_percolation_extrapolation.py)."""

from __future__ import annotations

import json

import pytest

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


def test_a_feasible_run_runs_and_reports_no_nan(small_config, tmp_path, capsys):
    rc = cs_main(["sim", "run", str(small_config), "-o", str(tmp_path / "r"), "--no-plots"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "site-steps" not in cap.err  # a 3 ms run says nothing about its cost
    assert "nan" not in cap.out


def test_a_long_run_says_its_estimate_before_it_starts():
    # 1e6 steps x 315 sites at 1e6 site-steps/s: 315 s, above the 60 s announcement threshold
    est = check_run_cost(1_000_000, 315)
    assert est["typical_s"] == pytest.approx(315.0)
    assert est["line"].endswith("about 5 min at 1 million site-steps per second")


def test_the_refusal_bound_is_the_fastest_rate():
    sites = 1000
    # exactly at the bound: allowed; 1 % above: refused
    n_ok = int(MAX_RUN_S * FASTEST_SITE_STEPS_PER_S / sites)
    assert check_run_cost(n_ok, sites)["fastest_s"] <= MAX_RUN_S
    with pytest.raises(InputError, match="even at 50 million site-steps per second"):
        check_run_cost(int(n_ok * 1.01), sites)
    # more workers raise the bound proportionally
    assert check_run_cost(int(n_ok * 1.01), sites, workers=2)["fastest_s"] < MAX_RUN_S
