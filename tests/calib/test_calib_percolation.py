"""Percolation law G' = G0 (c - c*)^t: coverage of the profile intervals, inverse, bad data."""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib.cli import main as calib_main
from calib.percolation import fit_percolation
from calib.synthetic import percolation_table
from labframe.errors import InputError

G0, CS, T = 600.0, 2.74, 1.9  # SI-like: c* = 2.74 wt%, G' ~ 0.8 Pa at 2.77 wt%
C = np.array([2.76, 2.78, 2.80, 2.85, 2.90, 3.00, 3.10, 3.25, 3.40, 3.60])


@pytest.mark.parametrize("with_errors", [True, False])
def test_profile_intervals_cover_the_truth(with_errors):
    # 200 seeded repeats with 15 % log-normal noise. Binomial(200, 0.95) has sd 1.5 %, so a
    # correct 95 % interval covers in >= 90 % of repeats with overwhelming probability, and
    # over-wide intervals (> 99.5 %) would be suspicious too.
    hits = np.zeros(3)
    widths = []
    for seed in range(200):
        df = percolation_table(
            G0_Pa=G0,
            c_star_wt_percent=CS,
            t=T,
            c_wt_percent=C,
            rel_noise=0.15,
            with_errors=with_errors,
            seed=seed,
        )
        f = fit_percolation(
            df["c_wt_percent"], df["G_storage_Pa"], df["G_storage_err_Pa"] if with_errors else None
        )
        ci = f.ci95
        hits += [
            ci["G0"][0] <= G0 <= ci["G0"][1],
            ci["c_star"][0] <= CS <= ci["c_star"][1],
            ci["t"][0] <= T <= ci["t"][1],
        ]
        widths.append(ci["t"][1] - ci["t"][0])
    cover = hits / 200
    assert np.all(cover >= 0.90), cover
    assert np.all(cover <= 0.995), cover
    assert 0.1 < np.median(widths) < 1.5  # informative, not trivially wide


def test_point_estimate_and_correlation():
    df = percolation_table(
        G0_Pa=G0, c_star_wt_percent=CS, t=T, c_wt_percent=C, rel_noise=0.02, seed=3
    )
    f = fit_percolation(df.c_wt_percent, df.G_storage_Pa, df.G_storage_err_Pa)
    # 2 % noise: parameters within a few standard errors; these are tight
    assert f.c_star_wt_percent == pytest.approx(CS, abs=4 * f.c_star_stderr_wt_percent)
    assert f.t == pytest.approx(T, abs=4 * f.t_stderr)
    assert f.G0_Pa == pytest.approx(G0, abs=4 * f.G0_stderr_Pa)
    # the SI's warning: the parameters are strongly correlated (c* and t anti-correlated)
    assert f.corr[1, 2] < -0.7
    np.testing.assert_allclose(np.diag(f.corr), 1.0)
    # Wald and profile intervals agree roughly for nearly linear problems
    lo, hi = f.ci95["t"]
    assert (hi - lo) / (2 * 1.96 * f.t_stderr) == pytest.approx(1.0, rel=0.35)


def test_inverse_round_trip_and_uncertainty():
    df = percolation_table(
        G0_Pa=G0, c_star_wt_percent=CS, t=T, c_wt_percent=C, rel_noise=0.1, seed=5
    )
    f = fit_percolation(df.c_wt_percent, df.G_storage_Pa, df.G_storage_err_Pa)
    for c in (2.77, 3.0, 3.5):
        G = float(f.G_storage_at(c))
        c_back, se = f.concentration_at(G)
        assert c_back == pytest.approx(c, rel=1e-12)
        assert se > 0
        # more uncertainty when G' itself is uncertain
        assert f.concentration_at(G, 0.3 * G)[1] > se
    # check the delta-method error against a parametric resample of the covariance
    rng = np.random.default_rng(0)
    draws = rng.multivariate_normal([f.ln_G0, f.c_star_wt_percent, f.t], f.cov, 20000)
    G = 0.78
    cs = draws[:, 1] + np.exp((np.log(G) - draws[:, 0]) / draws[:, 2])
    assert f.concentration_at(G)[1] == pytest.approx(np.std(cs), rel=0.1)


