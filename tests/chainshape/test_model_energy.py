"""Tests of chainshape.model: the energy functional, its Euler-Lagrange form, the minimisers."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy.optimize import approx_fprime

from chainshape import model as M
from chainshape.model import energy as ME
from labframe.constants import MU0_T_M_PER_A
from labframe.errors import InputError

# ----------------------------------------------------------------- analytic curve and bump


def _curve(x):
    """y = 0.3 sin(1.3 x) + 0.05 x^3 - 0.1 x and its derivatives 0..4."""
    s, c = np.sin(1.3 * x), np.cos(1.3 * x)
    return (
        0.3 * s + 0.05 * x**3 - 0.1 * x,
        0.39 * c + 0.15 * x**2 - 0.1,
        -0.507 * s + 0.3 * x,
        -0.6591 * c + 0.3,
        0.85683 * s,
    )


_BUMP = np.polynomial.Polynomial([1.0, 0.0, -1.0]) ** 6  # (1 - u^2)^6, C^5 at |u| = 1


def _bump(x, x0, w, k=0):
    u = (x - x0) / w
    val = _BUMP.deriv(k)(u) / w**k if k else _BUMP(u)
    return np.where(np.abs(u) < 1, val, 0.0)


def _directional_derivative(W, Cb, Cd, x0=0.7, w=0.9, eps=1e-4):
    """[E(y + eps eta) - E(y - eps eta)] / (2 eps) on the bump's support (exact elsewhere)."""

    def energy(e):
        return M.graph_energy_terms(
            lambda x: _curve(x)[0] + e * _bump(x, x0, w),
            lambda x: _curve(x)[1] + e * _bump(x, x0, w, 1),
            lambda x: _curve(x)[2] + e * _bump(x, x0, w, 2),
            x0 - w,
            x0 + w,
            W=W,
            Cb=Cb,
            Cd=Cd,
            n_quad=2000,
            n_panels=20,
        )["total"]

    return (energy(eps) - energy(-eps)) / (2 * eps)


def _projected(expr_key, W, Cb, Cd, x0=0.7, w=0.9, typo=False):
    t, wq = np.polynomial.legendre.leggauss(200)
    x = x0 + w * t
    f = M.functional_derivative(*_curve(x), W=W, Cb=Cb, Cd=Cd, s18_as_printed=typo)[expr_key]
    return float(w * wq @ (f * _bump(x, x0, w)))


@pytest.mark.parametrize(
    ("W", "Cb", "Cd", "key"),
    [
        (1.0, 0.0, 0.0, "S15"),
        (0.0, 1.0, 0.0, "S16"),
        (0.0, 0.0, 1.0, "S17"),
        (1.0, 0.4, 2.0, "S18"),
    ],
)
def test_functional_derivative_matches_S15_to_S18(W, Cb, Cd, key):
    # the first variation of the discretised energy along a compactly supported bump equals the
    # projection of the SI's Euler-Lagrange expression; central differences err by O(eps^2)
    # ~ 1e-8 relative and the quadratures are converged to better than that
    lhs = _directional_derivative(W, Cb, Cd)
    rhs = _projected(key, W, Cb, Cd)
    assert abs(lhs) > 1e-3  # a non-trivial comparison
    assert lhs == pytest.approx(rhs, rel=1e-6)


def test_uncorrected_S18_does_not_match():
    # the SI prints 5 C_b (-1 + 6 y'^2) y'^3; only y''^3 is the Euler-Lagrange derivative
    lhs = _directional_derivative(1.0, 0.4, 2.0)
    good = _projected("S18", 1.0, 0.4, 2.0)
    bad = _projected("S18", 1.0, 0.4, 2.0, typo=True)
    assert lhs == pytest.approx(good, rel=1e-6)
    assert abs(bad - lhs) > 0.01 * abs(lhs)


def test_S18_equals_sum_of_S15_to_S17():
    x = np.linspace(-2, 2, 50)
    f = M.functional_derivative(*_curve(x), W=1.3, Cb=0.7, Cd=2.1)
    np.testing.assert_allclose(f["S18"], f["S15+S16+S17"], rtol=1e-12, atol=1e-12)


# ----------------------------------------------------------------- W and dipoles


