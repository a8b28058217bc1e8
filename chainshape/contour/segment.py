"""Segmentation of bead chains in confocal stacks: background, denoising, threshold, objects.

Steps (:func:`segment`):

1. background: a smooth field from block medians (blocks of about four bead diameters per
   z-slice, bilinearly interpolated), subtracted from the raw stack;
2. noise: the robust (MAD) standard deviation of the residual;
3. denoising: a Gaussian of 0.12 d (um, anisotropic in voxels), on a 2 x 2 laterally binned
   copy when the pixels are finer than 0.15 d (the mask only separates objects; centre lines
   are refined on the full-resolution data);
4. hysteresis threshold between ``max(4 sigma, 0.2 S)`` and ``max(6 sigma, 0.4 S)``, where sigma
   is the noise of the smoothed stack and S its 99th percentile among clearly bright voxels;
   per-slice hole filling closes the dark centres of ring-labelled beads;
5. connected objects (26-connectivity), each measured and either kept as a chain candidate or
   rejected with a reason: ``debris`` (smaller than half a bead), ``single bead`` (shorter than
   1.6 d), ``aggregate`` (thicker than a bead).
"""

from __future__ import annotations

import os
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import cache, cached_property

import numpy as np
import pandas as pd
from scipy import ndimage as ndi

from chainshape.contour.centerline import _gaussian_weights, gaussian, resolve_engine
from labframe.errors import InputError

#: Objects shorter than this many bead diameters are single beads (segment's default).
MIN_LENGTH_BEADS = 1.6

#: Columns of the table of rejected objects (rejected.csv).
REJECTED_COLUMNS = [
    "object",
    "reason",
    "x_um",
    "y_um",
    "z_um",
    "volume_um3",
    "extent_um",
    "thickness_um",
    "touches_border",
]

__all__ = [
    "MIN_LENGTH_BEADS",
    "REJECTED_COLUMNS",
    "ObjectInfo",
    "Segmentation",
    "empty_rejected",
    "estimate_background",
    "rejected_row",
    "robust_sigma",
    "segment",
]


@dataclass(frozen=True)
class ObjectInfo:
    """One connected bright object.

    Attributes
    ----------
    label : int
        Its value in :attr:`Segmentation.labels`.
    bbox : tuple of slice
        Bounding box in voxels ``(z, y, x)``.
    n_voxels : int
    volume_um3 : float
    extent_um : float
        Largest distance between two of its voxels along its principal axis, um.
    thickness_um : float
        Twice the largest distance from a voxel inside to the object's surface, um.
    centroid_um : (3,) ndarray
        ``(x, y, z)``, um.
    touches_border : str
        Comma-separated stack faces it touches (``x-``, ``x+``, ``y-``, ``y+``, ``z-``, ``z+``),
        empty if none (z faces only for stacks with more than one slice).
    """

    label: int
    bbox: tuple
    n_voxels: int
    volume_um3: float
    extent_um: float
    thickness_um: float
    centroid_um: np.ndarray
    touches_border: str


@dataclass(frozen=True)
class _ResidualSource:
    """A residual not kept whole: the input and its background field, from which
    :func:`_kernels.residual_box` makes any box of it (the values of the whole array)."""

    src: np.ndarray  # the stack as the kernels read it (uint8, uint16 or float32)
    med: np.ndarray  # (nz, gy, gx) float32 block medians, or (nz, 1, 1) one value per slice
    weights: tuple  # (iy, ty, ix, tx) of the bilinear field

    @property
    def shape(self) -> tuple:
        return self.src.shape

    def box_into(self, bbox, out: np.ndarray) -> np.ndarray:
        from chainshape.contour._kernels import residual_box

        residual_box(self.src, self.med, *self.weights, *(sl.start for sl in bbox), out)
        return out


