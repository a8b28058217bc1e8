"""Per-chain measures: chain frame, rotation angle psi, deflection, curvature, undulation,
shape class.

Chain frame
-----------
x is the undeformed chain axis, y the field direction (made orthogonal to x), z = x cross y; the
origin is the middle of the centre line (by arc length). The undeformed axis is given, or taken
perpendicular to a given field within the image plane, or (neither given) the chain's own
principal axis, in which case psi is 0 by construction and only the shape measures mean
something. :func:`orient_centerline` reverses a centre line that runs towards -x.

psi
---
The angle of the end-to-end vector (first to last bead centre) to the undeformed axis, degrees,
positive towards the field direction: ``psi = atan2(e . y, e . x)``, in [-90, 90]. This is the
rotation angle of the minimal model (y = S x with S = tan psi).

Deflection and undulation
-------------------------
The signed deflection u(s) is the distance of the centre line from the end-to-end chord, in the
frame's xy plane. ``max_deflection_um`` is max |u|. The undulation wavelength and amplitude come
from a least-squares fit u(s) ~ a sin(2 pi s / lambda) + b cos(2 pi s / lambda) + c + e s over a
grid of wavelengths between 2 d and 2 L_c (then refined); amplitude = sqrt(a^2 + b^2).

Classes
-------
One classifier for contours and simulated chains, :func:`chainshape.shapes.classify_shape`, on
the centre line in the frame's xy plane (x the undeformed axis, y the field): ``straight``,
``rotated``, ``buckled``, ``s-shape``, ``hairpin`` (thresholds relative to the bead diameter;
see that module). ``n_lobes``, ``turning_deg`` and ``fold_contact_d`` (closest approach of two
parts of the centre line >= 1.75 d apart along it, in d: under 1.2 d it is a hairpin) are its
measures.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from chainshape.shapes import (
    DEFLECTION_TOL_D,
    FOLD_ALONG_D,
    FOLD_STEP_D,
    GAP_TOL_D,
    PSI_TOL_DEG,
    classify_shape,
    decide,
)

__all__ = [
    "ChainFrame",
    "chain_frame",
    "orient_centerline",
    "classify",
    "measure_chain",
    "undulation",
]

SHAPE_CLASSES = ("straight", "rotated", "buckled", "s-shape", "hairpin")
#: the measures written by _kernels.shape_measures, in its order
_SHAPE_MEASURES = (
    "psi_deg",
    "max_deflection_um",
    "n_lobes",
    "turning_deg",
    "end_to_end_um",
    "length_um",
    "n_pieces",
    "max_gap_um",
    "fold_contact_d",
)
_EZ = np.array([0.0, 0.0, 1.0])
_EZ.flags.writeable = False


@dataclass(frozen=True)
class ChainFrame:
    """Orthonormal chain frame: rows of ``axes`` are the unit vectors x, y, z in stack (x, y, z)
    coordinates; ``origin_um`` the chain middle; ``source`` how x was chosen."""

    origin_um: np.ndarray
    axes: np.ndarray
    source: str

    def to_frame(self, points_um: np.ndarray) -> np.ndarray:
        """(n, 3) stack coordinates, um -> (n, 3) frame coordinates, um."""
        return (np.asarray(points_um) - self.origin_um) @ self.axes.T


def _norm3(v: np.ndarray) -> float:
    """np.linalg.norm of a vector (the same sqrt(v . v)), without its overhead."""
    return math.sqrt(v.dot(v))


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / _norm3(v)


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross of two 3-vectors (the same products and differences)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def _interp_rows(x: float, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """``[np.interp(x, xp, fp[:, k]) for k ...]`` for increasing ``xp`` and finite values: the
    same bracket and the same slope formula (in double precision), one search for all columns."""
    j = int(np.searchsorted(xp, x, side="right")) - 1
    if j < 0:
        return fp[0].copy()
    if j >= xp.size - 1:
        return fp[-1].copy()
    x0, x1 = float(xp[j]), float(xp[j + 1])
    if x0 == x:
        return fp[j].copy()
    a, b = fp[j].tolist(), fp[j + 1].tolist()
    return np.array([(bk - ak) / (x1 - x0) * (x - x0) + ak for ak, bk in zip(a, b, strict=True)])


def _principal_axis(points: np.ndarray) -> np.ndarray:
    c = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    return vt[0]


def chain_frame(
    points_um: np.ndarray,
    s_um: np.ndarray,
    *,
    undeformed_axis: np.ndarray | None = None,
    field_direction: np.ndarray | None = None,
) -> ChainFrame:
    """The chain frame of a centre line (see the module docstring).

    Parameters
    ----------
    points_um : (m, 3) ndarray, um
        Centre line ``(x, y, z)``.
    s_um : (m,) ndarray, um
        Its arc length.
    undeformed_axis, field_direction : (3,) ndarray, optional
        Directions in stack coordinates (need not be unit vectors).
    """
    axes, source = _frame_axes(points_um, undeformed_axis, field_direction)
    return _frame_at_middle(points_um, s_um, axes, source)


def _frame_axes(points_um, undeformed_axis, field_direction) -> tuple[np.ndarray, str] | None:
    """The axes (rows x, y, z) and source of :func:`chain_frame`; ``points_um`` None: those
    that do not depend on the chain (an axis, or a field not along z, given), else None."""
    ez_img = _EZ
    if undeformed_axis is not None:
        ex = _unit(undeformed_axis)
        source = "given undeformed axis"
    elif field_direction is not None:
        f = _unit(field_direction)
        ex = _cross3(f, ez_img)
        if _norm3(ex) < 1e-6:
            if points_um is None:
                return None
            ex = _principal_axis(points_um)
            source = "principal axis (field along z)"
        else:
            ex = _unit(ex)
            source = "perpendicular to the field in the image plane"
    else:
        if points_um is None:
            return None
        ex = _principal_axis(points_um)
        source = "principal axis of the chain"
    if undeformed_axis is None and field_direction is None:
        # a principal axis has no sign: make it point towards +x (or +y)
        ref = np.array([1.0, 0.0, 0.0]) if abs(ex[0]) > 1e-9 else np.array([0.0, 1.0, 0.0])
        if np.dot(ex, ref) < 0:
            ex = -ex
    if field_direction is not None:
        fy = f if undeformed_axis is None else _unit(field_direction)
        ey = fy - np.dot(fy, ex) * ex
        if _norm3(ey) < 1e-6:
            ey = _cross3(ez_img, ex)
        ey = _unit(ey)
    else:
        ey = _cross3(ez_img, ex)
        ey = _unit(ey) if _norm3(ey) > 1e-6 else _unit(_cross3(ex, np.array([0.0, 1.0, 0.0])))
    ez = _cross3(ex, ey)
    axes = np.array([ex, ey, ez])
    if points_um is None:
        axes.flags.writeable = False  # shared by the chains of a frame
    return axes, source


def _frame_at_middle(points_um, s_um, axes: np.ndarray, source: str) -> ChainFrame:
    """The chain frame with these axes, its origin the middle of the centre line by arc length."""
    s = np.asarray(s_um, dtype=float)
    return ChainFrame(
        _interp_rows(0.5 * s[-1], s, np.asarray(points_um, dtype=float)), axes, source
    )


def orient_centerline(points_um: np.ndarray, s_um: np.ndarray, frame: ChainFrame):
    """Return ``(points, s, reversed)`` with the centre line running towards the frame's +x."""
    e = points_um[-1] - points_um[0]
    if np.dot(e, frame.axes[0]) >= 0:
        return points_um, s_um, False
    return points_um[::-1].copy(), (s_um[-1] - s_um[::-1]).copy(), True