def test_W_from_moment_is_the_dipole_pair_energy_scale():
    m, d_um = 1.45e-14, 1.48
    W = M.W_from_moment(m, d_um)
    d = d_um * 1e-6
    assert W == pytest.approx(3 * MU0_T_M_PER_A * m**2 / (4 * math.pi * d**4), rel=1e-14)
    # (S6)-(S8): two beads in contact, V(psi) - V(aligned with the field) = W d cos^2 psi
    psi = np.linspace(0, np.pi / 2, 7)
    V = M.dipole_pair_energy_J(m, d_um, psi)
    V_aligned = M.dipole_pair_energy_J(m, d_um, np.pi / 2)
    np.testing.assert_allclose(V - V_aligned, W * d * np.cos(psi) ** 2, rtol=1e-12, atol=1e-30)
    # and W d = 3 mu0 m^2 / (4 pi d^3) for the pair perpendicular vs parallel
    assert V[0] - V_aligned == pytest.approx(3 * MU0_T_M_PER_A * m**2 / (4 * math.pi * d**3))


def test_discrete_magnetic_energy_equals_sum_over_bead_pairs():
    # a straight chain at angle psi: N segments of W d cos^2 psi each, as N pair energies (S8)
    n, psi, m, d_um = 12, 0.4, 2e-14, 1.5
    mdl = M.ChainModel(M.W_from_moment(m, d_um), 0.0, 0.0, d_um, n)
    x, y = M.chain_positions(np.full(n, psi))
    terms = M.curve_energy(mdl, x * d_um, y * d_um)
    pair = M.dipole_pair_energy_J(m, d_um, psi) - M.dipole_pair_energy_J(m, d_um, np.pi / 2)
    assert terms["E_magn_J"] == pytest.approx(n * pair, rel=1e-12)


# ----------------------------------------------------------------- parametric vs graph form


def test_parametric_energy_converges_to_graph_form():
    W, Cb, Cd = 1.0, 0.5, 0.8

    def graph(k):
        return [
            lambda x: 0.5 * np.sin(0.8 * x),
            lambda x: 0.4 * np.cos(0.8 * x),
            lambda x: -0.32 * np.sin(0.8 * x),
        ][k]

    ref = M.graph_energy_terms(
        graph(0), graph(1), graph(2), -3, 3, W=W, Cb=Cb, Cd=Cd, n_quad=1000, n_panels=10
    )
    errs = []
    for n in (400, 800):
        x = np.linspace(-3, 3, n + 1)
        cur = M.curve_energy_terms(x, graph(0)(x), W=W, Cb=Cb, Cd=Cd)
        errs.append({k: abs(cur[k] - ref[k]) / abs(ref[k]) for k in ("magn", "bend", "displ")})
        assert cur["length"] == pytest.approx(ref["length"], rel=1e-5)
    # midpoint rule for the segment terms: second order (halving the spacing divides the error
    # by ~4); the bending sum has no vertex on the outer half segments (like a chain's end
    # beads): first order (~2)
    for k, order in (("magn", 4.0), ("displ", 4.0), ("bend", 2.0)):
        assert errs[1][k] < 1e-3
        assert 0.8 * order < errs[0][k] / errs[1][k] < 1.2 * order


def test_parametric_energy_of_a_hairpin():
    # right half circle of radius 1 centred at (0, 0.5): vertical tangent where y = 0.5
    phi = np.linspace(-np.pi / 2, np.pi / 2, 20001)
    x, y = np.cos(phi), 0.5 + np.sin(phi)
    arc = M.curve_energy_terms(x, y, W=1.0, Cb=1.0, Cd=1.0, displacement="arclength")
    # exact: int cos^2(theta) ds = int sin^2 phi = pi/2, int kappa^2 ds = pi, int y^2 ds = 3pi/4
    assert arc["magn"] == pytest.approx(np.pi / 2, rel=1e-6)
    # bending lacks one segment length ds = pi/20000 (first order): relative 5e-5
    assert arc["bend"] == pytest.approx(np.pi, rel=1e-4)
    assert arc["displ"] == pytest.approx(0.75 * np.pi, rel=1e-6)
    # the paper's form y^2 / cos^2(theta) diverges at the vertical tangent: it grows with the
    # resolution instead of converging
    d_coarse = M.curve_energy_terms(x[::100], y[::100], W=1, Cb=1, Cd=1)["displ"]
    d_fine = M.curve_energy_terms(x, y, W=1, Cb=1, Cd=1)["displ"]
    assert d_fine > 20 * d_coarse


def test_straight_chain_energy_matches_graph_form():
    L, psi, W, Cd = 7.0, 0.6, 1.3, 0.2
    X = 0.5 * L * math.cos(psi)
    S = math.tan(psi)
    g = M.graph_energy_terms(
        lambda x: S * x, lambda x: S + 0 * x, lambda x: 0 * x, -X, X, W=W, Cb=1.0, Cd=Cd
    )
    assert g["length"] == pytest.approx(L, rel=1e-12)
    assert g["total"] == pytest.approx(float(M.straight_chain_energy(psi, L, W, Cd)), rel=1e-12)


