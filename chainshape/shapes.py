"""One shape classifier for every chain: contours, simulated chains, comparisons, sweeps.

A chain is an ordered sequence of points in the plane, um: a densely sampled centre line
(``chainshape contour``) or the bead centres (the simulator's ``contours.csv``). The field lies
at ``field_angle_deg`` (counter-clockwise from +x); the undeformed chain axis is perpendicular
to it. Every threshold is relative to the bead diameter d (or an angle), so that the same chain
gets the same class whatever its sampling, position, orientation or direction of traversal.

Measures
--------
``psi_deg``
    Angle of the end-to-end vector to the undeformed axis, folded into (-90, 90].
``max_deflection_um``
    Largest distance of a point from the end-to-end chord.
``n_lobes``
    Runs of one sign of the signed deflection u(s) from the chord whose peak |u| exceeds the
    deflection tolerance, counted when the sign alternates.
``turning_deg``
    Range of the unwrapped tangent angle along the chain.
``end_to_end_um``, ``length_um`` (sum of the point-to-point distances).
``max_gap_um``, ``n_pieces``
    Surface-to-surface gap between consecutive points taken as bead centres
    (distance - d), and 1 + the number of gaps over ``GAP_TOL_D * d``. A dense centre line
    (point spacing < d) has no gaps.

Classes (first rule that applies)
---------------------------------
``broken``
    ``n_pieces > 1``: a gap between consecutive beads over ``GAP_TOL_D`` = 0.2 d.
``hairpin``
    ``turning_deg > HAIRPIN_TURNING_DEG`` (120) and end-to-end under ``HAIRPIN_END_TO_END``
    (0.5) x the length.
``straight`` / ``rotated``
    ``max_deflection_um <= DEFLECTION_TOL_D * d`` (0.15 d = 0.22 um at d = 1.48 um: just
    above the 0.2 um the contour extractor used for chains under 20 um, whose straight test
    chains it separates from their first buckles; the simulator's d / 2 let a visibly bent
    chain of 0.17 d pass as straight) and ``|psi|`` under / at least ``PSI_TOL_DEG`` (2 deg).
``s-shape``
    Two lobes (the odd shape of the minimal model, y = S x + M x^3).
``buckled``
    One lobe (a C-shaped bend) or three and more (an undulation).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from labframe.errors import InputError

__all__ = [
    "DEFLECTION_TOL_D",
    "GAP_TOL_D",
    "HAIRPIN_END_TO_END",
    "HAIRPIN_TURNING_DEG",
    "PSI_TOL_DEG",
    "SHAPE_CLASSES",
    "ShapeClass",
    "classify_shape",
    "decide",
]

SHAPE_CLASSES = ("straight", "rotated", "buckled", "s-shape", "hairpin", "broken")
DEFLECTION_TOL_D = 0.15  #: straight below this deflection, in bead diameters
PSI_TOL_DEG = 2.0  #: straight below this |psi|, degrees
GAP_TOL_D = 0.2  #: a bead-to-bead surface gap above this (in d) breaks the chain
HAIRPIN_TURNING_DEG = 120.0  #: hairpin: the tangent turns by more than this
HAIRPIN_END_TO_END = 0.5  #: hairpin: end-to-end under this fraction of the length


@dataclass(frozen=True)
class ShapeClass:
    """A chain's class and the measures it was decided from (see the module docstring)."""

    shape_class: str
    psi_deg: float
    max_deflection_um: float
    n_lobes: int
    turning_deg: float
    end_to_end_um: float
    length_um: float
    max_gap_um: float
    n_pieces: int
    deflection_tolerance_um: float

    def __str__(self) -> str:
        return self.shape_class

    def as_dict(self) -> dict:
        """The class and measures as a plain dict (units in the keys)."""
        return asdict(self)


def _lobes(u: np.ndarray, tol: float) -> int:
    """Runs of one sign of ``u`` whose peak exceeds ``tol``, counted when the sign alternates."""
    sign = np.sign(u)
    n, last, i = 0, 0.0, 0
    while i < u.size:
        j = i
        while j + 1 < u.size and sign[j + 1] == sign[i]:
            j += 1
        if sign[i] != 0 and np.max(np.abs(u[i : j + 1])) > tol and sign[i] != last:
            n += 1
            last = sign[i]
        i = j + 1
    return n


