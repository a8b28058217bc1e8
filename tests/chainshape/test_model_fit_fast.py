"""The contour fit's fast path (analytic Hessian, Newton, implicit-function Jacobian), honest and
flagged uncertainties, many chains per call, --dipole-sum, the onset ratios of model solve, the
inextensible (S18) and the arclength variant's all-or-nothing rotation (issue 12, issue 11 pt 4)."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest
from scipy.signal import lfilter

from chainshape.model import ChainModel, solve
from chainshape.model import fit as F
from chainshape.model import onset as O
from chainshape.model.energy import (
    _centre_weights,
    _chain_energy_grad,
    _chain_energy_hess,
    _ym_matrix,
)
from chainshape.model.equilibrium import _newton_discrete

D_UM = 1.0


@pytest.mark.parametrize("displacement", ["paper", "arclength"])
@pytest.mark.parametrize("n", [2, 7, 12])
def test_hessian_and_parameter_derivatives_match_differences_of_the_analytic_gradient(
    displacement, n
):
    rng = np.random.default_rng(n)
    w = _centre_weights(n)
    z = np.concatenate([rng.uniform(-1.0, 1.0, n), [0.3]])
    b, c = 1.3, 0.4
    H, gb, gc = _chain_energy_hess(z, b, c, displacement, w)
    h = 1e-6

    def grad(zz, bb=b, cc=c):
        return _chain_energy_grad(zz, bb, cc, displacement, w)[1]

    Hn = np.array([(grad(z + h * e) - grad(z - h * e)) / (2 * h) for e in np.eye(n + 1)])
    # central differences: truncation ~h^2 |g'''| ~ 1e-11, rounding ~eps |g| / h ~ 1e-10
    np.testing.assert_allclose(H, Hn, atol=1e-7)
    np.testing.assert_allclose(H, H.T, rtol=0, atol=1e-13)  # symmetric to rounding
    gbn = (grad(z, b * math.exp(h)) - grad(z, b * math.exp(-h))) / (2 * h)
    gcn = (grad(z, b, c * math.exp(h)) - grad(z, b, c * math.exp(-h))) / (2 * h)
    np.testing.assert_allclose(gb, gbn, atol=1e-7)
    np.testing.assert_allclose(gc, gcn, atol=1e-7)


@pytest.mark.parametrize(("b", "c", "n"), [(2.0, 0.3, 30), (5.0, 0.05, 24), (1.0, 0.5, 20)])
def test_newton_reaches_the_lbfgsb_minimum_and_its_implicit_derivative(b, c, n):
    sol = solve(ChainModel.dimensionless(b, c, n), n_starts=4, n_hops=0)
    z_ref = np.concatenate([sol.theta_rad, [sol.parameters["yc_um"]]])
    w = _centre_weights(n)
    A = _ym_matrix(n, w)
    # warm start from a perturbed shape, as between neighbouring parameter values
    z, e, H, gb, gc, ok = _newton_discrete(z_ref * 1.03 + 0.01, b, c, "paper", w, A)
    assert ok
    assert np.max(np.abs(_chain_energy_grad(z, b, c, "paper", w)[1])) < 1e-7
    # the same minimum: L-BFGS-B stops at gtol 1e-10 on an O(1)-conditioned problem
    np.testing.assert_allclose(z, z_ref, atol=1e-6)
    assert e == pytest.approx(sol.energy_J / sol.model.energy_unit_J, rel=1e-10)
    # implicit function theorem vs re-minimised shapes at b e^(+-h)
    dz = -np.linalg.solve(H, np.column_stack([gb, gc]))
    h = 1e-4
    zp = _newton_discrete(z, b * math.exp(h), c, "paper", w, A)[0]
    zm = _newton_discrete(z, b * math.exp(-h), c, "paper", w, A)[0]
    # central difference error ~h^2 |z'''| ~ 1e-8
    np.testing.assert_allclose((zp - zm) / (2 * h), dz[:, 0], atol=1e-5)


def _buckled(seed=3, n=30, **kw):
    return F.synthetic_buckled_contours(
        2.0, 0.3, [n], bead_diameter_um=D_UM, noise_um=0.05, seed=seed, **kw
    )


def test_fast_fit_equals_the_reference_within_a_small_fraction_of_the_stderr():
    df = _buckled()
    fast = F.fit_contours(df, bead_diameter_um=D_UM, method="fast")
    ref = F.fit_contours(df, bead_diameter_um=D_UM, method="reference")
    # both minimise the same cost; they differ by the reference's finite-difference Jacobian
    # and optimiser tolerances (1e-8 in the log-parameters), far below the statistical error
    for a, b, s in (
        (fast.Cb_over_W_um2, ref.Cb_over_W_um2, ref.Cb_over_W_stderr_um2),
        (fast.Cd_over_W_per_um2, ref.Cd_over_W_per_um2, ref.Cd_over_W_stderr_per_um2),
    ):
        assert abs(a - b) < 0.05 * s
    assert fast.Cb_determined
    assert fast.Cd_determined
    assert fast.method == "fast"
    assert ref.method == "reference"
    with pytest.raises(Exception, match="method"):
        F.fit_contours(df, bead_diameter_um=D_UM, method="newton")


def test_residual_correlation_time_white_and_ar1():
    rng = np.random.default_rng(0)
    # white residuals: tau = 1 + 2 sum of positive sample autocorrelations, each ~N(0, 1/n)
    white = [rng.standard_normal(2 * 400) for _ in range(5)]
    assert F.residual_correlation_time(white) < 1.1
    # AR(1) with coefficient a along each contour: tau = (1 + a) / (1 - a) = 3 for a = 0.5.
    # 100 chains of 31 nodes, as in a fit: over replications of this setting the estimate has
    # an SD of 0.14 and a bias of -0.12 (the sum stops at lag m/4 = 7 and the sample
    # autocorrelations of short series are biased low); 0.5 covers 3 SD plus the bias
    a = 0.5
    series = [
        lfilter([1.0], [1.0, -a], rng.standard_normal((81, 2)), axis=0)[50:].ravel()
        for _ in range(100)
    ]
    assert F.residual_correlation_time(series) == pytest.approx(3.0, abs=0.5)


def test_coverage_of_the_corrected_errors_on_correlated_noise():
    # 40 seeded 20-bead chains, noise smoothed along the contour over one bead. Corrected
    # intervals must cover the truth 68 % of the time; binomial SE sqrt(.68 .32 / 40) = 0.074,
    # so 3 SE = 0.22. The white-noise errors undercover (the point of the correction).
    n_seeds = 40
    frames = []
    for s in range(n_seeds):
        df = F.synthetic_buckled_contours(
            2.0, 0.3, [20], bead_diameter_um=D_UM, noise_um=0.05, noise_correlation_um=1.0,
            seed=100 + s,
        )  # fmt: skip
        df["chain"] = s
        frames.append(df)
    table, _ = F.fit_each_chain(pd.concat(frames, ignore_index=True), bead_diameter_um=D_UM)
    err_b = np.abs(np.log(table["Cb_over_W_um2"] / 2.0))
    err_d = np.abs(np.log(table["Cd_over_W_per_um2"] / 0.3))
    cov = {
        kind: (
            np.mean(err_b <= table[f"Cb_over_W_stderr{kind}_um2"] / table["Cb_over_W_um2"]),
            np.mean(err_d <= table[f"Cd_over_W_stderr{kind}_per_um2"] / table["Cd_over_W_per_um2"]),
        )
        for kind in ("", "_white")
    }
    assert (table["residual_correlation_time"] > 1.5).all()
    for k in range(2):
        assert abs(cov[""][k] - 0.68) < 0.22
        assert cov["_white"][k] < cov[""][k]


def test_a_chain_that_does_not_constrain_Cb_is_flagged():
    # a rotated straight chain (C_b/W = 1000 um^2 on 12 beads, below the onset): its shape has
    # no bending, so any large C_b/W fits (issue 11 point 4's 15 +- 5.6e5 um^2 kind)
    df = F.synthetic_buckled_contours(
        1000.0, 0.02, [12], bead_diameter_um=D_UM, noise_um=0.05, seed=1, rotate=False
    )
    fit = F.fit_contours(df, bead_diameter_um=D_UM, field_angle_deg=90.0)
    assert not fit.Cb_determined
    assert any("C_b/W" in w and "not determined" in w for w in fit.warnings)
    assert "C_b/W = not determined by the data" in fit.report()
    assert fit.to_dict()["determined"]["Cb_over_W"] is False
    # the rotation still fixes C_d/W (cos^4 psi = C_d L^2 / 12 W; 3 SE of the fit)
    assert fit.Cd_determined
    assert abs(fit.Cd_over_W_per_um2 - 0.02) < 3 * fit.Cd_over_W_stderr_per_um2
    fig = F.plot_fit(contour_fit=fit)
    assert "not determined" in fig.axes[0].get_title()
    assert "pm" in fig.axes[0].get_title()  # the uncertainty is in the title


def _three_chains(path):
    frames = []
    for i, n in enumerate([26, 30, 28]):
        d = _buckled(seed=i, n=n)
        d["chain"] = i
        frames.append(d)
    pd.concat(frames).to_csv(path, index=False)


def test_cli_fits_many_chains_one_row_each_with_progress(tmp_path, capsys):
    from chainshape.cli import main

    _three_chains(tmp_path / "contours.csv")
    out = tmp_path / "fit"
    rc = main(
        [
            "model", "fit", str(tmp_path / "contours.csv"), "-o", str(out),
            "--bead-diameter-um", "1.0", "--workers", "2", "--dipole-sum", "all",
        ]
    )  # fmt: skip
    assert rc == 0
    err = capsys.readouterr().err
    assert "3/3 chains" in err
    assert "ETA" in err
    fits = pd.read_csv(out / "fits.csv")
    assert list(fits["chain"]) == [0, 1, 2]
    assert {"Cb_over_W_um2", "Cd_over_W_stderr_per_um2", "Cb_over_W_determined"} <= set(fits)
    assert fits["Cb_over_W_determined"].all()
    res = json.loads((out / "result.json").read_text())
    assert res["dipole_sum"] == "all"
    assert res["determined"] == {"Cb_over_W": True, "Cd_over_W": True}
    # each chain's 68 % interval vs the truth 2.0 um^2: 3 SE covers it (0.3 % miss each)
    assert (np.abs(fits["Cb_over_W_um2"] - 2.0) < 3 * fits["Cb_over_W_stderr_um2"]).all()
    # the joint headline is consistent with the per-chain fits
    lo = fits["Cb_over_W_um2"].min() - 3 * fits["Cb_over_W_stderr_um2"].max()
    assert lo < res["Cb_over_W_um2"] < fits["Cb_over_W_um2"].max() + 1.0
    rec = json.loads((out / "record.json").read_text())
    assert rec["parameters"]["dipole_sum"] == "all"


def test_solve_records_dipole_sum_and_prints_all_onset_ratios(lab, tmp_path, capsys):
    from chainshape.cli import main
    from chainshape.magnetics import ZETA3

    W = {}
    for ds in ("nearest", "all"):
        out = tmp_path / ds
        rc = main(
            [
                "model", "solve", "-o", str(out), "--parameters",
                str(lab / "cal" / "parameters.json"), "--field-mT", "100", "--Cb-J-m", "1e-21",
                "--Cd-Pa", "1", "--n-beads", "10", "--n-starts", "2", "--n-hops", "0",
                "--dipole-sum", ds,
            ]
        )  # fmt: skip
        assert rc == 0
        res = json.loads((out / "result.json").read_text())
        assert res["dipole_sum"] == ds
        W[ds] = res["W_J_per_m"]
    assert W["all"] / W["nearest"] == pytest.approx(ZETA3, rel=1e-12)
    err = capsys.readouterr().err
    r = W["all"] ** 2 / (1e-21 * 1.0)
    assert f"W^2/(4 C_b C_d) = {r / 4:.4g}" in err
    assert f"W^2/(C_b C_d) = {r:.4g}" in err
    assert f"W^2/(16 C_b C_d) = {r / 16:.4g}" in err


def test_inextensible_s18_small_amplitude_is_its_linear_solution():
    # linearised with the length multiplier: 2 W y'' + 2 C_b y'''' + 2 C_d y = 0, i.e. the
    # inextensible onset's q^2 = (W +- sqrt(W^2 - 4 C_b C_d)) / (2 C_b)
    W, Cb = 1.0, 1 / (4 * math.pi**2)
    Cd = W**2 / (4 * Cb) / 1.5
    xp, yp = 0.5, 1e-4
    sol = O.integrate_s18(W, Cb, Cd, x_peak=xp, y_peak=yp, x_max=3.0, inextensible=True)
    q1, q2 = np.sqrt(O.linear_onset(W, Cb, Cd, constraint="inextensible").q2_per_m2.real)
    a = np.linalg.solve(
        [[np.sin(q1 * xp), np.sin(q2 * xp)], [q1 * np.cos(q1 * xp), q2 * np.cos(q2 * xp)]],
        [yp, 0.0],
    )
    lin = a[0] * np.sin(q1 * sol.x) + a[1] * np.sin(q2 * sol.x)
    # nonlinear corrections are O(y'^2) ~ 1e-7 relative
    np.testing.assert_allclose(sol.y, lin, atol=1e-4 * yp)
    assert sol.inextensible
    # the SI's equation (no multiplier) at the same coefficients is below its onset
    # (W^2/16CbCd = 0.375): not oscillatory, a different curve
    si = O.integrate_s18(W, Cb, Cd, x_peak=xp, y_peak=yp, x_max=1.0)
    assert np.max(np.abs(si.y[: si.y.size // 2] - lin[: si.y.size // 2])) > 0.01 * yp


@pytest.mark.parametrize("n", [4, 8, 10, 16, 20, 30])
def test_arclength_rotation_is_all_or_nothing(n):
    # E = W L cos^2 psi + C_d L^3 sin^2 psi / 12 is linear in sin^2 psi: psi in {0, 90} deg
    m = ChainModel.dimensionless(1e4, 0.02, n, displacement="arclength")
    psi = abs(solve(m, n_starts=3, n_hops=0).psi_deg)
    assert min(psi, abs(psi - 90.0)) < 0.5
    expect = 90.0 if 0.02 * n**2 / 12 < 1 else 0.0
    assert abs(psi - expect) < 0.5
    assert "Fig. S9" in ChainModel.__doc__
