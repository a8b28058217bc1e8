"""chainshape.magnetics: the dipole energy scales and W's uncertainty against a Monte Carlo."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.parameters import ParameterSet, Quantity
from chainshape.magnetics import (
    W_from_moment,
    W_from_parameters,
    dipole_coupling_J,
    dipole_pair_energy_J,
    moment_from_W,
    power_law_rel_stderr,
)
from labframe.constants import MU0_T_M_PER_A

CURVE = {
    "model": "langevin",
    "parameters": {"Ms_Am2_per_kg": 20.0, "a_m_per_A": 1e-4},
    "covariance": [[0.0, 0.0], [0.0, 0.0]],
    "parameter_order": ["Ms_Am2_per_kg", "a_m_per_A"],
    "temperature_K": 295.0,
}


def _ps(d_um, s_d_um, rho, s_rho):
    return ParameterSet(
        {
            "bead_diameter": Quantity(d_um, s_d_um, "um", {}),
            "density": Quantity(rho, s_rho, "kg/m^3", {}),
        },
        CURVE,
    )


def test_formulas_against_hand_computation():
    m, d = 2e-14, 1.48
    U0 = MU0_T_M_PER_A * m**2 / (4 * math.pi * (d * 1e-6) ** 3)
    assert dipole_coupling_J(m, d) == pytest.approx(U0, rel=1e-12)
    assert W_from_moment(m, d) == pytest.approx(3 * U0 / (d * 1e-6), rel=1e-12)
    assert W_from_moment(m, d, dipole_sum="all") == pytest.approx(1.2020569 * W_from_moment(m, d))
    assert moment_from_W(W_from_moment(m, d), d) == pytest.approx(m, rel=1e-12)
    # head to tail in contact: -2 U0; side by side: +U0
    assert dipole_pair_energy_J(m, d, math.pi / 2) == pytest.approx(-2 * U0, rel=1e-12)
    assert dipole_pair_energy_J(m, d, 0.0) == pytest.approx(U0, rel=1e-12)


def test_power_law_propagation_counts_the_diameter_once():
    # W ~ m^2 / d^4 with m ~ d^3: W ~ d^2, share 2 s_d/d (issue 12)
    assert power_law_rel_stderr(
        2, -4, moment_rel=None, diameter_rel=0.1, moment_from_diameter=True
    ) == pytest.approx(0.2)
    # a moment measured independently of d: 2 s_m/m and 4 s_d/d in quadrature
    assert power_law_rel_stderr(
        2, -4, moment_rel=0.1, diameter_rel=0.1, moment_from_diameter=False
    ) == pytest.approx(math.hypot(0.2, 0.4))
    assert (
        power_law_rel_stderr(2, -3, moment_rel=None, diameter_rel=None, moment_from_diameter=True)
        is None
    )


def test_issue12_numbers_diameter_only():
    """d = 1.48 +- 0.13 um, nothing else uncertain: s_W/W = 2 s_d/d = 0.176 (was 0.633)."""
    info = W_from_parameters(_ps(1.48, 0.13, 1700.0, 0.0), 18.7)
    rel = info["W_stderr_J_per_m"] / info["W_J_per_m"]
    assert rel == pytest.approx(2 * 0.13 / 1.48, rel=1e-9)
    assert rel < 0.2  # the old 6 s_d/d (+) 4 s_d/d gave 0.633


def test_W_stderr_matches_monte_carlo_through_the_same_functions():
    """Sample d and rho, compute W through moment_at_field and W_from_moment; compare stds.

    Tolerance: the MC estimate of a relative std from n samples has relative sampling error
    ~ 1/sqrt(2 n) (0.35 % for n = 40 000; 4 sigma = 1.4 %), and the first-order propagation
    differs from the exact std of this nonlinear map by O(r^2) (r = s_d/d = 0.088: about 1 %):
    2.5 % in all.
    """
    d, s_d, rho, s_rho, B = 1.48, 0.13, 1700.0, 85.0, 18.7
    ps = _ps(d, s_d, rho, s_rho)
    info = W_from_parameters(ps, B)
    rel_first_order = info["W_stderr_J_per_m"] / info["W_J_per_m"]
    assert rel_first_order == pytest.approx(math.hypot(2 * s_d / d, 2 * s_rho / rho), rel=1e-9)

    rng = np.random.default_rng(12)
    n = 40_000
    d_i = rng.normal(d, s_d, n)
    rho_i = rng.normal(rho, s_rho, n)
    m_at_d = np.array([ps.moment_at_field(B, bead_diameter_um=x)[0] for x in d_i[:2000]])
    # moment_at_field is linear in rho (m = pi/6 d^3 rho M): check that on a subsample, then
    # use it for all samples
    ps_rho = _ps(d, s_d, 2 * rho, s_rho)
    assert ps_rho.moment_at_field(B)[0] == pytest.approx(2 * ps.moment_at_field(B)[0], rel=1e-12)
    m_unit = ps.moment_at_field(B, bead_diameter_um=1.0)[0]  # m at d = 1 um, rho
    np.testing.assert_allclose(m_at_d, m_unit * d_i[:2000] ** 3, rtol=1e-10)
    m_i = m_unit * d_i**3 * rho_i / rho
    W_i = np.array([W_from_moment(m, x) for m, x in zip(m_i, d_i, strict=True)])
    rel_mc = float(np.std(W_i, ddof=1) / np.mean(W_i))
    assert rel_first_order == pytest.approx(rel_mc, rel=0.025)
    # and the old formula (diameter counted as 6 s_d/d and 4 s_d/d) is far outside
    old = math.hypot(2 * math.hypot(3 * s_d / d, s_rho / rho), 4 * s_d / d)
    assert old > 2 * rel_mc