def undulation(s_um: np.ndarray, u_um: np.ndarray, *, bead_diameter_um: float):
    """Dominant wavelength and amplitude of u(s), um (see the module docstring).

    Returns ``(wavelength_um, amplitude_um)``; NaN when fewer than 8 samples.
    """
    s = np.asarray(s_um, dtype=float)
    u = np.asarray(u_um, dtype=float)
    if s.size < 8 or s[-1] <= 0:
        return float("nan"), float("nan")
    L = s[-1]
    sc = (s - 0.5 * L) / L

    def fit(lam):
        k = 2 * np.pi / lam
        A = np.column_stack([np.sin(k * s), np.cos(k * s), np.ones_like(s), sc])
        coef, *_ = np.linalg.lstsq(A, u, rcond=None)
        r = u - A @ coef
        return float(r @ r), coef

    lo, hi = 2.0 * bead_diameter_um, 2.0 * L
    if hi <= lo:
        hi = lo * 1.01
    grid = np.geomspace(lo, hi, 120)
    # all grid wavelengths at once: normal equations of the 4-parameter linear fits
    k = 2 * np.pi / grid[:, None]
    ks = k * s
    A = np.empty((grid.size, 4, s.size))  # (G, 4, n): the design matrices, transposed
    np.sin(ks, out=A[:, 0])
    np.cos(ks, out=A[:, 1])
    A[:, 2] = 1.0
    A[:, 3] = sc
    AtA = A @ A.transpose(0, 2, 1)
    Atu = A @ u
    coef = np.linalg.solve(AtA + 1e-12 * np.eye(4), Atu[..., None])
    res = np.sum((u[None] - (coef.transpose(0, 2, 1) @ A)[:, 0]) ** 2, axis=1)
    i = int(np.argmin(res))
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)]
    if b > a:
        opt = minimize_scalar(
            lambda x: fit(x)[0], bounds=(a, b), method="bounded", options={"xatol": 1e-4 * L}
        )
        lam = float(opt.x)
    else:
        lam = float(grid[i])
    coef = fit(lam)[1]
    return lam, float(np.hypot(coef[0], coef[1]))


