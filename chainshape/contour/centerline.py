"""Centre lines of bead chains with sub-voxel accuracy: ridge route, bead route, hybrid.

Ridge route (:func:`ridge_centerline`), robust when beads are not resolved or appear as rings:

1. an initial path: the longest geodesic through the object's voxels, with step costs
   ``length / DT**2`` (DT = distance to the object surface, um), so the path keeps to the
   medial axis instead of cutting corners (with the numba engine on a sub-lattice of voxels
   about 0.3 d apart: it only seeds the refinement);
2. sub-voxel refinement: points every 0.25 um along a smoothing spline of the path are moved to
   the intensity centroid of the chain's cross-section in their normal plane (a Gaussian-windowed
   mean shift on trilinearly interpolated, background-subtracted intensities), iterated;
3. a least-squares cubic B-spline through the refined points (one knot per bead diameter);
4. the tips: along the curve, extended by its end tangents, the outermost half-maximum of the
   axial intensity of the end bead; the end bead centres lie d/2 inside the tips.

Bead route (:func:`locate_beads`, :func:`link_beads`): bead centres from local maxima of the
stack smoothed at the bead scale, refined by a Gaussian-weighted mean shift on the raw
intensities, then linked at contact distance (0.7 d - 1.35 d) into ordered chains; the centre
line is the interpolating cubic spline through the centres.

Hybrid (:func:`hybrid_centerline`): the ridge curve, plus the beads found near it (within 0.35 d);
if they are regularly spaced at contact and their number agrees with the ridge length, the beads
are taken (count exact, centre line through them), otherwise the ridge result stands. These tests
use a provisional ridge (:class:`RidgeFit`: one refinement iteration and one round of tips
with one more), which lies within a few hundredths of d of the final one; the final ridge is
computed only where the beads are not taken.

The contour length is always computed from the refined curve (tip to tip), never from a voxel
path.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage as ndi
from scipy.interpolate import make_interp_spline, make_lsq_spline
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from chainshape.curves import arclength, interp_along
from labframe.errors import InputError

__all__ = [
    "Centerline",
    "RidgeFit",
    "hybrid_centerline",
    "link_beads",
    "locate_beads",
    "ridge_centerline",
]

_DENSE_UM = 0.01
_REFINE_STEP_UM = 0.25
TAPER_OUT, TAPER_W = 0.55, 0.3


#: a bead maximum farther than this (in d) from an object's centre line is off it
OFF_LINE_D = 0.75


@dataclass(frozen=True)
class Centerline:
    """The centre line of one chain.

    Attributes
    ----------
    points_um : (m, 3) ndarray, um
        ``(x, y, z)`` samples of the centre line from the first to the last bead centre, evenly
        spaced in arc length.
    s_um : (m,) ndarray, um
        Arc length of each sample from the first bead centre.
    tips_um : (2, 3) ndarray, um
        The two chain tips (outer surfaces of the end beads).
    length_um : float
        Tip-to-tip contour length along the refined curve, um (about N d).
    beads_um : (n, 3) ndarray or None
        Bead centres, in chain order, when beads were resolved.
    n_beads : int
        Bead count: counted when ``beads_resolved``, else ``round(length_um / d)``.
    beads_resolved : bool
    route : str
        ``"ridge"``, ``"beads"`` or ``"hybrid"`` (the route that produced the curve).
    fit_rms_um : float
        A scatter estimate of the centre line, um: ridge route, RMS distance of the refined
        ridge points from the fitted spline; hybrid, RMS distance of the bead centres from the
        ridge curve; bead route, RMS deviation of the neighbour distances from d over sqrt 2.
    notes : list of str
    bead_spacing_um : float
        Median distance between consecutive bead maxima found on the curve when they are
        regularly spaced (coefficient of variation < 10 %), um; NaN otherwise. It should be d:
        a different value points to a wrong voxel size or z-scale.
    n_beads_off_line : int
        Hybrid route: bead maxima of the object farther than ``OFF_LINE_D`` d from the centre
        line (a second chain lying against this one, e.g. the other arm of a hairpin whose arms
        touch); 0 otherwise.
    """

    points_um: np.ndarray
    s_um: np.ndarray
    tips_um: np.ndarray
    length_um: float
    beads_um: np.ndarray | None
    n_beads: int
    beads_resolved: bool
    route: str
    fit_rms_um: float
    notes: list = field(default_factory=list)
    bead_spacing_um: float = float("nan")
    n_beads_off_line: int = 0

    @property
    def centerline_length_um(self) -> float:
        return float(self.s_um[-1]) if self.s_um.size else 0.0


@dataclass
class _Crop:
    """A crop of the stack around one object, with its origin in um."""

    img: np.ndarray  # background-subtracted raw intensities, other objects zeroed
    smooth: np.ndarray  # lightly smoothed img
    mask: np.ndarray  # this object's voxels
    origin_vox: np.ndarray  # (z, y, x) of crop[0, 0, 0]
    voxel_um: np.ndarray  # (z, y, x)
    is2d: bool
    # distance (um) to the object's surface in its bounding box, whose first voxel is
    # distance_origin_vox (z, y, x) of the stack (from the segmentation; None: computed here)
    distance_um: np.ndarray | None = None
    distance_origin_vox: np.ndarray | None = None
    # True where the distance box is known to hold all of the object's voxels (a crop of the
    # segmentation, whose box of the object it is); else :func:`_find_object_box` counts them
    distance_box_holds_object: bool = False

    def to_vox(self, xyz: np.ndarray) -> np.ndarray:
        """(..., 3) um (x, y, z) -> (3, ...) crop voxel coordinates (z, y, x)."""
        v = self.voxel_um
        z = xyz[..., 2] / v[0] - self.origin_vox[0]
        y = xyz[..., 1] / v[1] - self.origin_vox[1]
        x = xyz[..., 0] / v[2] - self.origin_vox[2]
        return np.stack([z, y, x])

    def kernel_args(self, which: str = "img") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(image, origin_vox, voxel_um) as the kernels take them: float32 C-ordered, float64
        (made once per crop and image: the kernels only read them)."""
        cache = self.__dict__.setdefault("_kernel_args", {})
        if which not in cache:
            arr = self.img if which == "img" else self.smooth
            cache[which] = (
                np.ascontiguousarray(arr, dtype=np.float32),
                self.origin_vox.astype(np.float64),
                self.voxel_um.astype(np.float64),
            )
        return cache[which]

    def sample(self, xyz: np.ndarray, which: str = "img") -> np.ndarray:
        arr = self.img if which == "img" else self.smooth
        c = self.to_vox(xyz)
        shp = c.shape[1:]
        return ndi.map_coordinates(
            arr, c.reshape(3, -1), order=1, mode="constant", cval=0.0
        ).reshape(shp)


# --------------------------------------------------------------------------- curve helpers