# ----------------------------------------------------------------- discrete chain


@pytest.mark.parametrize("displacement", ["paper", "arclength"])
@pytest.mark.parametrize("n", [5, 6, 17])
def test_discrete_gradient_matches_finite_differences(n, displacement):
    rng = np.random.default_rng(n)
    z = np.concatenate([0.4 * rng.standard_normal(n), [0.3]])
    w = ME._centre_weights(n)

    def f(v):
        return ME._chain_energy_grad(v, 1.3, 0.7, displacement, w)[0]

    g = ME._chain_energy_grad(z, 1.3, 0.7, displacement, w)[1]
    # forward differences with step 1e-7 err by ~1e-7 x the second derivative (O(1) here)
    np.testing.assert_allclose(g, approx_fprime(z, f, 1e-7), atol=2e-5 * n)


def test_discrete_chain_geometry_and_energy_consistency():
    rng = np.random.default_rng(3)
    th = 0.3 * rng.standard_normal(11)
    x, y = M.chain_positions(th, 0.2)
    np.testing.assert_allclose(np.hypot(np.diff(x), np.diff(y)), 1.0, rtol=1e-14)
    # the point at s = n/2 (midpoint of segment 5 for n = 11) is at (0, yc)
    assert 0.5 * (x[5] + x[6]) == pytest.approx(0.0, abs=1e-14)
    assert 0.5 * (y[5] + y[6]) == pytest.approx(0.2, abs=1e-14)
    e = M.chain_energy(th, 0.2, 1.3, 0.7)
    c = M.curve_energy_terms(x, y, W=1.0, Cb=1.3, Cd=0.7)
    for k in ("magn", "bend", "displ"):
        assert e[k] == pytest.approx(c[k], rel=1e-12)


def test_stiff_short_chain_rotates_as_straight_chain_formula():
    # with a very stiff chain the minimiser must find the rigid rotation; for N segments the
    # discrete displacement sum is c tan^2 psi N (N^2 - 1) / 12, so cos^4 psi = c (N^2 - 1) / 12
    n, c = 10, 0.05
    sol = M.solve(M.ChainModel.dimensionless(1e4, c, n), n_starts=3)
    expected = math.degrees(math.acos((c * (n**2 - 1) / 12) ** 0.25))
    assert abs(sol.psi_deg) == pytest.approx(expected, abs=0.05)
    assert sol.n_at_best >= 1
    assert sol.converged
    # bead centres (segment midpoints) of a nearly straight chain are one diameter apart
    assert sol.bead_centres_um.shape == (n, 2)
    gaps = np.hypot(*np.diff(sol.bead_centres_um, axis=0).T)
    np.testing.assert_allclose(gaps, 1.0, rtol=1e-6)
    # energy terms add up, in J, and the unrotated straight chain is W L
    assert sol.energy_J == pytest.approx(sum(sol.terms.values()), rel=1e-12)
    assert sol.energy_J < sol.model.W_J_per_m * sol.model.length_um * 1e-6


def test_cubic_ansatz_of_stiff_chain_is_rotated_straight_chain():
    # continuum straight chain: cos^4 psi = c N^2 / 12 (M -> 0 for a stiff chain)
    n, c = 10, 0.05
    sol = M.solve(M.ChainModel.dimensionless(1e4, c, n), ansatz="cubic", n_starts=2)
    expected = math.degrees(math.acos((c * n**2 / 12) ** 0.25))
    assert abs(sol.psi_deg) == pytest.approx(expected, abs=0.05)
    assert abs(sol.parameters["M_per_um2"]) < 1e-4
    # the nodes are one bead apart along the curve, so the polyline length is L
    seg = np.hypot(np.diff(sol.x_um), np.diff(sol.y_um))
    assert seg.sum() == pytest.approx(sol.model.length_um, rel=1e-4)


@pytest.mark.parametrize("ansatz", ["cubic", "odd5", "sine"])
def test_ansatz_length_constraint_and_energy_bound(ansatz):
    mdl = M.ChainModel.dimensionless(2.5, 0.02, 30)
    sol = M.solve(mdl, ansatz=ansatz, n_starts=2)
    seg = np.hypot(np.diff(sol.x_um), np.diff(sol.y_um))
    # nodes at unit arclength steps of a smooth curve: chords shorter than d by O(kappa^2 d^2)
    assert seg.sum() == pytest.approx(mdl.length_um, rel=1e-2)
    # every family contains the unrotated straight chain (energy W L) and does better
    assert sol.energy_J < 0.99 * mdl.energy_unit_J * mdl.n_beads
    # the ansatz-free chain is at least as good as the family, up to the discretisation
    free = M.solve(mdl, n_starts=4)
    assert free.energy_J < sol.energy_J * 1.01


