"""calib.magnets: the computed field against closed forms written here, independent of magpylib.

Oracles (SI units inside the formulas, lengths in mm at the API):

* on the axis of a cuboid magnetised along that axis, outside it, the field is that of two
  uniformly charged rectangles (surface charge Br / mu0): B = Br / (4 pi) (Omega_near - Omega_far)
  with the solid angle of a rectangle of half-sides A, B seen from distance d on its axis,
  Omega = 4 arctan(A B / (d sqrt(A^2 + B^2 + d^2)));
* on the axis of a cylinder (radius R, length L), d from the near face:
  B = Br / 2 ((d + L) / sqrt(R^2 + (d + L)^2) - d / sqrt(R^2 + d^2));
* far from any magnet, the point dipole of moment m = Br V / mu0:
  B = mu0 / (4 pi r^3) (3 (m . r^) r^ - m).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.field import analyze_field_scan
from calib.magnets import (
    DEFAULT_REGION_MM,
    arrangement_from_dict,
    field_gradient,
    field_on_plane,
    field_on_points,
    homogeneity,
)
from labframe.constants import MU0_T_M_PER_A
from labframe.errors import InputError

BR = 1.32
# magpylib and the formulas below are both closed forms: only round-off differs (~1e-15
# relative, amplified by the difference of two solid angles at the largest distance by ~1e3)
RTOL_CLOSED = 1e-9


def _cuboid(dims, pos, mdir, Br=BR, rotation=None):
    d = {
        "shape": "cuboid",
        "dimensions_mm": list(dims),
        "position_mm": list(pos),
        "magnetization_direction": list(mdir),
        "remanence_T": Br,
    }
    if rotation is not None:
        d["rotation"] = rotation
    return d


def _cylinder(diameter, height, axis, pos, mdir, Br=BR):
    return {
        "shape": "cylinder",
        "diameter_mm": diameter,
        "height_mm": height,
        "axis": list(axis),
        "position_mm": list(pos),
        "magnetization_direction": list(mdir),
        "remanence_T": Br,
    }


def _arr(*magnets):
    return arrangement_from_dict({"magnets": list(magnets)})


def _omega_rect(A, B, d):
    return 4 * np.arctan(A * B / (d * np.sqrt(A**2 + B**2 + d**2)))


def cuboid_on_axis_T(a_mm, b_mm, c_mm, d_mm, Br=BR):
    """B on the axis of an a x b x c cuboid magnetised along c, at distance d from its face."""
    A, B = a_mm / 2, b_mm / 2
    return Br / (4 * math.pi) * (_omega_rect(A, B, d_mm) - _omega_rect(A, B, d_mm + c_mm))


def cylinder_on_axis_T(D_mm, L_mm, d_mm, Br=BR):
    R = D_mm / 2
    return Br / 2 * ((d_mm + L_mm) / np.hypot(R, d_mm + L_mm) - d_mm / np.hypot(R, d_mm))


def test_cuboid_on_axis_closed_form():
    a, b, c = 14.0, 10.0, 15.0
    arr = _arr(_cuboid((a, b, c), (0, 0, -30), (0, 0, 1)))
    d = np.array([0.5, 2.0, 7.5, 20.0, 60.0])  # distance from the top face at z = -22.5
    pts = np.column_stack([np.zeros_like(d), np.zeros_like(d), -30 + c / 2 + d])
    B = field_on_points(arr, pts)
    np.testing.assert_allclose(B["Bz_mT"], 1e3 * cuboid_on_axis_T(a, b, c, d), rtol=RTOL_CLOSED)
    np.testing.assert_allclose(B[["Bx_mT", "By_mT"]].to_numpy(), 0, atol=1e-9)


def test_rotated_cuboid_on_axis_closed_form():
    # body z (edge c, the magnetisation edge) turned onto the array's -x... +x axis: rotation by
    # +90 deg about y maps body z to array +x and body x to array -z
    a, b, c = 8.0, 12.0, 5.0
    arr = _arr(
        _cuboid((a, b, c), (25, 0, 0), (1, 0, 0), rotation={"axis": [0, 1, 0], "angle_deg": 90})
    )
    d = np.array([1.0, 5.0, 15.0])
    x = 25 - c / 2 - d  # on the -x side of the magnet, towards the origin
    B = field_on_points(arr, np.column_stack([x, 0 * x, 0 * x]))
    # on the side of the magnet's south face the axial field still points along +M
    np.testing.assert_allclose(B["Bx_mT"], 1e3 * cuboid_on_axis_T(a, b, c, d), rtol=RTOL_CLOSED)


def test_cylinder_on_axis_closed_form():
    D, L = 10.0, 6.0
    arr = _arr(_cylinder(D, L, (0, 1, 0), (0, 20, 0), (0, 1, 0)))
    d = np.array([0.3, 3.0, 10.0, 40.0])
    y = 20 - L / 2 - d
    B = field_on_points(arr, np.column_stack([0 * y, y, 0 * y]))
    np.testing.assert_allclose(B["By_mT"], 1e3 * cylinder_on_axis_T(D, L, d), rtol=RTOL_CLOSED)
    np.testing.assert_allclose(B[["Bx_mT", "Bz_mT"]].to_numpy(), 0, atol=1e-9)


def _dipole_T(m_Am2, r_m):
    r = np.linalg.norm(r_m, axis=1, keepdims=True)
    rh = r_m / r
    return MU0_T_M_PER_A / (4 * math.pi * r**3) * (3 * (rh @ m_Am2)[:, None] * rh - m_Am2)


@pytest.mark.parametrize(
    "magnet",
    [
        _cuboid((10, 12, 8), (0, 0, 0.0), (0.3, -0.5, 0.8)),
        _cylinder(9, 13, (1, 1, 0), (0, 0, 0.0), (0, 0.6, 0.8)),
    ],
    ids=["cuboid", "cylinder"],
)
def test_far_field_is_the_point_dipole(magnet):
    magnet = dict(magnet, position_mm=[40.0, -20.0, 5.0])  # the origin must stay outside
    arr = _arr(magnet)
    m = arr.magnets[0]
    ell = m.bounding_radius_mm
    rng = np.random.default_rng(3)
    u = rng.normal(size=(20, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    errs = []
    for f in (30.0, 60.0):
        pts = np.asarray(m.position_mm) + f * ell * u
        B = field_on_points(arr, pts)[["Bx_mT", "By_mT", "Bz_mT"]].to_numpy() * 1e-3
        Bd = _dipole_T(m.moment_Am2, (pts - np.asarray(m.position_mm)) * 1e-3)
        err = np.max(np.linalg.norm(B - Bd, axis=1) / np.linalg.norm(Bd, axis=1))
        # the first correction to the dipole is the shape's quadrupole term, relative size
        # <= (ell / r)^2 with ell the half-diagonal (the bounding radius)
        assert err < (1 / f) ** 2
        errs.append(err)
    # and it is that term: doubling r divides the error by ~4 (r^-2), not by 2 or 8
    assert 3.0 < errs[0] / errs[1] < 5.0


def test_moment_is_Br_V_over_mu0():
    arr = _arr(_cuboid((10, 10, 10), (30, 0, 0), (0, 0, 1)))
    assert arr.magnets[0].moment_Am2[2] == pytest.approx(BR * 1e-6 / MU0_T_M_PER_A, rel=1e-12)


def test_gradient_matches_derivative_of_the_closed_form():
    a, b, c = 14.0, 14.0, 15.0
    arr = _arr(_cuboid((a, b, c), (0, 0, -30), (0, 0, 1)))
    d = 6.0
    g = field_gradient(arr, (0, 0, -30 + c / 2 + d))
    # derivative of the closed form by a 1e-4 mm central difference (error ~1e-8 relative)
    h = 1e-4
    dBdz = (cuboid_on_axis_T(a, b, c, d + h) - cuboid_on_axis_T(a, b, c, d - h)) / (2 * h * 1e-3)
    # the gradient's own 1 um step has relative truncation error ~ (1e-3 / 6)^2 ~ 3e-8
    assert g.grad_B_abs_T_per_m[2] == pytest.approx(dBdz, rel=1e-6)
    # off-axis components vanish by the four-fold symmetry (to round-off / step)
    assert np.all(np.abs(g.grad_B_abs_T_per_m[:2]) < 1e-6 * abs(dBdz))
    assert g.grad_B_abs_norm_T_per_m == pytest.approx(abs(dBdz), rel=1e-6)
    # grad B^2 = 2 |B| grad |B|
    np.testing.assert_allclose(
        g.grad_B2_T2_per_m, 2 * g.B_abs_mT * 1e-3 * g.grad_B_abs_T_per_m, rtol=1e-6, atol=1e-12
    )


def test_homogeneity_goes_through_calib_field():
    # four-magnet-like pair + the same grid analysed by calib.field directly
    arr = _arr(
        _cuboid((14, 14, 15), (26, 0, 0), (1, 0, 0)), _cuboid((14, 14, 15), (-26, 0, 0), (1, 0, 0))
    )
    fm = homogeneity(arr)
    h = DEFAULT_REGION_MM / 2
    tab = field_on_plane(arr, -h, h, -h, h, 21)[["x_mm", "y_mm", "B_mT"]]
    tab.attrs["kind"] = "grid"
    ref = analyze_field_scan(tab, region_mm=DEFAULT_REGION_MM)
    assert fm.homogeneity_ppm == ref.homogeneity_ppm
    # naive reference: peak-to-peak of |B| on a finer grid over the same square; the extremes of
    # this smooth, saddle-shaped field lie on the square's corners/edges, which both grids hold
    fine = field_on_plane(arr, -h, h, -h, h, 61)["B_mT"].to_numpy()
    B0 = field_on_points(arr, [[0, 0, 0]])["B_mT"].iloc[0]
    assert fm.homogeneity_ppm == pytest.approx((fine.max() - fine.min()) / B0 * 1e6, rel=1e-3)
    assert fm.center_field_mT == pytest.approx(B0, rel=1e-6)


# --------------------------------------------------------------------------- bad input


def _err(d) -> InputError:
    with pytest.raises(InputError) as ei:
        arrangement_from_dict(d, file="arr.json")
    assert ei.value.file == "arr.json"
    return ei.value


def test_overlapping_magnets():
    e = _err(
        {
            "magnets": [
                _cuboid((10, 10, 10), (20, 0, 0), (1, 0, 0)),
                _cuboid((10, 10, 10), (25, 3, 0), (1, 0, 0)),
            ]
        }
    )
    assert "overlap" in e.message
    assert e.key == "magnets[1].position_mm"


def test_touching_magnets_are_fine():
    arr = _arr(
        _cuboid((10, 10, 10), (20, 0, 0), (1, 0, 0)), _cuboid((10, 10, 10), (30, 0, 0), (1, 0, 0))
    )
    assert len(arr.magnets) == 2


def test_overlap_with_a_cylinder():
    e = _err(
        {
            "magnets": [
                _cuboid((10, 10, 10), (20, 0, 0), (1, 0, 0)),
                _cylinder(8, 8, (0, 0, 1), (27, 0, 0), (0, 0, 1)),
            ]
        }
    )
    assert "overlap" in e.message


@pytest.mark.parametrize(
    ("Br", "words"), [(0.0, "without remanence"), (1320.0, "looks like mT"), (-1.2, "remanence")]
)
def test_bad_remanence(Br, words):
    e = _err({"magnets": [_cuboid((10, 10, 10), (20, 0, 0), (1, 0, 0), Br=Br)]})
    assert e.key == "magnets[0].remanence_T"
    assert words in e.message
    assert "T" in e.expected


def test_metres_given_as_mm():
    # the SI's four-magnet array typed in metres: a 1000x too small array
    mags = [_cuboid((0.014, 0.014, 0.015), (s * 0.026, 0, 0), (1, 0, 0)) for s in (-1, 1)]
    e = _err({"magnets": mags})
    assert "metres" in e.message
    assert e.key.startswith("magnets[")
    assert "mm" in e.expected


def test_unknown_shape_and_missing_keys():
    e = _err({"magnets": [dict(_cuboid((1, 1, 1), (5, 0, 0), (1, 0, 0)), shape="sphere")]})
    assert e.key == "magnets[0].shape"
    assert "cuboid" in e.expected
    d = _cuboid((10, 10, 10), (20, 0, 0), (1, 0, 0))
    del d["remanence_T"]
    e = _err({"magnets": [d]})
    assert e.key == "magnets[0].remanence_T"
    assert e.message == "missing"
    assert "tesla" in e.expected
    d = _cuboid((10, 10, 10), (20, 0, 0), (1, 0, 0))
    del d["dimensions_mm"]
    assert _err({"magnets": [d]}).key == "magnets[0].dimensions_mm"
    e = _err(
        {
            "magnets": [
                dict(_cylinder(5, 5, (0, 0, 1), (20, 0, 0), (0, 0, 1)), dimensions_mm=[1, 1, 1])
            ]
        }
    )
    assert e.key == "magnets[0]"
    assert "cylinder" in e.expected
    assert _err({"magnets": []}).key == "magnets"
    assert _err({"magnet": []}).key == "magnets"


def test_zero_direction_and_origin_inside():
    e = _err({"magnets": [_cuboid((10, 10, 10), (20, 0, 0), (0, 0, 0))]})
    assert e.key == "magnets[0].magnetization_direction"
    e = _err({"magnets": [_cuboid((10, 10, 10), (2, 0, 0), (1, 0, 0))]})
    assert "inside" in e.message
    assert e.key == "magnets[0].position_mm"


def test_region_cutting_a_magnet_and_bead_inside_a_magnet():
    arr = _arr(_cuboid((10, 10, 10), (6, 0, 0), (1, 0, 0)))
    with pytest.raises(InputError, match="cuts magnet"):
        homogeneity(arr, region_mm=4.0)
    with pytest.raises(InputError, match="inside"):
        field_gradient(arr, (6, 0, 0))


def test_high_remanence_is_a_warning():
    arr = _arr(_cuboid((10, 10, 10), (20, 0, 0), (1, 0, 0), Br=1.8))
    assert any("commercial" in w for w in arr.warnings)
