"""calib.magnet_arrays: Halbach rings against the ideal Halbach cylinder, the SI's four-magnet
array (Fig. S6) and the shipped 32-magnet reconstruction (Fig. S5's ~216 mT)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from calib.magnet_arrays import (
    SI_REMANENCE_T,
    center_field_vs_separation,
    four_magnet_array,
    halbach32_reconstruction,
    halbach_ring,
    ideal_halbach_field_T,
    save_arrangement,
    separation_for_field,
)
from calib.magnets import example_path, homogeneity, read_arrangement
from labframe.errors import InputError

BR = SI_REMANENCE_T


def _center_T(arr) -> np.ndarray:
    return arr.field_T(np.zeros((1, 3)))[0]


@pytest.mark.parametrize("k", [4, 8, 16])
def test_sinc_factor_holds_for_annular_sectors(k):
    """The formula B = Br ln(Ro/Ri) sin(2 pi/k)/(2 pi/k) is exact at the centre of an infinitely
    long ring of k annular sectors, each magnetised along its mid-angle's Halbach direction
    (Halbach 1980). Checked with long magpylib cylinder segments; the finite length L removes
    at most ~ (Ro / L)^2 of the field."""
    import magpylib

    Ri, Ro, L = 10.0, 20.0, 2000.0
    srcs = []
    for j in range(k):
        th = 360.0 * j / k
        phi = 2 * math.radians(th)
        srcs.append(
            magpylib.magnet.CylinderSegment(
                polarization=(BR * math.cos(phi), BR * math.sin(phi), 0),
                dimension=(Ri * 1e-3, Ro * 1e-3, L * 1e-3, th - 180 / k, th + 180 / k),
            )
        )
    B = magpylib.getB(srcs, (0, 0, 0), sumup=True)
    assert B[0] == pytest.approx(ideal_halbach_field_T(BR, Ri, Ro, k), rel=(Ro / L) ** 2)
    assert abs(B[1]) < 1e-9


@pytest.mark.parametrize("k", [32, 64])
@pytest.mark.parametrize("t_mm", [2.0, 0.5])
def test_cuboid_ring_approaches_the_ideal_halbach_cylinder(k, t_mm):
    """k cuboids of radial depth t = Ro - Ri and width w = 2 Ri tan(pi/k) (neighbours touch at
    their inner edges), body x radial (our generator, orientation="radial"), very long.

    Derived here: at radius r the cuboids cover a fraction (Ri / r) tan(pi/k)/(pi/k) of the
    circle, so for large k the 2D centre field is B = Br (1 - Ri/Ro) sinc(2 pi/k), up to terms
    of relative order (pi/k)^2 (the cuboids are not sectors) and (Ro/L)^2 (ends). It tends to the
    ideal Halbach cylinder Br ln(Ro/Ri) sinc(2 pi/k) as the magnets fill the ring (t/Ri -> 0):
    (1 - Ri/Ro) / ln(Ro/Ri) = 1 - t/(2 Ri) + O((t/Ri)^2).
    """
    Ri = 10.0
    Ro = Ri + t_mm
    L = 80 * Ro
    w = 2 * Ri * math.tan(math.pi / k)
    arr = halbach_ring(Ri + t_mm / 2, k, (t_mm, w, L), remanence_T=BR, orientation="radial")
    B = _center_T(arr)
    a = 2 * math.pi / k
    predicted = BR * (1 - Ri / Ro) * math.sin(a) / a
    assert B[0] == pytest.approx(predicted, rel=(math.pi / k) ** 2 + (Ro / L) ** 2)
    assert abs(B[1]) < 1e-9 * B[0]
    ratio = B[0] / ideal_halbach_field_T(BR, Ri, Ro, k)
    x = t_mm / Ri
    # 1 - t/(2 Ri) with its O(x^2) remainder (the next term is + x^2 / 12 ... bounded by x^2)
    assert ratio == pytest.approx(1 - x / 2, abs=x**2 + (math.pi / k) ** 2)


def test_ring_field_points_along_x_and_overlap_is_refused():
    arr = halbach_ring(40.0, 8, (14, 14, 15))
    B = _center_T(arr)
    assert B[0] > 0
    assert abs(B[1]) < 1e-12
    assert abs(B[2]) < 1e-12
    with pytest.raises(InputError, match="overlap"):
        halbach_ring(15.0, 16, (14, 14, 15))


SEPARATIONS_MM = np.array([16, 20, 25, 30, 35, 40, 50, 60, 80, 100, 150, 200, 300.0])


def test_four_magnet_array_curve_is_monotone_and_spans_0_to_100_mT():
    c = center_field_vs_separation(SEPARATIONS_MM)
    B = c["B_center_mT"].to_numpy()
    assert np.all(np.diff(B) < 0)
    # SI: 0 to 101 mT by changing the separation; with 14 x 14 x 15 mm^3, 1.32 T magnets the
    # curve passes 101 mT at a gap of a few cm and falls below 1 mT at 30 cm
    assert B[0] > 101 > B[-1]
    assert B[-1] < 1.0
    s101 = separation_for_field(101.0)
    assert 20 < s101 < 60
    # the inverse is the exact root of the forward curve
    assert center_field_vs_separation([s101])["B_center_mT"].iloc[0] == pytest.approx(101, abs=1e-6)
    np.testing.assert_allclose(separation_for_field(B[2:6]), SEPARATIONS_MM[2:6], atol=1e-6)
    # far apart, the four magnets act as dipoles: B(s) ~ s^-3
    s1, s2 = 1000.0, 2000.0
    b1, b2 = center_field_vs_separation([s1, s2])["B_center_mT"]
    assert math.log(b1 / b2) / math.log(s2 / s1) == pytest.approx(3.0, abs=0.1)


def test_four_magnet_homogeneity_is_of_order_1e3_ppm():
    s101 = separation_for_field(101.0)
    fm = homogeneity(four_magnet_array(s101))
    # SI: ~4000 ppm over the central 2 mm^2 (measured); the ideal array gives the same order
    assert 300 < fm.homogeneity_ppm < 10000
    # calib.field takes B0 from a quadratic fit over the square: the quartic term (~(side/gap)^4)
    # shifts it by ~1e-6
    assert fm.center_field_mT == pytest.approx(101, rel=1e-5)


def test_four_magnet_bad_input():
    with pytest.raises(InputError, match="overlap"):
        four_magnet_array(10.0)  # below the 14 mm edge the corners collide
    with pytest.raises(InputError, match="outside"):
        separation_for_field(5000.0)


def test_shipped_32_magnet_reconstruction():
    arr = read_arrangement(example_path("halbach32_reconstruction"))
    assert arr.reconstruction
    assert "RECONSTRUCTION" in arr.description
    assert len(arr.magnets) == 32
    sizes = sorted({m.dimensions_mm for m in arr.magnets})
    assert sizes == [(8.0, 8.0, 15.0), (14.0, 14.0, 15.0)]  # SI 2.4's two magnet sizes
    assert {m.remanence_T for m in arr.magnets} == {1.32}
    fm = homogeneity(arr)
    # SI 2.4: ~216 mT at the centre (Fig. S5); the radii were chosen to give it to 1 %
    assert fm.center_field_mT == pytest.approx(216.0, rel=0.01)
    # SI: ~2000 ppm measured over the central 2 mm^2; the ideal layout: same order
    assert 300 < fm.homogeneity_ppm < 5000
    # the file is what the generator writes
    assert arr.to_dict()["magnets"] == halbach32_reconstruction().to_dict()["magnets"]


def test_shipped_four_magnet_example_and_save_roundtrip(tmp_path):
    arr = read_arrangement(example_path("four_magnet_array"))
    assert arr.generator["name"] == "four_magnet_array"
    p = tmp_path / "f.json"
    save_arrangement(four_magnet_array(45.0), p)
    back = read_arrangement(p)
    assert json.loads(p.read_text())["schema"] == "softgel-toolkit/magnet-arrangement/1"
    np.testing.assert_allclose(_center_T(back), _center_T(four_magnet_array(45.0)), rtol=1e-14)