def test_cannot_pin_c_star_warning():
    # all concentrations far above the threshold: c* is not determined
    c = np.array([4.0, 4.5, 5.0, 5.5, 6.0, 7.0])
    df = percolation_table(
        G0_Pa=G0, c_star_wt_percent=CS, t=T, c_wt_percent=c, rel_noise=0.15, seed=2
    )
    f = fit_percolation(df.c_wt_percent, df.G_storage_Pa, df.G_storage_err_Pa)
    assert any("cannot pin c*" in w or "too few points near" in w for w in f.warnings)


def test_well_sampled_data_have_no_warnings():
    df = percolation_table(
        G0_Pa=G0, c_star_wt_percent=CS, t=T, c_wt_percent=C, rel_noise=0.05, seed=8
    )
    f = fit_percolation(df.c_wt_percent, df.G_storage_Pa, df.G_storage_err_Pa)
    assert f.warnings == ()
    assert f.open_ends == ()


def test_bad_inputs():
    with pytest.raises(InputError, match="non-positive modulus"):
        fit_percolation([2.8, 2.9, 3.0, 3.1], [0.1, -0.2, 1.0, 2.0])
    with pytest.raises(InputError, match="at least 4 points"):
        fit_percolation([2.8, 2.9, 3.0], [0.1, 0.5, 1.0])
    with pytest.raises(InputError, match="distinct"):
        fit_percolation([2.8, 2.8, 2.9, 2.9], [0.1, 0.2, 0.5, 0.6])
    with pytest.raises(InputError, match="errors must be positive"):
        fit_percolation([2.8, 2.9, 3.0, 3.1], [0.1, 0.2, 1.0, 2.0], [0.1, 0.0, 0.1, 0.1])
    df = percolation_table(G0_Pa=G0, c_star_wt_percent=CS, t=T, c_wt_percent=C, seed=1)
    f = fit_percolation(df.c_wt_percent, df.G_storage_Pa)
    with pytest.raises(InputError, match="positive modulus"):
        f.concentration_at(0.0)


def test_profile_interval_matches_a_naive_refit_profile():
    # naive reference: for each fixed t, refit (ln G0, c*) with a general optimiser; the 95 %
    # interval is where the profiled chi2 stays below min + 3.84
    from scipy import optimize

    df = percolation_table(
        G0_Pa=G0, c_star_wt_percent=CS, t=T, c_wt_percent=C, rel_noise=0.1, seed=21
    )
    c, G, e = (df[k].to_numpy() for k in ("c_wt_percent", "G_storage_Pa", "G_storage_err_Pa"))
    f = fit_percolation(c, G, e)
    y, s = np.log(G), e / G

    def prof(t0):
        def res(p):
            return (y - p[0] - t0 * np.log(c - p[1])) / s

        best = np.inf
        for cs0 in (c.min() - 1e-3, c.min() - 0.02, c.min() - 0.1, c.min() - 0.5):
            r = optimize.least_squares(
                res, [y.mean(), cs0], bounds=([-np.inf, 0.0], [np.inf, c.min() - 1e-9])
            )
            best = min(best, 2 * r.cost)
        return best

    thr = f.chi2 + 3.841458820694124
    lo, hi = f.ci95["t"]
    # inside the interval just within its ends, outside just beyond (2e-3 in t)
    assert prof(lo + 2e-3) < thr < prof(lo - 2e-3)
    assert prof(hi - 2e-3) < thr < prof(hi + 2e-3)
    assert prof(f.t) == pytest.approx(f.chi2, abs=1e-6)


# ------------------------------------------------ from the acceptance (QA) round


def test_percolation_concentrations_as_fractions_warn(tmp_path):
    from calib.percolation import fit_percolation

    c = np.array([2.76, 2.78, 2.80, 2.85, 2.90, 3.00, 3.10, 3.25, 3.40, 3.60])
    d = percolation_table(G0_Pa=600, c_star_wt_percent=2.74, t=1.9, c_wt_percent=c, seed=3)
    fit = fit_percolation(d.c_wt_percent / 100, d.G_storage_Pa, d.G_storage_err_Pa)
    assert any("wt%" in w and "fraction" in w for w in fit.warnings)
    ok = fit_percolation(d.c_wt_percent, d.G_storage_Pa, d.G_storage_err_Pa)
    assert not any("fraction" in w for w in ok.warnings)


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