@functools.cache
def _numba_kernels():
    """:mod:`chainshape.contour._kernels`, imported on first use (numba's import, compilation)."""
    from chainshape.contour import _kernels

    return _kernels


def _geomspace(lo: float, hi: float, num: int) -> np.ndarray:
    """np.geomspace(lo, hi, num) for 0 < lo < hi, num >= 2 (the same steps: powers of 10 of
    the evenly spaced logarithms, the ends exact), without its overhead."""
    ls, le = np.log10(lo), np.log10(hi)
    y = np.arange(num, dtype=float)
    y *= (le - ls) / (num - 1)
    y += ls
    y[-1] = le
    r = np.power(10.0, y)
    r[0], r[-1] = lo, hi
    return r


def _undulation_numba(s_um: np.ndarray, u_um: np.ndarray, *, bead_diameter_um: float):
    """:func:`undulation` by :func:`chainshape.contour._kernels.undulation_fit` (the same grid
    and fits; a golden-section search to the same tolerance instead of SciPy's bounded Brent,
    so the wavelength agrees to ~1e-4 L; the reference decides where a normal matrix is
    singular)."""
    s = np.ascontiguousarray(s_um, dtype=float)
    u = np.ascontiguousarray(u_um, dtype=float)
    if s.size < 8 or s[-1] <= 0:
        return float("nan"), float("nan")
    L = s[-1]
    lo, hi = 2.0 * bead_diameter_um, 2.0 * L
    if hi <= lo:
        hi = lo * 1.01
    grid = _geomspace(lo, hi, 120)
    out = np.empty(2)
    if not _numba_kernels().undulation_fit(s, u, grid, 1e-4 * L, out, np.empty(grid.size)):
        return undulation(s, u, bead_diameter_um=bead_diameter_um)
    return float(out[0]), float(out[1])


