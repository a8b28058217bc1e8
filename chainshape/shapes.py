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
    Range of the unwrapped tangent angle along the chain (reported; no rule uses it).
``end_to_end_um``, ``length_um`` (sum of the point-to-point distances; reported).
``fold_contact_d``
    :func:`fold_contact`: the closest approach, in d, of two points of the chain at least
    ``FOLD_ALONG_D`` (1.75) d apart along it (arc length); inf when no two points are that far
    apart. For bead centres that is the closest pair with ``|i - j| >= 2``: i and i + 2 are
    >= 1.75 d apart along the chain while the overlaps stay under 12.5 % (a chain that holds
    has < 5 %), and neighbours never make a contact (they are 1.75 d apart along the chain only
    when their bond is that long, and then as far apart in space). For a dense centre line, 1.75 d keeps a bend from
    touching itself: a circular arc of radius R has chords 2 R sin(1.75 d / 2R) >= 1.2 d for
    every R >= 0.61 d (arms 1.22 d apart), so only arms that do come within ~1.2 d count.
    Near 1.2 d, where the rule decides, the value is the arms' spacing for either sampling
    (to < 0.01 d); for a wider bend it is a chord across the bend itself, shorter than the
    arms' spacing and a little longer for bead centres (i, i + 2 ~2 d along) than for a dense
    line (a U of radius 1.35 d: 1.82 d from its beads, 1.63 d from its centre line).
``max_gap_um``, ``n_pieces``
    Surface-to-surface gap between consecutive points taken as bead centres
    (distance - d), and 1 + the number of gaps over ``GAP_TOL_D * d``. A dense centre line
    (point spacing < d) has no gaps.

Classes (first rule that applies)
---------------------------------
``broken``
    ``n_pieces > 1``: a gap between consecutive beads over ``GAP_TOL_D`` = 0.2 d. Why this
    value and not another: see "The break rule" below.
``hairpin``
    ``fold_contact_d < FOLD_DISTANCE_D`` (1.2): the chain is folded onto itself, two parts of
    it in contact. This is the fold the paper's gel chains do not show (SI: they "do not fold
    back onto themselves") and the one the simulator's chains take when the hard core gives
    way (head-to-tail pairs at 0.76-0.84 d, issue 10). 1.2 d is the simulator's own criterion
    (:func:`chainshape.sim.regime.chain_integrity` calls :func:`fold_contact`), with which the
    holding map (``chainshape/sim/data/holding_map.json``) was measured: a pair of beads with a
    surface gap under 0.2 d is in contact by the same measure that keeps a chain in one piece.
    A deep U whose arms stay apart (the demo's 216 mT chain: arms ~2.8 d apart, closest fold
    approach 1.71 d) is not a hairpin but ``buckled``, however far the tangent turns or the
    ends come together (the earlier rule, turning > 120 deg and end-to-end < 0.5 L, called it
    a hairpin). A single sharp turn is not a fold either: at a bead, three beads in a row touch
    across (i - 1 and i + 1 within 1.2 d) only when the chain turns by more than 106 deg there,
    and then the contact rule sees it; the simulator's former extra rule (a bond-to-bond turn
    over 90 deg) is dropped, as it has no meaning for a dense centre line and decided no
    probe of the holding map.
``straight`` / ``rotated``
    ``max_deflection_um <= DEFLECTION_TOL_D * d`` (0.15 d = 0.22 um at d = 1.48 um: just
    above the 0.2 um the contour extractor used for chains under 20 um, whose straight test
    chains it separates from their first buckles; the simulator's d / 2 let a visibly bent
    chain of 0.17 d pass as straight) and ``|psi|`` under / at least ``PSI_TOL_DEG`` (2 deg).
``s-shape``
    Two lobes (the odd shape of the minimal model, y = S x + M x^3).
``buckled``
    One lobe (a C-shaped bend, a deep U) or three and more (an undulation).

The break rule
--------------
For bead centres, ``broken`` means two consecutive beads out of contact, with the one contact
distance of this module: centres within ``1 + GAP_TOL_D`` = ``FOLD_DISTANCE_D`` = 1.2 d touch
(a surface gap under 0.2 d), for the break as for the fold, so that "in one piece" and "folded
onto itself" are read off the same pairs the same way. The value is kept, not tuned, because
measured gaps show no natural cut between a buckled and a broken chain (issue 10, examined
2026-12-17):

* the buckled 40-bead chain of ``benchmarks/sim_paper_301x151.py`` (stiff layer) has 29 bonds
  in contact (gaps -0.033..-0.008 d) and 10 open by 0.20-0.23 d, unchanged from step 30 000 to
  55 000; the 12-bead ``paper_216mT_small.json`` chain (CI run) has 9 in contact and 2 open by
  0.15 and 0.17 d (one piece, narrowly);
* a converged soft-layer breakup (``soft_breakup_small.json``, dt = 2.5e-4) has open gaps of
  0.23-0.40 d, also held there by the gel; the 216 mT soft run 0.58-0.80 d, still growing;
* so the two overlap at 0.23 d: a threshold between them would be tuned to these runs; and
  the chain's own gap distribution does not help (both are bimodal: contacts, open gaps).