def decide(
    *,
    psi_deg: float,
    max_deflection_um: float,
    n_lobes: int,
    turning_deg: float,
    end_to_end_um: float,
    length_um: float,
    n_pieces: int,
    deflection_tolerance_um: float,
    psi_tolerance_deg: float = PSI_TOL_DEG,
) -> str:
    """The class from the measures, by the rules of the module docstring."""
    if n_pieces > 1:
        return "broken"
    if turning_deg > HAIRPIN_TURNING_DEG and end_to_end_um < HAIRPIN_END_TO_END * length_um:
        return "hairpin"
    if max_deflection_um <= deflection_tolerance_um:
        return "straight" if abs(psi_deg) < psi_tolerance_deg else "rotated"
    return "s-shape" if n_lobes == 2 else "buckled"


def classify_shape(
    x_um,
    y_um,
    *,
    bead_diameter_um: float,
    field_angle_deg: float,
    deflection_tolerance_um: float | None = None,
    psi_tolerance_deg: float | None = None,
) -> ShapeClass:
    """Classify one chain (see the module docstring for the measures and thresholds).

    Parameters
    ----------
    x_um, y_um : (m,) array_like, um
        The chain's points in order along it (centre line or bead centres), m >= 2.
    bead_diameter_um : float
        Bead diameter d, um; the deflection and gap thresholds are multiples of it.
    field_angle_deg : float
        Field direction, degrees counter-clockwise from +x; the undeformed axis is
        perpendicular to it (``field_angle_deg - 90``).
    deflection_tolerance_um, psi_tolerance_deg : float, optional
        Explicit overrides of ``DEFLECTION_TOL_D * d`` and ``PSI_TOL_DEG`` (a user's choice,
        recorded by the caller); default the shared thresholds, which every command uses.

    Returns
    -------
    ShapeClass
        The class (``str()`` of it) and the measures used.
    """
    x = np.asarray(x_um, dtype=float).ravel()
    y = np.asarray(y_um, dtype=float).ravel()
    d = float(bead_diameter_um)
    if not (np.isfinite(d) and d > 0):
        raise InputError(
            f"bead diameter {bead_diameter_um!r} um", key="bead_diameter_um", expected="> 0 um"
        )
    if x.size != y.size or x.size < 2 or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise InputError(
            f"{x.size} x and {y.size} y coordinates", key="contour", expected=">= 2 finite points"
        )
    # rotate into the chain frame: x along the undeformed axis, y along the field
    phi = math.radians(field_angle_deg - 90.0)
    c, s = math.cos(phi), math.sin(phi)
    P = np.column_stack([c * x + s * y, -s * x + c * y])
    seg = np.hypot(*np.diff(P, axis=0).T)
    length = float(seg.sum())
    e = P[-1] - P[0]
    e2e = float(np.hypot(*e))
    psi = math.degrees(math.atan2(e[1], e[0]))
    psi = (psi + 90.0) % 180.0 - 90.0
    if psi == -90.0:
        psi = 90.0
    t = e / e2e if e2e > 0 else np.array([1.0, 0.0])
    rel = P - P[0]
    u = rel @ np.array([-t[1], t[0]])  # signed distance from the chord
    tol = (
        DEFLECTION_TOL_D * d if deflection_tolerance_um is None else float(deflection_tolerance_um)
    )
    psi_tol = PSI_TOL_DEG if psi_tolerance_deg is None else float(psi_tolerance_deg)
    tangent = np.gradient(P, axis=0) if len(P) > 2 else np.diff(P, axis=0)
    theta = np.unwrap(np.arctan2(tangent[:, 1], tangent[:, 0]))
    gaps = seg - d
    n_pieces = 1 + int(np.sum(gaps > GAP_TOL_D * d))
    measures = dict(
        psi_deg=float(psi),
        max_deflection_um=float(np.max(np.abs(u))),
        n_lobes=_lobes(u, tol),
        turning_deg=float(np.degrees(theta.max() - theta.min())),
        end_to_end_um=e2e,
        length_um=length,
        n_pieces=n_pieces,
        deflection_tolerance_um=tol,
    )
    return ShapeClass(
        shape_class=decide(**measures, psi_tolerance_deg=psi_tol),
        max_gap_um=float(gaps.max()),
        **measures,
    )