def classify(
    *,
    max_deflection_um,
    psi_deg,
    n_lobes,
    turning_deg,
    end_to_end_um,
    centerline_length_um,
    tolerance_um,
    fold_contact_d,
    psi_tolerance_deg=PSI_TOL_DEG,
) -> str:
    """Shape class from the measures: :func:`chainshape.shapes.decide` for one piece
    (``fold_contact_d``: :func:`chainshape.shapes.fold_contact` of the centre line, in d)."""
    return decide(
        psi_deg=psi_deg,
        max_deflection_um=max_deflection_um,
        n_lobes=n_lobes,
        turning_deg=turning_deg,
        end_to_end_um=end_to_end_um,
        length_um=centerline_length_um,
        n_pieces=1,
        deflection_tolerance_um=tolerance_um,
        fold_contact_d=fold_contact_d,
        psi_tolerance_deg=psi_tolerance_deg,
    )


def measure_chain(
    points_um: np.ndarray,
    s_um: np.ndarray,
    frame: ChainFrame,
    *,
    bead_diameter_um: float,
    straight_tolerance_um: float | None = None,
    psi_tolerance_deg: float | None = None,
) -> tuple[dict, dict]:
    """Measures of one oriented centre line.

    The class is :func:`chainshape.shapes.classify_shape` of the centre line in the frame's xy
    plane; ``straight_tolerance_um`` / ``psi_tolerance_deg`` override its shared thresholds
    (default: 0.15 d and 2 deg, the same as for simulated chains).

    Returns
    -------
    row : dict
        Scalar measures (units in the keys).
    profiles : dict
        ``curvature_per_um`` (m,), ``deflection_um`` (m,) and ``frame_um`` (m, 3) along s.
    """
    return _measure(
        points_um,
        s_um,
        frame,
        bead_diameter_um=bead_diameter_um,
        straight_tolerance_um=straight_tolerance_um,
        psi_tolerance_deg=psi_tolerance_deg,
        engine="python",
    )