The physics of the open gaps is the same in all four: every open bond lies in the dipoles'
repulsive sector (68-89 deg from the field in the stiff runs, 58-85 deg in the soft ones; the
radial pair force of two parallel dipoles pushes them apart beyond arccos(1 / sqrt 3) =
54.7 deg), every closed one in the attractive sector (7-40 deg). How far such a bond opens is set by the gel that holds the
pieces in line, not by a property of the chain, so for bead centres a crest held open by more
than 0.2 d is out of contact and reads ``broken``; the buckling stays in the measures
(``max_deflection_um``, ``n_lobes``), which are reported with every class. A dense centre line
(``chainshape contour``) has no gaps: there a chain is broken when the extractor finds
separate objects, which the optical resolution decides (a 0.2 d = 0.3 um gap at d = 1.48 um is
at the confocal limit), so an image and a simulation of the same chain can disagree for open
gaps of ~0.2-0.3 d.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from labframe.errors import InputError

__all__ = [
    "DEFLECTION_TOL_D",
    "FOLD_ALONG_D",
    "FOLD_DISTANCE_D",
    "GAP_TOL_D",
    "PSI_TOL_DEG",
    "SHAPE_CLASSES",
    "ShapeClass",
    "classify_shape",
    "decide",
    "fold_contact",
]

SHAPE_CLASSES = ("straight", "rotated", "buckled", "s-shape", "hairpin", "broken")
DEFLECTION_TOL_D = 0.15  #: straight below this deflection, in bead diameters
PSI_TOL_DEG = 2.0  #: straight below this |psi|, degrees
GAP_TOL_D = 0.2  #: a bead-to-bead surface gap above this (in d) breaks the chain
FOLD_DISTANCE_D = 1.2  #: hairpin: two parts of the chain closer than this (in d) touch
FOLD_ALONG_D = 1.75  #: ... when at least this far apart along the chain (in d)
FOLD_STEP_D = 0.02  #: a dense centre line is thinned to points this far apart (in d) for it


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
    fold_contact_d: float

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


def fold_contact(x_um, y_um, *, bead_diameter_um: float) -> float:
    """Closest approach of two parts of a chain, in bead diameters.

    The smallest distance between two points of the chain that lie at least
    ``FOLD_ALONG_D`` d apart along it (arc length through the points in order); for bead
    centres that is the closest pair with ``|i - j| >= 2`` (module docstring). A centre line
    sampled more densely than ``FOLD_STEP_D`` d (0.02) is thinned to that step first (its own
    points, none interpolated), which changes the result by less than 0.02 d. The chain is
    folded onto itself (a hairpin) when this is under ``FOLD_DISTANCE_D``.

    Parameters
    ----------
    x_um, y_um : (m,) array_like, um
        The chain's points in order (a dense centre line or the bead centres).
    bead_diameter_um : float
        Bead diameter d, um.

    Returns
    -------
    float
        The closest approach in d; ``inf`` when no two points are ``FOLD_ALONG_D`` d apart
        along the chain (a chain shorter than that cannot touch itself).
    """
    P = np.column_stack(
        [np.asarray(x_um, dtype=float).ravel(), np.asarray(y_um, dtype=float).ravel()]
    )
    d = float(bead_diameter_um)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(P, axis=0).T))]) / d
    # a dense centre line is thinned to points >= FOLD_STEP_D apart along it (bead centres,
    # ~1 d apart, are all kept): the pairs are O(m^2), and the closest approach moves by less
    # than the step (by ~step^2 / (8 x 1.2 d) for two parallel arms)
    _, keep = np.unique(np.floor(s / FOLD_STEP_D), return_index=True)
    keep = np.union1d(keep, [len(s) - 1])
    P, s = P[keep], s[keep]
    best = math.inf
    # rows in blocks: a dense centre line of thousands of points stays within a few MB
    x, y = P[:, 0], P[:, 1]
    for a in range(0, len(P), 512):
        b = min(a + 512, len(P))
        # dx^2 + dy^2 as two arrays (a sum over a trailing axis of 2 is slow; the same values)
        r2 = (x[a:b, None] - x[None, :]) ** 2 + (y[a:b, None] - y[None, :]) ** 2
        far = np.abs(s[a:b, None] - s[None, :]) >= FOLD_ALONG_D
        if far.any():
            best = min(best, float(np.sqrt(r2[far].min())) / d)
    return best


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
    fold_contact_d: float,
    psi_tolerance_deg: float = PSI_TOL_DEG,
) -> str:
    """The class from the measures, by the rules of the module docstring.

    ``turning_deg``, ``end_to_end_um`` and ``length_um`` are accepted (they travel with the
    measures) but decide nothing; ``fold_contact_d`` is :func:`fold_contact`.
    """
    if n_pieces > 1:
        return "broken"
    if fold_contact_d < FOLD_DISTANCE_D:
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
        fold_contact_d=fold_contact(P[:, 0], P[:, 1], bead_diameter_um=d),
    )
    return ShapeClass(
        shape_class=decide(**measures, psi_tolerance_deg=psi_tol),
        max_gap_um=float(gaps.max()),
        **measures,
    )
