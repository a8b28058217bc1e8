"""The shared nonlinear fitter against NIST StRD certified results.

Data and certified values: NIST Statistical Reference Datasets, nonlinear regression
(https://www.itl.nist.gov/div898/strd/nls/nls_main.shtml): Misra1a (lower difficulty),
BoxBOD and MGH09 (higher difficulty). The data are typed in; that the certified residual sum of
squares is reproduced to 10 significant digits confirms every data digit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.fitting import FitError, fit_least_squares

MISRA1A_Y = [
    10.07,
    14.73,
    17.94,
    23.93,
    29.61,
    35.18,
    40.02,
    44.82,
    50.76,
    55.05,
    61.01,
    66.40,
    75.47,
    81.78,
]
MISRA1A_X = [
    77.6,
    114.9,
    141.1,
    190.8,
    239.9,
    289.0,
    332.8,
    378.4,
    434.8,
    477.3,
    536.8,
    593.1,
    689.1,
    760.0,
]
BOXBOD_Y = [109.0, 149.0, 149.0, 191.0, 213.0, 224.0]
BOXBOD_X = [1.0, 2.0, 3.0, 5.0, 7.0, 10.0]
MGH09_Y = [
    1.957000e-01,
    1.947000e-01,
    1.735000e-01,
    1.600000e-01,
    8.440000e-02,
    6.270000e-02,
    4.560000e-02,
    3.420000e-02,
    3.230000e-02,
    2.350000e-02,
    2.460000e-02,
]
MGH09_X = [4.0, 2.0, 1.0, 0.5, 0.25, 0.167, 0.125, 0.1, 0.0833, 0.0714, 0.0625]


def _exp_model(x, b):
    return b[0] * (1 - np.exp(-b[1] * x))


def _exp_jac(x, b):
    return np.column_stack([1 - np.exp(-b[1] * x), b[0] * x * np.exp(-b[1] * x)])


def _mgh09(x, b):
    return b[0] * (x**2 + x * b[1]) / (x**2 + x * b[2] + b[3])


def _stop_bound(x, b_cert, rss_cert, ftol=1e-15):
    """Largest relative parameter error the stopping rule allows, plus the certified values'
    rounding to 11 digits (<= 5e-11 relative).

    The fit stops when the relative RSS change is below ftol (fit_least_squares' default
    1e-15); RSS(b) - RSS* = d^T (Js^T Js) d for a relative step d (Js = dr/d ln b), so
    |d| <= sqrt(ftol RSS* / lambda_min(Js^T Js)).
    """
    x = np.asarray(x, float)
    js = _exp_jac(x, b_cert) * b_cert
    return math.sqrt(ftol * rss_cert / np.linalg.eigvalsh(js.T @ js).min()) + 5e-11


def _stderr_bound(x, b_cert, rss_cert, dof, bound):
    """Relative error of sd = sqrt(RSS / dof diag((J^T J)^-1)) that a parameter error of
    relative size ``bound`` can cause (its largest singular value of d ln sd / d ln b, by
    central differences of the analytic Jacobian), plus the 11-digit rounding."""
    x = np.asarray(x, float)

    def ln_sd(b):
        J = _exp_jac(x, b)
        return 0.5 * np.log(rss_cert / dof * np.diag(np.linalg.inv(J.T @ J)))

    h = 1e-6
    S = np.column_stack(
        [
            (ln_sd(b_cert * np.exp(h * e)) - ln_sd(b_cert * np.exp(-h * e))) / (2 * h)
            for e in np.eye(len(b_cert))
        ]
    )
    return np.linalg.norm(S, 2) * bound + 5e-11


def _rel(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b)))


@pytest.mark.parametrize("start", [[500.0, 1e-4], [250.0, 5e-4]])
def test_misra1a_certified_analytic_jacobian(start):
    r = fit_least_squares(_exp_model, MISRA1A_X, MISRA1A_Y, start, jac=_exp_jac)
    # certified: b1 = 2.3894212918E+02 (sd 2.7070075241E+00), b2 = 5.5015643181E-04
    # (sd 7.2668688436E-06), RSS 1.2455138894E-01, residual sd 1.0187876330E-01.
    # How close b can get is set by the stopping rule, not by one machine (see _stop_bound);
    # the standard errors inherit that step through the Jacobian (see _stderr_bound).
    b_cert = np.array([2.3894212918e02, 5.5015643181e-04])
    bound = _stop_bound(MISRA1A_X, b_cert, 1.2455138894e-01)
    assert _rel(r.params, b_cert) < bound
    sd_bound = _stderr_bound(MISRA1A_X, b_cert, 1.2455138894e-01, 12, bound)
    assert _rel(r.stderr, [2.7070075241e00, 7.2668688436e-06]) < sd_bound
    assert r.rss == pytest.approx(1.2455138894e-01, rel=1e-10)
    assert r.residual_sd == pytest.approx(1.0187876330e-01, rel=1e-10)
    assert r.dof == 12


@pytest.mark.parametrize("start", [[500.0, 1e-4], [250.0, 5e-4]])
def test_misra1a_certified_finite_difference_jacobian(start):
    r = fit_least_squares(_exp_model, MISRA1A_X, MISRA1A_Y, start)
    # forward differences inside MINPACK limit the optimum to ~7 significant digits
    assert _rel(r.params, [2.3894212918e02, 5.5015643181e-04]) < 1e-6
    assert _rel(r.stderr, [2.7070075241e00, 7.2668688436e-06]) < 1e-5
    assert r.rss == pytest.approx(1.2455138894e-01, rel=1e-9)


def test_boxbod_certified_second_start():
    r = fit_least_squares(_exp_model, BOXBOD_X, BOXBOD_Y, [100.0, 0.75], jac=_exp_jac)
    # certified b1 = 2.1380940889E+02 (sd 1.2354515176E+01), b2 = 5.4723748542E-01
    # (sd 1.0455993237E-01), RSS 1.1680088766E+03
    # was < 1e-8: tighter than the stopping rule guarantees here (1.2e-8, see _stop_bound), so
    # a platform whose LM path stops one iteration earlier could fail it
    b_cert = np.array([2.1380940889e02, 5.4723748542e-01])
    bound = _stop_bound(BOXBOD_X, b_cert, 1.1680088766e03)
    assert _rel(r.params, b_cert) < bound
    sd_bound = _stderr_bound(BOXBOD_X, b_cert, 1.1680088766e03, 4, bound)
    assert _rel(r.stderr, [1.2354515176e01, 1.0455993237e-01]) < sd_bound
    assert r.rss == pytest.approx(1.1680088766e03, rel=1e-10)


def test_boxbod_first_start_is_flagged_not_silently_wrong():
    # From NIST start 1 (b = 1, 1) LM runs into the saturated region (exp(-b2 x) ~ 0) where b2
    # is undetermined: the covariance must come out non-finite (not a confident wrong answer).
    r = fit_least_squares(_exp_model, BOXBOD_X, BOXBOD_Y, [1.0, 1.0], jac=_exp_jac)
    if abs(r.params[0] - 2.1380940889e02) > 1e-3:
        assert not np.all(np.isfinite(r.stderr))
        assert "could not be estimated" in r.report()


@pytest.mark.parametrize("start", [[25.0, 39.0, 41.5, 39.0], [0.25, 0.39, 0.415, 0.39]])
def test_mgh09_certified(start):
    r = fit_least_squares(_mgh09, MGH09_X, MGH09_Y, start)
    cert = [1.9280693458e-01, 1.9128232873e-01, 1.2305650693e-01, 1.3606233068e-01]
    cert_sd = [1.1435312227e-02, 1.9633220911e-01, 8.0842031232e-02, 9.0025542308e-02]
    # finite-difference Jacobian: 6 significant digits of b and the sd are reached
    assert _rel(r.params, cert) < 1e-6
    assert _rel(r.stderr, cert_sd) < 1e-5
    assert r.rss == pytest.approx(3.0750560385e-04, rel=1e-9)


def test_straight_line_covariance_matches_closed_form():
    rng = np.random.default_rng(4)
    x = np.linspace(0, 10, 25)
    y = 2.0 + 0.5 * x + rng.normal(0, 0.3, x.size)
    r = fit_least_squares(lambda x, p: p[0] + p[1] * x, x, y, [0.0, 0.0])
    A = np.column_stack([np.ones_like(x), x])
    coef, rss, *_ = np.linalg.lstsq(A, y, rcond=None)
    cov = rss[0] / (x.size - 2) * np.linalg.inv(A.T @ A)
    np.testing.assert_allclose(r.params, coef, rtol=1e-9)
    np.testing.assert_allclose(r.cov, cov, rtol=1e-6)


def test_absolute_sigma_is_not_rescaled():
    x = np.linspace(0, 1, 10)
    y = 1.0 + x + np.array([0.1, -0.1] * 5)
    sig = np.full(x.size, 0.5)
    r = fit_least_squares(
        lambda x, p: p[0] + p[1] * x, x, y, [0, 0], sigma=sig, absolute_sigma=True
    )
    A = np.column_stack([np.ones_like(x), x]) / 0.5
    np.testing.assert_allclose(r.cov, np.linalg.inv(A.T @ A), rtol=1e-6)


def test_too_few_points_is_an_error():
    with pytest.raises(FitError, match="cannot determine"):
        fit_least_squares(_mgh09, [1.0, 2.0], [1.0, 2.0], [1, 1, 1, 1])


def test_non_convergence_is_an_error():
    # an evaluation budget too small to converge must raise, not return a half-way answer
    with pytest.raises(FitError, match="did not converge"):
        fit_least_squares(_mgh09, MGH09_X, MGH09_Y, [25.0, 39.0, 41.5, 39.0], max_nfev=3)