def _resample(
    poly: np.ndarray, step_um: float, s0: float | None = None, s1: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    s = arclength(poly)
    a = 0.0 if s0 is None else s0
    b = s[-1] if s1 is None else s1
    n = max(int(np.round((b - a) / step_um)), 1)
    q = np.linspace(a, b, n + 1)
    out = interp_along(s, poly[:, :3], q)
    return out, q - a


def _lsq_curve(points: np.ndarray, knot_spacing_um: float, engine: str = "python") -> np.ndarray:
    """Least-squares cubic B-spline through ordered points -> dense polyline.

    ``engine="numba"``: fit and evaluation by a kernel (same curve to rounding), SciPy's
    ``make_lsq_spline`` (the reference) where the kernel declines (degree < 3, or knot spans
    without data)."""
    u = arclength(points)
    keep = np.concatenate([[True], np.diff(u) > 1e-9])
    points, u = points[keep], u[keep]
    if points.shape[0] < 2:
        return points.copy()
    U = u[-1]
    k = min(3, points.shape[0] - 1)
    n_int = max(int(np.floor(U / knot_spacing_um)) - 1, 0)
    n_int = min(n_int, max(points.shape[0] - k - 1, 0))
    interior = np.linspace(0, U, n_int + 2)[1:-1]
    t = np.concatenate([[0.0] * (k + 1), interior, [U] * (k + 1)])
    q = np.linspace(0, U, max(int(U / _DENSE_UM), 2) + 1)
    if engine == "numba" and k == 3:
        from chainshape.contour._kernels import lsq_cubic_spline

        out = np.empty((q.size, points.shape[1]))
        if lsq_cubic_spline(u, np.ascontiguousarray(points, dtype=np.float64), t, q, out):
            return out
    try:
        spl = make_lsq_spline(u, points, t, k=k)
    except (ValueError, np.linalg.LinAlgError):
        spl = make_lsq_spline(u, points, np.concatenate([[0.0] * (k + 1), [U] * (k + 1)]), k=k)
    return spl(q)


def _interp_curve(points: np.ndarray) -> np.ndarray:
    """Interpolating cubic spline (chord-length parameter) through points -> dense polyline."""
    u = arclength(points)
    k = min(3, points.shape[0] - 1)
    spl = make_interp_spline(u, points, k=k)
    q = np.linspace(0, u[-1], max(int(u[-1] / _DENSE_UM), 2) + 1)
    return spl(q)


def _tangents(poly: np.ndarray) -> np.ndarray:
    t = np.gradient(poly, axis=0)
    n = np.linalg.norm(t, axis=1, keepdims=True)
    return t / np.where(n > 0, n, 1.0)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (n, 3) arrays (np.cross without its axis handling)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def _normals(t: np.ndarray, is2d: bool) -> tuple[np.ndarray, np.ndarray]:
    # t x ez = (ty, -tx, 0)
    n1 = np.column_stack([t[:, 1], -t[:, 0], np.zeros(t.shape[0])])
    bad = np.sqrt(n1[:, 0] ** 2 + n1[:, 1] ** 2) < 0.2
    if bad.any():
        n1[bad] = _cross(t[bad], np.array([[0.0, 1.0, 0.0]]))
    n1 /= np.sqrt((n1**2).sum(axis=1))[:, None]
    n2 = _cross(t, n1)
    if is2d:
        n2[:] = 0.0
    return n1, n2


def _end_extension(poly: np.ndarray, d: float, length: float) -> np.ndarray:
    """Extend a dense polyline at both ends along its end tangents by ``length`` um."""
    s = arclength(poly)
    w = min(0.3 * d, 0.4 * s[-1])
    i0 = max(int(np.searchsorted(s, w)), 1)
    i1 = min(int(np.searchsorted(s, s[-1] - w)), poly.shape[0] - 2)
    t0 = poly[0] - poly[i0]
    t1 = poly[-1] - poly[i1]
    t0 /= np.linalg.norm(t0)
    t1 /= np.linalg.norm(t1)
    e = np.arange(_DENSE_UM, length + _DENSE_UM / 2, _DENSE_UM)
    head = poly[0] + e[::-1, None] * t0
    tail = poly[-1] + e[:, None] * t1
    return np.concatenate([head, poly, tail])


# --------------------------------------------------------------------------- ridge route


def _initial_path(crop: _Crop, engine: str = "python", d: float | None = None) -> np.ndarray:
    """Medial geodesic path through the object's voxels, (n, 3) um (x, y, z).

    ``engine``: the distance transform and the two shortest-path searches by the numba kernels
    (:func:`_kernels.distance_inside`, :func:`_kernels.medial_path`) or by SciPy's
    ``distance_transform_edt`` and ``dijkstra`` on the voxel graph (:func:`_geodesic_python`,
    the reference). ``d`` (bead diameter, um), numba only: the searches run on a sub-lattice
    of the voxels about 0.3 d apart (every second pixel for pixels <= 0.15 d); None: all
    voxels."""
    if engine == "numba":
        return _initial_path_numba(crop, d)
    v = crop.voxel_um
    # work in the object's own bounding box (+ the 1-voxel pad below): the distance transform
    # and the graph are the same as on the whole crop, the voxels the same in the same order
    nz_idx = [
        np.flatnonzero(crop.mask.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)
    ]
    if any(i.size == 0 for i in nz_idx):
        raise ValueError("empty object mask")
    lo = np.array([i[0] for i in nz_idx])
    mask = crop.mask[tuple(slice(i[0], i[-1] + 1) for i in nz_idx)]
    origin = crop.origin_vox + lo
    if (
        crop.distance_um is not None
        and crop.distance_um.shape == mask.shape
        and np.array_equal(crop.distance_origin_vox, origin)
    ):
        dt = crop.distance_um  # the same transform of the same mask, from the segmentation
    elif crop.is2d:
        dt2 = ndi.distance_transform_edt(np.pad(mask[0], 1), sampling=v[1:])[1:-1, 1:-1]
        dt = dt2[None]
    else:
        dt = ndi.distance_transform_edt(np.pad(mask, 1), sampling=v)[1:-1, 1:-1, 1:-1]
    flat = np.flatnonzero(mask)  # the object's voxels in raster order
    vox = np.column_stack(np.unravel_index(flat, mask.shape))
    xyz = np.column_stack(
        [
            (vox[:, 2] + origin[2]) * v[2],
            (vox[:, 1] + origin[1]) * v[1],
            (vox[:, 0] + origin[0]) * v[0],
        ]
    )
    if flat.size == 1:
        return xyz[:1]
    start = int(np.argmax(dt.ravel()[flat]))
    dist, pred = _geodesic_python(mask, dt, v, start)
    dist[~np.isfinite(dist)] = -1
    a = int(np.argmax(dist))
    dist, pred = _geodesic_python(mask, dt, v, a)
    dist[~np.isfinite(dist)] = -1
    b = int(np.argmax(dist))
    path = [b]
    while path[-1] != a and pred[path[-1]] >= 0:
        path.append(int(pred[path[-1]]))
    return xyz[np.array(path[::-1])]


def _object_box(crop: _Crop) -> tuple | None:
    """The box (slices of the crop) of the segmentation's distance transform when it holds all
    of the object's voxels, else None (the transform is then not the crop mask's own); found
    once per crop."""
    if "_object_box" not in crop.__dict__:
        crop.__dict__["_object_box"] = _find_object_box(crop)
    return crop.__dict__["_object_box"]


def _find_object_box(crop: _Crop) -> tuple | None:
    dt = crop.distance_um
    if dt is None or crop.distance_origin_vox is None or dt.ndim != 3:
        return None
    box = []
    for a, o, n, m in zip(
        crop.distance_origin_vox, crop.origin_vox, dt.shape, crop.mask.shape, strict=True
    ):
        lo = int(a) - int(o)
        if lo < 0 or lo + n > m:
            return None
        box.append(slice(lo, lo + n))
    box = tuple(box)
    if crop.distance_box_holds_object:
        return box
    if np.count_nonzero(crop.mask[box]) != np.count_nonzero(crop.mask):
        return None
    return box


def _path_stride(voxel_um: np.ndarray, d: float | None, is2d: bool) -> np.ndarray:
    """Sub-lattice steps (z, y, x) of the initial path: about 0.3 d (the refinement that
    follows moves points by up to 0.4 d per iteration), at least one voxel (cached: not to
    be written)."""
    return _path_stride_of(tuple(float(x) for x in voxel_um), d, bool(is2d))


@functools.lru_cache(maxsize=16)
def _path_stride_of(voxel_um: tuple, d: float | None, is2d: bool) -> np.ndarray:
    if d is None:
        return np.ones(3, dtype=np.int64)
    st = np.maximum(np.floor(0.3 * d / np.asarray(voxel_um, dtype=float)), 1).astype(np.int64)
    if is2d:
        st[0] = 1
    return st


def _initial_path_numba(crop: _Crop, d: float | None = None) -> np.ndarray:
    """:func:`_initial_path` by the kernels: the distance transform (the segmentation's for the
    object's box, else computed on the crop) and both searches in one kernel."""
    from chainshape.contour._kernels import distance_inside, medial_path, path_points

    v = crop.voxel_um.astype(np.float64)
    box = _object_box(crop)
    if box is None:
        # the transform and the graph do not depend on the box, as long as it holds the object
        mask = np.ascontiguousarray(crop.mask)
        dt = np.empty(mask.shape)
        distance_inside(mask, v, not crop.is2d, dt)
        lo = np.zeros(3, dtype=np.int64)
    else:
        mask = np.ascontiguousarray(crop.mask[box])
        dt = np.ascontiguousarray(crop.distance_um, dtype=np.float64)
        lo = np.array([b.start for b in box], dtype=np.int64)
    origin = np.asarray(crop.origin_vox) + lo
    stride = _path_stride(v, d, crop.is2d)
    org = np.rint(origin).astype(np.int64)
    path = np.empty(mask.size, dtype=np.int64)
    m = medial_path(mask, dt, v, org, stride, path)
    if m < 0:  # the sub-lattice does not connect the object: every voxel
        m = medial_path(mask, dt, v, org, np.ones(3, dtype=np.int64), path)
    if m == 0:
        raise ValueError("empty object mask")
    xyz = np.empty((m, 3))
    path_points(path, m, mask.shape[1], mask.shape[2], origin.astype(np.float64), v, xyz)
    return xyz


def _geodesic_python(mask: np.ndarray, dt: np.ndarray, v: np.ndarray, start: int):
    """SciPy reference of the geodesic kernel: (dist, predecessor) over the mask's voxels in
    raster order (ids, -9999 for none), from voxel id ``start``."""
    ids = -np.ones(mask.shape, dtype=np.int64)
    n = int(mask.sum())
    ids[mask] = np.arange(n)
    dtv = dt[mask]
    rows, cols, wts = [], [], []
    offsets = [
        (dz, dy, dx)
        for dz in (-1, 0, 1)
        for dy in (-1, 0, 1)
        for dx in (-1, 0, 1)
        if (dz, dy, dx) > (0, 0, 0)
    ]
    shp = mask.shape
    for dz, dy, dx in offsets:
        src = tuple(
            slice(max(-o, 0), s - max(o, 0)) for o, s in zip((dz, dy, dx), shp, strict=True)
        )
        dst = tuple(
            slice(max(o, 0), s - max(-o, 0)) for o, s in zip((dz, dy, dx), shp, strict=True)
        )
        a, b = ids[src], ids[dst]
        ok = (a >= 0) & (b >= 0)
        if not ok.any():
            continue
        a, b = a[ok], b[ok]
        step = np.sqrt((dz * v[0]) ** 2 + (dy * v[1]) ** 2 + (dx * v[2]) ** 2)
        dd = 0.5 * (dtv[a] + dtv[b])
        rows.append(a)
        cols.append(b)
        wts.append(step / (dd**2 + 1e-3))
    if not rows:
        dist = np.full(n, np.inf)
        dist[start] = 0.0
        return dist, np.full(n, -9999)
    g = coo_matrix(
        (np.concatenate(wts), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    ).tocsr()
    return dijkstra(g, directed=False, indices=start, return_predecessors=True)


@functools.lru_cache(maxsize=16)
def _stencil(d: float, is2d: bool):
    """Offsets (um) along the two normals and their Gaussian weights (nu, nv); cached (the
    arrays are read-only).

    15 x 11 samples over +-0.85 d x +-1.0 d: spacings 0.12 d and 0.2 d (0.18 and 0.30 um for
    1.48 um beads), finer than the lateral and axial voxel of a typical confocal stack, so
    the Gaussian-weighted sums of the trilinearly interpolated intensities are converged to
    well below the route's 0.05 um (21 x 15 samples gave the same accuracy table within
    +-0.002 um of centre-line RMS at 1.9 x the cost; 13 x 9 lost up to 0.008 um)."""
    u = np.linspace(-0.85 * d, 0.85 * d, 15)
    v = np.array([0.0]) if is2d else np.linspace(-1.0 * d, 1.0 * d, 11)
    wu = np.exp(-(u**2) / (2 * (0.35 * d) ** 2))
    wv = np.exp(-(v**2) / (2 * (0.5 * d) ** 2))
    W = wu[:, None] * wv[None, :]
    for a in (u, v, W):
        a.flags.writeable = False
    return u, v, W


def resolve_engine(engine: str) -> str:
    """``"auto"`` -> ``"numba"`` where numba imports, else ``"python"``; validates the name."""
    if engine not in ("auto", "numba", "python"):
        raise InputError(
            f"unknown engine {engine!r}", key="engine", expected="'auto', 'numba' or 'python'"
        )
    if engine == "python":
        return "python"
    try:
        import numba  # noqa: F401
    except ImportError:
        if engine == "numba":
            raise InputError(
                "numba is not installed", key="engine", expected="engine='python' or 'auto'"
            ) from None
        return "python"
    return "numba"


def _gaussian_weights(sigma: float, truncate: float) -> np.ndarray | None:
    """SciPy's sampled, normalised Gaussian of ``gaussian_filter1d`` (None for sigma 0)."""
    if sigma <= 1e-15:
        return None
    r = int(truncate * float(sigma) + 0.5)
    x = np.arange(-r, r + 1)
    phi = np.exp(-0.5 / (float(sigma) * float(sigma)) * x**2)
    return (phi / phi.sum())[::-1].copy()


def gaussian(
    img: np.ndarray,
    sigma_vox,
    *,
    mode: str,
    truncate: float,
    engine: str,
    parallel: bool = False,
) -> np.ndarray:
    """``scipy.ndimage.gaussian_filter(img, sigma_vox, mode=mode, truncate=truncate)``, ``mode``
    "nearest" or "constant"; for float32 stacks with ``engine="numba"`` by the numba kernels
    (the same sums; ``parallel`` only from one Python thread at a time)."""
    if engine != "numba" or np.asarray(img).dtype != np.float32:
        return ndi.gaussian_filter(img, sigma_vox, mode=mode, truncate=truncate)
    from chainshape.contour._kernels import gaussian_separable

    src = np.ascontiguousarray(img)
    out, tmp = np.empty_like(src), np.empty_like(src)
    weights = [_gaussian_weights(s, truncate) for s in sigma_vox]
    gaussian_separable(src, weights, out, tmp, constant=mode == "constant", parallel=parallel)
    return out


def _ridge_moments_python(crop: _Crop, P, n1, n2, u, v, W) -> np.ndarray:
    """NumPy reference: (m, 3) = sum w f, sum w f u, sum w f v over the normal-plane stencil."""
    X = (
        P[:, None, None, :]
        + u[None, :, None, None] * n1[:, None, None, :]
        + v[None, None, :, None] * n2[:, None, None, :]
    )
    wf = crop.sample(X) * W[None]
    return np.stack(
        [
            wf.sum(axis=(1, 2)),
            (wf * u[None, :, None]).sum(axis=(1, 2)),
            (wf * v[None, None, :]).sum(axis=(1, 2)),
        ],
        axis=1,
    )


def _ridge_moments(crop: _Crop, P, n1, n2, u, v, W, engine: str) -> np.ndarray:
    if engine == "numba":
        # numba kernels: imported (and compiled) only when the numba engine runs
        from chainshape.contour._kernels import ridge_moments

        out = np.empty((P.shape[0], 3))
        ridge_moments(
            *crop.kernel_args("img"),
            np.ascontiguousarray(P, dtype=np.float64),
            np.ascontiguousarray(n1, dtype=np.float64),
            np.ascontiguousarray(n2, dtype=np.float64),
            u,
            v,
            W,
            out,
        )
        return out
    return _ridge_moments_python(crop, P, n1, n2, u, v, W)


def _refine_points(
    crop: _Crop,
    poly: np.ndarray,
    d: float,
    n_iter: int,
    knot_um: float,
    engine: str = "python",
    resample: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean-shift the points of ``poly`` onto the cross-section centroids; returns
    (refined points, final dense spline).

    ``resample``: start from ``poly`` resampled every 0.25 um (False: ``poly`` is the points
    returned by an earlier call, continued: ``n`` then ``m`` iterations give the points of
    ``n + m``). ``engine="numba"``: all iterations in one kernel (:func:`_kernels.refine_ridge`,
    the same steps to rounding); this loop (the reference) where the kernel declines a spline
    fit."""
    u, v, W = _stencil(d, crop.is2d)
    if engine == "numba":
        from chainshape.contour._kernels import refine_ridge

        ok, pts, dense = refine_ridge(
            *crop.kernel_args("img"),
            np.ascontiguousarray(poly[:, :3], dtype=np.float64),
            int(n_iter),
            float(knot_um),
            _REFINE_STEP_UM,
            _DENSE_UM,
            u,
            v,
            W,
            0.4 * d,
            bool(crop.is2d),
            bool(resample),
        )
        if ok:
            return pts, dense
    pts = _resample(poly, _REFINE_STEP_UM)[0] if resample else np.array(poly[:, :3], dtype=float)
    for _ in range(n_iter):
        dense = _lsq_curve(pts, knot_um, engine) if pts.shape[0] >= 4 else pts
        P, _ = _resample(dense, _REFINE_STEP_UM)
        T = _tangents(P)
        n1, n2 = _normals(T, crop.is2d)
        mom = _ridge_moments(crop, P, n1, n2, u, v, W, engine)
        den, du, dv = mom[:, 0], mom[:, 1], mom[:, 2]
        ok = den > 0
        du = np.where(ok, du / np.where(ok, den, 1), 0.0)
        dv = np.where(ok, dv / np.where(ok, den, 1), 0.0)
        lim = 0.4 * d
        du = np.clip(du, -lim, lim)
        dv = np.clip(dv, -lim, lim)
        pts = P + du[:, None] * n1 + dv[:, None] * n2
    dense = _lsq_curve(pts, knot_um, engine) if pts.shape[0] >= 4 else pts
    return pts, dense


def _find_tip(
    crop: _Crop,
    poly_ext: np.ndarray,
    s_end: float,
    outward: int,
    d: float,
    engine: str = "python",
    s: np.ndarray | None = None,
) -> float:
    """Arc-length position (on ``poly_ext``) of the tip beyond ``s_end`` (outward = +1 / -1).

    ``s``: the arc length of ``poly_ext`` when known; ``engine="numba"``: the search by the
    kernel :func:`_kernels.find_tip` (this function is its reference)."""
    if s is None:
        s = arclength(poly_ext)
    q = np.arange(s_end - outward * 1.0 * d, s_end + outward * 1.5 * d, outward * 0.02)
    q = np.clip(q, 0, s[-1])
    if engine == "numba":
        from chainshape.contour._kernels import find_tip

        return float(
            find_tip(
                *crop.kernel_args("smooth"),
                s,
                np.ascontiguousarray(poly_ext[:, :3], dtype=np.float64),
                q,
                float(s_end),
                int(outward),
                float(d),
            )
        )
    pts = interp_along(s, poly_ext[:, :3], q)
    prof = crop.sample(pts, "smooth")
    rel = outward * (q - s_end)

    def crossing(iref):
        above = np.flatnonzero(prof >= 0.5 * iref)
        if above.size == 0:
            return s_end
        j = above[-1]  # outermost sample above half maximum
        if j + 1 >= q.size:
            return q[j]
        p0, p1 = prof[j], prof[j + 1]
        f = 0.0 if p0 == p1 else (p0 - 0.5 * iref) / (p0 - p1)
        return q[j] + f * (q[j + 1] - q[j])

    win = rel <= 0.5 * d
    iref = prof[win].max() if win.any() else prof.max()
    tip = crossing(iref)
    win2 = (outward * (q - tip) <= 0) & (outward * (q - tip) >= -0.4 * d)
    if win2.any():
        tip = crossing(prof[win2].max())
    return float(tip)


#: the lateral profiles (tip calibration): spacing along the chain, um, and across it, um;
#: the provisional ridge's (only its bead count test reads its tips) 2 x coarser each way
_LATERAL_STEP_UM = (_REFINE_STEP_UM, 2 * _REFINE_STEP_UM)
_LATERAL_DU_UM = (0.02, 0.04)


@functools.lru_cache(maxsize=16)
def _lateral_offsets(d: float, du: float = 0.02) -> np.ndarray:
    """Offsets (um) of the lateral intensity profiles across the chain, every ``du`` um
    (cached, read-only)."""
    u = np.arange(-1.2 * d, 1.2 * d + 1e-9, du)
    u.flags.writeable = False
    return u


def _lateral_half_width(
    crop: _Crop,
    dense: np.ndarray,
    d: float,
    engine: str = "python",
    step_um: float = _REFINE_STEP_UM,
    du_um: float = 0.02,
) -> float:
    """Half width at half maximum of the chain across its axis (in-plane normal), at the
    widest places (the bead centres): 80th percentile along the chain, um; profiles every
    ``step_um`` along the chain, sampled every ``du_um`` across it.

    ``engine="numba"``: the profiles by the kernel :func:`_kernels.lateral_half_widths`
    (this function is its reference)."""
    u = _lateral_offsets(d, du_um)
    if engine == "numba":
        from chainshape.contour._kernels import lateral_half_widths

        w = lateral_half_widths(
            *crop.kernel_args("smooth"),
            np.ascontiguousarray(dense[:, :3], dtype=np.float64),
            step_um,
            u,
            bool(crop.is2d),
        )
        w = w[np.isfinite(w)]
        return float(np.percentile(w, 80)) if w.size else float("nan")
    P, _ = _resample(dense, step_um)
    if P.shape[0] < 3:
        return float("nan")
    T = _tangents(P)
    n1, _ = _normals(T, crop.is2d)
    X = P[:, None, :] + u[None, :, None] * n1[:, None, :]
    prof = crop.sample(X, "smooth")
    # per row: the first and last sample at or above half the row's maximum
    half = 0.5 * prof.max(axis=1)
    above = prof >= half[:, None]
    ok = above.any(axis=1)
    i = np.argmax(above, axis=1)
    j = u.size - 1 - np.argmax(above[:, ::-1], axis=1)
    ok &= (i > 0) & (j < u.size - 1)
    if not ok.any():
        return float("nan")
    r = np.flatnonzero(ok)
    i, j, half = i[r], j[r], half[r]
    fl = (half - prof[r, i - 1]) / (prof[r, i] - prof[r, i - 1])
    fr = (prof[r, j] - half) / (prof[r, j] - prof[r, j + 1])
    left = u[i - 1] + fl * (u[i] - u[i - 1])
    right = u[j] + fr * (u[j + 1] - u[j])
    return float(np.percentile(0.5 * (right - left), 80))


def _ridge_result(
    crop: _Crop,
    pts: np.ndarray,
    dense: np.ndarray,
    *,
    d: float,
    knot: float,
    sampling_um: float,
    engine: str,
    passes: int,
    pass_iter: int = 2,
    coarse: bool = False,
) -> Centerline:
    """The ridge centre line from refined points and their spline: ``passes`` rounds of
    (tips, ``pass_iter`` refinement iterations between them), then the tips, calibrated by the
    lateral half width.

    ``coarse`` (the provisional ridge): the lateral profiles 2 x coarser along and across the
    chain (``_LATERAL_STEP_UM``, ``_LATERAL_DU_UM``), no fit residual (``fit_rms_um`` NaN).

    ``engine="numba"``: the rounds by :func:`_kernels.round_segment` and the refinement
    kernel, the end by :func:`_kernels.ridge_tail` (this function is their reference; it takes
    over where a spline fit leaves fewer than 3 points)."""
    if engine == "numba":
        from chainshape.contour._kernels import ridge_tail, round_segment

        sm, origin, voxel = crop.kernel_args("smooth")
        while passes > 0 and dense.shape[0] >= 3:
            status, seg = round_segment(
                sm,
                origin,
                voxel,
                np.ascontiguousarray(dense[:, :3], dtype=np.float64),
                float(d),
                _REFINE_STEP_UM,
                _DENSE_UM,
            )
            if status == 1:
                raise ValueError("tips closer than one bead diameter")
            pts, dense = _refine_points(crop, seg, d, pass_iter, knot, engine)
            passes -= 1
    if engine == "numba" and passes == 0 and dense.shape[0] >= 3:
        status, points, s_out, tips, length, rms, half_w, corr = ridge_tail(
            sm,
            origin,
            voxel,
            np.ascontiguousarray(pts[:, :3], dtype=np.float64),
            np.ascontiguousarray(dense[:, :3], dtype=np.float64),
            float(d),
            _REFINE_STEP_UM,
            _DENSE_UM,
            bool(crop.is2d),
            float(sampling_um),
            _lateral_offsets(d, _LATERAL_DU_UM[coarse]),
            _LATERAL_STEP_UM[coarse],
            not coarse,
        )
        if status == 2:
            raise ValueError("chain shorter than one bead diameter")
        notes = [f"tip correction {corr:+.3f} um (lateral half width {half_w:.3f} um)"]
        n_est = max(round(length / d), 1)  # half to even, as np.round
        return Centerline(
            points, s_out, tips, float(length), None, n_est, False, "ridge", float(rms), notes
        )
    notes: list[str] = []
    for _ in range(passes):
        ext = _end_extension(dense, d, 2.0 * d)
        se = arclength(ext)
        s_a, s_b = 2.0 * d, se[-1] - 2.0 * d  # ends of the fitted part in ext
        tip_a = _find_tip(crop, ext, s_a, -1, d, engine, se)
        tip_b = _find_tip(crop, ext, s_b, +1, d, engine, se)
        if tip_b - tip_a < 0.9 * d:
            raise ValueError("tips closer than one bead diameter")
        seg, _ = _resample(ext, _REFINE_STEP_UM, tip_a + 0.3 * d, tip_b - 0.3 * d)
        pts, dense = _refine_points(crop, seg, d, pass_iter, knot, engine)
    ext = _end_extension(dense, d, 2.0 * d)
    se = arclength(ext)
    tip_a = _find_tip(crop, ext, 2.0 * d, -1, d, engine, se)
    tip_b = _find_tip(crop, ext, se[-1] - 2.0 * d, +1, d, engine, se)
    # the half maximum lies inside the bead surface by an amount set by the PSF and the bead
    # curvature; the same offset shows in the lateral half width of the chain at the bead
    # centres, so the lateral half width calibrates the tips (beads are spheres)
    half_w = _lateral_half_width(
        crop, dense, d, engine, _LATERAL_STEP_UM[coarse], _LATERAL_DU_UM[coarse]
    )
    corr = float(np.clip(0.5 * d - half_w, -0.25 * d, 0.25 * d)) if np.isfinite(half_w) else 0.0
    notes.append(f"tip correction {corr:+.3f} um (lateral half width {half_w:.3f} um)")
    tip_a, tip_b = max(tip_a - corr, 0.0), min(tip_b + corr, se[-1])
    length = tip_b - tip_a
    tips = interp_along(se, ext[:, :3], [tip_a, tip_b])
    if length <= d:
        raise ValueError("chain shorter than one bead diameter")
    points, s_out = _resample(ext, sampling_um, tip_a + 0.5 * d, tip_b - 0.5 * d)
    rms = float("nan") if coarse else _rms_to_curve(pts, ext, engine)
    n_est = max(int(np.round(length / d)), 1)
    return Centerline(points, s_out, tips, float(length), None, n_est, False, "ridge", rms, notes)


#: the provisional ridge: iterations of the first pass (of its ``n_iter``), then rounds of
#: (tips, iterations between them)
_PROVISIONAL_ITER = 1
_PROVISIONAL_PASSES = 1
_PROVISIONAL_PASS_ITER = 1


class RidgeFit:
    """The ridge route of one object in stages (see the module docstring).

    The initial path is refined in a first pass of ``n_iter`` iterations, then
    (:meth:`final`) in two rounds of tips and refinement between them. The hybrid route's tests
    (branched object, beads on the line, bead count against the length) need the curve to a
    fraction of a bead diameter only: :meth:`provisional` gives the centre line after the first
    ``_PROVISIONAL_ITER`` iteration(s) and one round of tips with one iteration between them
    (the later iterations move the points by a few hundredths of a um); :meth:`final`
    continues the first pass from there only where it is needed, to the same result as one
    uninterrupted run. The round makes the provisional curve reach the end beads (the first
    pass stops d/2 short of the object's ends), which the hybrid route's fit residual uses.

    Raises ValueError (from the constructor or either method) where an object has no ridge
    centre line (too short, tips too close).
    """

    def __init__(
        self,
        crop: _Crop,
        *,
        d: float,
        knot: float,
        sampling_um: float,
        engine: str,
        n_iter: int = 4,
    ):
        self.crop, self.d, self.knot = crop, d, knot
        self.sampling_um, self.engine, self.n_iter = sampling_um, engine, int(n_iter)
        path = _initial_path(crop, engine, d)
        s = arclength(path)
        if s[-1] < 0.5 * d:
            raise ValueError("object too short for a centre line")
        self._core = None
        if engine == "numba" and path.shape[0] >= 4:
            from chainshape.contour._kernels import ridge_core

            ok, core = ridge_core(
                np.ascontiguousarray(path, dtype=np.float64), d, knot, _REFINE_STEP_UM, _DENSE_UM
            )
            self._core = core if ok else None
        if self._core is None:
            # smooth the voxel path, then drop its ends (they run into the surface of the end
            # caps); the reference of the kernel ridge_core
            path_s = _lsq_curve(path, knot, engine) if path.shape[0] >= 4 else path
            ss = arclength(path_s)
            trim = min(0.5 * d, 0.3 * ss[-1])
            self._core, _ = _resample(path_s, _REFINE_STEP_UM, trim, ss[-1] - trim)
        self._pts = self._dense = None
        self._done = 0
        self._final: Centerline | None = None

    def _first_pass(self, n: int) -> None:
        """Run the first pass up to ``n`` iterations in all."""
        n = min(n, self.n_iter)
        if self._pts is None:
            self._pts, self._dense = _refine_points(
                self.crop, self._core, self.d, n, self.knot, self.engine
            )
        elif n > self._done:
            self._pts, self._dense = _refine_points(
                self.crop, self._pts, self.d, n - self._done, self.knot, self.engine, False
            )
        self._done = max(self._done, n)

    def _result(self, passes: int, pass_iter: int = 2, coarse: bool = False) -> Centerline:
        return _ridge_result(
            self.crop,
            self._pts,
            self._dense,
            d=self.d,
            knot=self.knot,
            sampling_um=self.sampling_um,
            engine=self.engine,
            passes=passes,
            pass_iter=pass_iter,
            coarse=coarse,
        )

    def provisional(self) -> Centerline:
        """The provisional centre line (see the class docstring)."""
        if self._final is not None:
            return self._final
        self._first_pass(_PROVISIONAL_ITER)
        return self._result(_PROVISIONAL_PASSES, _PROVISIONAL_PASS_ITER, coarse=True)

    def final(self) -> Centerline:
        """The ridge route's centre line (:func:`ridge_centerline`)."""
        if self._final is None:
            self._first_pass(self.n_iter)
            self._final = self._result(2)
        return self._final


def ridge_centerline(
    crop: _Crop,
    *,
    bead_diameter_um: float,
    n_iter: int = 4,
    knot_spacing_um: float | None = None,
    sampling_um: float = 0.1,
    engine: str = "auto",
) -> Centerline:
    """Ridge route for one object (see the module docstring).

    ``engine``: ``"auto"`` | ``"numba"`` | ``"python"`` for the normal-plane moments."""
    engine = resolve_engine(engine)
    d = float(bead_diameter_um)
    knot = d if knot_spacing_um is None else float(knot_spacing_um)
    fit = RidgeFit(crop, d=d, knot=knot, sampling_um=sampling_um, engine=engine, n_iter=n_iter)
    return fit.final()


def _project(
    points: np.ndarray, poly: np.ndarray, engine: str = "python"
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest vertex of a dense polyline for each point: (distance um, arc length um).

    ``engine="numba"``: by the kernel :func:`_kernels.nearest_vertices` (brute force), else a
    k-d tree (the reference)."""
    s = arclength(poly)
    if engine == "numba" and poly.shape[0] > 0:
        from chainshape.contour._kernels import nearest_vertices

        dist = np.empty(points.shape[0])
        j = np.empty(points.shape[0], dtype=np.int64)
        nearest_vertices(
            np.ascontiguousarray(points[:, :3], dtype=np.float64),
            np.ascontiguousarray(poly[:, :3], dtype=np.float64),
            dist,
            j,
        )
        return dist, s[j]
    dist, j = cKDTree(poly).query(points)
    return dist, s[j]


def _rms_to_curve(points: np.ndarray, poly: np.ndarray, engine: str = "python") -> float:
    if points.shape[0] == 0:
        return float("nan")
    dist, _ = _project(points, poly[::2], engine)  # every second vertex of a 0.01 um polyline
    return float(np.sqrt(np.mean(dist**2)))


# --------------------------------------------------------------------------- bead route


def _bead_mean_shift_python(img, pad, off, v, d, sl, sz, n_iter, limits, c) -> np.ndarray:
    """NumPy reference of the bead mean shift (voxel coordinates (z, y, x), per-bead stop)."""
    c = c.copy()
    active = np.ones(c.shape[0], dtype=bool)
    for _ in range(n_iter):
        if not active.any():
            break
        ca = c[active]
        idx = np.rint(ca).astype(int)[:, None, :] + off[None, :, :]
        vals = np.clip(
            img[idx[..., 0] + pad[0], idx[..., 1] + pad[1], idx[..., 2] + pad[2]], 0, None
        )
        dlt = (idx - ca[:, None, :]) * v[None, None, :]
        r = np.sqrt(dlt[..., 1] ** 2 + dlt[..., 2] ** 2)
        # Gaussian window, tapered to zero at the bead surface: the light of the neighbours
        # (one-sided for end beads and in bends) barely enters, the bead's own light is symmetric
        taper = np.clip((TAPER_OUT * d - r) / (TAPER_W * d), 0.0, 1.0) ** 2
        w = taper * np.exp(-(r**2) / (2 * sl**2) - (dlt[..., 0] ** 2) / (2 * sz**2))
        wf = w * vals
        den = wf.sum(axis=1)
        ok = den > 0
        new = (wf[..., None] * idx).sum(axis=1) / np.where(ok, den, 1)[:, None]
        step = np.clip(new - ca, -0.3 * d / v, 0.3 * d / v)
        c_new = np.clip(ca + step, 0, limits)
        moved = np.abs(c_new - ca).max(axis=1)
        c_new[~ok] = ca[~ok]
        ids = np.flatnonzero(active)
        c[ids] = c_new
        active[ids[(moved < 1e-3) | ~ok]] = False
    return c


def _masked_maxima(
    G: np.ndarray, mask: np.ndarray, footprint: np.ndarray, threshold: float, engine: str = "python"
):
    """Local maxima of ``G`` inside ``mask``, (k, 3) voxel indices in raster order.

    The rule of scikit-image's ``peak_local_max(G, footprint=footprint, labels=mask,
    threshold_abs=threshold, exclude_border=False)`` for one label (the reference of the
    tests): in the mask's bounding box, ``G`` with the voxels outside the mask set to the
    lowest float, its maximum filter over ``footprint`` (edges repeated); a maximum is a mask
    voxel equal to it and above ``threshold``; where every mask voxel equals it (a flat
    object), the voxels that an opening of the mask removes. ``engine="numba"``: the maxima
    by :func:`~chainshape.contour._kernels.masked_maxima` (the same voxels), this code for a
    flat object.
    """
    if engine == "numba" and _kernel_footprint(footprint) is not None and G.dtype.kind == "f":
        from chainshape.contour._kernels import masked_maxima

        mask = np.asarray(mask, dtype=bool)
        roi = _mask_bbox(mask)
        if roi is None:
            return np.empty((0, 3), dtype=np.int64)
        all_max, pk, vals = masked_maxima(
            G, mask, np.zeros(3, dtype=np.int64), roi, _kernel_footprint(footprint)
        )
        if not all_max:
            return pk[vals > threshold]
    nz = [np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)]
    if any(i.size == 0 for i in nz):
        return np.empty((0, 3), dtype=np.int64)
    roi = tuple(slice(i[0], i[-1] + 1) for i in nz)
    m = mask[roi]
    img = G[roi].copy()
    img[~m] = np.finfo(img.dtype).min if np.issubdtype(img.dtype, np.floating) else 0
    if footprint.size == 1 or img.size == 1:
        out = img > threshold
    else:
        out = img == ndi.maximum_filter(img, footprint=footprint, mode="nearest")
        if np.all(out[m]):
            out = np.logical_xor(m, ndi.binary_opening(m))
        out &= img > threshold
    out &= m
    return np.argwhere(out) + np.array([i[0] for i in nz])


def _mask_bbox(mask: np.ndarray) -> np.ndarray | None:
    """The bounding box of a bool mask's voxels, (6,) int64 z0, z1, y0, y1, x0, x1 (half-open),
    by :func:`~chainshape.contour._kernels.mask_bbox` (a Fortran-ordered mask read as its
    C-ordered transpose); None where it is empty."""
    from chainshape.contour._kernels import mask_bbox

    out = np.empty(6, dtype=np.int64)
    if mask.flags.f_contiguous and not mask.flags.c_contiguous:
        if not mask_bbox(mask.T, out):
            return None
        return out[[4, 5, 2, 3, 0, 1]]
    return out if mask_bbox(mask, out) else None


def _kernel_footprint(footprint: np.ndarray) -> np.ndarray | None:
    """A footprint's offsets from its centre (k, 3) int64, nearest first (the maxima kernel
    stops at the first brighter neighbour); None where the kernel does not apply (an even
    size, the centre not in it)."""
    fp = np.asarray(footprint, dtype=bool)
    if fp.ndim != 3 or any(n % 2 == 0 for n in fp.shape) or not fp[tuple(n // 2 for n in fp.shape)]:
        return None
    off = np.argwhere(fp) - np.array(fp.shape) // 2
    return np.ascontiguousarray(off[np.argsort((off**2).sum(axis=1), kind="stable")])


@functools.lru_cache(maxsize=16)
def _bead_geometry(d: float, voxel_um: tuple, is2d: bool) -> dict:
    """The bead-scale constants of :func:`locate_beads` for one bead diameter and voxel size
    (read-only arrays): the smoothing (sigma and reach per axis, voxels, and its weights), the
    maxima's footprint and its kernel offsets, the mean shift's window."""
    v = np.asarray(voxel_um, dtype=float)
    sig = [0.0 if is2d else 0.2 * d / v[0], 0.2 * d / v[1], 0.2 * d / v[2]]
    reach = [int(3.0 * s + 0.5) if s > 1e-15 else 0 for s in sig]
    rad = 0.4 * d
    fz = 0 if is2d else int(np.floor(rad / v[0]))
    fy, fx = int(np.floor(rad / v[1])), int(np.floor(rad / v[2]))
    zz, yy, xx = np.mgrid[-fz : fz + 1, -fy : fy + 1, -fx : fx + 1]
    fp = ((zz * v[0]) ** 2 + (yy * v[1]) ** 2 + (xx * v[2]) ** 2) <= rad**2
    wz = 0 if is2d else int(np.ceil(0.9 * d / v[0]))
    win = np.array([wz, int(np.ceil(0.9 * d / v[1])), int(np.ceil(0.9 * d / v[2]))])
    weights = [
        None if w is None else np.ascontiguousarray(w, dtype=np.float64)
        for w in (_gaussian_weights(s, 3.0) for s in sig)
    ]
    out = {
        "sig": sig,
        "reach": reach,
        "weights": weights,
        "fp": fp,
        "fp_off": _kernel_footprint(fp),
        "win": win.astype(np.int64),
        "reach_vox": np.array(reach, dtype=np.int64),
        # the weights per axis for the kernel ([1.0]: no pass)
        "passes": tuple(np.ones(1) if w is None else w for w in weights),
    }
    for a in [fp, out["fp_off"], out["win"], out["reach_vox"], *out["passes"]]:
        a.setflags(write=False)
    return out


def _bead_box(crop: _Crop, geo: dict, bbox) -> tuple[np.ndarray, tuple]:
    """The first voxel (3,) and the slices of the object's bounding box ``bbox`` (z0, z1, y0,
    y1, x0, x1) grown by the smoothing's reach, within the crop."""
    reach = geo["reach"]
    shape = crop.mask.shape
    lo = [max(int(bbox[0]) - reach[0], 0), max(int(bbox[2]) - reach[1], 0)]
    lo.append(max(int(bbox[4]) - reach[2], 0))
    box = tuple(slice(lo[a], min(int(bbox[2 * a + 1]) + reach[a], shape[a])) for a in range(3))
    return np.array(lo, dtype=np.int64), box


def _bead_xyz(crop: _Crop, c: np.ndarray) -> np.ndarray:
    """Crop voxel coordinates (k, 3) (z, y, x) -> (k, 3) um (x, y, z) (in 2D at the plane)."""
    v = crop.voxel_um
    xyz = np.column_stack(
        [
            (c[:, 2] + crop.origin_vox[2]) * v[2],
            (c[:, 1] + crop.origin_vox[1]) * v[1],
            (c[:, 0] + crop.origin_vox[0]) * v[0],
        ]
    )
    if crop.is2d:
        xyz[:, 2] = crop.origin_vox[0] * v[0]
    return xyz


def locate_beads(
    crop: _Crop, *, bead_diameter_um: float, n_iter: int = 10, engine: str = "auto"
) -> np.ndarray:
    """Bead centres (x, y, z) um in one object: bead-scale maxima, then a weighted mean shift.

    The bead-scale smoothing (sigma 0.2 d) of the object's bounding box; its maxima within a
    0.4 d ball, inside the object, above 0.3 of its brightest (:func:`_masked_maxima`); from
    each, a mean shift on the raw intensities; of centres closer than d / 2 the brighter
    seed's.

    ``engine``: ``"auto"`` | ``"numba"`` | ``"python"`` (the reference: SciPy's filters and
    NumPy)."""
    engine = resolve_engine(engine)
    d = float(bead_diameter_um)
    v = crop.voxel_um
    geo = _bead_geometry(d, tuple(map(float, v)), bool(crop.is2d))
    sl, sz = 0.3 * d, 0.45 * d
    if engine == "numba":
        from chainshape.contour._kernels import (
            bead_box,
            bead_mean_shift,
            masked_gaussian,
            masked_maxima,
            merged_centres,
        )

        # (one kernel for all of it would save ~50 us per object, but its first-use
        # compilation re-optimises the kernels it calls: +6 s)
        img, origin, vox = crop.kernel_args("img")  # float32, C-ordered
        mask = np.ascontiguousarray(crop.mask)
        b = np.empty(12, dtype=np.int64)
        if not bead_box(mask, geo["reach_vox"], b):
            return np.empty((0, 3))
        bbox, lo, hi = b[:6], b[6:9], b[9:]
        # the bead-scale smoothing is read inside the object only: smooth its bounding box
        # plus the filter's radius (the same values there as smoothing the whole crop)
        if crop.img.dtype == np.float32:
            # the smoothing at the object's voxels only (the maxima read nothing else)
            G, P1, P2 = np.empty((3, *(hi - lo)), dtype=np.float32)
            masked_gaussian(img, lo, hi, mask, bbox, *geo["passes"], G, P1, P2)
        else:
            G = ndi.gaussian_filter(
                crop.img[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]],
                geo["sig"],
                mode="constant",
                truncate=3.0,
            )
        all_max, pk, gval = masked_maxima(G, mask, lo, bbox, geo["fp_off"])
        # maxima above 0.3 of the object's brightest (its brightest voxel is one of them)
        thr = 0.3 * gval.max()
        if all_max:  # a flat object: the reference's rule
            box = tuple(slice(a, z) for a, z in zip(lo, hi, strict=True))
            pk = _masked_maxima(G, mask[box], geo["fp"], thr) + lo
            gval = G[tuple((pk - lo).T)]
        else:
            sel = gval > thr
            pk, gval = pk[sel], gval[sel]
        if pk.shape[0] == 0:
            return np.empty((0, 3))
        c = pk.astype(float)
        bead_mean_shift(img, geo["win"], vox, d, sl, sz, TAPER_OUT, TAPER_W, n_iter, c)
        return merged_centres(c, gval.astype(np.float64), origin, vox, bool(crop.is2d), 0.5 * d)
    nzi = [
        np.flatnonzero(crop.mask.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)
    ]
    if any(i.size == 0 for i in nzi):
        return np.empty((0, 3))
    lo, box = _bead_box(crop, geo, [x for i in nzi for x in (i[0], i[-1] + 1)])
    G = ndi.gaussian_filter(crop.img[box], geo["sig"], mode="constant", truncate=3.0)
    in_box = crop.mask[box]
    gmax = G[in_box].max()
    # maxima within the footprint, inside the object, above 0.3 of its brightest; in raster order
    pk = _masked_maxima(G, in_box, geo["fp"], 0.3 * gmax)
    if pk.shape[0] == 0:
        return np.empty((0, 3))
    seeds = (pk + lo).astype(float)
    # mean shift on the raw (background-subtracted) intensities
    wz, wy, wx = (int(w) for w in geo["win"])
    oz, oy, ox = np.mgrid[-wz : wz + 1, -wy : wy + 1, -wx : wx + 1]
    off = np.stack([oz.ravel(), oy.ravel(), ox.ravel()], axis=1)
    pad = np.array([wz, wy, wx])
    img = np.pad(crop.img, [(p, p) for p in pad])
    limits = np.array(crop.img.shape, dtype=float) - 1
    c = _bead_mean_shift_python(img, pad, off, v, d, sl, sz, n_iter, limits, seeds)
    xyz = _bead_xyz(crop, c)
    # merge duplicates closer than d/2 (keep the brighter seed)
    gval = G[tuple((np.round(seeds).astype(int) - lo).T)]
    order = np.argsort(-gval)
    close = np.sqrt(((xyz[:, None, :] - xyz[None, :, :]) ** 2).sum(axis=2)) < 0.5 * d
    keep = np.zeros(xyz.shape[0], dtype=bool)
    for i in order:
        if not (close[i] & keep).any():
            keep[i] = True
    return xyz[keep]


def link_beads(
    beads_um: np.ndarray, *, bead_diameter_um: float, tolerance: tuple[float, float] = (0.7, 1.35)
) -> list[np.ndarray]:
    """Link bead centres at contact distance into ordered chains.

    Parameters
    ----------
    beads_um : (n, 3) ndarray, um
    bead_diameter_um : float
        d, um.
    tolerance : (float, float)
        Accepted neighbour distances, in units of d.

    Returns
    -------
    list of (n_i, 3) ndarray
        Each chain's bead centres in order along the chain (branches are cut: a bead with more
        than two contacts keeps the two most nearly opposite ones).
    """
    b = np.asarray(beads_um, dtype=float)
    n = b.shape[0]
    if n == 0:
        return []
    d = float(bead_diameter_um)
    D = np.linalg.norm(b[:, None] - b[None], axis=2)
    adj = (D >= tolerance[0] * d) & (D <= tolerance[1] * d)
    # a bead with more than two contacts (a touching chain) keeps the two most nearly opposite
    # ones (the straightest continuation through it), mutually
    for i in np.argsort(-adj.sum(axis=1)):
        nb = np.flatnonzero(adj[i])
        if nb.size <= 2:
            continue
        u = b[nb] - b[i]
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        cosm = u @ u.T
        np.fill_diagonal(cosm, np.inf)
        j, k = np.unravel_index(np.argmin(cosm), cosm.shape)
        drop = np.setdiff1d(nb, nb[[j, k]])
        adj[i, drop] = False
        adj[drop, i] = False
    ncomp, lab = connected_components(adj, directed=False)
    chains = []
    for c in range(ncomp):
        members = np.flatnonzero(lab == c)
        deg = adj[np.ix_(members, members)].sum(axis=1)
        ends = members[deg <= 1]
        start = int(ends[0]) if ends.size else int(members[0])
        order = [start]
        prev = -1
        while True:
            nb = [j for j in np.flatnonzero(adj[order[-1]]) if j != prev and j not in order]
            if not nb:
                break
            prev = order[-1]
            order.append(int(nb[0]))
        chains.append(b[np.array(order)])
    return chains


def _bead_centerline(
    beads: np.ndarray, d: float, sampling_um: float, route: str, notes: list, engine: str = "auto"
) -> Centerline:
    """The centre line through ordered bead centres (n, 3) um: the interpolating cubic spline
    (:func:`_interp_curve`), its length with both ends extended by d / 2, points every
    ``sampling_um``. ``engine="numba"``: the curve by :func:`~chainshape.contour._kernels.
    bead_curve` (the same to rounding; this code, the reference, where it declines)."""
    ok = False
    kernels = resolve_engine(engine) == "numba"
    if kernels:
        from chainshape.contour._kernels import bead_curve, gap_rms

        b64 = np.ascontiguousarray(beads, dtype=np.float64)
        tips = np.empty((2, 3))
        ok, points, s_out, length = bead_curve(b64, d, 0.5 * d, _DENSE_UM, sampling_um, tips)
    if not ok:
        dense = _interp_curve(beads)
        ext = _end_extension(dense, d, 0.5 * d)
        se = arclength(ext)
        tips = ext[[0, -1]]
        length = float(se[-1] - se[0])
        points, s_out = _resample(dense, sampling_um)
    # the scatter of the neighbour distances about d estimates the localisation error
    # (a distance mixes two independent errors: divide by sqrt 2)
    if kernels:
        loc = float(gap_rms(b64, float(d)))
    else:
        gaps = np.linalg.norm(np.diff(beads, axis=0), axis=1)
        loc = float(np.sqrt(np.mean((gaps - d) ** 2) / 2)) if gaps.size else float("nan")
    return Centerline(
        points,
        s_out,
        tips,
        float(length),
        beads.copy(),
        int(beads.shape[0]),
        True,
        route,
        loc,
        notes,
    )


def beads_regular(beads: np.ndarray, d: float, length_um: float | None = None) -> bool:
    """True when consecutive centres are at contact (0.75-1.3 d) and the count fits the length."""
    if beads.shape[0] < 2:
        return False
    gaps = np.linalg.norm(np.diff(beads, axis=0), axis=1)
    if np.any(gaps < 0.75 * d) or np.any(gaps > 1.3 * d):
        return False
    return not (length_um is not None and abs(beads.shape[0] - length_um / d) > 0.75)


def bead_route_centerlines(
    crop: _Crop, *, bead_diameter_um: float, sampling_um: float = 0.1, engine: str = "auto"
) -> list[Centerline]:
    """Bead route for one object: one Centerline per linked chain of >= 2 beads."""
    d = float(bead_diameter_um)
    beads = locate_beads(crop, bead_diameter_um=d, engine=engine)
    out = []
    for ch in link_beads(beads, bead_diameter_um=d):
        if ch.shape[0] >= 2:
            out.append(_bead_centerline(ch, d, sampling_um, "beads", [], engine))
    return out


def _ring_median_ratio(crop: _Crop, beads: np.ndarray, d: float, engine: str = "auto"):
    """Across the axis half-way between consecutive beads (n, 3) um, the smoothed image's
    middle sample over its largest along the in-plane normal (+-0.8 d); their median (float32).

    ``engine="numba"`` (a float32 smoothed crop): by
    :func:`~chainshape.contour._kernels.ring_median_ratio` (the same to rounding)."""
    u = np.arange(-0.8 * d, 0.8 * d + 1e-9, 0.02)
    if resolve_engine(engine) == "numba" and crop.smooth.dtype == np.float32:
        from chainshape.contour._kernels import ring_median_ratio

        img, origin, vox = crop.kernel_args("smooth")
        b = np.ascontiguousarray(beads, dtype=np.float64)
        return np.float32(ring_median_ratio(img, origin, vox, b, u, crop.is2d))
    mid = 0.5 * (beads[1:] + beads[:-1])
    t = beads[1:] - beads[:-1]
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    n1, _ = _normals(t, crop.is2d)
    prof = crop.sample(mid[:, None, :] + u[None, :, None] * n1[:, None, :], "smooth")
    centre = prof[:, u.size // 2]
    ratio = centre / np.maximum(prof.max(axis=1), 1e-12)
    return np.median(ratio)


def _ring_like_between(crop: _Crop, beads: np.ndarray, d: float, engine: str = "auto") -> bool:
    """True when the chain is dark on its axis half-way between the found maxima."""
    return bool(_ring_median_ratio(crop, beads, d, engine) < 0.7)


def _beads_on_ridge(
    beads: np.ndarray, full: np.ndarray, d: float, length_um: float, engine: str = "python"
) -> tuple[int, np.ndarray, float, bool, float]:
    """The hybrid route's tests of the bead maxima (n, 3) um against the ridge ``full`` (its
    points from tip to tip): (number of maxima off the line, the maxima on it in order along
    it, their spacing (NaN unless regular), whether they are regular at contact and their
    number fits ``length_um``, their RMS distance from the ridge um).

    ``engine="numba"``: by the kernel :func:`_kernels.beads_on_ridge`; this is its reference.
    """
    if engine == "numba":
        from chainshape.contour._kernels import beads_on_ridge

        n_off, idx, spacing, regular, rms = beads_on_ridge(
            np.ascontiguousarray(beads, dtype=np.float64),
            np.ascontiguousarray(full, dtype=np.float64),
            d,
            0.35,
            OFF_LINE_D,
            float(length_um),
        )
        return int(n_off), beads[idx], float(spacing), bool(regular), float(rms)
    dist, s = _project(beads, full)
    on = dist < 0.35 * d
    # a maximum inside a single chain's mask lies within its half-width (~d/2 plus blur) of the
    # centre line; one beyond OFF_LINE_D d belongs to a second chain lying against this one
    n_off = int(np.count_nonzero(dist > OFF_LINE_D * d))
    sel = beads[on][np.argsort(s[on], kind="stable")]
    spacing = float("nan")
    if sel.shape[0] >= 3:
        gaps = np.linalg.norm(np.diff(sel, axis=0), axis=1)
        if np.std(gaps) < 0.1 * np.mean(gaps):
            spacing = float(np.median(gaps))
    regular = beads_regular(sel, d, length_um)
    return n_off, sel, spacing, regular, _rms_to_curve(sel, full)


def hybrid_centerline(
    crop: _Crop,
    *,
    bead_diameter_um: float,
    sampling_um: float = 0.1,
    ridge: Centerline | None = None,
    engine: str = "auto",
    fit: RidgeFit | None = None,
) -> Centerline:
    """Hybrid route: the ridge curve, replaced by the beads on it when they are resolved.

    ``ridge``: the object's ridge centre line (computed when None). ``fit``: the object's
    :class:`RidgeFit` when ``ridge`` is its provisional centre line; the tests use it, and the
    final ridge is computed only where the beads are not taken (it may raise ValueError)."""
    engine = resolve_engine(engine)
    d = float(bead_diameter_um)
    if ridge is None:
        ridge = ridge_centerline(crop, bead_diameter_um=d, sampling_um=sampling_um, engine=engine)
    n_off, spacing = 0, float("nan")

    def ridge_result(note: str) -> Centerline:
        out = fit.final() if fit is not None else ridge
        changes = {}
        if n_off:
            changes["n_beads_off_line"] = n_off
        if np.isfinite(spacing):
            changes["bead_spacing_um"] = spacing
        out = dataclasses.replace(out, **changes)
        out.notes.append(note)
        return out

    beads = locate_beads(crop, bead_diameter_um=d, engine=engine)
    if beads.shape[0] < 2:
        return ridge_result("beads not resolved: fewer than two found")
    # the ridge curve from tip to tip
    full = np.concatenate([ridge.tips_um[:1], ridge.points_um, ridge.tips_um[1:]])
    n_off, sel, spacing, regular, rms = _beads_on_ridge(beads, full, d, ridge.length_um, engine)
    if not regular:
        return ridge_result("beads not resolved: irregular spacing or count")
    if _ring_like_between(crop, sel, d, engine):
        return ridge_result(
            "beads not resolved: dark bead centres between the maxima "
            "(ring-labelled beads; the maxima are the contacts)"
        )
    cl = _bead_centerline(sel, d, sampling_um, "hybrid", list(ridge.notes), engine)
    return Centerline(
        cl.points_um,
        cl.s_um,
        cl.tips_um,
        cl.length_um,
        cl.beads_um,
        cl.n_beads,
        True,
        "hybrid",
        rms,
        cl.notes,
        spacing,
        n_off,
    )
