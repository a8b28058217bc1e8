"""Chain measures on analytic curves (oracles), z-scale calibration, bead linking."""

from __future__ import annotations

import numpy as np
import pytest

from chainshape.contour import calibrate_z_scale, parse_direction
from chainshape.contour import measure as M
from chainshape.contour.centerline import link_beads
from chainshape.contour.measure import chain_frame, orient_centerline, undulation
from labframe.errors import InputError

try:
    import numba  # noqa: F401

    ENGINES = ["python", "numba"]
except ImportError:  # pragma: no cover
    ENGINES = ["python"]


@pytest.fixture(params=ENGINES)
def engine(request):
    """The measures by the NumPy reference and by the numba kernels: both meet the oracles."""
    return request.param


def _curve(x, y, z=None):
    P = np.column_stack([x, y, np.zeros_like(x) if z is None else z])
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    return P, s


_ENGINE = {"name": "python"}


@pytest.fixture(autouse=True)
def _use_engine(engine):
    _ENGINE["name"] = engine


def _measure(P, s, **kw):
    fr = chain_frame(
        P, s, undeformed_axis=kw.pop("ux", [1, 0, 0]), field_direction=kw.pop("fy", [0, 1, 0])
    )
    P, s, _ = orient_centerline(P, s, fr)
    kw.setdefault("straight_tolerance_um", None)
    kw.setdefault("psi_tolerance_deg", None)
    if _ENGINE["name"] == "python":
        return M.measure_chain(P, s, fr, bead_diameter_um=1.48, **kw)
    return M._measure(P, s, fr, bead_diameter_um=1.48, engine=_ENGINE["name"], **kw)


@pytest.mark.parametrize("psi", [-60.0, -5.0, 0.0, 12.5, 45.0, 89.0])
def test_psi_of_a_straight_line(psi):
    t = np.linspace(-5, 5, 201)
    a = np.deg2rad(psi)
    P, s = _curve(t * np.cos(a), t * np.sin(a))
    row, prof = _measure(P, s)
    assert row["psi_deg"] == pytest.approx(psi, abs=1e-9)
    assert row["end_to_end_um"] == pytest.approx(10.0)
    assert row["max_deflection_um"] == pytest.approx(0.0, abs=1e-9)
    assert row["shape_class"] == ("straight" if abs(psi) < 2 else "rotated")
    np.testing.assert_allclose(prof["curvature_per_um"], 0.0, atol=1e-9)


def test_psi_is_independent_of_the_point_order():
    t = np.linspace(-5, 5, 201)
    P, s = _curve(t * np.cos(0.3), t * np.sin(0.3))
    r1, _ = _measure(P, s)
    r2, _ = _measure(P[::-1].copy(), s)
    assert r1["psi_deg"] == pytest.approx(r2["psi_deg"])


def test_curvature_of_a_circle_arc_and_deep_u_and_hairpin_classes():
    R = 2.0
    th = np.linspace(-np.pi / 2, np.pi / 2, 2001)
    P, s = _curve(R * np.cos(th), R * np.sin(th))
    row, prof = _measure(P, s)
    k = prof["curvature_per_um"][5:-5]  # one-sided differences at the ends
    np.testing.assert_allclose(k, 1 / R, rtol=1e-4)
    assert row["turning_deg"] == pytest.approx(180.0, abs=0.2)
    # a semicircle alone: end-to-end 2R = 4 > half its length pi R / 2 = 3.14: a bend
    assert row["shape_class"] == "buckled"

    def u_shape(radius_um, arm_um, n_arm):
        th = np.linspace(-np.pi / 2, np.pi / 2, 2001)
        arm = np.linspace(arm_um, 0, n_arm)[:-1]
        x = np.concatenate([-arm, radius_um * np.cos(th), -arm[::-1]])
        y = np.concatenate([-radius_um + 0 * arm, radius_um * np.sin(th), radius_um + 0 * arm])
        return _measure(*_curve(x, y))[0]

    # with 3 um arms: end-to-end 4 < half the length (2 pi + 6) / 2 = 6.1, turning 180 deg
    # (the old rule's hairpin), but the arms stay 4 um = 2.7 d apart: a deep U, buckled. Its
    # closest fold approach is the chord of a 1.75 d arc of the semicircle, 2 R sin(1.75 d / 2R)
    row = u_shape(R, 3.0, 301)
    assert row["end_to_end_um"] < 0.5 * row["centerline_length_um"]
    assert row["fold_contact_d"] == pytest.approx(
        2 * R / 1.48 * np.sin(1.75 * 1.48 / (2 * R)),
        abs=0.02,  # 0.02 d: the thinning step
    )
    assert row["shape_class"] == "buckled"
    # folded onto itself: a 0.55 d tip radius (arms 1.1 d apart, in contact; the semicircle,
    # pi 0.55 = 1.73 d, is shorter than 1.75 d, so the arms are the closest parts), 12 um arms
    row = u_shape(0.55 * 1.48, 12.0, 1201)
    assert row["fold_contact_d"] == pytest.approx(1.1, abs=0.02)
    assert row["shape_class"] == "hairpin"


def test_sine_wavelength_amplitude_and_lobes():
    lam, A = 6.0, 0.7
    s = np.linspace(0, 3 * lam, 3001)
    u = A * np.sin(2 * np.pi * s / lam + 0.4) + 0.1 + 0.02 * s
    got_lam, got_A = undulation(s, u, bead_diameter_um=1.48)
    assert got_lam == pytest.approx(lam, rel=1e-4)
    assert got_A == pytest.approx(A, rel=1e-4)