def _measure(
    points_um: np.ndarray,
    s_um: np.ndarray,
    frame: ChainFrame,
    *,
    bead_diameter_um: float,
    straight_tolerance_um: float | None,
    psi_tolerance_deg: float | None,
    engine: str,
) -> tuple[dict, dict]:
    """:func:`measure_chain` with the profiles, class measures and undulation by the numba
    kernels (``engine="numba"``) or NumPy and :func:`chainshape.shapes.classify_shape`
    (``"python"``, the reference; the same results to rounding)."""
    P = np.asarray(points_um, dtype=float)
    s = np.asarray(s_um, dtype=float)
    F = frame.to_frame(P)
    e = P[-1] - P[0]
    ef = frame.axes @ e
    e2e = _norm3(e)
    psi = float(np.degrees(np.arctan2(ef[1], ef[0])))
    Lc = float(s[-1])
    eh = e / e2e if e2e > 0 else frame.axes[0]
    cxy = np.array([ef[0], ef[1]]) / max(np.hypot(ef[0], ef[1]), 1e-12)
    d = float(bead_diameter_um)
    numba_path = engine == "numba" and P.shape[0] >= 2 and math.isfinite(d) and d > 0
    if numba_path:
        K = _numba_kernels()
        P = np.ascontiguousarray(P)
        u, kappa, c = np.empty(P.shape[0]), np.empty(P.shape[0]), np.empty(P.shape)
        o, om = np.empty(3), np.empty(9)
        tol = (
            DEFLECTION_TOL_D * d if straight_tolerance_um is None else float(straight_tolerance_um)
        )
        psi_tol = PSI_TOL_DEG if psi_tolerance_deg is None else float(psi_tolerance_deg)
        # frame y is the field direction: classify_shape's rotation is the identity
        args = (1.0, 0.0, d, tol, GAP_TOL_D, FOLD_ALONG_D, FOLD_STEP_D)
        if K.chain_measures(P, np.ascontiguousarray(s), F, eh, cxy, u, kappa, c, o, *args, om):
            max_defl, max_kappa, kappa_area = o.tolist()
            m = dict(zip(_SHAPE_MEASURES, om.tolist(), strict=True))
            del m["max_gap_um"]
            m["n_lobes"], m["n_pieces"] = int(m["n_lobes"]), int(m["n_pieces"])
            n_lobes, turning, fold = m["n_lobes"], m["turning_deg"], m["fold_contact_d"]
            shape = decide(**m, deflection_tolerance_um=tol, psi_tolerance_deg=psi_tol)
        else:  # non-finite points: the reference raises
            numba_path = False
    if not numba_path:
        # signed deflection from the chord in the frame xy plane; 3D distance for the maximum
        rel = P - P[0]
        perp = rel - np.outer(rel @ eh, eh)
        dist = np.linalg.norm(perp, axis=1)
        Fr = F - F[0]
        u = Fr[:, 0] * (-cxy[1]) + Fr[:, 1] * cxy[0]
        # curvature (3D)
        ds = np.gradient(s)
        d1 = np.gradient(P, axis=0) / ds[:, None]
        d2 = np.gradient(d1, axis=0) / ds[:, None]
        sp = np.linalg.norm(d1, axis=1)
        kappa = np.linalg.norm(np.cross(d1, d2), axis=1) / np.maximum(sp, 1e-12) ** 3
        max_defl, max_kappa = float(dist.max()), float(kappa.max())
        kappa_area = float(np.trapezoid(kappa, s))
        c = P - P.mean(axis=0)
        cls = classify_shape(
            F[:, 0],
            F[:, 1],
            bead_diameter_um=bead_diameter_um,
            field_angle_deg=90.0,  # frame y is the field direction
            deflection_tolerance_um=straight_tolerance_um,
            psi_tolerance_deg=psi_tolerance_deg,
        )
        shape, n_lobes, turning, fold = (
            cls.shape_class,
            cls.n_lobes,
            cls.turning_deg,
            cls.fold_contact_d,
        )
    # chain plane
    if numba_path:
        pl = np.empty(4)
        K.chain_plane(c, pl)
        planar = bool(pl[0])
        normal = pl[1:] if planar else np.full(3, np.nan)
    else:
        _, sv, vt = np.linalg.svd(c, full_matrices=False)
        planar = sv[1] > 0.01 * sv[0] if sv.size > 1 else False
        normal = vt[2] if planar else np.full(3, np.nan)
    if planar and normal[2] < 0:
        normal = -normal
    tilt = float(np.degrees(np.arccos(min(abs(normal[2]), 1.0)))) if planar else float("nan")
    if shape in ("straight", "rotated", "hairpin"):
        lam, amp = float("nan"), float("nan")
    else:
        lam, amp = (_undulation_numba if numba_path else undulation)(
            s, u, bead_diameter_um=bead_diameter_um
        )
    ex_, ey_, ez_ = e.tolist()
    nx_, ny_, nz_ = normal.tolist()
    cx_, cy_, cz_ = np.asarray(frame.origin_um, dtype=float).tolist()
    row = dict(
        centerline_length_um=Lc,
        end_to_end_um=e2e,
        end_to_end_x_um=ex_,
        end_to_end_y_um=ey_,
        end_to_end_z_um=ez_,
        psi_deg=psi,
        max_deflection_um=max_defl,
        wavelength_um=lam,
        amplitude_um=amp,
        n_lobes=n_lobes,
        turning_deg=turning,
        fold_contact_d=fold,
        max_curvature_per_um=max_kappa,
        mean_curvature_per_um=kappa_area / Lc if Lc > 0 else float("nan"),
        center_x_um=cx_,
        center_y_um=cy_,
        center_z_um=cz_,
        frame_x_axis=tuple(frame.axes[0].tolist()),
        frame_y_axis=tuple(frame.axes[1].tolist()),
        frame_source=frame.source,
        plane_normal_x=nx_,
        plane_normal_y=ny_,
        plane_normal_z=nz_,
        plane_tilt_deg=tilt,
        shape_class=shape,
    )
    prof = dict(curvature_per_um=kappa, deflection_um=u, frame_um=F)
    return row, prof
