"""Issue 11 point 5: one shape classifier for the contour extractor, the simulator's chain
tables, compare and sweep.

The same bead-centre coordinates go through every path; each must give the expected class
(an analytic shape whose class is unambiguous: its deflection is far from the 0.15 d
threshold, its |psi| far from 2 deg) and all paths the same class, at several field angles.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest

from chainshape.contour.measure import chain_frame, measure_chain, orient_centerline
from chainshape.pipeline.compare import shape_metrics
from chainshape.pipeline.sweep import classify_shape as sweep_classify
from chainshape.shapes import DEFLECTION_TOL_D, SHAPE_CLASSES, classify_shape
from chainshape.sim.frame import chain_tables

D = 1.48  # bead diameter, um


def _beads_along(x, y, n_beads, *, centred=False):
    """Bead centres spaced by d in arc length along a dense curve (x, y), from its start or
    centred on its arc-length middle."""
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    sk = np.arange(n_beads) * D
    if centred:
        sk = sk - sk[-1] / 2 + s[-1] / 2
    assert sk[0] >= 0
    assert sk[-1] <= s[-1] + 1e-9
    return np.column_stack([np.interp(sk, s, x), np.interp(sk, s, y)])


def _family():
    """name -> (bead centres in the chain frame (x the undeformed axis), expected class)."""
    t = np.linspace(0.0, 40.0, 40001)
    out = {}
    out["straight"] = (_beads_along(t, 0 * t, 12), "straight")
    a = math.radians(20.0)
    out["rotated"] = (_beads_along(t * math.cos(a), t * math.sin(a), 12), "rotated")
    # C bend with a peak deflection of ~0.35 d: above the 0.15 d threshold. The old simulator
    # rule (deflection > d / 2) called it straight, the old contour rule (> 0.2 um) buckled.
    L = 11 * D
    out["slight bend"] = (_beads_along(t, 0.35 * D * np.sin(np.pi * t / L), 12), "buckled")
    out["undulation"] = (_beads_along(t, 1.2 * np.sin(2 * np.pi * t / (4 * D)), 16), "buckled")
    # the minimal model's odd cubic, centred: two lobes about the chord (s-shape; the old
    # simulator rule called it buckled)
    xc = np.linspace(-8.0, 8.0, 40001)
    out["s-shape"] = (_beads_along(xc, 0.1 * xc + 0.01 * xc**3, 13, centred=True), "s-shape")
    # hairpin: two 6-bead arms joined by a semicircle of radius 2 um
    th = np.linspace(-np.pi / 2, np.pi / 2, 4001)
    arm = np.linspace(10.0, 0.0, 4001)[:-1]
    hx = np.concatenate([-arm, 2.0 * np.cos(th), -arm[::-1]])
    hy = np.concatenate([-2.0 + 0 * arm, 2.0 * np.sin(th), 2.0 + 0 * arm])
    out["hairpin"] = (_beads_along(hx, hy, 18), "hairpin")
    # broken: a gap of 0.5 d (> 0.2 d) between beads 5 and 6 of a straight chain
    b = np.column_stack([np.arange(12) * D, np.zeros(12)])
    b[6:, 0] += 0.5 * D
    out["broken"] = (b, "broken")
    return out


FAMILY = _family()


def _rotate(xy, deg):
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return xy @ np.array([[c, -s], [s, c]]).T


def _contour_path(xy, field_angle_deg):
    P = np.column_stack([xy, np.zeros(len(xy))])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    f = math.radians(field_angle_deg)
    fr = chain_frame(P, s, field_direction=np.array([math.cos(f), math.sin(f), 0.0]))
    P, s, _ = orient_centerline(P, s, fr)
    row, _ = measure_chain(P, s, fr, bead_diameter_um=D)
    return row["shape_class"]


def _sim_path(xy, field_angle_deg):
    system = SimpleNamespace(
        length_unit_um=1.0,
        bead_diameter=D,
        n_chains=1,
        body_chain=np.zeros(len(xy), dtype=int),
        body_bead=np.arange(len(xy)),
        body_positions=np.asarray(xy, dtype=float),
    )
    _, chains = chain_tables(system, field_angle_deg=field_angle_deg)
    return chains["shape_class"].iloc[0]


def _sweep_path(xy, field_angle_deg):
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    df = pd.DataFrame({"chain": 0, "s_um": s, "x_um": xy[:, 0], "y_um": xy[:, 1]})
    return sweep_classify(df, bead_diameter_um=D, field_angle_deg=field_angle_deg)["shape_class"]


def _compare_path(xy, field_angle_deg):
    return shape_metrics(xy, field_angle_deg=field_angle_deg, bead_diameter_um=D)["shape_class"]


@pytest.mark.parametrize("field_angle_deg", [90.0, 33.0, -120.0])
@pytest.mark.parametrize("name", list(FAMILY))
def test_every_path_gives_the_same_expected_class(name, field_angle_deg):
    xy0, expected = FAMILY[name]
    # the picture rotated with the field: the chain keeps its shape relative to the field
    xy = _rotate(xy0, field_angle_deg - 90.0)
    got = {
        "classifier": classify_shape(
            xy[:, 0], xy[:, 1], bead_diameter_um=D, field_angle_deg=field_angle_deg
        ).shape_class,
        "contour": _contour_path(xy, field_angle_deg),
        "simulator": _sim_path(xy, field_angle_deg),
        "sweep": _sweep_path(xy, field_angle_deg),
        "compare": _compare_path(xy, field_angle_deg),
        "reversed": classify_shape(
            xy[::-1, 0], xy[::-1, 1], bead_diameter_um=D, field_angle_deg=field_angle_deg
        ).shape_class,
    }
    assert set(got.values()) == {expected}, got


def test_thresholds_are_relative_to_the_bead_diameter():
    # the same bend in units of d is classified the same at any bead size
    t = np.linspace(0, 1, 401)
    for d in (0.4, 1.48, 4.5):
        x = 12 * d * t
        for frac, cls in (
            (0.8 * DEFLECTION_TOL_D, "straight"),
            (1.3 * DEFLECTION_TOL_D, "buckled"),
        ):
            y = frac * d * np.sin(np.pi * t)
            got = classify_shape(x, y, bead_diameter_um=d, field_angle_deg=90.0)
            assert got.shape_class == cls, (d, frac, got)
            # measures come back with the class (exact chord distance of the sampled sine peak)
            assert got.max_deflection_um == pytest.approx(frac * d, rel=1e-9)


def test_measures_and_classes_are_documented_values():
    got = classify_shape(*FAMILY["s-shape"][0].T, bead_diameter_um=D, field_angle_deg=90.0)
    assert got.n_lobes == 2
    assert str(got) == "s-shape"
    assert set(got.as_dict()) >= {"psi_deg", "max_deflection_um", "n_lobes", "turning_deg"}
    assert set(SHAPE_CLASSES) == {"straight", "rotated", "buckled", "s-shape", "hairpin", "broken"}