def test_shape_classes_of_cubic_and_sine():
    x = np.linspace(-6, 6, 1201)
    P, s = _curve(x, 0.1 * x + 0.01 * x**3)  # S-shape of the minimal model
    row, _ = _measure(P, s)
    assert row["shape_class"] == "s-shape"
    assert row["n_lobes"] == 2
    P, s = _curve(x, 0.8 * np.sin(2 * np.pi * x / 5.0))
    row, _ = _measure(P, s)
    assert row["shape_class"] == "buckled"
    assert row["n_lobes"] >= 3
    P, s = _curve(x, 0.02 * x**2)  # a C-shaped bend: one lobe
    row, _ = _measure(P, s)
    assert row["shape_class"] == "buckled"
    assert row["n_lobes"] == 1
    P, s = _curve(x, 0.005 * x**2)  # deflection 0.18 um < 0.2 um tolerance: straight
    row, _ = _measure(P, s)
    assert row["shape_class"] == "straight"


def test_chain_plane_of_a_tilted_arc():
    th = np.linspace(-1, 1, 401)
    x, y = 5 * np.sin(th), 5 * (1 - np.cos(th))
    tilt = np.deg2rad(30)
    P, s = _curve(x, y * np.cos(tilt), y * np.sin(tilt))
    row, _ = _measure(P, s)
    assert row["plane_tilt_deg"] == pytest.approx(30.0, abs=1e-6)


def test_frame_without_directions_uses_principal_axis():
    t = np.linspace(-5, 5, 101)
    P, s = _curve(-t * np.cos(0.5), -t * np.sin(0.5))
    fr = chain_frame(P, s)
    assert fr.source.startswith("principal")
    assert fr.axes[0, 0] > 0  # sign fixed towards +x
    np.testing.assert_allclose(abs(fr.axes[0] @ [np.cos(0.5), np.sin(0.5), 0]), 1.0)


def test_calibrate_z_scale_recovers_the_factor():
    rng = np.random.default_rng(1)
    d, true_s = 1.48, 0.8
    # true neighbour vectors of length d at random elevations, z seen stretched by 1 / 0.8
    el = rng.uniform(0.2, 0.8, 30)
    az = rng.uniform(0, 2 * np.pi, 30)
    v = d * np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    v[:, 2] /= true_s
    v += rng.normal(scale=0.01, size=v.shape)  # 10 nm localisation noise
    s, n = calibrate_z_scale(v, bead_diameter_um=d)
    assert n == 30
    assert s == pytest.approx(true_s, rel=0.01)
    with pytest.raises(InputError, match="cannot calibrate"):
        calibrate_z_scale(np.array([[d, 0, 0.01]] * 5), bead_diameter_um=d)


def test_link_beads_orders_and_cuts_branches():
    d = 1.48
    a = np.column_stack([np.arange(7) * d, np.zeros(7), np.zeros(7)])
    b = np.column_stack([np.full(4, 3 * d), (np.arange(4) + 1) * d, np.zeros(4)])  # T branch
    rng = np.random.default_rng(0)
    beads = np.concatenate([a, b])[rng.permutation(11)]
    chains = link_beads(beads, bead_diameter_um=d)
    lens = sorted(c.shape[0] for c in chains)
    assert lens == [4, 7]
    long = next(c for c in chains if c.shape[0] == 7)
    assert np.all(np.abs(np.diff(long[:, 0])) == pytest.approx(d))  # in order


def test_parse_direction():
    np.testing.assert_allclose(parse_direction(90, name="f"), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(parse_direction("y", name="f"), [0, 1, 0])
    np.testing.assert_allclose(parse_direction("1,1", name="f"), [2**-0.5, 2**-0.5, 0])
    assert parse_direction(None, name="f") is None
    with pytest.raises(InputError, match="'f'"):
        parse_direction("north", name="f")
    with pytest.raises(InputError):
        parse_direction([0, 0, 0], name="f")


def test_frame_helpers_equal_numpy():
    """The measures' shortcuts give NumPy's own values: np.interp per column, np.geomspace,
    and chain_frame's axes computed once for the frame."""
    rng = np.random.default_rng(5)
    for n in (2, 3, 40, 333):
        P = np.cumsum(rng.normal(size=(n, 3)), axis=0)
        s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
        for x in (0.5 * s[-1], s[n // 2], 0.0, s[-1], rng.uniform(0, s[-1])):
            want = [np.interp(x, s, P[:, k]) for k in range(3)]
            np.testing.assert_array_equal(M._interp_rows(x, s, P), want)
        for ux, fy in [(None, [0.3, 1.0, 0.1]), ([1.0, 0.2, 0.0], None), ([1, 0, 0], [0, 1, 0])]:
            ux = None if ux is None else np.asarray(ux, dtype=float)
            fy = None if fy is None else np.asarray(fy, dtype=float)
            ref = chain_frame(P, s, undeformed_axis=ux, field_direction=fy)
            fr = M._frame_at_middle(P, s, *M._frame_axes(None, ux, fy))
            np.testing.assert_array_equal(fr.axes, ref.axes)
            np.testing.assert_array_equal(fr.origin_um, ref.origin_um)
            assert fr.source == ref.source
    # the principal axis depends on the chain: no frame-wide axes
    assert M._frame_axes(None, None, None) is None
    assert M._frame_axes(None, None, np.array([0.0, 0.0, 1.0])) is None
    np.testing.assert_array_equal(M._geomspace(2.96, 31.0, 120), np.geomspace(2.96, 31.0, 120))
