"""Bead chains in confocal stacks: find them, extract sub-voxel centre lines, measure them.

:func:`extract_chains` is the whole step (``chainshape contour`` is a thin layer over it):

1. input: a path (read with :func:`microrheo.io.read_stack`), a ``Stack`` or an array with
   ``axes`` ``"YX"``, ``"ZYX"`` or ``"TZYX"``; voxel sizes from the metadata or ``voxel_um``;
   an optional z-scale factor for the refractive-index mismatch (or ``"auto"``: calibrated so that
   resolved neighbouring beads lie one diameter apart);
2. segmentation (:mod:`chainshape.contour.segment`), with debris, single beads and aggregates rejected
   with reasons;
3. centre lines (:mod:`chainshape.contour.centerline`) by the ridge, bead or hybrid route; branched
   objects (touching or crossing chains) are separated by bead linking where the beads are
   resolved, else rejected with a reason;
4. measures (:mod:`chainshape.contour.measure`) in a chain frame; chains touching the stack border are
   kept and flagged (their length is a lower bound);
5. for time series, chains are matched between frames (nearest centres, Hungarian assignment), so
   that ``chain`` is the same chain in every frame.

Coordinates are ``(x, y, z)`` in um with the centre of voxel ``(k, j, i)`` at
``(i * voxel_x, j * voxel_y, k * voxel_z * z_scale)``.

Examples
--------
>>> from chainshape import contour
>>> from chainshape.contour import microscopy
>>> ch = microscopy.straight_chain(8, center_um=(12.8, 12.8, 5.0))
>>> st = microscopy.render_stack([ch], shape=(20, 128, 128), voxel_um=(0.5, 0.2, 0.2))
>>> res = contour.extract_chains(st, voxel_um=(0.5, 0.2, 0.2), bead_diameter_um=1.48)
>>> int(res.chains.n_beads[0])
8
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import pickle
import threading
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment, minimize_scalar
from scipy.spatial import cKDTree

from chainshape.contour.centerline import (
    OFF_LINE_D,
    Centerline,
    RidgeFit,
    _bead_centerline,
    _Crop,
    _gaussian_weights,
    _object_box,
    beads_regular,
    gaussian,
    hybrid_centerline,
    link_beads,
    locate_beads,
    resolve_engine,
    ridge_centerline,
)
from chainshape.contour.measure import (
    _frame_at_middle,
    _frame_axes,
    _measure,
    chain_frame,
    orient_centerline,
)
from chainshape.contour.segment import (
    MIN_LENGTH_BEADS,
    _box_bounds,
    _measure_object,
    _segment_stack,
    _sort_objects,
    _thread_pool,
    empty_rejected,
    rejected_row,
)
from labframe import columns as C
from labframe.errors import InputError, PlausibilityWarning
from labframe.kernel_cache import announce_compilation
from labframe.plausibility import check_plausible
from labframe.records import atomic_write_bytes
from microrheo.io import read_stack

__all__ = [
    "CHAINS_COLUMNS",
    "CONTOURS_COLUMNS",
    "ChainSet",
    "calibrate_z_scale",
    "extract_chains",
    "parse_direction",
]

#: Leading columns of chains.csv (more follow; units in the names).
CHAINS_COLUMNS = [
    C.CHAIN,
    "length_um",
    "n_beads",
    "psi_deg",
    "max_deflection_um",
    "wavelength_um",
    "shape_class",
]
#: Columns of contours.csv (the contract), then the extra ``curvature_per_um`` and frame coords.
CONTOURS_COLUMNS = [C.CHAIN, C.S_UM, C.X_UM, C.Y_UM, C.Z_UM]

ROUTES = ("auto", "ridge", "beads", "hybrid")


@dataclass(frozen=True)
class ChainSet:
    """Chains found in a stack or time series.

    Attributes
    ----------
    chains : DataFrame
        One row per chain (per frame for time series): ``chain, length_um, n_beads, psi_deg,
        max_deflection_um, wavelength_um, shape_class``, then ``frame, t_s`` (time series),
        ``amplitude_um, end_to_end_um, centerline_length_um, n_beads_counted, touches_border,
        border_faces, route, ...``.
    contours : DataFrame
        ``chain, s_um, x_um, y_um, z_um`` (+ ``frame``, ``curvature_per_um``,
        ``x_frame_um, y_frame_um, z_frame_um``): the centre line from the first to the last bead
        centre, sampled every ``sampling_um``.
    beads : DataFrame
        ``chain, bead, x_um, y_um, z_um`` (+ ``frame``) for chains with resolved beads.
    rejected : DataFrame
        Objects not taken as chains, with ``reason``.
    centerlines : dict
        ``(frame, chain) -> Centerline``.
    projections : (n_frames, y, x) ndarray
        Maximum projections along z (for overlays).
    voxel_um : (3,) tuple
        Voxel size ``(z, y, x)`` used, um (z includes ``z_scale``).
    parameters : dict
    warnings : list of str
    """

    chains: pd.DataFrame
    contours: pd.DataFrame
    beads: pd.DataFrame
    rejected: pd.DataFrame
    centerlines: dict
    projections: np.ndarray
    voxel_um: tuple
    parameters: dict
    warnings: list = field(default_factory=list)

    def report(self) -> str:
        """A plain-text summary."""
        lines = [f"{len(self.chains)} chain rows, {len(self.rejected)} rejected objects"]
        if len(self.chains):
            counts = self.chains.shape_class.value_counts().to_dict()
            lines.append("shape classes: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
            nb = int(self.chains.touches_border.sum())
            if nb:
                lines.append(f"{nb} chain rows touch the stack border (lengths are lower bounds)")
        if len(self.rejected):
            for reason, n in self.rejected.reason.value_counts().items():
                lines.append(f"rejected: {n} x {reason}")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


# --------------------------------------------------------------------------- input handling


def parse_direction(value, *, name: str) -> np.ndarray | None:
    """A direction from an angle (degrees in the xy plane, from +x towards +y) or a vector.

    Accepts None, a number, a string (``"90"``, ``"x"``, ``"y"``, ``"z"``, ``"1,0,0"``) or a
    2- or 3-sequence ``(x, y[, z])``. Returns a unit (3,) vector or None.
    """
    if value is None:
        return None
    if isinstance(value, str):
        v = value.strip().lower()
        if v in ("x", "+x"):
            return np.array([1.0, 0.0, 0.0])
        if v in ("y", "+y"):
            return np.array([0.0, 1.0, 0.0])
        if v in ("z", "+z"):
            return np.array([0.0, 0.0, 1.0])
        parts = [p for p in v.replace(",", " ").split() if p]
        try:
            nums = [float(p) for p in parts]
        except ValueError:
            raise InputError(
                f"cannot read direction {value!r}",
                key=name,
                expected="an angle in degrees, 'x', 'y', 'z' or 'X,Y[,Z]'",
            ) from None
        value = nums[0] if len(nums) == 1 else nums
    if np.isscalar(value):
        a = np.deg2rad(float(value))
        return np.array([np.cos(a), np.sin(a), 0.0])
    vec = np.asarray(value, dtype=float).ravel()
    if vec.size == 2:
        vec = np.append(vec, 0.0)
    if vec.size != 3 or not np.all(np.isfinite(vec)) or np.linalg.norm(vec) == 0:
        raise InputError(
            f"bad direction {value!r}",
            key=name,
            expected="an angle in degrees or a non-zero vector (x, y[, z])",
        )
    return vec / np.linalg.norm(vec)


_CALIBRATION_FIELDS = {"pixel_size_um": "y x", "z_step_um": "z", "voxel_um": "z y x"}


def _read_stack_checked(read_stack, path: Path, **kw):
    """``read_stack`` whose calibration errors name this command's --voxel-um option.

    (Truncated or corrupt TIFFs are refused by ``microrheo.io`` itself.)
    """
    try:
        return read_stack(path, **kw)
    except InputError as exc:
        if exc.key in _CALIBRATION_FIELDS and "--voxel-um" not in str(exc):
            raise InputError(
                exc.message,
                file=exc.file,
                key=exc.key,
                expected=f"the voxel size from the metadata or --voxel-um Z Y X in um "
                f"(here: {_CALIBRATION_FIELDS[exc.key]}; a pixel of 351 nm is 0.351 um)",
            ) from None
        raise


def _load(source, *, voxel_um, axes, channel):
    """-> (data as (t, z, y, x), voxel (z, y, x) with z possibly None for 2D, is2d, dt, path)."""
    path = None
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        st = _read_stack_checked(read_stack, path, channel=channel, voxel_um=voxel_um)
        data, ax, vox, dt = st.data, st.axes, st.voxel_um, st.frame_interval_s
        inferred = False
    elif hasattr(source, "data") and hasattr(source, "axes"):
        data, ax = np.asarray(source.data), source.axes
        vox = source.voxel_um
        if voxel_um is not None:  # the argument wins, element by element (None keeps metadata)
            arg = [None, voxel_um, voxel_um] if np.isscalar(voxel_um) else list(voxel_um)
            if len(arg) == 2:
                arg = [None, *arg]
            meta = list(vox) if vox is not None else [None, None, None]
            vox = [a if a is not None else b for a, b in zip(arg, meta, strict=False)]
        dt = getattr(source, "frame_interval_s", None)
        path = getattr(source, "source", None)
        inferred = False
    else:
        data = np.asarray(source)
        if data.ndim not in (2, 3, 4):
            raise InputError(
                f"array has {data.ndim} dimensions",
                key="stack",
                expected="(y, x), (z, y, x) or (t, z, y, x)",
            )
        inferred = axes is None
        ax = axes or {2: "YX", 3: "ZYX", 4: "TZYX"}[data.ndim]
        vox = voxel_um
        dt = None
    ax = str(ax).upper()
    if ax not in ("YX", "ZYX", "TZYX") or len(ax) != data.ndim:
        raise InputError(
            f"axes {ax!r} do not fit an array of shape {data.shape}",
            file=path,
            key="axes",
            expected="'YX', 'ZYX' or 'TZYX' matching the dimensions",
        )
    if vox is None:
        raise InputError(
            "voxel size unknown: not in the metadata and not given",
            file=path,
            key="voxel_um",
            expected="(z, y, x) in um, e.g. --voxel-um 0.5 0.2 0.2",
        )
    vox = list(vox) if not np.isscalar(vox) else [None, float(vox), float(vox)]
    if len(vox) == 2:
        vox = [None, *vox]
    if len(vox) != 3:
        raise InputError(
            f"voxel_um has {len(vox)} values",
            file=path,
            key="voxel_um",
            expected="(z, y, x) in um",
        )
    if ax == "YX":
        data = data[None, None]
    elif ax == "ZYX":
        data = data[None]
    is2d = data.shape[1] == 1
    vz, vy, vx = vox
    for nm, v in (("voxel_um[y]", vy), ("voxel_um[x]", vx)):
        if v is None or not np.isfinite(float(v)) or not 0.005 <= float(v) <= 50:
            raise InputError(
                f"lateral voxel size {v!r} um is missing or implausible",
                file=path,
                key=nm,
                expected="0.005 - 50 um",
            )
    if is2d:
        vz = 1.0 if vz is None else float(vz)
    elif vz is None or not np.isfinite(float(vz)) or not 0.005 <= float(vz) <= 50:
        raise InputError(
            f"z step {vz!r} um is missing or implausible",
            file=path,
            key="voxel_um[z]",
            expected="0.005 - 50 um",
        )
    vz, vy, vx = float(vz), float(vy), float(vx)
    if inferred and data.shape[1] > 1:
        nz, ny, nx = data.shape[1:]
        if nx < nz and nx < ny and nx * 2 <= min(nz, ny):
            raise InputError(
                f"stack shape {data.shape[1:]} looks like (y, x, z) order: its last axis is the "
                "shortest, while confocal stacks have fewer z slices than pixels per line",
                file=path,
                key="axes",
                expected="a (z, y, x) array (np.moveaxis(a, -1, 0)) or axes given explicitly",
            )
        if vz < 0.5 * min(vy, vx) and nz > max(ny, nx):
            raise InputError(
                f"stack shape {data.shape[1:]} with voxel (z, y, x) = {(vz, vy, vx)} um looks "
                "transposed: more z slices than pixels per line and a z step much finer than "
                "the pixels",
                file=path,
                key="axes",
                expected="a (z, y, x) array or axes given explicitly",
            )
    return data, (vz, vy, vx), is2d, dt, path


# --------------------------------------------------------------------------- per frame


@functools.cache
def _crop_weights(is2d: bool) -> tuple:
    """The crop's smoothing weights (z, y, x) for :func:`_kernels.object_crop` (computed
    once; read-only, shared by the object threads)."""
    out = []
    for s in (0.0 if is2d else 0.5, 0.5, 0.5):
        w = _gaussian_weights(s, 4.0)
        w = np.empty(0) if w is None else w
        w.flags.writeable = False
        out.append(w)
    return tuple(out)


def _crop(seg, obj, voxel, d, is2d, engine="python", object_boxes=None):
    """The crop of candidate ``obj`` (a :class:`_Crop`): its box padded by 1.6 d. With the
    numba engine and ``object_boxes`` ((n, 6) int64: z0, z1, y0, y1, x0, x1 of every object of
    ``seg``), the labels are read only where the objects' boxes overlap the crop (None: in the
    whole crop); the same crop either way."""
    pad = [0 if (is2d and a == 0) else int(np.ceil(1.6 * d / v)) for a, v in enumerate(voxel)]
    shp = seg.shape
    bb = tuple(
        slice(max(s.start - p, 0), min(s.stop + p, n))
        for s, p, n in zip(obj.bbox, pad, shp, strict=True)
    )
    sigma = [0.0 if is2d else 0.5, 0.5, 0.5]
    if engine == "numba":
        # the box of the residual (made here unless the residual is kept whole), the other
        # objects zeroed and the object's voxels marked in one pass over the binned labels,
        # and its smoothing, plane by plane: the same values as below
        from chainshape.contour._kernels import object_crop

        shape = tuple(s.stop - s.start for s in bb)
        img = seg.residual_in(bb, np.empty(shape, dtype=np.float32))
        mask = np.zeros(shape, dtype=bool)
        sm = np.empty(shape, dtype=np.float32)
        if object_boxes is None:
            boxes = np.array([_box_bounds(bb)], dtype=np.int64)
        else:
            boxes = object_boxes
        object_crop(
            np.ascontiguousarray(seg.grid_labels, dtype=np.int32),
            seg.grid_bin,
            *(s.start for s in bb),
            obj.label,
            boxes,
            *_crop_weights(is2d),
            img,
            mask,
            sm,
        )
    else:
        lab = seg.labels_in(bb)
        img = seg.residual[bb].copy()
        img[(lab != 0) & (lab != obj.label)] = 0.0
        mask = lab == obj.label
        sm = gaussian(img, sigma, mode="nearest", truncate=4.0, engine=engine)
    return _Crop(
        img,
        sm,
        mask,
        np.array([s.start for s in bb]),
        np.asarray(voxel, dtype=float),
        is2d,
        seg.distance_um.get(obj.label),
        np.array([s.start for s in obj.bbox]),
        # the crop's mask is the object's voxels of the labels, all inside its box
        obj.label in seg.distance_um,
    )


def _branched(crop: _Crop, cl: Centerline, d: float, engine: str = "python") -> float:
    """Fraction of the object's voxels farther than 1.2 d from the centre line (tips incl.).

    ``engine="numba"``: by the kernel :func:`_kernels.far_fraction`; else a k-d tree (the
    reference)."""
    line = np.concatenate([cl.tips_um[:1], cl.points_um, cl.tips_um[1:]])
    v = crop.voxel_um
    if engine == "numba":
        from chainshape.contour._kernels import far_fraction, subdivided

        dense = subdivided(np.ascontiguousarray(line, dtype=np.float64), 5)  # 5 per segment
        # the object's own box (its voxels in the same raster order), where it is known
        box = _object_box(crop)
        mask = crop.mask if box is None else crop.mask[box]
        origin = crop.origin_vox if box is None else crop.origin_vox + [b.start for b in box]
        n = int(np.count_nonzero(mask))
        if n == 0:
            return 0.0
        stride = n // 20000 + 1 if n > 20000 else 1
        return float(
            far_fraction(
                np.ascontiguousarray(mask),
                origin.astype(np.float64),
                v.astype(np.float64),
                np.ascontiguousarray(dense),
                1.2 * d,
                stride,
                float(dense[0, 2]) if crop.is2d else float("nan"),
            )
        )
    # 5 points per segment (start included), then the last point
    f = np.arange(5) / 5.0
    seg = line[:-1, None, :] + f[None, :, None] * np.diff(line, axis=0)[:, None, :]
    dense = np.concatenate([seg.reshape(-1, 3), line[-1:]])
    n = int(np.count_nonzero(crop.mask))
    stride = n // 20000 + 1 if n > 20000 else 1
    vox = np.argwhere(crop.mask)[::stride]
    xyz = np.column_stack(
        [
            (vox[:, 2] + crop.origin_vox[2]) * v[2],
            (vox[:, 1] + crop.origin_vox[1]) * v[1],
            (vox[:, 0] + crop.origin_vox[0]) * v[0],
        ]
    )
    if crop.is2d:
        xyz[:, 2] = dense[0, 2]
    dist, _ = cKDTree(dense).query(xyz)
    return float(np.mean(dist > 1.2 * d))


def _centerlines_for_object(crop, *, route, d, sampling_um, min_beads, engine="auto"):
    """-> (list of Centerline, reason or None)."""
    if route == "beads":
        beads = locate_beads(crop, bead_diameter_um=d, engine=engine)
        out = []
        for ch in link_beads(beads, bead_diameter_um=d):
            if ch.shape[0] >= max(min_beads, 2):
                out.append(_bead_centerline(ch, d, sampling_um, "beads", [], engine))
        if not out:
            return [], "beads not resolved: no linked chain of beads"
        return out, None
    fit = None
    try:
        if route == "ridge":
            ridge = ridge_centerline(
                crop, bead_diameter_um=d, sampling_um=sampling_um, engine=engine
            )
        else:
            # the tests below need the ridge to a fraction of d: the provisional one; the
            # final ridge only where the beads are not taken
            fit = RidgeFit(
                crop, d=d, knot=d, sampling_um=sampling_um, engine=resolve_engine(engine)
            )
            ridge = fit.provisional()
    except ValueError as exc:
        return [], f"no centre line: {exc}"
    frac = _branched(crop, ridge, d, engine)
    if frac > 0.05:
        # touching / crossing chains: separate by linking resolved beads
        beads = locate_beads(crop, bead_diameter_um=d, engine=engine)
        parts = [
            ch
            for ch in link_beads(beads, bead_diameter_um=d)
            if ch.shape[0] >= max(min_beads, 2) and beads_regular(ch, d)
        ]
        used = sum(p.shape[0] for p in parts)
        if len(parts) >= 2 and used >= 0.8 * beads.shape[0]:
            cls = [
                _bead_centerline(
                    p,
                    d,
                    sampling_um,
                    "beads",
                    ["separated from a branched object by bead linking"],
                    engine,
                )
                for p in parts
            ]
            return cls, None
        return [], (
            f"branched object ({100 * frac:.0f} % of it off the main centre line): "
            "touching or crossing chains that could not be separated"
        )
    if route == "ridge":
        return [ridge], None
    try:
        cl = hybrid_centerline(
            crop, bead_diameter_um=d, sampling_um=sampling_um, ridge=ridge, engine=engine, fit=fit
        )
    except ValueError as exc:  # the final ridge, where the beads were not taken
        return [], f"no centre line: {exc}"
    if cl.n_beads_off_line >= 2:
        # chains lying against each other (a hairpin whose arms touch, two chains side by
        # side): the centre line follows one of them; the object as a whole is not one chain
        return [], (
            f"{cl.n_beads_off_line} bead maxima more than {OFF_LINE_D:g} d off the centre "
            "line: touching or crossing chains that could not be separated"
        )
    return [cl], None


def _box_size(bb) -> int:
    """Voxels of a box of slices."""
    return math.prod(sl.stop - sl.start for sl in bb)


def _n_threads(engine: str) -> int:
    """Threads for the objects of a frame: numba's thread count (NUMBA_NUM_THREADS) with the
    numba engine, else 1."""
    if engine != "numba":
        return 1
    import numba

    return max(int(numba.get_num_threads()), 1)


def _extract_frame(
    vol,
    voxel,
    is2d,
    *,
    d,
    route,
    threshold,
    min_beads,
    sampling_um,
    engine="auto",
    measure: Callable | None = None,
    projection: bool = False,
):
    """Segment one frame and take the centre lines of its objects (in threads).

    Returns ``(found, rejected, seg)``: ``found`` lists ``(Centerline, ObjectInfo)`` of the
    chains, or with ``measure`` (called in the object's thread on each chain of at least
    ``min_beads`` beads) ``(Centerline, ObjectInfo, measure(cl, obj))``. ``projection``: the
    segmentation also makes the frame's maximum projection (``seg.projection``).
    """
    # the segmentation's last step, each object's measures and test (segment() runs it
    # serially), runs here object by object, a candidate's centre lines right after its test
    seg, tests, boxes = _segment_stack(
        vol,
        voxel_um=voxel,
        bead_diameter_um=d,
        threshold=threshold,
        min_length_beads=MIN_LENGTH_BEADS,
        engine=engine,
        projection=projection,
        keep_residual=False,  # the crops make their boxes of it (the frame is not changed)
    )
    found = []
    extra_rej = []
    # every object's box (the rejected ones' too: their voxels are zeroed in the crops)
    object_boxes = np.array([_box_bounds(bb) for _, bb in boxes], dtype=np.int64).reshape(-1, 6)

    def tested(item):
        measured = _measure_object(seg, tests, *item)
        info, reason, dt, _ = measured
        if reason is not None:
            return measured, None
        seg.distance_um[info.label] = dt  # the crop's initial path reads it
        crop = _crop(seg, info, voxel, d, is2d, engine, object_boxes)
        cls, why = _centerlines_for_object(
            crop, route=route, d=d, sampling_um=sampling_um, min_beads=min_beads, engine=engine
        )
        if measure is None:
            return measured, (cls, why, None)
        rows = [measure(cl, info) if cl.n_beads >= min_beads else None for cl in cls]
        return measured, (cls, why, rows)

    n_workers = min(_n_threads(engine), len(boxes))
    if n_workers > 1:
        # objects in parallel: the kernels, SciPy's filters and graph searches release the GIL;
        # the largest boxes first, so that no thread is left with a big one at the end
        order = iter(sorted(range(len(boxes)), key=lambda i: -_box_size(boxes[i][1])))
        both = [None] * len(boxes)
        lock = threading.Lock()

        def work():
            while True:
                with lock:
                    i = next(order, None)
                if i is None:
                    return
                both[i] = tested(boxes[i])

        # this thread and the segmentation's kept pool (no threads started per frame)
        pool = _thread_pool(n_workers - 1, "objects")
        others = [pool.submit(work) for _ in range(n_workers - 1)]
        try:
            work()
        finally:
            for f in others:
                f.result()
    else:
        both = [tested(item) for item in boxes]
    _sort_objects(seg, tests, [measured for measured, _ in both])
    results = [res for measured, res in both if measured[1] is None]
    rejected = [seg.rejected]
    for obj, (cls, reason, measured) in zip(seg.candidates, results, strict=True):
        kept = [cl for cl in cls if cl.n_beads >= min_beads]
        if cls and not kept:
            n = max(cl.n_beads for cl in cls)
            reason = f"single bead: {n} bead(s), fewer than min_beads={min_beads}"
        if measured is None:
            found.extend((cl, obj) for cl in kept)
        else:
            found.extend((cl, obj, m) for cl, m in zip(cls, measured, strict=True) if m is not None)
        if not kept:
            extra_rej.append(rejected_row(obj, reason))
    if extra_rej:
        rejected.append(pd.DataFrame(extra_rej))
    rej = (
        pd.concat([r for r in rejected if len(r)], ignore_index=True)
        if any(len(r) for r in rejected)
        else seg.rejected
    )
    return found, rej, seg


def calibrate_z_scale(
    bead_pairs_um: Sequence[tuple[np.ndarray, np.ndarray]] | np.ndarray,
    *,
    bead_diameter_um: float,
    min_dz_fraction: float = 0.15,
) -> tuple[float, int]:
    """z-scale factor s that puts neighbouring beads one diameter apart.

    Parameters
    ----------
    bead_pairs_um : (n, 3) ndarray
        Differences ``(dx, dy, dz)`` between neighbouring bead centres, measured with z-scale 1.
    bead_diameter_um : float
        d, um.
    min_dz_fraction : float
        Pairs with ``|dz| < min_dz_fraction * d`` carry no information on s and are ignored.

    Returns
    -------
    (s, n_pairs)
        Minimises ``sum (sqrt(dx^2 + dy^2 + (s dz)^2) - d)^2``; InputError with fewer than 3
        informative pairs.
    """
    D = np.atleast_2d(np.asarray(bead_pairs_um, dtype=float))
    d = float(bead_diameter_um)
    use = np.abs(D[:, 2]) >= min_dz_fraction * d if D.size else np.zeros(0, bool)
    D = D[use]
    if D.shape[0] < 3:
        raise InputError(
            f"cannot calibrate the z-scale: only {D.shape[0]} neighbouring bead pairs differ in "
            f"z by more than {min_dz_fraction:g} d (chains lie in the focal plane, or beads are "
            "not resolved)",
            key="z_scale",
            expected="a number (e.g. --z-scale 0.85)",
        )
    lat2 = D[:, 0] ** 2 + D[:, 1] ** 2

    def cost(s):
        return float(np.sum((np.sqrt(lat2 + (s * D[:, 2]) ** 2) - d) ** 2))

    opt = minimize_scalar(cost, bounds=(0.3, 3.0), method="bounded", options={"xatol": 1e-5})
    return float(opt.x), int(D.shape[0])


def _match(prev: pd.DataFrame, cur: pd.DataFrame, max_dist: float) -> dict[int, int]:
    """Map current row index -> previous chain id by the nearest centres (Hungarian)."""
    if prev.empty or cur.empty:
        return {}
    A = prev[["center_x_um", "center_y_um", "center_z_um"]].to_numpy()
    B = cur[["center_x_um", "center_y_um", "center_z_um"]].to_numpy()
    cost = np.linalg.norm(A[:, None] - B[None], axis=2)
    big = 1e6
    cost = np.where(cost <= max_dist, cost, big)
    r, c = linear_sum_assignment(cost)
    return {
        int(cur.index[j]): int(prev[C.CHAIN].iloc[i])
        for i, j in zip(r, c, strict=True)
        if cost[i, j] < big
    }


def _frame_columns(
    ids, points_um, frame, *, s_um=None, curvature_per_um=None, frame_um=None
) -> pd.DataFrame:
    """One frame's table of points, the chains' arrays joined (rows in chain order).

    Columns ``chain``, ``s_um`` (given) or else ``bead`` (the index along the chain), ``x_um,
    y_um, z_um``, ``frame`` (when not None), then ``curvature_per_um`` and ``x_frame_um,
    y_frame_um, z_frame_um`` (when given); ``ids``, ``points_um`` ((m_i, 3) arrays) and the
    other lists hold one entry per chain.
    """
    sizes = [len(p) for p in points_um]
    P = np.concatenate(points_um)
    cols = {C.CHAIN: np.repeat(np.asarray(ids, dtype=np.int64), sizes)}
    if s_um is not None:
        cols[C.S_UM] = np.concatenate(s_um)
    else:
        cols["bead"] = np.concatenate([np.arange(n) for n in sizes])
    cols[C.X_UM], cols[C.Y_UM], cols[C.Z_UM] = P[:, 0], P[:, 1], P[:, 2]
    if frame is not None:
        cols[C.FRAME] = np.full(P.shape[0], frame)
    if curvature_per_um is not None:
        cols["curvature_per_um"] = np.concatenate(curvature_per_um)
    if frame_um is not None:
        F = np.concatenate(frame_um)
        cols["x_frame_um"], cols["y_frame_um"], cols["z_frame_um"] = F[:, 0], F[:, 1], F[:, 2]
    return pd.DataFrame(cols)


def _measure_found(
    cl: Centerline,
    obj,
    *,
    d,
    uax,
    fdir,
    axes,
    straight_tolerance_um,
    psi_tolerance_deg,
    engine,
) -> tuple[dict, dict, Centerline]:
    """One chain's row of chains.csv (without its id) and profiles, and its centre line turned
    to run towards the frame's +x (:mod:`chainshape.contour.measure`). ``axes``: the frame's
    ``(axes, source)`` when they do not depend on the chain, else None."""
    if axes is None:
        fr = chain_frame(cl.points_um, cl.s_um, undeformed_axis=uax, field_direction=fdir)
    else:
        fr = _frame_at_middle(cl.points_um, cl.s_um, *axes)
    pts, s_o, flipped = orient_centerline(cl.points_um, cl.s_um, fr)
    if flipped:
        cl = dataclasses.replace(
            cl,
            points_um=pts,
            s_um=s_o,
            tips_um=cl.tips_um[::-1].copy(),
            beads_um=None if cl.beads_um is None else cl.beads_um[::-1].copy(),
        )
    row, prof = _measure(
        cl.points_um,
        cl.s_um,
        fr,
        bead_diameter_um=d,
        straight_tolerance_um=straight_tolerance_um,
        psi_tolerance_deg=psi_tolerance_deg,
        engine=engine,
    )
    fx = row.pop("frame_x_axis")
    fy = row.pop("frame_y_axis")
    row.update(
        frame_x_axis_x=fx[0],
        frame_x_axis_y=fx[1],
        frame_x_axis_z=fx[2],
        frame_y_axis_x=fy[0],
        frame_y_axis_y=fy[1],
        frame_y_axis_z=fy[2],
    )
    row.update(
        length_um=cl.length_um,
        n_beads=cl.n_beads,
        n_beads_counted=bool(cl.beads_resolved),
        length_from_beads_um=cl.n_beads * d if cl.beads_resolved else float("nan"),
        touches_border=bool(obj.touches_border),
        border_faces=obj.touches_border,
        route=cl.route,
        fit_rms_um=cl.fit_rms_um,
        bead_spacing_um=cl.bead_spacing_um,
        object=obj.label,
        notes="; ".join(cl.notes),
    )
    return row, prof, cl


def _sorted(table: pd.DataFrame, keys: list[str]) -> pd.DataFrame:
    """``table.sort_values(keys, kind="stable").reset_index(drop=True)``, without the sort
    where the rows are in that order already (each frame's tables are built in chain order)."""
    if len(table) > 1:
        order = np.lexsort([table[k].to_numpy() for k in keys[::-1]])
        if np.any(order != np.arange(len(table))):
            return table.sort_values(keys, kind="stable").reset_index(drop=True)
    if table.index.equals(pd.RangeIndex(len(table))):
        return table
    return table.reset_index(drop=True)


def _joined(tables: list[pd.DataFrame]) -> pd.DataFrame:
    """The frames' tables one after the other (the one table itself for one frame)."""
    return tables[0] if len(tables) == 1 else pd.concat(tables, ignore_index=True)


def _ordered(table: pd.DataFrame, lead: list[str]) -> pd.DataFrame:
    """``table`` with the columns ``lead`` first, the others after them in their order
    (``table`` itself where they are in that order already)."""
    cols = lead + [c for c in table.columns if c not in lead]
    return table if list(table.columns) == cols else table[cols]


def _frame_record(
    vol,
    t,
    n_frames,
    prev,
    next_id,
    vox_eff,
    is2d,
    path,
    *,
    d,
    route,
    threshold,
    min_beads,
    sampling_um,
    uax,
    fdir,
    straight_tolerance_um,
    psi_tolerance_deg,
    match_d,
    dt,
    engine,
) -> dict:
    """Everything found in one frame (a plain dict, also what a checkpoint stores)."""
    out_rows, out_cont, out_beads, out_cl = [], [], [], {}
    axes = _frame_axes(None, uax, fdir)  # the same for every chain, unless a principal axis

    def measure(cl, obj):
        return _measure_found(
            cl,
            obj,
            d=d,
            uax=uax,
            fdir=fdir,
            axes=axes,
            straight_tolerance_um=straight_tolerance_um,
            psi_tolerance_deg=psi_tolerance_deg,
            engine=engine,
        )

    try:
        found, rej, seg = _extract_frame(
            vol,
            vox_eff,
            is2d,
            d=d,
            route=route,
            threshold=threshold,
            min_beads=int(min_beads),
            sampling_um=sampling_um,
            engine=engine,
            measure=measure,
            projection=True,
        )
    except InputError as exc:
        if n_frames == 1:
            raise InputError(exc.message, file=path, key=exc.key, expected=exc.expected) from None
        return dict(error=f"frame {t}: {exc.message}")
    rows = [m for _, _, m in found]  # (row, profiles, oriented Centerline)
    # the previous frame's chains only matter from the second frame on
    mapping = _match(prev, pd.DataFrame([r for r, _, _ in rows]), match_d) if t > 0 else {}
    ids = []
    for i in range(len(rows)):
        if i in mapping:
            ids.append(mapping[i])
        else:
            ids.append(next_id)
            next_id += 1
        next_id = max(next_id, ids[-1] + 1)
    for (row, _, cl), cid in zip(rows, ids, strict=True):
        row[C.CHAIN] = cid
        if n_frames > 1:
            row[C.FRAME] = t
            row[C.T_S] = t * dt if dt is not None else float("nan")
        out_rows.append(row)
        out_cl[(t, cid)] = cl
    # one table per frame, each column joined over the chains once
    if rows:
        out_cont.append(
            _frame_columns(
                ids,
                [cl.points_um for _, _, cl in rows],
                t if n_frames > 1 else None,
                s_um=[cl.s_um for _, _, cl in rows],
                curvature_per_um=[p["curvature_per_um"] for _, p, _ in rows],
                frame_um=[p["frame_um"] for _, p, _ in rows],
            )
        )
    with_beads = [(cid, cl.beads_um) for (_, _, cl), cid in zip(rows, ids, strict=True)]
    with_beads = [(cid, b) for cid, b in with_beads if b is not None]
    if with_beads:
        out_beads.append(
            _frame_columns(
                [cid for cid, _ in with_beads],
                [b for _, b in with_beads],
                t if n_frames > 1 else None,
            )
        )
    if len(rej) and n_frames > 1:
        rej = rej.copy()  # the segmentation's own table stays as it was
        rej[C.FRAME] = t
    return dict(
        error=None,
        rows=out_rows,
        contours=out_cont,
        beads=out_beads,
        rejected=rej if len(rej) else None,
        centerlines=out_cl,
        next_id=next_id,
        seg_warnings=list(seg.warnings),
        projection=seg.projection,
    )


class _Checkpoint:
    """Per-frame results of a time series in a folder, to resume an interrupted run.

    Each frame is stored as ``frame_NNNNN.pkl`` with a key made of the parameters and the SHA-256
    of the frame's pixels; a stored frame is used only when its key matches.
    """

    def __init__(self, folder, params_key: str):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.params_key = params_key

    def _key(self, vol) -> str:
        h = hashlib.sha256(self.params_key.encode())
        h.update(np.ascontiguousarray(vol).tobytes())
        return h.hexdigest()

    def _file(self, t: int) -> Path:
        return self.folder / f"frame_{t:05d}.pkl"

    def load(self, t: int, vol):
        f = self._file(t)
        if not f.is_file():
            return None
        try:
            with open(f, "rb") as fh:
                stored = pickle.load(fh)  # written by this class only, in the output folder
        except Exception:
            return None
        return stored["record"] if stored.get("key") == self._key(vol) else None

    def save(self, t: int, vol, rec: dict) -> None:
        atomic_write_bytes(
            self._file(t),
            pickle.dumps({"key": self._key(vol), "record": rec}, protocol=pickle.HIGHEST_PROTOCOL),
        )


def extract_chains(
    stack_or_array,
    *,
    voxel_um=None,
    axes: str | None = None,
    channel: int | None = None,
    bead_diameter_um: float | None = None,
    z_scale: float | str = 1.0,
    route: str = "auto",
    field_direction=None,
    undeformed_axis=None,
    threshold: float | None = None,
    min_beads: int = 2,
    straight_tolerance_um: float | None = None,
    psi_tolerance_deg: float | None = None,
    sampling_um: float = 0.1,
    frame_interval_s: float | None = None,
    match_distance_um: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    checkpoint_dir: str | os.PathLike | None = None,
    engine: str = "auto",
) -> ChainSet:
    """Find the bead chains of a confocal stack (or time series), their centre lines and measures.

    Parameters
    ----------
    stack_or_array : path, Stack or ndarray
        A TIFF / OME-TIFF / PNG path (read with :func:`microrheo.io.read_stack`), a ``Stack``, or
        an array with axes ``axes``.
    voxel_um : (3,) floats or float, optional
        Voxel size ``(z, y, x)`` in um (a float: lateral only). Overrides the metadata; required
        for arrays.
    axes : {"YX", "ZYX", "TZYX"}, optional
        Axis order of an array (default from its number of dimensions; a 3D array whose last
        axis is clearly the shortest is refused as probably (y, x, z)).
    channel : int, optional
        Channel of a multi-channel file.
    bead_diameter_um : float, um
        Bead diameter ``d``; required (bead counts of unresolved chains are lengths / d). Take
        it from the calibration (``bead_diameter`` of calib's parameters.json, e.g. 1.48 um
        in the paper from LSCM chain lengths / bead counts). Recorded in ``parameters``.
    z_scale : float or "auto"
        Factor applied to the z step (refractive-index mismatch). ``"auto"`` calibrates it from
        resolved neighbouring beads that differ in z (:func:`calibrate_z_scale`).
    route : {"auto", "ridge", "beads", "hybrid"}
        Centre-line route. ``auto`` = ``hybrid``: the ridge curve, replaced by the bead centres
        when the beads are resolved (count exact); ``ridge`` for ring-labelled or unresolved
        beads; ``beads`` links located beads only.
    field_direction, undeformed_axis : angle (deg) or vector, optional
        Field direction (frame y) and undeformed chain axis (frame x), see
        :mod:`chainshape.contour.measure`. With neither, each chain's principal axis is its x axis
        (psi = 0 by construction; a warning says so).
    threshold : float, optional
        Low segmentation threshold (background-subtracted grey values); default automatic.
    min_beads : int
        Objects with fewer beads are rejected as single beads / debris.
    straight_tolerance_um : float, optional
        Deflection below which a chain counts as straight; default 0.15 d, the threshold of
        :mod:`chainshape.shapes` that the simulator's tables, compare and sweep use too.
    psi_tolerance_deg : float, optional
        |psi| below which a straight chain is ``straight`` rather than ``rotated`` (default 2,
        also from :mod:`chainshape.shapes`).
    sampling_um : float
        Spacing of the contour points, um.
    frame_interval_s : float, optional
        Time between frames (time series), s; from the metadata when read from a file.
    match_distance_um : float, optional
        Largest centre displacement between frames for a match (default 3 d).
    progress : callable(done, total), optional
        Called after each frame.
    checkpoint_dir : path, optional
        Folder for per-frame results of a time series: frames already stored there with the
        same parameters and pixels are loaded instead of recomputed (resume after an
        interruption). The caller removes it when done. Unused for a single stack.
    engine : {"auto", "numba", "python"}
        Implementation of the two inner loops (normal-plane moments, bead mean shift): numba
        kernels or their NumPy references (same results to rounding).

    Returns
    -------
    ChainSet

    Raises
    ------
    InputError
        Missing voxel size, wrong axis order, empty or saturated stack, no chains found.
    """
    engine = resolve_engine(engine)
    if route not in ROUTES:
        raise InputError(f"unknown route {route!r}", key="route", expected=" | ".join(ROUTES))
    if bead_diameter_um is None:
        raise InputError(
            "the bead diameter is not given (bead counts of unresolved chains come from it)",
            key="bead_diameter_um",
            expected="the bead diameter in um, e.g. calib's bead_diameter",
        )
    d = check_plausible("bead_diameter", bead_diameter_um, key="bead_diameter_um")
    if int(min_beads) < 1:
        raise InputError("min_beads must be >= 1", key="min_beads", expected=">= 1")
    for name, value, low, high, unit in (
        ("sampling_um", sampling_um, 1e-3, 0.5 * float(bead_diameter_um), "um"),
        ("straight_tolerance_um", straight_tolerance_um, 0.0, 10.0 * float(bead_diameter_um), "um"),
        ("psi_tolerance_deg", psi_tolerance_deg, 0.0, 90.0, "deg"),
    ):
        if value is None:
            continue
        v = float(value)
        if not (math.isfinite(v) and low <= v <= high):
            raise InputError(
                f"{value!r} {unit} is outside {low:g} - {high:g} {unit}",
                key=name,
                expected=f"{low:g} <= {name} <= {high:g} (from the bead diameter)",
            )
    if threshold is not None and not (math.isfinite(float(threshold)) and float(threshold) > 0):
        raise InputError(
            f"{threshold!r} grey values",
            key="threshold",
            expected="a positive threshold above the background (or none: automatic)",
        )
    fdir = parse_direction(field_direction, name="field_direction")
    uax = parse_direction(undeformed_axis, name="undeformed_axis")
    data, voxel, is2d, dt_meta, path = _load(
        stack_or_array, voxel_um=voxel_um, axes=axes, channel=channel
    )
    dt = frame_interval_s if frame_interval_s is not None else dt_meta
    if engine == "numba":
        from chainshape.contour import _kernels

        announce_compilation(_kernels, "contour")
    warns: list[str] = []
    zs_auto = isinstance(z_scale, str)
    if zs_auto and z_scale.lower() != "auto":
        raise InputError(
            f"bad z_scale {z_scale!r}", key="z_scale", expected="a positive number or 'auto'"
        )
    if not zs_auto:
        zsf = float(z_scale)
        if not 0.2 <= zsf <= 5:
            raise InputError(
                f"z-scale {zsf:g} is implausible",
                key="z_scale",
                expected="0.2 - 5 (1 = no correction)",
            )
    else:
        if is2d:
            raise InputError(
                "cannot calibrate the z-scale of a 2D image", key="z_scale", expected="a number"
            )
        found0, _, _ = _extract_frame(
            data[0],
            voxel,
            is2d,
            d=d,
            route="beads",
            threshold=threshold,
            min_beads=2,
            sampling_um=sampling_um,
            engine=engine,
        )
        pairs = [np.diff(cl.beads_um, axis=0) for cl, _ in found0 if cl.beads_um is not None]
        zsf, npairs = calibrate_z_scale(
            np.concatenate(pairs) if pairs else np.empty((0, 3)), bead_diameter_um=d
        )
        warns.append(f"z-scale calibrated to {zsf:.4f} from {npairs} neighbouring bead pairs")
    if not 0.2 <= zsf <= 5:
        raise InputError(f"calibrated z-scale {zsf:g} is implausible", key="z_scale")
    vox_eff = (voxel[0] * zsf, voxel[1], voxel[2])
    n_frames = data.shape[0]
    match_d = 3 * d if match_distance_um is None else float(match_distance_um)
    if fdir is None and uax is None:
        warns.append(
            "no field direction or undeformed axis given: each chain's principal axis "
            "is its frame x axis, so psi_deg is 0 by construction"
        )
    rows_all, cont_all, bead_all, rej_all = [], [], [], []
    centerlines = {}
    projections = []  # each frame's, from its segmentation where it is segmented here
    params_key = json.dumps(
        [
            list(vox_eff),
            d,
            route,
            None if fdir is None else fdir.tolist(),
            None if uax is None else uax.tolist(),
            threshold,
            int(min_beads),
            straight_tolerance_um,
            psi_tolerance_deg,
            sampling_um,
            dt,
            match_d,
            list(data.shape),
            str(data.dtype),
        ]
    )
    prev = pd.DataFrame() if n_frames > 1 else None  # the previous frame's chains
    next_id = 0
    seg_warn = set()
    use_ckpt = checkpoint_dir is not None and n_frames > 1
    ckpt = _Checkpoint(checkpoint_dir, params_key) if use_ckpt else None
    for t in range(n_frames):
        vol = np.asarray(data[t])
        rec = ckpt.load(t, vol) if ckpt is not None else None
        if rec is None:
            rec = _frame_record(
                vol,
                t,
                n_frames,
                prev,
                next_id,
                vox_eff,
                is2d,
                path,
                d=d,
                route=route,
                threshold=threshold,
                min_beads=int(min_beads),
                sampling_um=sampling_um,
                uax=uax,
                fdir=fdir,
                straight_tolerance_um=straight_tolerance_um,
                psi_tolerance_deg=psi_tolerance_deg,
                match_d=match_d,
                dt=dt,
                engine=engine,
            )
            proj = rec.pop("projection", None)
            if ckpt is not None:
                ckpt.save(t, vol, rec)
        else:
            proj = None
        projections.append(vol.max(axis=0) if proj is None else proj)
        if rec["error"] is not None:
            warns.append(rec["error"])
        else:
            seg_warn.update(rec["seg_warnings"])
            rows_all.extend(rec["rows"])
            cont_all.extend(rec["contours"])
            bead_all.extend(rec["beads"])
            if rec["rejected"] is not None:
                rej_all.append(rec["rejected"])
            centerlines.update(rec["centerlines"])
            next_id = rec["next_id"]
            if t + 1 < n_frames:  # the next frame's chains are matched to these
                prev = pd.DataFrame(rec["rows"])
        if progress is not None:
            progress(t + 1, n_frames)
    warns.extend(sorted(seg_warn))
    rejected = pd.concat(rej_all, ignore_index=True) if rej_all else empty_rejected()
    if not rows_all:
        reasons = rejected.reason.value_counts().to_dict() if len(rejected) else {}
        detail = "; ".join(f"{n} x {r}" for r, n in reasons.items()) or "no bright objects"
        raise InputError(
            f"no chains found ({detail})",
            file=path,
            key="stack",
            expected="chains of at least min_beads beads",
        )
    lead = CHAINS_COLUMNS + ([C.FRAME, C.T_S] if n_frames > 1 else [])
    lead += ["amplitude_um", "end_to_end_um", "centerline_length_um", "touches_border"]
    keys = list(dict.fromkeys(k for row in rows_all for k in row))  # first seen, in order
    chains = pd.DataFrame(rows_all, columns=lead + [c for c in keys if c not in lead])
    sort = [C.FRAME, C.CHAIN] if n_frames > 1 else [C.CHAIN]
    chains = _sorted(chains, sort)
    ccols = CONTOURS_COLUMNS + ([C.FRAME] if n_frames > 1 else [])
    contours = _joined(cont_all)
    contours = _sorted(_ordered(contours, ccols), sort + [C.S_UM])
    bcols = [C.CHAIN, "bead", C.X_UM, C.Y_UM, C.Z_UM] + ([C.FRAME] if n_frames > 1 else [])
    beads = _ordered(_joined(bead_all), bcols) if bead_all else pd.DataFrame(columns=bcols)
    nb = int(chains.touches_border.sum())
    if nb:
        warns.append(
            f"{nb} chain row(s) touch the stack border: flagged in touches_border, "
            "their length is a lower bound"
        )
    spacing = chains["bead_spacing_um"].to_numpy(dtype=float)
    spacing = spacing[np.isfinite(spacing)]
    if spacing.size and abs(np.median(spacing) / d - 1) > 0.1:
        msg = (
            f"regularly spaced bead maxima are {np.median(spacing):.3f} um apart, not "
            f"bead_diameter_um={d:g}: check the voxel size (and z-scale) or the bead diameter"
        )
        warns.append(msg)
        warnings.warn(msg, PlausibilityWarning, stacklevel=2)
    params = dict(
        voxel_um=list(voxel),
        z_scale=zsf,
        voxel_um_effective=list(vox_eff),
        bead_diameter_um=d,
        route=route,
        field_direction=None if fdir is None else fdir.tolist(),
        undeformed_axis=None if uax is None else uax.tolist(),
        threshold=threshold,
        min_beads=int(min_beads),
        straight_tolerance_um=straight_tolerance_um,
        psi_tolerance_deg=psi_tolerance_deg,
        sampling_um=sampling_um,
        frame_interval_s=dt,
        match_distance_um=match_d,
        n_frames=n_frames,
        engine=engine,
        stack_shape_tzyx=list(data.shape),
    )
    return ChainSet(
        chains,
        contours,
        beads,
        rejected,
        centerlines,
        np.stack(projections),
        vox_eff,
        params,
        warns,
    )