def test_multiple_starts_report_the_lowest():
    mdl = M.ChainModel.dimensionless(2.53, 0.01, 40)
    sol = M.solve(mdl, n_starts=6, seed=1, n_hops=0)
    assert sol.energy_J == pytest.approx(min(sol.start_energies_J), rel=1e-12)
    assert len(sol.start_energies_J) == 6


def test_basin_hopping_finds_lower_minima_of_a_strongly_buckled_chain():
    # W^2/16CbCd = 5, wavelength ~10 beads: many metastable shapes. Hops never raise the energy
    # and here lower it (the 6 starts alone stop 0.05 W d above the best of 40 starts)
    mdl = M.ChainModel.dimensionless(0.28, 1 / (16 * 0.28 * 5.0), 30)
    plain = M.solve(mdl, n_starts=6, seed=0, n_hops=0)
    hopped = M.solve(mdl, n_starts=6, seed=0, n_hops=15)
    assert len(hopped.start_energies_J) == 21
    assert hopped.energy_J < plain.energy_J - 0.01 * mdl.energy_unit_J
    assert hopped.parameters["hops_improved"] >= 1


# ----------------------------------------------------------------- validation and CLI


@pytest.mark.parametrize(
    "kwargs",
    [
        {"W_J_per_m": -1.0},
        {"W_J_per_m": float("nan")},
        {"Cb_J_m": -1e-24},
        {"Cd_Pa": float("inf")},
        {"bead_diameter_um": 0.0},
        {"n_beads": 1},
        {"n_beads": 2.5},
        {"displacement": "other"},
    ],
)
def test_unphysical_parameters_raise(kwargs):
    base = {
        "W_J_per_m": 1e-11,
        "Cb_J_m": 1e-23,
        "Cd_Pa": 0.3,
        "bead_diameter_um": 1.5,
        "n_beads": 20,
    }
    base.update(kwargs)
    with pytest.raises(InputError) as exc:
        M.ChainModel(**base)
    assert exc.value.key == next(iter(kwargs))


def test_solve_rejects_bad_options():
    mdl = M.ChainModel.dimensionless(1.0, 0.1, 10)
    with pytest.raises(InputError, match="ansatz"):
        M.solve(mdl, ansatz="quartic")
    with pytest.raises(InputError):
        M.solve(mdl, theta0=[np.zeros(3)])


def test_cli_solve_writes_result_and_shape(tmp_path):
    from chainshape.cli import main

    out = tmp_path / "solve"
    rc = main(
        [
            "model",
            "solve",
            "-o",
            str(out),
            "--W-J-per-m",
            "1.3e-11",
            "--Cb-J-m",
            "8e-24",
            "--Cd-Pa",
            "0.25",
            "--n-beads",
            "20",
            "--bead-diameter-um",
            "1.48",
            "--n-starts",
            "3",
        ]
    )
    assert rc == 0
    res = json.loads((out / "result.json").read_text())
    terms = res["E_magn_J"] + res["E_bend_J"] + res["E_displ_J"]
    assert res["energy_J"] == pytest.approx(terms, rel=1e-12)
    assert res["Cd_Pa"] == 0.25
    assert res["n_beads"] == 20
    assert -90 <= res["psi_deg"] <= 90
    shape = np.loadtxt(out / "shape.csv", delimiter=",", skiprows=1)
    assert shape.shape == (21, 3)
    assert (out / "shape.csv").read_text().splitlines()[0] == "s_um,x_um,y_um"
    np.testing.assert_allclose(np.hypot(*np.diff(shape[:, 1:], axis=0).T), 1.48, rtol=1e-10)
    rec = json.loads((out / "record.json").read_text())
    assert rec["command"] == "chainshape model solve"


def test_cli_solve_bad_input_exit_2_nothing_written(tmp_path, capsys):
    from chainshape.cli import main

    out = tmp_path / "bad"
    rc = main(
        [
            "model",
            "solve",
            "-o",
            str(out),
            "--W-J-per-m",
            "1e-11",
            "--Cb-J-m",
            "-1",
            "--Cd-Pa",
            "0.25",
            "--n-beads",
            "20",
            "--bead-diameter-um",
            "1.48",
        ]
    )
    assert rc == 2
    assert "Cb_J_m" in capsys.readouterr().err
    assert not out.exists()