@dataclass
class Segmentation:
    """Result of :func:`segment`.

    Attributes
    ----------
    residual : (z, y, x) float32 ndarray
        Background-subtracted raw stack (photons); where :func:`segment` did not keep it
        (``keep_residual=False``), made on first access from the input and its background
        (:meth:`residual_in` gives a box of it without the whole array).
    smoothed : (z, y', x') float32 ndarray
        Denoised residual on the segmentation grid (laterally binned 2 x 2 when the pixels are
        finer than 0.15 d, else the stack's grid).
    labels : (z, y, x) int32 ndarray
        Object labels (0 = background), on the stack's grid (made from ``grid_labels`` on first
        access; :meth:`labels_in` gives a box of it without the whole array).
    grid_labels : (z, y', x') int32 ndarray
        The labels on the segmentation grid (that of ``smoothed``).
    grid_bin : int
        Lateral binning b of the segmentation grid (1 or 2).
    noise_sigma : float
        Robust noise of the residual, photons.
    signal_level : float
        S, the bright level used for the relative thresholds, photons.
    thresholds : (float, float)
        Low and high hysteresis thresholds on the smoothed stack.
    candidates : list of ObjectInfo
        Objects kept as chain candidates.
    rejected : DataFrame
        ``object, reason, x_um, y_um, z_um, volume_um3, extent_um, thickness_um``.
    saturated_fraction : float
        Fraction of foreground voxels at the maximum of the integer input type.
    warnings : list of str
    projection : (y, x) ndarray or None
        Maximum projection of the input stack along z, in its type (``segment(...,
        projection=True)``), else None.
    """

    _residual: np.ndarray | _ResidualSource
    smoothed: np.ndarray
    grid_labels: np.ndarray
    grid_bin: int
    noise_sigma: float
    signal_level: float
    thresholds: tuple[float, float]
    candidates: list[ObjectInfo]
    rejected: pd.DataFrame
    saturated_fraction: float
    warnings: list[str] = field(default_factory=list)
    engine: str = "auto"
    #: label -> (z, y, x) distance (um) of each voxel of the candidate's bounding box to the
    #: object's surface (0 outside it), as measured for ``thickness_um``; the ridge route's
    #: initial path reuses it
    distance_um: dict = field(default_factory=dict, repr=False)
    projection: np.ndarray | None = field(default=None, repr=False)

    @property
    def shape(self) -> tuple:
        """(nz, ny, nx) of the stack."""
        return tuple(self._residual.shape)

    @cached_property
    def residual(self) -> np.ndarray:
        if isinstance(self._residual, np.ndarray):
            return self._residual
        out = np.empty(self.shape, dtype=np.float32)
        return self._residual.box_into(tuple(slice(0, n) for n in self.shape), out)

    def residual_in(self, bbox, out: np.ndarray | None = None) -> np.ndarray:
        """``residual[bbox]`` (a new float32 array, or written into ``out``) for a box of
        slices with steps of 1 inside the stack, without the whole residual."""
        bbox = tuple(slice(*sl.indices(n)[:2]) for sl, n in zip(bbox, self.shape, strict=True))
        if out is None:
            out = np.empty(tuple(sl.stop - sl.start for sl in bbox), dtype=np.float32)
        if "residual" in self.__dict__ or isinstance(self._residual, np.ndarray):
            out[...] = self.residual[bbox]
            return out
        return self._residual.box_into(bbox, out)

    @cached_property
    def labels(self) -> np.ndarray:
        if self.grid_bin == 1:
            return self.grid_labels
        return _upsample_labels(
            self.grid_labels, self.grid_bin, self.shape[1:], resolve_engine(self.engine)
        )

    def labels_in(self, bbox) -> np.ndarray:
        """``labels[bbox]`` (a copy) for a box of slices with steps of 1 on the stack's grid."""
        if "labels" in self.__dict__ or self.grid_bin == 1:
            return self.labels[bbox].copy()
        return _labels_window(self.grid_labels, self.grid_bin, bbox, self.shape[1:])


def robust_sigma(values: np.ndarray) -> float:
    """1.4826 * median absolute deviation (Gaussian-consistent), of a sample of ``values``."""
    v = _sigma_sample(values)
    med = np.median(v)
    return float(1.4826 * np.median(np.abs(v - med)))


def _sigma_step(n: int) -> int:
    """The stride of :func:`_sigma_sample` for ``n`` values: a strided sample of ~300 000 values
    above 600 000 (0.1 % precision on sigma), else every value."""
    return n // 300_000 if n > 600_000 else 1


def _sigma_sample(values: np.ndarray) -> np.ndarray:
    """The float64 sample of :func:`robust_sigma` (a copy)."""
    v = np.asarray(values).ravel()
    return v[:: _sigma_step(v.size)].astype(np.float64)


def _robust_sigma(values: np.ndarray, engine: str) -> float:
    """:func:`robust_sigma`, its medians by the kernels with ``engine="numba"`` (the same
    value)."""
    values = np.asarray(values)
    if engine != "numba" or values.size == 0:
        return robust_sigma(values)
    return _sample_sigma(_sigma_sample(values), values.dtype)


def _sample_sigma(sample: np.ndarray, dtype) -> float:
    """1.4826 * the median absolute deviation of a non-empty float64 sample (overwritten) of
    values of ``dtype``, by the kernels: those of uint8 / uint16 by counting, others by
    selection (the same value as :func:`robust_sigma`'s medians)."""
    from chainshape.contour._kernels import (
        median_abs_deviation,
        median_abs_deviation_counted,
    )

    dtype = np.dtype(dtype)
    if dtype.kind == "u" and dtype.itemsize <= 2:
        return float(1.4826 * median_abs_deviation_counted(sample, np.iinfo(dtype).max))
    return float(1.4826 * median_abs_deviation(sample))


#: input types whose float32 values the numba kernels of the background read directly
_KERNEL_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32))


def estimate_background(
    stack: np.ndarray,
    *,
    voxel_um,
    block_um: float,
    flat_tolerance: float | None = None,
    engine: str = "python",
) -> np.ndarray:
    """Smooth background per z-slice from lateral block medians, same shape as ``stack``.

    Parameters
    ----------
    stack : (z, y, x) ndarray
    voxel_um : (3,) floats, um
    block_um : float
        Lateral block size, um (several bead diameters, so that chains are a minority of each
        block).
    flat_tolerance : float, optional
        If every block median is within this of its slice's median, return the per-slice
        medians (broadcast, read-only) instead of the interpolated field.
    engine : {"python", "numba"}
        The block medians and the interpolation by NumPy or by the kernels of
        :mod:`chainshape.contour._kernels` (the same medians; the interpolation to float32
        rounding).
    """
    kind, med, weights = _background_nodes(stack, voxel_um, block_um, flat_tolerance, engine)
    if kind == "one block":
        return np.broadcast_to(med[:, None, None], stack.shape).astype(np.float32)
    if kind == "flat":
        return np.broadcast_to(med[:, None, None], stack.shape)
    if engine == "numba":
        from chainshape.contour._kernels import bilinear_field

        out = np.empty(stack.shape, dtype=np.float32)
        bilinear_field(med, *weights, out)
        return out
    return _bilinear_python(med, *weights)


