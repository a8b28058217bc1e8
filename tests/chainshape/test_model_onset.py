"""Tests of chainshape.model.onset: linear onset (S19, S20), finite chains, (S18) shooting (Fig. S10)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chainshape import model as M
from chainshape.model import onset as O
from labframe.constants import MU0_T_M_PER_A
from labframe.errors import InputError

B_STIFF = 2.53  # C_b / (W d^2): critical wavelength ~15 beads, lattice effects ~1 %


@pytest.mark.parametrize(("constraint", "drive"), [("paper", 1.0), ("inextensible", 2.0)])
def test_linear_onset_roots_solve_the_characteristic_equation(constraint, drive):
    W, Cb, Cd = 1.3e-11, 8e-24, 0.25
    lo = O.linear_onset(W, Cb, Cd, constraint=constraint)
    # y = exp(i q x) in  drive W y'' + 2 Cb y'''' + 2 Cd y = 0
    for q2 in lo.q2_per_m2:
        res = 2 * Cb * q2**2 - drive * W * q2 + 2 * Cd
        assert abs(res) < 1e-9 * 2 * Cd
    assert lo.ratio == pytest.approx((drive * W) ** 2 / (16 * Cb * Cd), rel=1e-12)
    assert lo.W_critical_J_per_m == pytest.approx(4 * math.sqrt(Cb * Cd) / drive, rel=1e-12)
    # at either threshold the double root is q_c^4 = C_d / C_b
    at = O.linear_onset(lo.W_critical_J_per_m, Cb, Cd, constraint=constraint)
    np.testing.assert_allclose(np.sqrt(at.q2_per_m2.real), lo.q_critical_per_m, rtol=1e-6)
    assert lo.oscillatory
    assert lo.q_band_per_m[0] < lo.q_critical_per_m < lo.q_band_per_m[1]


def test_graph_energy_of_a_mode_shows_both_thresholds():
    # y = A sin(q_c x) with q_c^4 = C_d/C_b: on a FIXED x-interval (no length constraint) the
    # energy change changes sign at W^2 = 16 Cb Cd (the SI's S19/S20); when the contour length is
    # held fixed (the x-extent shrinks) it changes sign at W^2 = 4 Cb Cd
    Cb, Cd, A = 1.0, 1.0, 1e-3
    q = (Cd / Cb) ** 0.25
    X = 20 * math.pi / q  # 10 periods on each side

    def dE(W, constrained):
        def y(k):
            return [
                lambda x: A * np.sin(q * x),
                lambda x: A * q * np.cos(q * x),
                lambda x: -A * q * q * np.sin(q * x),
            ][k]

        Xs = X
        if constrained:  # shrink the interval to keep the length 2X
            for _ in range(30):
                ell = M.graph_energy_terms(y(0), y(1), y(2), -Xs, Xs, W=W, Cb=Cb, Cd=Cd)
                Xs *= 2 * X / ell["length"]
        e = M.graph_energy_terms(
            y(0), y(1), y(2), -Xs, Xs, W=W, Cb=Cb, Cd=Cd, n_quad=4000, n_panels=40
        )["total"]
        return e - W * 2 * X  # straight chain: W L

    Wc_paper, Wc_inext = 4 * math.sqrt(Cb * Cd), 2 * math.sqrt(Cb * Cd)
    assert dE(0.9 * Wc_paper, False) > 0 > dE(1.1 * Wc_paper, False)
    assert dE(0.9 * Wc_inext, True) > 0 > dE(1.1 * Wc_inext, True)
    assert dE(0.9 * Wc_paper, True) < 0  # the inextensible chain is unstable already


def test_lattice_onset_is_a_zero_of_the_growth_rate():
    lat = O.lattice_onset(B_STIFF, 0.1)
    crit = O.lattice_onset(B_STIFF, lat["c_critical"])
    assert crit["growth"] == pytest.approx(0.0, abs=1e-12)
    # continuum limit of the lattice threshold: 4 b c -> 1
    assert 4 * B_STIFF * lat["c_critical"] == pytest.approx(1.0, rel=0.06)
    big = O.lattice_onset(400.0, 1.0)  # long wavelength: lattice corrections vanish
    assert 4 * 400.0 * big["c_critical"] == pytest.approx(1.0, rel=2e-3)


def test_finite_chain_onset_converges_to_the_lattice_threshold():
    lattice = 1.0 / (16 * B_STIFF * O.lattice_onset(B_STIFF, 0.1)["c_critical"])
    ratios = [
        O.finite_chain_onset(n, B_STIFF, which=["interior"])["ratio_interior"]
        for n in (40, 80, 160)
    ]
    err = [abs(r - lattice) for r in ratios]
    assert err[0] > err[1] > err[2]  # converges with N
    assert err[2] < 0.01 * lattice
    # the interior sets in near W^2 = 4 Cb Cd (ratio 1/4), far below the SI's W^2 = 16 Cb Cd
    assert ratios[2] == pytest.approx(0.25, rel=0.06)
    # free ends deflect earlier: near W^2 = Cb Cd (ratio 1/16 in the continuum)
    end = O.finite_chain_onset(50, B_STIFF, which=["end"])["ratio_end"]
    assert end < ratios[1]
    assert end == pytest.approx(1 / 16, rel=0.15)


def _interior(sol, n):
    yb = 0.5 * (sol.y_um[1:] + sol.y_um[:-1]) / sol.model.bead_diameter_um
    s = np.arange(n) + 0.5 - 0.5 * n
    return s, yb


def test_minimiser_interior_undulation_sets_in_at_the_inextensible_threshold():
    n = 100
    amp = {}
    for r in (0.15, 0.30):
        mdl = M.ChainModel.dimensionless(B_STIFF, 1 / (16 * B_STIFF * r), n)
        sol = M.solve(mdl, n_starts=4)
        s, yb = _interior(sol, n)
        amp[r] = float(np.sqrt(np.mean(yb[np.abs(s) < n / 4] ** 2)))
        if r == 0.30:
            mid = np.abs(s) < n / 3
            y, ss = yb[mid], s[mid]
            i = np.flatnonzero(np.sign(y[:-1]) != np.sign(y[1:]))
            zc = ss[i] - y[i] * (ss[i + 1] - ss[i]) / (y[i + 1] - y[i])
            q = math.pi / np.mean(np.diff(zc))
            # the linear wavenumber (C_d/C_b)^(1/4); the unstable band at this drive spans
            # +-20 %, so 5 % is a sharp check
            assert q == pytest.approx((mdl.c / mdl.b) ** 0.25, rel=0.05)
    # below the interior threshold (but above the end threshold): the ends deflect, the centre
    # stays straight; above it the centre undulates with an amplitude of order d
    assert amp[0.15] < 0.03
    assert amp[0.30] > 0.3


def test_integrate_s18_small_amplitude_is_the_linear_solution():
    W, Cb = 1.0, 1 / (4 * math.pi**2)
    Cd = W**2 / (16 * Cb) / 1.5
    xp, yp = 0.5, 1e-4
    sol = O.integrate_s18(W, Cb, Cd, x_peak=xp, y_peak=yp, x_max=3.0)
    q1, q2 = np.sqrt(O.linear_onset(W, Cb, Cd, constraint="paper").q2_per_m2.real)
    a = np.linalg.solve(
        [[np.sin(q1 * xp), np.sin(q2 * xp)], [q1 * np.cos(q1 * xp), q2 * np.cos(q2 * xp)]],
        [yp, 0.0],
    )
    lin = a[0] * np.sin(q1 * sol.x) + a[1] * np.sin(q2 * sol.x)
    # nonlinear corrections are O(y'^2) ~ 1e-7 relative
    np.testing.assert_allclose(sol.y, lin, atol=1e-4 * yp)
    assert not sol.diverged
    assert sol.x_end == 3.0


def test_figure_s10_sensitivity():
    cases = O.figure_s10_cases()
    for label, xp, yp in O.FIG_S10_CASES:
        c = cases[label]
        i = np.argmin(np.abs(c.x - xp))
        assert c.y[i] == pytest.approx(yp, abs=1e-4)  # the prescribed maximum is met
        assert abs(c.y1[i]) < 0.02
    # (a) and (b) differ by 0.005 in the first maximum; (b) stays bounded to x = 3 while (a)
    # turns vertical; (d) oscillates, (c) diverges soon after its maximum
    assert not cases["b"].diverged
    assert not cases["d"].diverged
    assert cases["a"].diverged
    assert cases["c"].diverged
    assert cases["c"].x_end < 1.0
    xa = cases["a"].x
    yb_on_a = np.interp(xa, cases["b"].x, cases["b"].y)
    assert np.max(np.abs(cases["a"].y - yb_on_a)) > 20 * 0.005
    # the SI's printed (S18), with y'^3 for y''^3, gives other solutions
    typo = O.integrate_s18(
        1.0,
        1 / (4 * math.pi**2),
        1 / (16 / (4 * math.pi**2)) / 1.9,
        x_peak=0.5,
        y_peak=0.2,
        x_max=3.0,
        corrected=False,
    )
    yb_on_t = np.interp(typo.x, cases["b"].x, cases["b"].y)
    assert np.max(np.abs(typo.y - yb_on_t)) > 0.05


def test_critical_field_with_a_linear_moment_curve():
    Cb, Cd, d_um, chi = 8e-24, 0.25, 1.48, 1e-15  # moment = chi * B[mT]

    class Params:  # ParameterSet-like: moment_at_field(field_mT) -> (value, stderr)
        @staticmethod
        def moment_at_field(field_mT):
            return chi * field_mT, 0.1 * chi * field_mT

    cf = O.critical_field_mT(Cb, Cd, d_um, Params())
    Wc = 2 * math.sqrt(Cb * Cd)
    mc = math.sqrt(4 * math.pi * (d_um * 1e-6) ** 4 * Wc / (3 * MU0_T_M_PER_A))
    assert cf.moment_Am2 == pytest.approx(mc, rel=1e-12)
    assert cf.field_mT == pytest.approx(mc / chi, rel=1e-8)
    assert M.W_from_moment(chi * cf.field_mT, d_um) == pytest.approx(Wc, rel=1e-7)
    assert cf.field_stderr_mT == pytest.approx(0.1 * cf.field_mT, rel=1e-4)
    paper = O.critical_field_mT(Cb, Cd, d_um, lambda B: chi * B, constraint="paper")
    assert paper.field_mT == pytest.approx(math.sqrt(2) * cf.field_mT, rel=1e-8)
    with pytest.raises(InputError, match="reaches only"):
        O.critical_field_mT(Cb, Cd, d_um, lambda B: 1e-30 * B)


def test_onset_rejects_bad_input():
    with pytest.raises(InputError):
        O.linear_onset(1.0, -1.0, 1.0)
    with pytest.raises(InputError):
        O.linear_onset(1.0, 1.0, 1.0, constraint="fixed")
    with pytest.raises(InputError):
        O.finite_chain_onset(1, 1.0)