def _background_nodes(stack, voxel_um, block_um: float, flat_tolerance, engine: str):
    """The background of :func:`estimate_background` as ``(kind, values, weights)``: kind
    "one block" or "flat", one value per slice (nz,); "field", the (nz, gy, gx) float32 block
    medians and the weights ``(iy, ty, ix, tx)`` of their bilinear interpolation."""
    nz, ny, nx = stack.shape
    by = max(int(round(block_um / voxel_um[1])), 4)
    bx = max(int(round(block_um / voxel_um[2])), 4)
    gy, gx = max(ny // by, 1), max(nx // bx, 1)
    kernel = engine == "numba" and stack.dtype in _KERNEL_DTYPES
    if gy == 1 and gx == 1:
        if kernel:
            med = _block_medians_numba(stack, 0, 0, (1, 1), (ny, nx), 1)[:, 0, 0]
        else:
            med = np.median(stack.reshape(nz, -1), axis=1)
        return "one block", med, None
    cy, cx = gy * by if gy > 1 else ny, gx * bx if gx > 1 else nx
    ylo, xlo = (ny - cy) // 2, (nx - cx) // 2
    # median of every second pixel of each block (plenty for a smooth background), (nz, gy, gx)
    if kernel:
        med = _block_medians_numba(stack, ylo, xlo, (gy, gx), (cy // gy, cx // gx), 2)
    else:
        med = _block_medians(stack, ylo, xlo, (gy, gx), (cy // gy, cx // gx))
    if flat_tolerance is not None:
        per_slice = np.median(med.reshape(nz, -1), axis=1)
        if np.max(np.abs(med - per_slice[:, None, None])) <= flat_tolerance:
            # flat within the tolerance: one value per slice, no interpolation needed
            return "flat", per_slice, None
    # bilinear interpolation between block centres (edges extended)
    yc = ylo + (np.arange(gy) + 0.5) * (cy / gy) - 0.5
    xc = xlo + (np.arange(gx) + 0.5) * (cx / gx) - 0.5
    iy, ty = _interp_weights(np.arange(ny), yc)
    ix, tx = _interp_weights(np.arange(nx), xc)
    return "field", med, (iy, ty, ix, tx)


def _block_medians(img, ylo: int, xlo: int, grid, block) -> np.ndarray:
    """(nz, gy, gx) medians of every second pixel of each block."""
    (gy, gx), (by, bx) = grid, block
    core = img[:, ylo : ylo + gy * by, xlo : xlo + gx * bx]
    blocks = core.reshape(img.shape[0], gy, by, gx, bx)
    return np.median(blocks[:, :, ::2, :, ::2], axis=(2, 4)).astype(np.float32)


def _block_medians_numba(img, ylo: int, xlo: int, grid, block, step: int) -> np.ndarray:
    """(nz, gy, gx) float32 medians of every ``step``-th pixel of each block, by the kernel."""
    from chainshape.contour._kernels import block_medians

    out = np.empty((img.shape[0], *grid), dtype=np.float32)
    src = np.ascontiguousarray(img)
    args = (src, ylo, xlo, block[0], block[1], step, src.dtype.kind == "u", out)
    _in_threads(block_medians, img.shape[0] * grid[0], *args)
    return out


def _interp_weights(q: np.ndarray, nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-linear interpolation at ``q`` between ``nodes`` (constant beyond the ends):
    the lower node of each query and the weight ``t`` of the next one."""
    if nodes.size == 1:
        return np.zeros(q.size, dtype=np.int64), np.zeros(q.size)
    f = np.interp(q, nodes, np.arange(nodes.size, dtype=float))
    i0 = np.clip(np.floor(f).astype(np.int64), 0, nodes.size - 2)
    return i0, f - i0


def _interp_matrix(i0: np.ndarray, t: np.ndarray, n_nodes: int) -> np.ndarray:
    """(len(i0), n_nodes) matrix of the weights of :func:`_interp_weights`."""
    W = np.zeros((i0.size, n_nodes), dtype=np.float32)
    W[np.arange(i0.size), i0] = 1 - t
    W[np.arange(i0.size), np.minimum(i0 + 1, n_nodes - 1)] += t
    return W


def _bilinear_python(med, iy, ty, ix, tx) -> np.ndarray:
    """NumPy reference: the (nz, ny, nx) bilinear interpolation of the block values."""
    Wy = _interp_matrix(iy, ty, med.shape[1])
    Wx = _interp_matrix(ix, tx, med.shape[2])
    return np.einsum("yg,kgh,xh->kyx", Wy, med, Wx, optimize=True).astype(np.float32)


def _bin_python(img: np.ndarray, b: int) -> np.ndarray:
    """NumPy reference: lateral b x b binning by the mean (incomplete edge bins dropped)."""
    nz, ny, nx = img.shape
    ny2, nx2 = ny // b * b, nx // b * b
    return img[:, :ny2, :nx2].reshape(nz, ny2 // b, b, nx2 // b, b).mean(axis=(2, 4))


def _gaussian_python(img: np.ndarray, sigma_vox) -> np.ndarray:
    """SciPy reference of the denoising Gaussian (edges extended, 3 sigma, float32 passes)."""
    return ndi.gaussian_filter(img, sigma_vox, mode="nearest", truncate=3.0, output=np.float32)


@cache
def _thread_pool(n: int, role: str = "passes") -> ThreadPoolExecutor:
    """A pool of ``n`` threads kept for the whole-stack passes (``role`` "passes") or the
    objects of a frame ("objects"; separate, so that an object's work may itself run
    passes). Idle threads wait without spinning, unlike an OpenMP team, whose spinning would
    take a core from the threads that run next."""
    return ThreadPoolExecutor(n, thread_name_prefix=f"chainshape-contour-{role}")


if hasattr(os, "register_at_fork"):
    # a forked child has none of the parent's threads: its first call makes new pools
    os.register_at_fork(after_in_child=_thread_pool.cache_clear)


def _in_threads(kernel, n: int, *args) -> None:
    """``kernel(*args, lo, hi)`` over ``0 .. n - 1`` cut into numba's thread count
    (``numba.get_num_threads()``) of contiguous ranges: the first in this thread, the others
    in :func:`_thread_pool` (``kernel`` releases the GIL)."""
    import numba

    nt = max(min(int(numba.get_num_threads()), n), 1)
    if nt == 1:
        kernel(*args, 0, n)
        return
    cuts = [n * t // nt for t in range(nt + 1)]
    futures = [
        _thread_pool(nt - 1).submit(kernel, *args, cuts[t], cuts[t + 1]) for t in range(1, nt)
    ]
    kernel(*args, cuts[0], cuts[1])
    for f in futures:
        f.result()


def _in_background(fn, *args) -> Future:
    """``fn(*args)`` in :func:`_thread_pool`, or in this thread at once where numba runs one
    thread: its Future."""
    import numba

    nt = int(numba.get_num_threads())
    if nt > 1:
        return _thread_pool(nt - 1).submit(fn, *args)
    done: Future = Future()
    done.set_result(fn(*args))
    return done


def _smooth(img: np.ndarray, sigma_vox, engine: str) -> np.ndarray:
    if engine != "numba":
        return _gaussian_python(img, sigma_vox)
    if img.dtype == np.float32:
        # the separable passes plane by plane through two cache-resident planes (not three
        # passes over the stack), runs of planes in threads: the same values as gaussian()
        from chainshape.contour._kernels import smooth_planes

        src = np.ascontiguousarray(img)
        w = [
            np.empty(0) if x is None else x for x in (_gaussian_weights(s, 3.0) for s in sigma_vox)
        ]
        out = np.empty_like(src)
        _in_threads(smooth_planes, src.shape[0], src, *w, out)
        return out
    return gaussian(img, sigma_vox, mode="nearest", truncate=3.0, engine="numba", parallel=True)


def _upsample_python(labels: np.ndarray, b: int, shape_yx) -> np.ndarray:
    """NumPy reference: labels of a laterally b x b binned grid on the full grid."""
    ny, nx = shape_yx
    up = np.repeat(np.repeat(labels, b, axis=1), b, axis=2)
    if up.shape[1] < ny or up.shape[2] < nx:
        up = np.pad(up, [(0, 0), (0, ny - up.shape[1]), (0, nx - up.shape[2])], mode="edge")
    return up


def _labels_window(grid_labels: np.ndarray, b: int, bbox, shape_yx) -> np.ndarray:
    """The labels of a b x b binned grid in a box of the full grid (edge rows / columns of
    the binned grid repeated, as :func:`_upsample_labels`)."""
    full = (grid_labels.shape[0], *shape_yx)
    zs, ys, xs = (slice(*sl.indices(n)[:2]) for sl, n in zip(bbox, full, strict=True))
    jj = np.minimum(np.arange(ys.start, ys.stop) // b, grid_labels.shape[1] - 1)
    ii = np.minimum(np.arange(xs.start, xs.stop) // b, grid_labels.shape[2] - 1)
    return grid_labels[zs][:, jj][:, :, ii]


def _distance_python(sub: np.ndarray, voxel_um, pad_z: bool) -> np.ndarray:
    """SciPy reference of :func:`_kernels.distance_inside`: the distance (um) of each voxel of
    ``sub`` to the nearest voxel outside it, the box's surroundings counting as outside (with
    ``pad_z`` False, of a single slice, in its plane)."""
    if not pad_z:
        return ndi.distance_transform_edt(np.pad(sub[0], 1), sampling=voxel_um[1:])[1:-1, 1:-1][
            None
        ]
    return ndi.distance_transform_edt(np.pad(sub, 1), sampling=voxel_um)[1:-1, 1:-1, 1:-1]


def _object_distance(grid_labels, b: int, bbox, lab: int, voxel_um, pad_z: bool):
    """(mask, distance um) of object ``lab`` in a box of the full grid, by one kernel (the
    labels window of :func:`_labels_window` and the transform of :func:`_distance_python`)."""
    from chainshape.contour._kernels import object_mask_distance

    shape = tuple(sl.stop - sl.start for sl in bbox)
    mask = np.empty(shape, dtype=bool)
    dt = np.empty(shape)
    object_mask_distance(
        np.ascontiguousarray(grid_labels, dtype=np.int32),
        b,
        bbox[0].start,
        bbox[1].start,
        bbox[2].start,
        lab,
        np.asarray(voxel_um, dtype=np.float64),
        pad_z,
        mask,
        dt,
    )
    return mask, dt


def _upsample_labels(labels: np.ndarray, b: int, shape_yx, engine: str = "python") -> np.ndarray:
    """Labels of a laterally b x b binned grid -> full grid (edge rows / columns repeated)."""
    if engine != "numba":
        return _upsample_python(labels, b, shape_yx)
    from chainshape.contour._kernels import upsample_labels

    up = np.empty((labels.shape[0], *shape_yx), dtype=np.int32)
    upsample_labels(np.ascontiguousarray(labels, dtype=np.int32), b, up)
    return up


def _upsample_boxes(objs: list, b: int, grid_yx, shape_yx) -> list:
    """Bounding boxes on a laterally b x b binned grid -> on the full grid (the last row /
    column of the binned grid covers the full grid's remainder)."""
    (my, mx), (ny, nx) = grid_yx, shape_yx
    out = []
    for bb in objs:
        if bb is None:
            out.append(None)
            continue
        ys = slice(bb[1].start * b, ny if bb[1].stop == my else bb[1].stop * b)
        xs = slice(bb[2].start * b, nx if bb[2].stop == mx else bb[2].stop * b)
        out.append((bb[0], ys, xs))
    return out


def hysteresis_labels(
    smoothed: np.ndarray,
    low: float,
    high: float,
    *,
    engine: str = "auto",
    row_max: np.ndarray | None = None,
) -> tuple[np.ndarray, list]:
    """Hysteresis threshold and labels: 26-connected regions above ``low`` that reach ``high``.

    Parameters
    ----------
    smoothed : (nz, ny, nx) ndarray
    low, high : float
        Thresholds, same units as ``smoothed``.
    engine : {"auto", "numba", "python"}
        One union-find pass (numba kernel) or SciPy's labelling and a lookup table (same labels).
    row_max : (nz, ny) float32 ndarray, optional
        The largest value of each row of ``smoothed`` (:func:`_kernels.row_maxima`), where
        already made; the numba kernel visits only the rows above ``low``.

    Returns
    -------
    labels : (nz, ny, nx) int32 ndarray
        The kept regions numbered 1..n in raster order of their first voxel, 0 elsewhere.
    objs : list of tuple of slice
        Bounding box of each kept region (``objs[i]`` for label ``i + 1``).

    Notes
    -----
    One labelling and a lookup table. scikit-image's ``apply_hysteresis_threshold`` connects
    regions through faces only and a second labelling would be needed for the numbers;
    ``python benchmarks/bench_contour.py --skimage`` compares both.
    """
    if resolve_engine(engine) == "numba":
        from chainshape.contour._kernels import hysteresis_label26

        img = np.ascontiguousarray(smoothed, dtype=np.float32)
        if row_max is None:
            row_max = _row_maxima(img)
        labels = np.zeros(img.shape, dtype=np.int32)
        # thresholds in float32, as NumPy compares a float32 array with a Python float
        bbox = hysteresis_label26(img, np.float32(low), np.float32(high), row_max, labels)
        return labels, [
            (slice(b[0], b[1]), slice(b[2], b[3]), slice(b[4], b[5])) for b in bbox.tolist()
        ]
    return _hysteresis_python(smoothed, low, high)


def _row_maxima(img: np.ndarray) -> np.ndarray:
    """(nz, ny) float32: the largest value of each row of a C-ordered float32 stack (kernel)."""
    from chainshape.contour._kernels import row_maxima

    out = np.empty(img.shape[:2], dtype=np.float32)
    _in_threads(row_maxima, img.shape[0] * img.shape[1], img, out)
    return out


def _hysteresis_python(smoothed: np.ndarray, low: float, high: float) -> tuple[np.ndarray, list]:
    """SciPy reference of :func:`hysteresis_labels`."""
    low_lab, n_low = ndi.label(smoothed > low, structure=np.ones((3, 3, 3), dtype=bool))
    keep = np.zeros(n_low + 1, dtype=bool)
    keep[np.unique(low_lab[smoothed > high])] = True
    keep[0] = False
    # relabel the kept regions 1..n (a lookup table instead of a second labelling)
    lut = np.zeros(n_low + 1, dtype=np.int32)
    lut[keep] = np.arange(1, int(keep.sum()) + 1, dtype=np.int32)
    objs_low = ndi.find_objects(low_lab)
    return lut[low_lab], [objs_low[i - 1] for i in np.flatnonzero(keep)]


def _border_faces(bbox, shape) -> str:
    faces = []
    names = (("z-", "z+"), ("y-", "y+"), ("x-", "x+"))
    for ax in (2, 1, 0):
        if ax == 0 and shape[0] == 1:
            continue
        sl = bbox[ax]
        if sl.start == 0:
            faces.append(names[ax][0])
        if sl.stop == shape[ax]:
            faces.append(names[ax][1])
    return ",".join(faces)


def _check_finite(raw: np.ndarray) -> None:
    if not np.all(np.isfinite(raw)):
        raise InputError(
            "stack holds NaN or infinite values", key="stack", expected="finite intensities"
        )


def _check_saturation(frac_all: float, sat_value) -> None:
    if frac_all > 0.5:
        raise InputError(
            f"stack is saturated ({100 * frac_all:.0f} % of voxels at {sat_value})",
            key="stack",
            expected="an exposure without saturation",
        )


def _residual_python(data, voxel_um, d: float, b: int, sat_value, projection: bool = False):
    """NumPy / SciPy reference of the first whole-stack passes of :func:`segment`: the
    background-subtracted float32 stack, its b x b binned copy (itself for b = 1), the
    residual's robust noise and (``projection``) the maximum projection of ``data`` along z
    (else None)."""
    raw = data.astype(np.float32)
    if sat_value is None:
        _check_finite(raw)
    else:
        _check_saturation(float(np.mean(data == sat_value)), sat_value)
    # a rough noise level (the chains are a minority of the voxels) decides whether the
    # background is flat enough to be one value per slice
    rough = robust_sigma(raw)
    bg = estimate_background(raw, voxel_um=voxel_um, block_um=4 * d, flat_tolerance=0.25 * rough)
    residual = raw
    residual -= bg  # in place: the float copy of the raw data is not needed any more
    del raw
    sigma_raw = robust_sigma(residual)
    proj = data.max(axis=0) if projection else None
    return residual, (_bin_python(residual, b) if b > 1 else residual), sigma_raw, proj


def _residual_numba(
    data,
    voxel_um,
    d: float,
    b: int,
    sat_value,
    projection: bool = False,
    keep: bool = True,
    sigma: bool = True,
):
    """:func:`_residual_python` by the kernels (the same values): block medians by selection,
    then one pass from the raw stack to the residual, its binned copy, the count of saturated
    voxels and the projection (no float copy of the raw stack, no background array).

    ``keep`` False: the residual is not kept (its first value is then a :class:`_ResidualSource`,
    from which any box of it is made later; the binned copy is made either way). ``sigma``
    False: the third value is the residual's float64 sample instead of its robust noise (which
    is then ``_sample_sigma(sample, np.float32)``, made by the caller)."""
    from chainshape.contour._kernels import residual_binned

    src = np.ascontiguousarray(data)
    counted = src.dtype in _KERNEL_DTYPES
    if not counted:
        src = data.astype(np.float32)
    if sat_value is None:
        _check_finite(src)
    elif not counted:
        _check_saturation(float(np.mean(data == sat_value)), sat_value)
    # the samples of uint8 / uint16 values are those of their float32 copy (exact)
    rough = _robust_sigma(src, "numba")
    kind, med, weights = _background_nodes(
        src, voxel_um, 4 * d, flat_tolerance=0.25 * rough, engine="numba"
    )
    nz, ny, nx = src.shape
    if kind != "field":
        med = np.asarray(med, dtype=np.float32).reshape(nz, 1, 1)
        weights = (np.zeros(ny, np.int64), np.zeros(ny), np.zeros(nx, np.int64), np.zeros(nx))
    # without binning the residual is the segmentation's grid: kept
    keep = keep or b == 1
    residual = np.empty(src.shape if keep else (0, 0, 0), dtype=np.float32)
    binned = np.empty((nz, ny // 2, nx // 2) if b == 2 else (nz, 0, 0), dtype=np.float32)
    sat = int(sat_value) if (counted and sat_value is not None) else -1
    n_sat = np.empty((nz, (ny + 1) // 2), dtype=np.int64)
    # the projection of the input's own values (a float32 copy of another type is not them)
    proj_in_pass = projection and counted
    proj = np.empty((ny, nx) if proj_in_pass else (0, 0), dtype=src.dtype)
    # the sample of robust_sigma (_sigma_sample) written by the same pass
    step = _sigma_step(src.size)
    sample = np.empty(-(-src.size // step))
    args = (src, med, *weights, sat, residual, binned, n_sat, proj, sample, step)
    _in_threads(residual_binned, (ny + 1) // 2, *args)
    if sat >= 0:
        _check_saturation(int(n_sat.sum()) / src.size, sat_value)
    if not sample.size:
        sigma_raw = robust_sigma(residual)
    else:
        sigma_raw = _sample_sigma(sample, np.float32) if sigma else sample
    if projection and not proj_in_pass:
        proj = data.max(axis=0)
    if not keep:
        residual = _ResidualSource(src, np.ascontiguousarray(med, dtype=np.float32), weights)
    return residual, (binned if b > 1 else residual), sigma_raw, (proj if projection else None)


def segment(
    stack: np.ndarray,
    *,
    voxel_um,
    bead_diameter_um: float,
    threshold: float | None = None,
    min_length_beads: float = MIN_LENGTH_BEADS,
    engine: str = "auto",
    projection: bool = False,
    keep_residual: bool = True,
) -> Segmentation:
    """Find the bright objects of a (z, y, x) stack and sort them into chain candidates.

    Parameters
    ----------
    stack : (z, y, x) ndarray
        Raw intensities (photon counts or grey values).
    voxel_um : (3,) floats
        Voxel size ``(z, y, x)`` in um (z already corrected by any z-scale factor).
    bead_diameter_um : float
        d, um.
    threshold : float, optional
        Low hysteresis threshold on the smoothed, background-subtracted stack (grey values); the
        high one is twice it. Default: automatic (see module docstring).
    min_length_beads : float
        Objects shorter than this many bead diameters are rejected as single beads.
    engine : {"auto", "numba", "python"}
        The whole-stack passes (background, binning, smoothing, labelling) by the numba kernels of
        :mod:`chainshape.contour._kernels` or by their NumPy / SciPy references.
    projection : bool
        Also make the maximum projection of the stack along z (``Segmentation.projection``), in
        the pass that reads the raw stack.
    keep_residual : bool
        Keep the full-resolution residual (``Segmentation.residual``). False, numba engine:
        it is not kept (4 bytes per voxel less, one write of the stack less); it is made on
        first access of ``residual`` and box by box by ``residual_in`` from ``stack`` and its
        background, so ``stack`` must not be changed while the Segmentation is in use.

    Raises
    ------
    InputError
        Empty stack (no signal above the noise) or a mostly saturated stack.
    """
    seg, tests, boxes = _segment_stack(
        stack,
        voxel_um=voxel_um,
        bead_diameter_um=bead_diameter_um,
        threshold=threshold,
        min_length_beads=min_length_beads,
        engine=engine,
        projection=projection,
        keep_residual=keep_residual,
    )
    return _sort_objects(seg, tests, [_measure_object(seg, tests, lab, bb) for lab, bb in boxes])


@dataclass(frozen=True)
class _ObjectTests:
    """What :func:`_measure_object` needs of the stack (one per :func:`segment` call)."""

    data: np.ndarray  # the input stack
    sat_value: float | None  # the maximum of its integer type (None: floats, or none reaches it)
    voxel_um: tuple  # (z, y, x)
    d: float
    min_length_beads: float


def _segment_stack(
    stack,
    *,
    voxel_um,
    bead_diameter_um,
    threshold,
    min_length_beads,
    engine,
    projection,
    keep_residual=True,
):
    """:func:`segment` up to its objects: the Segmentation without candidates (its rejected
    table empty), the tests of :func:`_measure_object`, and ``(label, box on the stack's
    grid)`` of every object in label order."""
    engine = resolve_engine(engine)
    data = np.asarray(stack)
    if data.ndim != 3:
        raise InputError(f"expected a (z, y, x) stack, got {data.ndim} dimensions", key="stack")
    d = float(bead_diameter_um)
    vz, vy, vx = (float(v) for v in voxel_um)
    warns: list[str] = []
    sat_value = np.iinfo(data.dtype).max if np.issubdtype(data.dtype, np.integer) else None
    nz, ny, nx = data.shape
    # finely sampled stacks (>= 6.7 pixels per bead diameter) are thresholded on a 2 x 2
    # laterally binned copy: the mask only has to separate objects, the centre lines are refined
    # on the full-resolution residual
    b = 2 if (max(vy, vx) <= 0.15 * d and ny >= 32 and nx >= 32) else 1
    if engine == "numba":
        # keep_residual False: the full-resolution residual is made where it is read (the
        # objects' boxes), or on first access of Segmentation.residual
        residual, res_seg, sigma_raw, max_projection = _residual_numba(
            data, (vz, vy, vx), d, b, sat_value, projection, keep=keep_residual, sigma=False
        )
    else:
        residual, res_seg, sigma_raw, max_projection = _residual_python(
            data, (vz, vy, vx), d, b, sat_value, projection
        )
    s_um = 0.12 * d
    sig_vox = (s_um / vz if nz > 1 else 0.0, s_um / (vy * b), s_um / (vx * b))
    smoothed = _smooth(res_seg, sig_vox, engine)
    del res_seg
    pending = None
    if isinstance(sigma_raw, np.ndarray):
        # the residual's noise from its sample, in another thread while this one takes the
        # smoothed stack's (both kernels release the GIL)
        pending = _in_background(_sample_sigma, sigma_raw, np.float32)
    sigma_s = _robust_sigma(smoothed, engine)
    if pending is not None:
        sigma_raw = pending.result()
    if not np.isfinite(sigma_s) or sigma_s <= 0:
        sigma_s = max(sigma_raw, 1e-12)
    row_max = None
    if engine == "numba" and smoothed.dtype == np.float32 and smoothed.flags.c_contiguous:
        from chainshape.contour._kernels import values_above

        # each row's maximum, so that the passes below read only the rows with objects
        row_max = _row_maxima(smoothed)
        # NumPy compares float32 values with a Python float in float32 (NEP 50): the same
        bright = values_above(smoothed, np.float32(5 * sigma_s), row_max)
    else:
        bright = smoothed[smoothed > 5 * sigma_s]
    if bright.size < 10:
        raw_max = float(data.max())
        raw_med = float(np.median(data[:: max(data.shape[0] // 3, 1)]))
        raise InputError(
            "no signal above the noise: the stack is empty or constant "
            f"(robust noise {sigma_raw:.3g}, maximum {raw_max - raw_med:.3g} "
            "above the median)",
            key="stack",
            expected="bright bead chains on a dark background",
        )
    S = float(np.percentile(bright, 99.0))
    if threshold is None:
        low = max(4 * sigma_s, 0.2 * S)
        high = max(6 * sigma_s, 0.4 * S)
    else:
        low, high = float(threshold), 2 * float(threshold)
    labels, objs = hysteresis_labels(smoothed, low, high, engine=engine, row_max=row_max)
    # close the dark centres of ring-labelled beads, slice by slice, object by object
    if engine == "numba":
        from chainshape.contour._kernels import fill_slice_holes

        bounds = [_box_bounds(bb) for bb in objs]
        fill_slice_holes(labels, np.array(bounds, dtype=np.int64).reshape(-1, 6))
    else:
        _fill_holes_python(labels, objs)
    if b > 1:
        objs = _upsample_boxes(objs, b, labels.shape[1:], (ny, nx))
    seg = Segmentation(
        residual,
        smoothed,
        labels,
        b,
        sigma_raw,
        S,
        (low, high),
        [],
        empty_rejected(),
        0.0,
        warns,
        engine,
        {},
        max_projection,
    )
    if sat_value is not None and max_projection is not None and max_projection.max() < sat_value:
        sat_value = None  # no voxel at the saturation value: no object's count to make
    tests = _ObjectTests(data, sat_value, (vz, vy, vx), d, float(min_length_beads))
    return seg, tests, [(lab, bb) for lab, bb in enumerate(objs, start=1) if bb is not None]


def _box_bounds(bb) -> list:
    """``[z0, z1, y0, y1, x0, x1]`` of a box of slices."""
    return [x for sl in bb for x in (sl.start, sl.stop)]


def _fill_holes_python(labels: np.ndarray, objs: list) -> None:
    """Close the holes of each object slice by slice, in label order (``labels`` changed in
    place; ``objs[i]`` the box of label ``i + 1`` or None): the background voxels of
    ``ndi.binary_fill_holes`` of the object in each z-plane of its box (the reference of
    :func:`_kernels.fill_slice_holes`)."""
    st2 = np.zeros((3, 3, 3), dtype=bool)
    st2[1] = ndi.generate_binary_structure(2, 1)
    for lab, bb in enumerate(objs, start=1):
        if bb is None:
            continue
        sub = labels[bb] == lab
        filled = ndi.binary_fill_holes(sub, structure=st2)
        holes = filled & ~sub & (labels[bb] == 0)
        if holes.any():
            labels[bb][holes] = lab


def _measure_object(seg: Segmentation, tests: _ObjectTests, lab: int, bb) -> tuple:
    """One object's measures and its test (independent of the other objects: the objects
    of a stack may be measured in threads).

    Returns ``(info, reason, distance_um, n_saturated)``: the ObjectInfo, the reason of its
    rejection (None: a chain candidate), the distance (um) of each voxel of its box to its
    surface, and its voxels at the saturation value.
    """
    vz, vy, vx = tests.voxel_um
    data, d, b, nz = tests.data, tests.d, seg.grid_bin, tests.data.shape[0]
    if seg.engine == "numba":
        sub, dt = _object_distance(seg.grid_labels, b, bb, lab, tests.voxel_um, nz > 1)
    else:
        if b > 1:
            sub = _labels_window(seg.grid_labels, b, bb, data.shape[1:]) == lab
        else:
            sub = seg.grid_labels[bb] == lab
        dt = _distance_python(sub, tests.voxel_um, nz > 1)
    n_sat = 0
    if tests.sat_value is not None:
        n_sat = int(np.count_nonzero(data[bb][sub] == tests.sat_value))
    if seg.engine == "numba":
        from chainshape.contour._kernels import object_moments

        m = np.empty(6)
        v = np.array(tests.voxel_um, dtype=np.float64)
        object_moments(sub, dt, bb[0].start, bb[1].start, bb[2].start, v, m)
        nvox = int(m[0])
        cen = m[1:4].copy()
        extent = float(m[4]) + vx if nvox >= 3 else float(vx)
        thickness = 2 * float(m[5])
    else:
        idx = np.argwhere(sub)
        nvox = idx.shape[0]
        xyz = np.column_stack(
            [
                (idx[:, 2] + bb[2].start) * vx,
                (idx[:, 1] + bb[1].start) * vy,
                (idx[:, 0] + bb[0].start) * vz,
            ]
        )
        cen = xyz.mean(axis=0)
        if nvox >= 3:
            cov = np.cov((xyz - cen).T)
            w, V = np.linalg.eigh(cov)
            proj = (xyz - cen) @ V[:, -1]
            extent = float(proj.max() - proj.min()) + vx
        else:
            extent = float(vx)
        thickness = 2 * float(dt.max())
    volume = nvox * (vz * vy * vx) if nz > 1 else nvox * vy * vx * d
    info = ObjectInfo(lab, bb, nvox, volume, extent, thickness, cen, _border_faces(bb, data.shape))
    reason = None
    if volume < 0.5 * (np.pi / 6 * d**3):
        reason = "debris: smaller than half a bead"
    elif extent < tests.min_length_beads * d:
        reason = f"single bead: shorter than {tests.min_length_beads:.2g} bead diameters"
    elif thickness > 1.6 * d:
        reason = "aggregate: thicker than one bead"
    return info, reason, dt, n_sat


@cache
def _empty_rejected_template() -> pd.DataFrame:
    return pd.DataFrame(columns=REJECTED_COLUMNS)


def empty_rejected() -> pd.DataFrame:
    """An empty table of rejected objects (:data:`REJECTED_COLUMNS`, a new one each call)."""
    return _empty_rejected_template().copy()


def rejected_row(info: ObjectInfo, reason: str) -> dict:
    """The row of the rejected table (:data:`REJECTED_COLUMNS`) of an object and its reason."""
    cen = info.centroid_um
    return dict(
        object=info.label,
        reason=reason,
        x_um=cen[0],
        y_um=cen[1],
        z_um=cen[2],
        volume_um3=info.volume_um3,
        extent_um=info.extent_um,
        thickness_um=info.thickness_um,
        touches_border=info.touches_border,
    )


def _sort_objects(seg: Segmentation, tests: _ObjectTests, measured: list) -> Segmentation:
    """Fill ``seg``'s candidates (with their distances), rejected table, saturated fraction
    and saturation warning from :func:`_measure_object` of its objects, in label order."""
    candidates: list[ObjectInfo] = []
    distances: dict = {}
    rej_rows = []
    for info, reason, dt, _ in measured:
        if reason is None:
            candidates.append(info)
            distances[info.label] = dt
            continue
        rej_rows.append(rejected_row(info, reason))
    n_fg = sum(m[0].n_voxels for m in measured) if tests.sat_value is not None else 0
    sat_frac = sum(m[3] for m in measured) / n_fg if n_fg else 0.0
    if sat_frac > 0.01:
        seg.warnings.append(
            f"{100 * sat_frac:.1f} % of the chain voxels are saturated "
            f"(value {tests.sat_value}): centre lines are still found, intensities are not "
            "quantitative"
        )
    seg.candidates = candidates
    seg.distance_um = distances
    seg.rejected = (
        pd.DataFrame(rej_rows, columns=REJECTED_COLUMNS) if rej_rows else empty_rejected()
    )
    seg.saturated_fraction = sat_frac
    return seg
