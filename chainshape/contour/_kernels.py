"""Numba kernels of the contour step (private; array-only signatures, preallocated outputs).

Each kernel has a NumPy / SciPy reference that ``tests/chainshape/test_contour_kernels.py``
checks it against: in :mod:`chainshape.contour.centerline` (``_ridge_moments_python``,
``_bead_mean_shift_python``, ``_geodesic_python``, ``_lsq_curve(..., "python")`` with SciPy's
``make_lsq_spline``; ``_refine_points``, ``_find_tip`` and ``_lateral_half_width`` with
``engine="python"`` for :func:`refine_ridge`, :func:`find_tip` and
:func:`lateral_half_widths`), :mod:`chainshape.contour.extract` (``_branched(...,
"python")``, a k-d tree, for :func:`far_fraction`) and :mod:`chainshape.contour.segment`
(``_bilinear_python``, ``_bin_python``, ``_gaussian_python``, ``_hysteresis_python``,
``_upsample_python``); the measures' kernels (banner "measures") against
:func:`chainshape.shapes.classify_shape`, :func:`chainshape.contour.measure.undulation` and
``measure._measure(..., engine="python")``.

The whole-stack kernels of the segmentation are ``parallel`` (numba threads); the per-object
kernels are serial and release the GIL, so that objects can run in threads (never call a
parallel kernel from those threads: numba's default threading layer is not reentrant).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# --------------------------------------------------------------------------- segmentation


@njit(cache=True, nogil=True, inline="always")
def _field_row(med, k, j, iy, ty, row):
    """Row ``j`` of slice ``k`` of the bilinear field between block values, at the block
    columns (float64, into ``row`` (gx,)): the first step of :func:`bilinear_field`, shared by
    the kernels that make the field or subtract it (so that they give the same values)."""
    gy, gx = med.shape[1], med.shape[2]
    j0 = iy[j]
    j1 = min(j0 + 1, gy - 1)
    for h in range(gx):
        row[h] = (1.0 - ty[j]) * med[k, j0, h] + ty[j] * med[k, j1, h]


@njit(cache=True, nogil=True, inline="always")
def _column_runs(ix, runs):
    """The runs of columns with the same lower node (``ix`` non-decreasing): run r is
    ``runs[r] .. runs[r + 1]``; returns their number (``runs`` (ix.size + 1,) int64, written)."""
    n = ix.size
    n_runs = 0
    for i in range(n):
        if i == 0 or ix[i] != ix[i - 1]:
            runs[n_runs] = i
            n_runs += 1
    runs[n_runs] = n
    return n_runs


@njit(cache=True, nogil=True, inline="always")
def _row_minus_field(src, tx, ix, row, runs, n_runs, dst):
    """``dst = float32(src) - float32(field)`` along a row, the field between the block columns
    ``row`` (:func:`_field_row`) with weights ``tx`` and nodes ``ix`` (aligned with ``src``):
    one contiguous loop per run of :func:`_column_runs`, which the compiler vectorises; shared
    by the kernels that subtract the field, so that they give the same values."""
    gx = row.size
    for r in range(n_runs):
        a = runs[r]
        e = runs[r + 1]
        i0 = ix[a]
        r0 = row[i0]
        r1 = row[min(i0 + 1, gx - 1)]
        tr = tx[a:e]
        sr = src[a:e]
        dr = dst[a:e]
        for i in range(e - a):
            bg = np.float32((1.0 - tr[i]) * r0 + tr[i] * r1)
            dr[i] = np.float32(sr[i]) - bg


@njit(cache=True, parallel=True)
def bilinear_field(med, iy, ty, ix, tx, out):
    """Bilinear interpolation of block values onto the pixel grid, per slice.

    Parameters
    ----------
    med : (nz, gy, gx) float32, block values
    iy, ix : (ny,), (nx,) int64, lower node of each row / column (the upper is iy + 1, clipped)
    ty, tx : (ny,), (nx,) float64, weight of the upper node
    out : (nz, ny, nx) float32, written
    """
    nz, gx = med.shape[0], med.shape[2]
    ny = iy.size
    nx = ix.size
    for k in prange(nz):
        row = np.empty(gx, dtype=np.float64)
        for j in range(ny):
            _field_row(med, k, j, iy, ty, row)
            for i in range(nx):
                i0 = ix[i]
                i1 = min(i0 + 1, gx - 1)
                out[k, j, i] = (1.0 - tx[i]) * row[i0] + tx[i] * row[i1]


@njit(cache=True, parallel=True)
def _correlate_x(src, w, constant, dst):
    """Symmetric correlation along x (axis 2), edges extended (``constant``: zeros beyond);
    float64 sums in SciPy's order."""
    nz, ny, nx = src.shape
    r = (w.size - 1) // 2
    for t in prange(nz * ny):
        k = t // ny
        j = t % ny
        line = np.empty(nx + 2 * r, dtype=np.float64)
        for q in range(nx):
            line[q + r] = src[k, j, q]
        for q in range(r):
            line[q] = 0.0 if constant else line[r]
            line[nx + r + q] = 0.0 if constant else line[nx + r - 1]
        for q in range(nx):
            acc = line[q + r] * w[r]
            for m in range(r, 0, -1):
                acc += (line[q + r - m] + line[q + r + m]) * w[r - m]
            dst[k, j, q] = acc


@njit(cache=True, parallel=True)
def _correlate_zy(src, w, axis, constant, dst):
    """Symmetric correlation along z (axis 0) or y (axis 1), edges extended (``constant``:
    zeros beyond), whole rows at once (contiguous in x); float64 sums in SciPy's order."""
    nz, ny, nx = src.shape
    r = (w.size - 1) // 2
    n = nz if axis == 0 else ny
    for t in prange(nz * ny):
        k = t // ny
        j = t % ny
        c = k if axis == 0 else j
        acc = np.empty(nx, dtype=np.float64)
        for i in range(nx):
            acc[i] = np.float64(src[k, j, i]) * w[r]
        for m in range(r, 0, -1):
            lo = max(c - m, 0)
            hi = min(c + m, n - 1)
            # beyond the edge: 0.0 (constant), which adds exactly as SciPy's zero padding
            f_lo = 0.0 if (constant and c - m < 0) else 1.0
            f_hi = 0.0 if (constant and c + m > n - 1) else 1.0
            wm = w[r - m]
            if axis == 0:
                for i in range(nx):
                    a = f_lo * np.float64(src[lo, j, i])
                    b = f_hi * np.float64(src[hi, j, i])
                    acc[i] += (a + b) * wm
            else:
                for i in range(nx):
                    a = f_lo * np.float64(src[k, lo, i])
                    b = f_hi * np.float64(src[k, hi, i])
                    acc[i] += (a + b) * wm
        for i in range(nx):
            dst[k, j, i] = acc[i]


# the same, serial, for per-object crops in threads (a parallel kernel is not reentrant)
_correlate_x_serial = njit(cache=True, nogil=True)(_correlate_x.py_func)
_correlate_zy_serial = njit(cache=True, nogil=True)(_correlate_zy.py_func)


def gaussian_separable(img, weights, out, tmp, *, constant=False, parallel=True):
    """Separable correlation of a float32 stack, one symmetric kernel per axis (None: skip).

    img, out, tmp : (nz, ny, nx) float32 (out and tmp written; img untouched);
    weights : 3 x (2 r + 1,) float64 or None. Edges extended (SciPy ``mode="nearest"``) or,
    with ``constant``, zeros beyond them (``mode="constant"``). Each pass rounds to float32, as
    SciPy's ``gaussian_filter`` of a float32 array does. ``parallel``: numba threads (not from
    several Python threads at once).
    """
    passes = [(axis, w) for axis, w in enumerate(weights) if w is not None]
    if not passes:
        out[...] = img
        return
    fx, fzy = (
        (_correlate_x, _correlate_zy) if parallel else (_correlate_x_serial, _correlate_zy_serial)
    )
    # alternate between out and tmp so that the last pass writes into out
    dsts = [out, tmp] if len(passes) % 2 else [tmp, out]
    src = img
    for q, (axis, w) in enumerate(passes):
        dst = dsts[q % 2]
        w64 = np.ascontiguousarray(w, dtype=np.float64)
        if axis == 2:
            fx(src, w64, constant, dst)
        else:
            fzy(src, w64, axis, constant, dst)
        src = dst


@njit(cache=True)
def _find(parent, a):
    root = a
    while parent[root] != root:
        root = parent[root]
    while parent[a] != root:
        nxt = parent[a]
        parent[a] = root
        a = nxt
    return root


@njit(cache=True, nogil=True)
def row_maxima(a, out, t0, t1):
    """The largest value of rows ``t0 .. t1 - 1`` (of the nz * ny in raster order) of a
    C-ordered (nz, ny, nx) float32 array: ``out[k, j]`` ((nz, ny) float32) written; -inf
    for a row of NaNs (NaN values are never the maximum)."""
    nz, ny, nx = a.shape
    for t in range(t0, t1):
        k = t // ny
        j = t - k * ny
        row = a[k, j]
        m = -np.inf
        for i in range(nx):
            v = row[i]
            m = v if v > m else m
        out[k, j] = m


@njit(cache=True)
def hysteresis_label26(img, low, high, row_max, labels):
    """26-connected regions of ``img > low`` that hold a voxel ``> high``, numbered 1..n in raster
    order of their first voxel (two-pass union-find; whether a region holds a voxel above
    ``high`` is carried along its unions in the first pass). Only the rows whose maximum is
    above ``low`` are visited (the others hold no region's voxel).

    Parameters
    ----------
    img : (nz, ny, nx) float32
    low, high : float32
    row_max : (nz, ny) float32, :func:`row_maxima` of ``img``
    labels : (nz, ny, nx) int32, zeros on entry; the kept regions' voxels written (in each row
        only from its first to its last voxel above ``low``)

    Returns
    -------
    bbox : (n, 6) int64, ``z0, z1, y0, y1, x0, x1`` (half-open) of region i + 1
    """
    nz, ny, nx = img.shape
    # each row's voxels above low lie in first[k, j] .. last[k, j] - 1 (empty: 0 .. 0)
    first = np.zeros((nz, ny), dtype=np.int64)
    last = np.zeros((nz, ny), dtype=np.int64)
    n_fg = 0
    for k in range(nz):
        for j in range(ny):
            if row_max[k, j] > low:
                row = img[k, j]
                lo = 0
                while not row[lo] > low:
                    lo += 1
                hi = nx
                while not row[hi - 1] > low:
                    hi -= 1
                first[k, j] = lo
                last[k, j] = hi
                for i in range(lo, hi):
                    n_fg += row[i] > low
    parent = np.empty(n_fg + 1, dtype=np.int64)
    parent[0] = 0
    # hit[r]: the provisional region whose root is r holds a voxel above high (or-ed into the
    # surviving root at each union, so that it holds for the root of every merged region)
    hit = np.empty(n_fg + 1, dtype=np.bool_)
    n_prov = 0
    for k in range(nz):
        for j in range(ny):
            for i in range(first[k, j], last[k, j]):
                if not img[k, j, i] > low:
                    continue
                cur = 0
                # the 13 neighbours already visited in raster order
                for dk in range(-1, 1):
                    kk = k + dk
                    if kk < 0:
                        continue
                    for dj in range(-1, 2):
                        jj = j + dj
                        if jj < 0 or jj >= ny:
                            continue
                        if dk == 0 and dj == 1:
                            continue
                        for di in range(-1, 2):
                            ii = i + di
                            if ii < 0 or ii >= nx:
                                continue
                            if dk == 0 and dj == 0 and di >= 0:
                                continue
                            lab = labels[kk, jj, ii]
                            if lab == 0:
                                continue
                            r = _find(parent, lab)
                            if cur == 0:
                                cur = r
                            elif r != cur:
                                if r < cur:
                                    parent[cur] = r
                                    hit[r] |= hit[cur]
                                    cur = r
                                else:
                                    parent[r] = cur
                                    hit[cur] |= hit[r]
                if cur == 0:
                    n_prov += 1
                    parent[n_prov] = n_prov
                    hit[n_prov] = False
                    cur = n_prov
                labels[k, j, i] = cur
                if img[k, j, i] > high:
                    hit[cur] = True
    final = np.zeros(n_prov + 1, dtype=np.int32)
    bbox = np.empty((n_prov, 6), dtype=np.int64)
    n = 0
    for k in range(nz):
        for j in range(ny):
            for i in range(first[k, j], last[k, j]):
                lab = labels[k, j, i]
                if lab == 0:
                    continue
                r = _find(parent, lab)
                if not hit[r]:
                    labels[k, j, i] = 0
                    continue
                f = final[r]
                if f == 0:
                    n += 1
                    final[r] = n
                    f = n
                    bbox[f - 1, 0] = k
                    bbox[f - 1, 1] = k + 1
                    bbox[f - 1, 2] = j
                    bbox[f - 1, 3] = j + 1
                    bbox[f - 1, 4] = i
                    bbox[f - 1, 5] = i + 1
                else:
                    bbox[f - 1, 1] = max(bbox[f - 1, 1], k + 1)
                    bbox[f - 1, 2] = min(bbox[f - 1, 2], j)
                    bbox[f - 1, 3] = max(bbox[f - 1, 3], j + 1)
                    bbox[f - 1, 4] = min(bbox[f - 1, 4], i)
                    bbox[f - 1, 5] = max(bbox[f - 1, 5], i + 1)
                labels[k, j, i] = f
    return bbox[:n].copy()


@njit(cache=True, nogil=True)
def fill_slice_holes(labels, boxes):
    """Close the holes of each object slice by slice, in label order: in every z-plane of
    its box, the voxels that the plane's border cannot reach through face-connected
    voxels of other labels or background (``ndi.binary_fill_holes`` of ``labels[box] == lab``
    with the in-plane cross as structure) and that are background are set to the object's
    label (``segment._fill_holes_python``, the same labels).

    Parameters
    ----------
    labels : (nz, ny, nx) int32, changed in place
    boxes : (n, 6) int64, ``z0, z1, y0, y1, x0, x1`` (half-open) of label ``i + 1``

    Returns
    -------
    n : int, the voxels set
    """
    size = 1
    for q in range(boxes.shape[0]):
        size = max(size, (boxes[q, 3] - boxes[q, 2]) * (boxes[q, 5] - boxes[q, 4]))
    reach = np.empty(size, dtype=np.uint8)
    todo = np.empty(size, dtype=np.int64)
    n_set = 0
    for q in range(boxes.shape[0]):
        lab = q + 1
        z0, z1, y0, y1, x0, x1 = (
            boxes[q, 0],
            boxes[q, 1],
            boxes[q, 2],
            boxes[q, 3],
            boxes[q, 4],
            boxes[q, 5],
        )
        h = y1 - y0
        w = x1 - x0
        for k in range(z0, z1):
            plane = labels[k]
            top = 0
            for j in range(h):
                edge_row = j == 0 or j == h - 1
                for i in range(w):
                    p = j * w + i
                    if plane[y0 + j, x0 + i] != lab and (edge_row or i == 0 or i == w - 1):
                        reach[p] = 1
                        todo[top] = p
                        top += 1
                    else:
                        reach[p] = 0
            while top > 0:
                top -= 1
                p = todo[top]
                j = p // w
                i = p - j * w
                for dj, di in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                    jj = j + dj
                    ii = i + di
                    if jj < 0 or jj >= h or ii < 0 or ii >= w:
                        continue
                    pp = jj * w + ii
                    if reach[pp] == 0 and plane[y0 + jj, x0 + ii] != lab:
                        reach[pp] = 1
                        todo[top] = pp
                        top += 1
            for j in range(h):
                for i in range(w):
                    if reach[j * w + i] == 0 and plane[y0 + j, x0 + i] == 0:
                        plane[y0 + j, x0 + i] = lab
                        n_set += 1
    return n_set


@njit(cache=True, parallel=True)
def upsample_labels(labels, b, out):
    """Labels of a laterally b x b binned grid onto the full grid (edge rows / columns repeated).

    labels : (nz, my, mx) int32; out : (nz, ny, nx) int32 with ny >= b my, nx >= b mx, written.
    """
    nz, ny, nx = out.shape
    my, mx = labels.shape[1], labels.shape[2]
    for t in prange(nz * ny):
        k = t // ny
        j = t % ny
        jj = min(j // b, my - 1)
        for ii in range(mx):
            v = labels[k, jj, ii]
            for p in range(b):
                out[k, j, ii * b + p] = v
        last = labels[k, jj, mx - 1]
        for i in range(mx * b, nx):
            out[k, j, i] = last


# --------------------------------------------------------------------------- segmentation:
# fused whole-stack passes (seg2): block medians, robust sigma, residual + binning in one pass.
# References: np.median (segment._block_medians, segment.robust_sigma) and NumPy's float32
# arithmetic of bilinear_field / segment._bin_python; segment._residual_python as a whole.


@njit(cache=True, nogil=True)
def _select(a, n, k):
    """Rearrange ``a[:n]`` so that ``a[k]`` holds the value of rank k, the values before it
    are <= and those after it >= (Wirth's selection); returns ``a[k]``."""
    lo = 0
    hi = n - 1
    while lo < hi:
        x = a[k]
        i = lo
        j = hi
        while True:
            while a[i] < x:
                i += 1
            while x < a[j]:
                j -= 1
            if i <= j:
                t = a[i]
                a[i] = a[j]
                a[j] = t
                i += 1
                j -= 1
            if i > j:
                break
        if j < k:
            lo = i
        if k < i:
            hi = j
    return a[k]


@njit(cache=True, nogil=True)
def _middle(a, j, odd):
    """The median from a selection that put the value of the upper middle rank at ``a[j]``
    (the smaller ones before it): as NumPy, that value (``odd``) or the mean of it and the
    largest before it, summed from +0.0 (so -0.0 gives +0.0) in the array's precision."""
    hi = a[j]
    if odd:
        s = hi
    else:
        lo = a[0]
        for q in range(1, j):
            lo = max(lo, a[q])
        s = lo + hi
    if s == 0:
        s = abs(s)
    return s if odd else s * 0.5


@njit(cache=True, nogil=True)
def _median_inplace(a, n):
    """``np.median(a[:n])`` of finite values, ``a[:n]`` reordered (see :func:`_middle`)."""
    _select(a, n, n // 2)
    return _middle(a, n // 2, n % 2 == 1)


@njit(cache=True, nogil=True)
def _median_bracketed(x, n, work):
    """``np.median(x[:n])`` of finite values (``x`` untouched; ``work`` (n,) scratch), the same
    value as :func:`_median_inplace`. The two middle ranks are bracketed between two values of
    an evenly strided sample of 4096; the selection runs on the values inside the bracket
    (about 6 % of them), or on all of them where the bracket misses."""
    k = n // 2
    m = 4096
    if n < 8 * m:
        for q in range(n):
            work[q] = x[q]
        return _median_inplace(work, n)
    stride = n // m
    smp = np.empty(m, dtype=x.dtype)
    for q in range(m):
        smp[q] = x[q * stride]
    # the ranks' fraction in the sample has a standard deviation below 0.5 / sqrt(m) = 32 / m:
    # +-128 sample ranks is 4 of them
    r = int(k / n * m)
    a = _select(smp, m, max(r - 128, 0))
    b = _select(smp, m, min(r + 128, m - 1))
    n_below = 0
    n_in = 0
    for q in range(n):  # branch-free: every value is written, the next overwrites it if out
        v = x[q]
        work[n_in] = v
        n_below += v < a
        n_in += (v >= a) & (v <= b)
    need = k - 1 if n % 2 == 0 else k
    if not (n_below <= need and k < n_below + n_in):
        for q in range(n):
            work[q] = x[q]
        return _median_inplace(work, n)
    _select(work, n_in, k - n_below)
    return _middle(work, k - n_below, n % 2 == 1)


@njit(cache=True, nogil=True)
def median_abs_deviation(x):
    """Median absolute deviation from the median of a float64 sample (``x`` overwritten):
    ``np.median(np.abs(x - np.median(x)))``, the same value."""
    n = x.size
    work = np.empty(n, dtype=np.float64)
    med = _median_bracketed(x, n, work)
    for q in range(n):
        x[q] = abs(x[q] - med)
    return _median_bracketed(x, n, work)


@njit(cache=True, nogil=True)
def _median_counted(buf, n, vmin, vmax, hist):
    """``np.median`` of the integer values ``buf[:n]`` (all in ``vmin..vmax``, a range no
    longer than ``hist``) by counting: the same value as :func:`_median_inplace`."""
    span = int(vmax - vmin) + 1
    for q in range(span):
        hist[q] = 0
    for q in range(n):
        hist[int(buf[q] - vmin)] += 1
    k = n // 2
    # the values of rank k - 1 and k
    c = 0
    lo = -1
    hi = -1
    for q in range(span):
        c += hist[q]
        if lo < 0 and c >= k:  # rank k - 1 reached (c counts ranks 0 .. c - 1)
            lo = q
        if c > k:
            hi = q
            break
    vhi = vmin + hi
    if n % 2:
        return vhi
    return (vhi + (vmin + lo)) * 0.5


@njit(cache=True, nogil=True)
def median_abs_deviation_counted(x, vmax):
    """:func:`median_abs_deviation` of a float64 sample of integer values in 0 .. ``vmax``
    (``x`` overwritten) by counting (:func:`_median_counted`): the same value. A median halfway
    between two integers leaves deviations of k + 1/2: those are counted doubled."""
    n = x.size
    hist = np.empty(2 * int(vmax) + 2, dtype=np.int64)
    med = _median_counted(x, n, 0.0, float(vmax), hist)
    if med == np.floor(med):
        for q in range(n):
            x[q] = abs(x[q] - med)
        return _median_counted(x, n, 0.0, float(vmax), hist)
    for q in range(n):
        x[q] = 2.0 * abs(x[q] - med)
    return 0.5 * _median_counted(x, n, 0.0, float(2 * int(vmax) + 1), hist)


@njit(cache=True, nogil=True)
def values_above(a, thr, row_max):
    """``a[a > thr]`` of a C-ordered (nz, ny, nx) float32 array and a float32 threshold: (m,)
    float32, in raster order; only the rows whose ``row_max`` ((nz, ny), :func:`row_maxima`)
    is above ``thr`` are read."""
    nz, ny, nx = a.shape
    m = 0
    for k in range(nz):
        for j in range(ny):
            if row_max[k, j] > thr:
                for i in range(nx):
                    m += a[k, j, i] > thr
    out = np.empty(m, dtype=np.float32)
    m = 0
    for k in range(nz):
        for j in range(ny):
            if row_max[k, j] > thr:
                for i in range(nx):
                    v = a[k, j, i]
                    if v > thr:
                        out[m] = v
                        m += 1
    return out


@njit(cache=True, nogil=True)
def block_medians(img, ylo, xlo, by, bx, step, integer, out, t0, t1):
    """Medians of lateral blocks, per slice, of the float32 values of a stack.

    img : (nz, ny, nx) uint8, uint16 or float32 (``integer``: uint8 or uint16, whose medians
    are found by counting); out : (nz, gy, gx) float32, rows ``t0 .. t1 - 1`` of its nz * gy
    block rows written: ``out[k, g, h]`` = ``np.median`` of
    ``float32(img[k, y0:y0 + by:step, x0:x0 + bx:step])`` with ``y0 = ylo + g by``,
    ``x0 = xlo + h bx``.
    """
    nz, gy, gx = out.shape
    n = ((by + step - 1) // step) * ((bx + step - 1) // step)
    n_hist = 4 * n
    for t in range(t0, t1):
        k = t // gy
        g = t % gy
        # float64: the selection compiled once for this and median_abs_deviation; a mean of
        # two float32 values halved in float64 and rounded once is the float32 mean
        buf = np.empty(n, dtype=np.float64)
        hist = np.empty(n_hist if integer else 0, dtype=np.int64)
        for h in range(gx):
            m = 0
            vmin = np.inf
            vmax = -np.inf
            for q in range(0, by, step):
                for p in range(0, bx, step):
                    v = np.float64(np.float32(img[k, ylo + g * by + q, xlo + h * bx + p]))
                    buf[m] = v
                    vmin = min(vmin, v)
                    vmax = max(vmax, v)
                    m += 1
            if integer and vmax - vmin < n_hist:
                out[k, g, h] = _median_counted(buf, n, vmin, vmax, hist)
            else:
                out[k, g, h] = _median_inplace(buf, n)


@njit(cache=True, nogil=True)
def residual_binned(img, med, iy, ty, ix, tx, sat, res, binned, n_sat, proj, sample, step, p0, p1):
    """``float32(img)`` minus the bilinear field of :func:`bilinear_field`, its lateral 2 x 2
    means (``segment._bin_python``: float32 sums of the four values row by row, times 0.25), the
    count of saturated voxels and the maximum projection along z, in one pass.

    Parameters
    ----------
    img : (nz, ny, nx) uint8, uint16 or float32
    med, iy, ty, ix, tx : as :func:`bilinear_field` (``ix`` non-decreasing; ``med`` (nz, 1, 1)
        and zero weights for one value per slice)
    sat : int, the saturation value of ``img``'s type (< 0: not counted)
    res : (nz, ny, nx) float32, written; or (0, 0, 0): not kept (each row made in a buffer;
        :func:`residual_box` makes any box of it later, the same values)
    binned : (nz, ny // 2, nx // 2) float32 written, or (nz, 0, 0): no binning
    n_sat : (nz, (ny + 1) // 2) int64, written: the voxels equal to ``sat`` in each slice's
        pair of rows (2 p, 2 p + 1)
    proj : (ny, nx), ``img``'s type, written: ``img.max(axis=0)``; or (0, 0): not made
    sample : (ceil(res.size / step),) float64, written: ``res.ravel()[::step]``, the sample of
        ``segment.robust_sigma``; or (0,): not made
    step : int >= 1
    p0, p1 : int, the pairs of rows ``p0 .. p1 - 1`` made (of ``(ny + 1) // 2``)

    Notes
    -----
    Split over pairs of rows (threads: :func:`segment._in_threads`): each pair's rows of
    every slice, so that the projection of a row is made by one thread.
    """
    nz, ny, nx = img.shape
    gx = med.shape[2]
    my, mx = binned.shape[1], binned.shape[2]
    with_proj = proj.shape[0] > 0
    with_sample = sample.size > 0
    keep = res.shape[0] > 0
    runs = np.empty(nx + 1, dtype=np.int64)
    n_runs = _column_runs(ix, runs)
    for p in range(p0, p1):
        row = np.empty(gx, dtype=np.float64)
        acc = np.empty(mx, dtype=np.float32)
        buf = np.empty(0 if keep else nx, dtype=np.float32)
        for k in range(nz):
            c = 0
            for j in range(2 * p, min(2 * p + 2, ny)):
                _field_row(med, k, j, iy, ty, row)
                src = img[k, j]
                dst = res[k, j] if keep else buf
                _row_minus_field(src, tx, ix, row, runs, n_runs, dst)
                if with_sample:
                    base = (k * ny + j) * nx
                    i = (step - base % step) % step
                    while i < nx:
                        sample[(base + i) // step] = dst[i]
                        i += step
                if sat >= 0:
                    for i in range(nx):
                        c += src[i] == sat
                if with_proj:
                    pr = proj[j]
                    if k == 0:
                        for i in range(nx):
                            pr[i] = src[i]
                    else:
                        for i in range(nx):
                            pr[i] = max(pr[i], src[i])
                if p < my:
                    if j % 2 == 0:
                        for i in range(mx):
                            acc[i] = 0.0
                    for i in range(mx):
                        acc[i] = (acc[i] + dst[2 * i]) + dst[2 * i + 1]
                    if j % 2 == 1:
                        out = binned[k, p]
                        for i in range(mx):
                            out[i] = acc[i] * np.float32(0.25)
            n_sat[k, p] = c


@njit(cache=True, nogil=True)
def residual_box(img, med, iy, ty, ix, tx, z0, y0, x0, out):
    """The box of :func:`residual_binned`'s residual whose first voxel is (z0, y0, x0): the same
    values (the same field and difference, element by element), without the whole stack's.

    img, med, iy, ty, ix, tx : as :func:`residual_binned`; z0, y0, x0 : int >= 0;
    out : (bz, by, bx) float32, written (the box inside the stack).
    """
    bz, by, bx = out.shape
    row = np.empty(med.shape[2], dtype=np.float64)
    ixb = ix[x0 : x0 + bx]
    txb = tx[x0 : x0 + bx]
    runs = np.empty(bx + 1, dtype=np.int64)
    n_runs = _column_runs(ixb, runs)
    for k in range(bz):
        for j in range(by):
            _field_row(med, z0 + k, y0 + j, iy, ty, row)
            _row_minus_field(
                img[z0 + k, y0 + j, x0 : x0 + bx], txb, ixb, row, runs, n_runs, out[k, j]
            )


# --------------------------------------------------------------------------- centre lines


@njit(cache=True, nogil=True)
def _trilinear(img, z, y, x):
    """Trilinear interpolation, zero beyond the outer voxel centres (SciPy ``mode="constant"``)."""
    nz, ny, nx = img.shape
    if z < 0.0 or y < 0.0 or x < 0.0 or z > nz - 1 or y > ny - 1 or x > nx - 1:
        return 0.0
    k0 = int(np.floor(z))
    j0 = int(np.floor(y))
    i0 = int(np.floor(x))
    fz = z - k0
    fy = y - j0
    fx = x - i0
    acc = 0.0
    for dk in range(2):
        k = k0 + dk
        if k < 0 or k >= nz:
            continue
        wk = fz if dk == 1 else 1.0 - fz
        if wk == 0.0:
            continue
        for dj in range(2):
            j = j0 + dj
            if j < 0 or j >= ny:
                continue
            wj = fy if dj == 1 else 1.0 - fy
            if wj == 0.0:
                continue
            for di in range(2):
                i = i0 + di
                if i < 0 or i >= nx:
                    continue
                wi = fx if di == 1 else 1.0 - fx
                if wi == 0.0:
                    continue
                acc += wk * wj * wi * img[k, j, i]
    return acc


@njit(cache=True, nogil=True, inline="always")
def _trilinear_fast(img, zz, yy, xx):
    """:func:`_trilinear` with the 8 neighbours read without checks where all are inside
    (the same interpolation, summed in another order: equal to rounding); inlined into the
    callers' loops (a call per sample would double the moments' time)."""
    nz, ny, nx = img.shape
    if 0.0 <= zz < nz - 1 and 0.0 <= yy < ny - 1 and 0.0 <= xx < nx - 1:
        k0 = int(zz)  # the floor of a non-negative number
        j0 = int(yy)
        i0 = int(xx)
        fz = zz - k0
        fy = yy - j0
        fx = xx - i0
        c00 = img[k0, j0, i0] * (1.0 - fx) + img[k0, j0, i0 + 1] * fx
        c01 = img[k0, j0 + 1, i0] * (1.0 - fx) + img[k0, j0 + 1, i0 + 1] * fx
        c10 = img[k0 + 1, j0, i0] * (1.0 - fx) + img[k0 + 1, j0, i0 + 1] * fx
        c11 = img[k0 + 1, j0 + 1, i0] * (1.0 - fx) + img[k0 + 1, j0 + 1, i0 + 1] * fx
        return (c00 * (1.0 - fy) + c01 * fy) * (1.0 - fz) + (c10 * (1.0 - fy) + c11 * fy) * fz
    return _trilinear(img, zz, yy, xx)


@njit(cache=True, nogil=True, inline="always")
def _trilinear_inside(flat, ny, nx, zz, yy, xx):
    """The interpolation of :func:`_trilinear_fast` at a point with all 8 neighbours inside,
    read from the C-ordered image's flat view ``flat`` (one index computation per sample)."""
    k0 = int(zz)  # the floor of a non-negative number
    j0 = int(yy)
    i0 = int(xx)
    fz = zz - k0
    fy = yy - j0
    fx = xx - i0
    # unsigned indices: numba reads them without the test for negative ones
    one = np.uint64(1)
    q = np.uint64((k0 * ny + j0) * nx + i0)
    r = q + np.uint64(nx)
    c00 = flat[q] * (1.0 - fx) + flat[q + one] * fx
    c01 = flat[r] * (1.0 - fx) + flat[r + one] * fx
    q += np.uint64(ny * nx)
    r += np.uint64(ny * nx)
    c10 = flat[q] * (1.0 - fx) + flat[q + one] * fx
    c11 = flat[r] * (1.0 - fx) + flat[r + one] * fx
    return (c00 * (1.0 - fy) + c01 * fy) * (1.0 - fz) + (c10 * (1.0 - fy) + c11 * fy) * fz


@njit(cache=True, nogil=True)
def ridge_moments(img, origin_vox, voxel_um, P, n1, n2, u, v, W, out):
    """Weighted intensity moments in the normal plane of each curve point.

    Parameters
    ----------
    img : (nz, ny, nx) float32, C-ordered
    origin_vox : (3,) float64, voxel index (z, y, x) of img[0, 0, 0]
    voxel_um : (3,) float64, (z, y, x) um
    P, n1, n2 : (m, 3) float64, points and unit normals, (x, y, z) um
    u, v : (nu,), (nv,) float64 offsets along n1 and n2, um, increasing (the bounds test of
        each stencil reads its corners)
    W : (nu, nv) float64 weights
    out : (m, 3) float64, written: sum w f, sum w f u, sum w f v
    """
    m = P.shape[0]
    nz, ny, nx = img.shape
    flat = img.ravel()
    nu = u.size
    nv = v.size
    # per point: the offsets v n2 in voxels, made once for the whole stencil
    vz = np.empty(nv)
    vy = np.empty(nv)
    vx = np.empty(nv)
    f = np.empty(nv)
    for p in range(m):
        z0 = P[p, 2] / voxel_um[0] - origin_vox[0]
        y0 = P[p, 1] / voxel_um[1] - origin_vox[1]
        x0 = P[p, 0] / voxel_um[2] - origin_vox[2]
        az, ay, ax = n1[p, 2] / voxel_um[0], n1[p, 1] / voxel_um[1], n1[p, 0] / voxel_um[2]
        bz, by, bx = n2[p, 2] / voxel_um[0], n2[p, 1] / voxel_um[1], n2[p, 0] / voxel_um[2]
        for b in range(nv):
            vz[b] = v[b] * bz
            vy[b] = v[b] * by
            vx[b] = v[b] * bx
        # u and v are increasing and rounding is monotone: each coordinate's extremes over the
        # stencil lie at its corners, so these four tell whether all samples are inside
        inside = True
        for a in (0, nu - 1):
            za = z0 + u[a] * az
            ya = y0 + u[a] * ay
            xa = x0 + u[a] * ax
            for b in (0, nv - 1):
                zz = za + vz[b]
                yy = ya + vy[b]
                xx = xa + vx[b]
                if not (0.0 <= zz < nz - 1 and 0.0 <= yy < ny - 1 and 0.0 <= xx < nx - 1):
                    inside = False
        den = 0.0
        su = 0.0
        sv = 0.0
        for a in range(nu):
            # voxel coordinates (z, y, x) of P + u n1 + v n2, summed in that order; a line of
            # samples first, then its sums (a loop without a test per sample runs faster)
            ua = u[a]
            za = z0 + ua * az
            ya = y0 + ua * ay
            xa = x0 + ua * ax
            if inside:
                for b in range(nv):
                    f[b] = _trilinear_inside(flat, ny, nx, za + vz[b], ya + vy[b], xa + vx[b])
            else:
                for b in range(nv):
                    zz = za + vz[b]
                    yy = ya + vy[b]
                    xx = xa + vx[b]
                    if 0.0 <= zz < nz - 1 and 0.0 <= yy < ny - 1 and 0.0 <= xx < nx - 1:
                        f[b] = _trilinear_inside(flat, ny, nx, zz, yy, xx)
                    else:
                        f[b] = _trilinear(img, zz, yy, xx)  # at and beyond the edges
            for b in range(nv):
                wf = W[a, b] * f[b]
                den += wf
                su += wf * ua
                sv += wf * v[b]
        out[p, 0] = den
        out[p, 1] = su
        out[p, 2] = sv


@njit(cache=True, nogil=True)
def _cubic_basis(t, span, x, N, left, right):
    """The 4 non-zero cubic B-splines span-3..span at x in [t[span], t[span+1]), into N
    (Cox-de Boor recursion; left, right: (4,) work arrays)."""
    N[0] = 1.0
    for j in range(1, 4):
        left[j] = x - t[span + 1 - j]
        right[j] = t[span + j] - x
        saved = 0.0
        for r in range(j):
            temp = N[r] / (right[r + 1] + left[j - r])
            N[r] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        N[j] = saved


@njit(cache=True, nogil=True, inline="always")
def _bisect(a, lo, hi, x):
    """The last index in lo..hi-1 with a[index] <= x, for increasing a with a[lo] <= x < a[hi]
    (bisection)."""
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if a[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True, inline="always")
def _walk(a, j, x):
    """:func:`_bisect`'s index ``(a, 0, a.size - 1, x)`` (the last j with a[j] <= x, for
    non-decreasing a with a[0] <= x < a[-1]) by steps from the guess ``j`` (0 .. size - 2):
    fast where x moves by a few entries between calls."""
    n = a.size
    while j < n - 2 and a[j + 1] <= x:
        j += 1
    while j > 0 and a[j] > x:
        j -= 1
    return j


@njit(cache=True, nogil=True)
def _interval(t, n, x):
    """span with t[span] <= x < t[span+1], 3 <= span <= n - 1 (the last one for x at the end)."""
    hi = n - 1
    if x >= t[hi]:
        return hi
    lo = _bisect(t, 3, hi, x)
    return lo if x < t[lo + 1] else hi


@njit(cache=True, nogil=True)
def lsq_cubic_spline(x, y, t, q, out):
    """Least-squares cubic B-spline through ``(x, y)`` with knots ``t``, evaluated at ``q``.

    Parameters
    ----------
    x : (m,) float64, increasing parameters of the data
    y : (m, c) float64, data
    t : (n + 4,) float64, knots (4-fold at both ends, in [x[0], x[-1]])
    q : (p,) float64, evaluation points in [t[0], t[-1]]
    out : (p, c) float64, written

    Returns
    -------
    ok : bool
        False when the normal equations are not positive definite (knots without data between
        them, the Schoenberg-Whitney condition): ``out`` is then not written.
    """
    n = t.size - 4
    c = y.shape[1]
    A = np.zeros((n, n))
    rhs = np.zeros((n, c))
    N = np.empty(4)
    left = np.empty(4)
    right = np.empty(4)
    for i in range(x.size):
        span = _interval(t, n, x[i])
        _cubic_basis(t, span, x[i], N, left, right)
        for a in range(4):
            ra = span - 3 + a
            for b in range(4):
                A[ra, span - 3 + b] += N[a] * N[b]
            for d in range(c):
                rhs[ra, d] += N[a] * y[i, d]
    # Cholesky factorisation A = L L^T (dense: n is the number of knot spans + 3, small)
    L = np.zeros((n, n))
    scale = 0.0
    for i in range(n):
        scale = max(scale, A[i, i])
    for j in range(n):
        s = A[j, j]
        for p in range(j):
            s -= L[j, p] * L[j, p]
        if not s > 1e-12 * scale:
            return False
        L[j, j] = np.sqrt(s)
        for i in range(j + 1, n):
            s = A[i, j]
            for p in range(j):
                s -= L[i, p] * L[j, p]
            L[i, j] = s / L[j, j]
    coef = np.empty((n, c))
    for d in range(c):
        for i in range(n):  # forward: L z = rhs
            s = rhs[i, d]
            for p in range(i):
                s -= L[i, p] * coef[p, d]
            coef[i, d] = s / L[i, i]
        for i in range(n - 1, -1, -1):  # backward: L^T coef = z
            s = coef[i, d]
            for p in range(i + 1, n):
                s -= L[p, i] * coef[p, d]
            coef[i, d] = s / L[i, i]
    # evaluation, q increasing: per knot span, the cubic through the spline's values at 4
    # evenly spaced points of the span (Newton's divided differences: exact for a cubic, to
    # rounding), then Horner's scheme at each q of the span (a few flops instead of the basis)
    vals = np.empty((4, c))
    cn = np.empty((4, c))
    i = 0
    while i < q.size:
        span = _interval(t, n, q[i])
        a0 = t[span]
        h = (t[span + 1] - a0) / 3.0
        for k in range(4):
            xk = a0 + k * h
            _cubic_basis(t, span, xk, N, left, right)
            for d in range(c):
                acc = 0.0
                for a in range(4):
                    acc += N[a] * coef[span - 3 + a, d]
                vals[k, d] = acc
        for d in range(c):
            v0, v1, v2, v3 = vals[0, d], vals[1, d], vals[2, d], vals[3, d]
            cn[0, d] = v0
            cn[1, d] = (v1 - v0) / h
            cn[2, d] = (v2 - 2.0 * v1 + v0) / (2.0 * h * h)
            cn[3, d] = (v3 - 3.0 * v2 + 3.0 * v1 - v0) / (6.0 * h * h * h)
        end = t[span + 1]
        while i < q.size and (q[i] < end or span == n - 1):
            x = q[i]
            dx0 = x - a0
            dx1 = dx0 - h
            dx2 = dx1 - h
            for d in range(c):
                out[i, d] = cn[0, d] + dx0 * (cn[1, d] + dx1 * (cn[2, d] + dx2 * cn[3, d]))
            i += 1
    return True


# --------------------------------------------------------------------------- fused refinement


@njit(cache=True, nogil=True)
def _arclength(p, out):
    """Cumulative chord length of the polyline ``p`` (n, 3) into ``out`` (n,), from 0."""
    out[0] = 0.0
    for i in range(1, p.shape[0]):
        dx = p[i, 0] - p[i - 1, 0]
        dy = p[i, 1] - p[i - 1, 1]
        dz = p[i, 2] - p[i - 1, 2]
        out[i] = out[i - 1] + np.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, nogil=True)
def _linspace(a, b, n, out):
    """NumPy's ``linspace(a, b, n)`` (n >= 2) into ``out``: a + i * step, the last exactly b."""
    step = (b - a) / (n - 1)
    for i in range(n):
        out[i] = i * step + a
    out[n - 1] = b


@njit(cache=True, nogil=True)
def _resample_step(poly, step):
    """``centerline._resample(poly, step)`` (points only): ``round(L / step) + 1`` points evenly
    spaced in chord length from the first to the last vertex, linearly interpolated."""
    n = poly.shape[0]
    s = np.empty(n)
    _arclength(poly, s)
    total = s[n - 1]
    m = max(int(np.rint(total / step)), 1) + 1
    q = np.empty(m)
    _linspace(0.0, total, m, q)
    out = np.empty((m, 3))
    j = 0
    for i in range(m):
        x = q[i]
        # as np.interp: clamp at the ends, else the segment with s[j] <= x < s[j + 1]
        if x <= s[0]:
            for c in range(3):
                out[i, c] = poly[0, c]
            continue
        if x >= s[n - 1]:
            for c in range(3):
                out[i, c] = poly[n - 1, c]
            continue
        while j < n - 2 and s[j + 1] <= x:
            j += 1
        while j > 0 and s[j] > x:
            j -= 1
        h = s[j + 1] - s[j]
        for c in range(3):
            slope = (poly[j + 1, c] - poly[j, c]) / h
            out[i, c] = slope * (x - s[j]) + poly[j, c]
    return out


@njit(cache=True, nogil=True)
def _lsq_dense(pts, knot_um, dense_um):
    """``centerline._lsq_curve(pts, knot_um, "numba")`` for 4 or more distinct points: the
    least-squares cubic B-spline (one interior knot per ``knot_um``) sampled every ~``dense_um``.

    Returns (ok, dense); ok is False where the kernel declines (fewer than 4 distinct points,
    or the normal equations are singular): the caller falls back to SciPy.
    """
    n0 = pts.shape[0]
    u0 = np.empty(n0)
    _arclength(pts, u0)
    keep = np.empty(n0, dtype=np.bool_)
    keep[0] = True
    m = 1
    for i in range(1, n0):
        keep[i] = u0[i] - u0[i - 1] > 1e-9
        if keep[i]:
            m += 1
    if m < 4:
        return False, np.empty((0, 3))
    # the kept points keep their arc lengths along the whole polyline (as _lsq_curve)
    p = np.empty((m, 3))
    u = np.empty(m)
    r = 0
    for i in range(n0):
        if keep[i]:
            for c in range(3):
                p[r, c] = pts[i, c]
            u[r] = u0[i]
            r += 1
    total = u[m - 1]
    n_int = max(int(np.floor(total / knot_um)) - 1, 0)
    n_int = min(n_int, max(m - 4, 0))
    t = np.empty(n_int + 8)
    for i in range(4):
        t[i] = 0.0
        t[n_int + 4 + i] = total
    if n_int > 0:
        grid = np.empty(n_int + 2)
        _linspace(0.0, total, n_int + 2, grid)
        for i in range(n_int):
            t[4 + i] = grid[i + 1]
    nq = max(int(total / dense_um), 2) + 1
    q = np.empty(nq)
    _linspace(0.0, total, nq, q)
    dense = np.empty((nq, 3))
    ok = lsq_cubic_spline(u, p, t, q, dense)
    return ok, dense


@njit(cache=True, nogil=True)
def refine_ridge(
    img,
    origin_vox,
    voxel_um,
    poly,
    n_iter,
    knot_um,
    step_um,
    dense_um,
    u,
    v,
    W,
    lim,
    is2d,
    resample_first,
):
    """The ridge refinement of ``centerline._refine_points`` in one call.

    Each iteration: the least-squares cubic spline through the points (sampled every
    ``dense_um``), resampled every ``step_um``; tangents (central differences); normals (the
    in-plane normal t x ez, or t x ey for steep tangents, and t x n1); the normal-plane moments
    of :func:`ridge_moments`; each point moved to its cross-section centroid, clipped to
    ``lim``.

    Parameters
    ----------
    img : (nz, ny, nx) float32
    origin_vox, voxel_um : (3,) float64, as :func:`ridge_moments`
    poly : (n, 3) float64, the start curve (x, y, z) um
    n_iter : int
    knot_um, step_um, dense_um : float, knot spacing, point spacing, dense sampling, um
    u, v, W : the normal-plane stencil (:func:`ridge_moments`)
    lim : float, largest shift per iteration, um
    is2d : bool, no shift along the second normal
    resample_first : bool
        Resample ``poly`` every ``step_um`` before the first iteration (False: ``poly`` is
        the points of earlier iterations, which this call continues).

    Returns
    -------
    ok : bool
        False where a spline fit declines (fewer than 4 distinct points, singular normal
        equations): the caller runs the reference instead.
    pts : (m, 3) float64, the refined points
    dense : (p, 3) float64, the spline through them, every ~``dense_um``
    """
    pts = _resample_step(poly, step_um) if resample_first else poly.copy()
    mom = np.empty((1, 3))
    for _ in range(n_iter):
        if pts.shape[0] >= 4:
            ok, dense = _lsq_dense(pts, knot_um, dense_um)
            if not ok:
                return False, pts, pts
        else:
            dense = pts
        P = _resample_step(dense, step_um)
        m = P.shape[0]
        n1 = np.empty((m, 3))
        n2 = np.empty((m, 3))
        _tangent_normals(P, is2d, n1, n2)
        if mom.shape[0] != m:
            mom = np.empty((m, 3))
        ridge_moments(img, origin_vox, voxel_um, P, n1, n2, u, v, W, mom)
        new = np.empty((m, 3))
        for i in range(m):
            den = mom[i, 0]
            du = mom[i, 1] / den if den > 0 else 0.0
            dv = mom[i, 2] / den if den > 0 else 0.0
            du = min(max(du, -lim), lim)
            dv = min(max(dv, -lim), lim)
            for c in range(3):
                new[i, c] = P[i, c] + du * n1[i, c] + dv * n2[i, c]
        pts = new
    if pts.shape[0] >= 4:
        ok, dense = _lsq_dense(pts, knot_um, dense_um)
        if not ok:
            return False, pts, pts
    else:
        dense = pts.copy()
    return True, pts, dense


@njit(cache=True, nogil=True)
def nearest_vertices(points, poly, dist, index):
    """For each point the nearest vertex of a polyline (by brute force: the polylines of one
    object have a few thousand vertices at most), the first of equally near ones.

    points : (m, 3) float64; poly : (n, 3) float64, n >= 1; dist : (m,) float64, written:
    the Euclidean distances; index : (m,) int64, written: the vertices' indices.
    """
    for i in range(points.shape[0]):
        best = np.inf
        jb = 0
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        for j in range(poly.shape[0]):
            dx = poly[j, 0] - x
            dy = poly[j, 1] - y
            dz = poly[j, 2] - z
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best:
                best = d2
                jb = j
        dist[i] = np.sqrt(best)
        index[i] = jb


@njit(cache=True, nogil=True)
def _tangent_normals(P, is2d, n1, n2):
    """Unit tangents (NumPy's ``gradient``: central differences, one-sided at the ends) and
    the normals of ``centerline._normals``: n1 = t x ez (t x ey where that is short), n2 =
    t x n1 (zero with ``is2d``). P : (m, 3), m >= 2; n1, n2 : (m, 3), written."""
    m = P.shape[0]
    for i in range(m):
        a = i + 1 if i + 1 < m else m - 1
        b = i - 1 if i > 0 else 0
        f = 0.5 if (i > 0 and i + 1 < m) else 1.0
        tx = (P[a, 0] - P[b, 0]) * f
        ty = (P[a, 1] - P[b, 1]) * f
        tz = (P[a, 2] - P[b, 2]) * f
        nt = np.sqrt(tx * tx + ty * ty + tz * tz)
        if nt > 0:
            tx /= nt
            ty /= nt
            tz /= nt
        ax, ay, az = ty, -tx, 0.0
        if np.sqrt(ax * ax + ay * ay) < 0.2:
            ax, ay, az = -tz, 0.0, tx  # t x ey
        na = np.sqrt(ax * ax + ay * ay + az * az)
        ax /= na
        ay /= na
        az /= na
        n1[i, 0] = ax
        n1[i, 1] = ay
        n1[i, 2] = az
        if is2d:
            n2[i, 0] = 0.0
            n2[i, 1] = 0.0
            n2[i, 2] = 0.0
        else:
            n2[i, 0] = ty * az - tz * ay
            n2[i, 1] = tz * ax - tx * az
            n2[i, 2] = tx * ay - ty * ax


@njit(cache=True, nogil=True)
def _sample32(img, origin_vox, voxel_um, x, y, z):
    """``_Crop.sample`` of one point (x, y, z) um: trilinear, zero outside, rounded to float32
    as SciPy's ``map_coordinates`` returns it for a float32 image."""
    return np.float32(
        _trilinear_fast(
            img,
            z / voxel_um[0] - origin_vox[0],
            y / voxel_um[1] - origin_vox[1],
            x / voxel_um[2] - origin_vox[2],
        )
    )


@njit(cache=True, nogil=True)
def _crossing(prof, q, iref):
    """Arc length of the outermost half-maximum crossing of ``prof`` (at ``q``) of ``iref``
    (float32 arithmetic, as NumPy's on the float32 profile)."""
    half = np.float32(0.5) * iref
    j = -1
    for i in range(prof.size):
        if prof[i] >= half:
            j = i
    if j < 0:
        return np.nan  # the caller's s_end
    if j + 1 >= q.size:
        return q[j]
    p0 = prof[j]
    p1 = prof[j + 1]
    f = 0.0 if p0 == p1 else (p0 - half) / (p0 - p1)
    return q[j] + f * (q[j + 1] - q[j])


@njit(cache=True, nogil=True)
def find_tip(img, origin_vox, voxel_um, s, poly, q, s_end, outward, d):
    """The tip search of ``centerline._find_tip`` along a curve.

    Parameters
    ----------
    img : (nz, ny, nx) float32, the lightly smoothed crop
    origin_vox, voxel_um : (3,) float64, as :func:`ridge_moments`
    s : (n,) float64, arc length of the vertices of ``poly``
    poly : (n, 3) float64, the extended curve (x, y, z) um
    q : (k,) float64, the arc lengths sampled (clipped to the curve)
    s_end : float, end of the fitted part, um
    outward : int, +1 or -1
    d : float, bead diameter, um

    Returns
    -------
    float, the tip's arc length on ``poly``, um
    """
    k = q.size
    n = s.size
    prof = np.empty(k, dtype=np.float32)
    j = -1
    for i in range(k):
        x = q[i]
        if x <= s[0]:
            px, py, pz = poly[0, 0], poly[0, 1], poly[0, 2]
        elif x >= s[n - 1]:
            px, py, pz = poly[n - 1, 0], poly[n - 1, 1], poly[n - 1, 2]
        else:
            # s[j] <= x < s[j + 1]; q runs either way in small steps
            j = _bisect(s, 0, n - 1, x) if j < 0 else _walk(s, j, x)
            h = s[j + 1] - s[j]
            t = x - s[j]
            px = (poly[j + 1, 0] - poly[j, 0]) / h * t + poly[j, 0]
            py = (poly[j + 1, 1] - poly[j, 1]) / h * t + poly[j, 1]
            pz = (poly[j + 1, 2] - poly[j, 2]) / h * t + poly[j, 2]
        prof[i] = _sample32(img, origin_vox, voxel_um, px, py, pz)
    # the brightest sample within d/2 outside the end (all samples when none)
    iref = -np.inf
    for i in range(k):
        if outward * (q[i] - s_end) <= 0.5 * d and prof[i] > iref:
            iref = prof[i]
    if iref == -np.inf:
        for i in range(k):
            iref = max(iref, prof[i])
    tip = _crossing(prof, q, np.float32(iref))
    if np.isnan(tip):
        tip = s_end
    # again with the brightest sample within 0.4 d inside that tip
    iref2 = -np.inf
    for i in range(k):
        r = outward * (q[i] - tip)
        if r <= 0 and r >= -0.4 * d and prof[i] > iref2:
            iref2 = prof[i]
    if iref2 != -np.inf:
        tip2 = _crossing(prof, q, np.float32(iref2))
        tip = s_end if np.isnan(tip2) else tip2
    return tip


@njit(cache=True, nogil=True)
def lateral_half_widths(img, origin_vox, voxel_um, dense, step_um, u, is2d):
    """Per point of ``dense`` resampled every ``step_um``: the half width at half maximum
    across the chain along the in-plane normal, sampled at offsets ``u`` (um), as
    ``centerline._lateral_half_width`` (NaN where the profile does not fall below half its
    maximum on both sides; an empty array for fewer than 3 points). ``u`` increasing (the
    bounds test of each profile reads its ends).

    img : (nz, ny, nx) float32, the lightly smoothed crop, C-ordered; dense : (n, 3) float64 um.
    """
    P = _resample_step(dense, step_um)
    m = P.shape[0]
    if m < 3:
        return np.empty(0)
    n1 = np.empty((m, 3))
    n2 = np.empty((m, 3))
    _tangent_normals(P, is2d, n1, n2)
    nu = u.size
    prof = np.empty(nu, dtype=np.float32)
    out = np.empty(m)
    nz, ny, nx = img.shape
    flat = img.ravel()
    for p in range(m):
        # voxel coordinates of P + u n1, as in ridge_moments (equal to rounding)
        z0 = P[p, 2] / voxel_um[0] - origin_vox[0]
        y0 = P[p, 1] / voxel_um[1] - origin_vox[1]
        x0 = P[p, 0] / voxel_um[2] - origin_vox[2]
        az, ay, ax = n1[p, 2] / voxel_um[0], n1[p, 1] / voxel_um[1], n1[p, 0] / voxel_um[2]
        pmax = np.float32(-np.inf)
        # u increasing, rounding monotone: the profile's ends bound its coordinates
        inside = True
        for a in (0, nu - 1):
            zz, yy, xx = z0 + u[a] * az, y0 + u[a] * ay, x0 + u[a] * ax
            if not (0.0 <= zz < nz - 1 and 0.0 <= yy < ny - 1 and 0.0 <= xx < nx - 1):
                inside = False
        for a in range(nu):
            zz, yy, xx = z0 + u[a] * az, y0 + u[a] * ay, x0 + u[a] * ax
            if inside or (0.0 <= zz < nz - 1 and 0.0 <= yy < ny - 1 and 0.0 <= xx < nx - 1):
                prof[a] = np.float32(_trilinear_inside(flat, ny, nx, zz, yy, xx))
            else:
                prof[a] = np.float32(_trilinear(img, zz, yy, xx))
            pmax = max(pmax, prof[a])
        half = np.float32(0.5) * pmax
        i = -1
        j = -1
        for a in range(nu):
            if prof[a] >= half:
                if i < 0:
                    i = a
                j = a
        if i <= 0 or j < 0 or j >= nu - 1:
            out[p] = np.nan
            continue
        fl = (half - prof[i - 1]) / (prof[i] - prof[i - 1])
        fr = (prof[j] - half) / (prof[j] - prof[j + 1])
        left = u[i - 1] + fl * (u[i] - u[i - 1])
        right = u[j] + fr * (u[j + 1] - u[j])
        out[p] = 0.5 * (right - left)
    return out


@njit(cache=True, nogil=True)
def _end_extension(poly, d, length, dense_um):
    """``centerline._end_extension``: the polyline (n, 3), n >= 3, extended at both ends along
    its end tangents by ``length`` um in steps of ``dense_um``."""
    n = poly.shape[0]
    s = np.empty(n)
    _arclength(poly, s)
    w = min(0.3 * d, 0.4 * s[n - 1])
    i0 = max(np.searchsorted(s, w), 1)
    i1 = min(np.searchsorted(s, s[n - 1] - w), n - 2)
    t0 = poly[0] - poly[i0]
    t1 = poly[n - 1] - poly[i1]
    t0 /= np.sqrt(np.sum(t0 * t0))
    t1 /= np.sqrt(np.sum(t1 * t1))
    e = np.arange(dense_um, length + dense_um / 2, dense_um)
    ne = e.size
    out = np.empty((n + 2 * ne, 3))
    for i in range(ne):
        for c in range(3):
            out[i, c] = poly[0, c] + e[ne - 1 - i] * t0[c]
            out[ne + n + i, c] = poly[n - 1, c] + e[i] * t1[c]
    out[ne : ne + n] = poly
    return out


@njit(cache=True, nogil=True)
def _interp_rows(s, poly, q, out):
    """``curves.interp_along(s, poly, q)`` (np.interp per column: clamped at the ends)."""
    n = s.size
    for i in range(q.size):
        x = q[i]
        if x <= s[0]:
            out[i] = poly[0]
        elif x >= s[n - 1]:
            out[i] = poly[n - 1]
        else:
            j = _bisect(s, 0, n - 1, x)
            h = s[j + 1] - s[j]
            for c in range(3):
                out[i, c] = (poly[j + 1, c] - poly[j, c]) / h * (x - s[j]) + poly[j, c]


@njit(cache=True, nogil=True)
def _resample_range(poly, s, step, a, b):
    """``centerline._resample(poly, step, a, b)``: (points (n + 1, 3), their arc lengths from
    ``a``); ``s`` the arc length of ``poly``."""
    n = max(int(np.rint((b - a) / step)), 1)
    q = np.empty(n + 1)
    _linspace(a, b, n + 1, q)
    out = np.empty((n + 1, 3))
    _interp_rows(s, poly, q, out)
    return out, q - a


@njit(cache=True, nogil=True)
def _tip_pair(smooth, origin_vox, voxel_um, ext, se, s_a, s_b, d):
    """The tips of ``centerline._find_tip`` beyond arc lengths ``s_a`` (outward -1) and ``s_b``
    (+1) of the extended curve ``ext`` (arc length ``se``)."""
    out = np.empty(2)
    for k in range(2):
        outward = -1 if k == 0 else 1
        s_end = s_a if k == 0 else s_b
        q = np.arange(s_end - outward * 1.0 * d, s_end + outward * 1.5 * d, outward * 0.02)
        q = np.minimum(np.maximum(q, 0.0), se[se.size - 1])
        out[k] = find_tip(smooth, origin_vox, voxel_um, se, ext, q, s_end, outward, d)
    return out


@njit(cache=True, nogil=True)
def beads_on_ridge(beads, full, d, on_d, off_d, length_um):
    """The hybrid route's tests of bead maxima against a ridge curve
    (``centerline._beads_on_ridge`` is the reference).

    Parameters
    ----------
    beads : (n, 3) float64 um; full : (m, 3) float64 um, the ridge from tip to tip
    d : float, bead diameter, um; on_d, off_d : float, on-line and off-line distances, in d
    length_um : float, the ridge's length

    Returns
    -------
    n_off : int, maxima farther than ``off_d`` d from the ridge's vertices
    sel : (k,) int64, the maxima within ``on_d`` d, in order of their nearest vertex (stable)
    spacing : float, median gap of ``sel`` where there are >= 3 with std < 0.1 mean, else NaN
    regular : bool, the gaps at contact (0.75-1.3 d) and the count within 0.75 of L / d
    rms : float, RMS distance of ``sel`` from every second vertex of ``full`` (NaN for none)
    """
    n = beads.shape[0]
    m = full.shape[0]
    s = np.empty(m)
    _arclength(full, s)
    dist = np.empty(n)
    idx = np.empty(n, dtype=np.int64)
    nearest_vertices(beads, full, dist, idx)
    n_off = 0
    k = 0
    for i in range(n):
        if dist[i] > off_d * d:
            n_off += 1
        if dist[i] < on_d * d:
            k += 1
    cand = np.empty(k, dtype=np.int64)
    s_sel = np.empty(k)
    k = 0
    for i in range(n):
        if dist[i] < on_d * d:
            cand[k] = i
            s_sel[k] = s[idx[i]]
            k += 1
    # stable insertion sort by the arc length (a few dozen maxima at most)
    sel = cand.copy()
    for i in range(1, k):
        key_s = s_sel[i]
        key_i = sel[i]
        j = i - 1
        while j >= 0 and s_sel[j] > key_s:
            s_sel[j + 1] = s_sel[j]
            sel[j + 1] = sel[j]
            j -= 1
        s_sel[j + 1] = key_s
        sel[j + 1] = key_i
    gaps = np.empty(max(k - 1, 0))
    for i in range(k - 1):
        a = sel[i]
        b = sel[i + 1]
        dx = beads[b, 0] - beads[a, 0]
        dy = beads[b, 1] - beads[a, 1]
        dz = beads[b, 2] - beads[a, 2]
        gaps[i] = np.sqrt(dx * dx + dy * dy + dz * dz)
    spacing = np.nan
    if k >= 3:
        g = k - 1
        mean = 0.0
        for i in range(g):
            mean += gaps[i]
        mean /= g
        var = 0.0
        for i in range(g):
            var += (gaps[i] - mean) ** 2
        if np.sqrt(var / g) < 0.1 * mean:
            srt, _ = _sorted_finite(gaps)  # distances: all finite
            spacing = srt[g // 2] if g % 2 else 0.5 * (srt[g // 2 - 1] + srt[g // 2])
    regular = k >= 2
    for i in range(k - 1):
        if gaps[i] < 0.75 * d or gaps[i] > 1.3 * d:
            regular = False
    if regular and abs(k - length_um / d) > 0.75:
        regular = False
    rms = np.nan
    if k > 0:
        half = full[::2].copy()
        pts = np.empty((k, 3))
        for i in range(k):
            pts[i] = beads[sel[i]]
        dd = np.empty(k)
        ii = np.empty(k, dtype=np.int64)
        nearest_vertices(pts, half, dd, ii)
        acc = 0.0
        for i in range(k):
            acc += dd[i] * dd[i]
        rms = np.sqrt(acc / k)
    return n_off, sel, spacing, regular, rms


@njit(cache=True, nogil=True)
def ridge_core(path, d, knot_um, step_um, dense_um):
    """The start curve of the ridge refinement (``centerline.RidgeFit``): the least-squares
    spline through the voxel path (:func:`_lsq_dense`), its ends trimmed by min(d/2, 0.3 L),
    resampled every ``step_um``.

    path : (n, 3) float64 um. Returns (ok, core (m, 3)); ok False where the spline fit
    declines (the caller runs the reference).
    """
    ok, dense = _lsq_dense(path, knot_um, dense_um)
    if not ok:
        return False, dense
    s = np.empty(dense.shape[0])
    _arclength(dense, s)
    total = s[s.size - 1]
    trim = min(0.5 * d, 0.3 * total)
    core, _ = _resample_range(dense, s, step_um, trim, total - trim)
    return True, core


@njit(cache=True, nogil=True)
def _sorted_finite(x):
    """The finite values of x (n,) float64 in increasing order, by insertion (a few dozen
    values): (array whose first ``count`` entries hold them, count)."""
    v = np.empty(x.size)
    n = 0
    for i in range(x.size):
        if np.isfinite(x[i]):
            y = x[i]
            j = n - 1
            while j >= 0 and v[j] > y:
                v[j + 1] = v[j]
                j -= 1
            v[j + 1] = y
            n += 1
    return v, n


@njit(cache=True, nogil=True)
def _percentile_finite(x, q):
    """``np.percentile(x[np.isfinite(x)], q)`` (NumPy's default linear rule, its lerp), NaN
    for no finite value; x : (n,) float64 (a few dozen values: insertion sort)."""
    v, n = _sorted_finite(x)
    if n == 0:
        return np.nan
    pos = (n - 1) * (q / 100.0)
    lo = int(np.floor(pos))
    hi = min(lo + 1, n - 1)
    t = pos - lo
    a, b = v[lo], v[hi]
    diff = b - a
    return b - diff * (1.0 - t) if t >= 0.5 else a + diff * t


@njit(cache=True, nogil=True)
def round_segment(smooth, origin_vox, voxel_um, dense, d, step_um, dense_um):
    """One round of ``centerline._ridge_result`` before its refinement: the tips of the
    extended curve, and the curve between them (0.3 d inside), resampled every ``step_um``.

    smooth : the lightly smoothed crop, float32 C-ordered; dense : (p, 3) float64, p >= 3.
    Returns (status, segment (m, 3)): status 1 where the tips lie closer than 0.9 d.
    """
    ext = _end_extension(dense, d, 2.0 * d, dense_um)
    se = np.empty(ext.shape[0])
    _arclength(ext, se)
    tp = _tip_pair(smooth, origin_vox, voxel_um, ext, se, 2.0 * d, se[se.size - 1] - 2.0 * d, d)
    if tp[1] - tp[0] < 0.9 * d:
        return 1, np.empty((0, 3))
    seg, _ = _resample_range(ext, se, step_um, tp[0] + 0.3 * d, tp[1] - 0.3 * d)
    return 0, seg


@njit(cache=True, nogil=True)
def ridge_tail(
    smooth,
    origin_vox,
    voxel_um,
    pts,
    dense,
    d,
    step_um,
    dense_um,
    is2d,
    sampling_um,
    u_lat,
    lat_step_um,
    want_rms,
):
    """The end of ``centerline._ridge_result`` (after its rounds, :func:`round_segment` and
    :func:`refine_ridge`), in one call: the tips, their lateral-half-width correction, the
    output points and the fit residual.

    Parameters
    ----------
    smooth : (nz, ny, nx) float32, the lightly smoothed crop, C-ordered
    origin_vox, voxel_um : (3,) float64, as :func:`ridge_moments`
    pts : (m, 3) float64, refined points; dense : (p, 3) float64, p >= 3, their spline
    d, step_um, dense_um : float, bead diameter, point spacing of the refinement, dense
        sampling, um
    is2d : bool
    sampling_um : float, spacing of the output points
    u_lat : (k,) float64, offsets of the lateral profiles, um
    lat_step_um : float, spacing of the lateral profiles along the chain, um
    want_rms : bool, compute the fit residual (else NaN)

    Returns
    -------
    status : int, 0 done, 2 length not above d
    points : (q, 3) float64, um; s_out : (q,) float64, um, from the first point
    tips : (2, 3) float64, um
    length : float, um
    rms : float, um
    half_w : float, lateral half width, um (NaN where no profile gives one)
    corr : float, tip correction per end, um
    """
    empty2 = np.empty((0, 3))
    empty1 = np.empty(0)
    tips = np.zeros((2, 3))
    ext = _end_extension(dense, d, 2.0 * d, dense_um)
    se = np.empty(ext.shape[0])
    _arclength(ext, se)
    send = se[se.size - 1]
    tp = _tip_pair(smooth, origin_vox, voxel_um, ext, se, 2.0 * d, send - 2.0 * d, d)
    w = lateral_half_widths(smooth, origin_vox, voxel_um, dense, lat_step_um, u_lat, is2d)
    half_w = _percentile_finite(w, 80.0)
    corr = min(max(0.5 * d - half_w, -0.25 * d), 0.25 * d) if np.isfinite(half_w) else 0.0
    tip_a = max(tp[0] - corr, 0.0)
    tip_b = min(tp[1] + corr, send)
    length = tip_b - tip_a
    q = np.empty(2)
    q[0] = tip_a
    q[1] = tip_b
    _interp_rows(se, ext, q, tips)
    if length <= d:
        return 2, empty2, empty1, tips, length, np.nan, half_w, corr
    points, s_out = _resample_range(ext, se, sampling_um, tip_a + 0.5 * d, tip_b - 0.5 * d)
    rms = np.nan
    if want_rms and pts.shape[0] > 0:
        # the fit residual: the refined points' distances to every second vertex of ext
        half = ext[::2].copy()
        dist = np.empty(pts.shape[0])
        idx = np.empty(pts.shape[0], dtype=np.int64)
        nearest_vertices(pts, half, dist, idx)
        rms = np.sqrt(np.mean(dist**2))
    return 0, points, s_out, tips, length, rms, half_w, corr


@njit(cache=True, nogil=True)
def subdivided(line, k):
    """The polyline (n, 3) with ``k`` points per segment (its start and k - 1 evenly spaced
    ones), then the last vertex: ((n - 1) k + 1, 3), as ``extract._branched`` builds it."""
    n = line.shape[0]
    out = np.empty(((n - 1) * k + 1, 3))
    for i in range(n - 1):
        for j in range(k):
            f = j / k
            for c in range(3):
                out[i * k + j, c] = line[i, c] + f * (line[i + 1, c] - line[i, c])
    for c in range(3):
        out[(n - 1) * k, c] = line[n - 1, c]
    return out


@njit(cache=True, nogil=True)
def far_fraction(mask, origin_vox, voxel_um, line, r, stride, z_flat):
    """Fraction of the voxels of ``mask`` farther than ``r`` from every vertex of ``line``.

    Parameters
    ----------
    mask : (nz, ny, nx) bool
    origin_vox : (3,) float64, voxel index (z, y, x) of mask[0, 0, 0]
    voxel_um : (3,) float64, (z, y, x) um
    line : (k, 3) float64, vertices (x, y, z) um
    r : float, um
    stride : int, every stride-th mask voxel in raster order is tested (1: all)
    z_flat : float, the z (um) given to every voxel when finite (2D), else NaN

    Returns
    -------
    float, the far fraction of the tested voxels (0 for none)

    Notes
    -----
    The distance to the nearest vertex, as a k-d tree query gives it; the search starts at the
    vertex found for the voxel before it in the previous row (else for the previous voxel) and
    goes outward both ways until a vertex within ``r`` (any start gives the same result).
    Consecutive vertices lie at most h apart, so the vertices less than ``(D - r) / h`` steps
    from a vertex at distance D > r are all farther than ``r``: the search skips them.
    """
    nz, ny, nx = mask.shape
    k = line.shape[0]
    h = 0.0
    total = 0.0
    for j in range(k - 1):
        dx = line[j + 1, 0] - line[j, 0]
        dy = line[j + 1, 1] - line[j, 1]
        dz = line[j + 1, 2] - line[j, 2]
        step = np.sqrt(dx * dx + dy * dy + dz * dz)
        h = max(h, step)
        total += step
    # a hit at the edge of the run of vertices within r: the next search starts this many
    # vertices farther in, near the middle of the run (a guess; any start gives the same result)
    jump = int(0.5 * r / (total / (k - 1))) if total > 0.0 else 0
    flat_z = np.isfinite(z_flat)
    # the nearest vertex found for each column of the previous row (-1: none): a voxel's
    # search starts there when its neighbour in the row before was tested, else at the
    # previous voxel's
    above = np.full(nx, -1, dtype=np.int64)
    n_tested = 0
    n_far = 0
    countdown = 0
    j_prev = 0
    for a in range(nz):
        z = z_flat if flat_z else (a + origin_vox[0]) * voxel_um[0]
        for b in range(ny):
            y = (b + origin_vox[1]) * voxel_um[1]
            row = mask[a, b]
            for c in range(nx):
                if not row[c]:
                    above[c] = -1
                    continue
                if countdown > 0:  # every stride-th voxel of the mask in raster order
                    countdown -= 1
                    above[c] = -1
                    continue
                countdown = stride - 1
                n_tested += 1
                x = (c + origin_vox[2]) * voxel_um[2]
                if above[c] >= 0:
                    j_prev = above[c]
                near = False
                best = np.inf
                j_best = j_prev
                # two cursors outward from the start vertex (hi starts on it)
                lo = j_prev - 1
                hi = j_prev
                while not near and (lo >= 0 or hi < k):
                    for side in range(2):
                        j = hi if side == 0 else lo
                        if j < 0 or j >= k:
                            continue
                        dx = x - line[j, 0]
                        dy = y - line[j, 1]
                        dz = z - line[j, 2]
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 < best:
                            best = d2
                            j_best = j
                        dist = np.sqrt(d2)
                        if dist <= r:
                            near = True
                            if j != j_prev:
                                j_best = j + jump if side == 0 else j - jump
                                j_best = min(max(j_best, 0), k - 1)
                            break
                        skip = 1
                        if h > 0.0:
                            skip = max(int((dist - r) / h * (1.0 - 1e-9)), 1)
                        if side == 0:
                            hi += skip
                        else:
                            lo -= skip
                j_prev = j_best
                above[c] = j_best
                if not near:
                    n_far += 1
    return n_far / n_tested if n_tested > 0 else 0.0


# --------------------------------------------------------------------------- bead route
# (the beads part of the contour speed work: locate_beads, _masked_maxima, _bead_centerline,
# _ring_like_between). References, in chainshape.contour.centerline: locate_beads(...,
# engine="python") (SciPy's gaussian_filter and _bead_mean_shift_python), _masked_maxima(...,
# "python") (SciPy's maximum_filter; the tests check it against scikit-image's peak_local_max),
# _bead_centerline(..., engine="python") (SciPy's make_interp_spline) and
# _ring_median_ratio(..., "python") (SciPy's map_coordinates).


@njit(cache=True, nogil=True)
def mask_bbox(mask, out):
    """Bounding box of the True voxels of ``mask`` (nz, ny, nx) bool, into ``out`` (6,) int64:
    z0, z1, y0, y1, x0, x1 (half-open). Returns False (``out`` not written) where none is.
    (Fastest for a C-ordered mask: give a Fortran-ordered one transposed.)"""
    nz, ny, nx = mask.shape
    z0, y0, x0 = nz, ny, nx
    z1, y1, x1 = -1, -1, -1
    for k in range(nz):
        for j in range(ny):
            row = False
            for i in range(nx):  # a plain OR over the row, then its ends
                row |= mask[k, j, i]
            if not row:
                continue
            z0 = min(z0, k)
            z1 = k
            y0 = min(y0, j)
            y1 = max(y1, j)
            a = 0
            while not mask[k, j, a]:
                a += 1
            b = nx - 1
            while not mask[k, j, b]:
                b -= 1
            x0 = min(x0, a)
            x1 = max(x1, b)
    if z1 < 0:
        return False
    out[0], out[1], out[2], out[3], out[4], out[5] = z0, z1 + 1, y0, y1 + 1, x0, x1 + 1
    return True


@njit(cache=True, nogil=True)
def masked_maxima(G, mask, lo, roi, off):
    """Local maxima of ``G`` among the ``mask`` voxels of ``roi`` (scikit-image's rule for one
    label, without its threshold; ``centerline._masked_maxima`` is the reference).

    A mask voxel is a maximum where no mask voxel of the footprint around it is brighter;
    outside ``roi`` the footprint reads the nearest voxel of ``roi`` (SciPy's
    ``mode="nearest"`` on the cut-out); voxels outside the mask count as the lowest value.

    Parameters
    ----------
    G : (gz, gy, gx) float, the image of the box whose first voxel is ``lo`` of ``mask``
    mask : (nz, ny, nx) bool
    lo : (3,) int64
    roi : (6,) int64, the mask's bounding box (:func:`mask_bbox`), inside G's box
    off : (k, 3) int64, the footprint's offsets (z, y, x), the centre among them

    Returns
    -------
    all_max : bool
        True where every mask voxel is a maximum (a flat object: scikit-image's rule differs,
        the caller applies it).
    peaks : (p, 3) int64, the maxima (mask voxel indices), in raster order
    vals : (p,) G's dtype, G at them
    """
    z0, z1, y0, y1, x0, x1 = roi[0], roi[1], roi[2], roi[3], roi[4], roi[5]
    cap = 64
    peaks = np.empty((cap, 3), dtype=np.int64)
    vals = np.empty(cap, dtype=G.dtype)
    n = 0
    all_max = True
    # where the whole footprint lies inside roi: flat offsets, no clamping (the same tests)
    nz, ny, nx = mask.shape
    gz, gy, gx = G.shape
    mz, my, mx = 0, 0, 0
    d_m = np.empty(off.shape[0], dtype=np.int64)
    d_g = np.empty(off.shape[0], dtype=np.int64)
    for o in range(off.shape[0]):
        mz = max(mz, abs(off[o, 0]))
        my = max(my, abs(off[o, 1]))
        mx = max(mx, abs(off[o, 2]))
        d_m[o] = (off[o, 0] * ny + off[o, 1]) * nx + off[o, 2]
        d_g[o] = (off[o, 0] * gy + off[o, 1]) * gx + off[o, 2]
    # first a row's x neighbours where the footprint holds them (vectorised): a voxel with a
    # brighter mask voxel beside it is no maximum; then the footprint at the others
    nb_lo = False
    nb_hi = False
    for o in range(off.shape[0]):
        if off[o, 0] == 0 and off[o, 1] == 0:
            nb_lo |= off[o, 2] == -1
            nb_hi |= off[o, 2] == 1
    cand = np.empty(x1 - x0, dtype=np.bool_)
    at = np.empty(x1 - x0 + 1, dtype=np.int64)
    mflat = mask.ravel()
    gflat = G.ravel()
    for k in range(z0, z1):
        for j in range(y0, y1):
            inner = k - mz >= z0 and k + mz < z1 and j - my >= y0 and j + my < y1
            base_m = (k * ny + j) * nx
            base_g = ((k - lo[0]) * gy + j - lo[1]) * gx - lo[2]
            mrow = mask[k, j, x0:x1]
            grow = G[k - lo[0], j - lo[1], x0 - lo[2] : x1 - lo[2]]
            nr = x1 - x0
            for i in range(nr):
                cand[i] = mrow[i]
            if nb_hi:  # (a > b: a and not b)
                for i in range(nr - 1):
                    cand[i] = cand[i] > (mrow[i + 1] & (grow[i + 1] > grow[i]))
            if nb_lo:
                for i in range(1, nr):
                    cand[i] = cand[i] > (mrow[i - 1] & (grow[i - 1] > grow[i]))
            # the candidates' columns (branch-free), a mask voxel left out: no maximum
            n_c = 0
            n_m = 0
            for i in range(nr):
                at[n_c] = i + x0
                n_c += cand[i]
                n_m += mrow[i]
            if n_c < n_m:
                all_max = False
            for t in range(n_c):
                i = at[t]
                g = gflat[base_g + i]
                is_max = True
                inside = inner and i - mx >= x0 and i + mx < x1
                for o in range(off.shape[0]):
                    if inside:
                        im = base_m + i + d_m[o]
                        ig = base_g + i + d_g[o]
                    else:
                        kk = min(max(k + off[o, 0], z0), z1 - 1)
                        jj = min(max(j + off[o, 1], y0), y1 - 1)
                        ii = min(max(i + off[o, 2], x0), x1 - 1)
                        im = (kk * ny + jj) * nx + ii
                        ig = ((kk - lo[0]) * gy + jj - lo[1]) * gx + ii - lo[2]
                    if mflat[im] and gflat[ig] > g:
                        is_max = False
                        break
                if not is_max:
                    all_max = False
                    continue
                if n == cap:
                    cap *= 2
                    p2 = np.empty((cap, 3), dtype=np.int64)
                    v2 = np.empty(cap, dtype=G.dtype)
                    p2[:n] = peaks[:n]
                    v2[:n] = vals[:n]
                    peaks, vals = p2, v2
                peaks[n, 0], peaks[n, 1], peaks[n, 2] = k, j, i
                vals[n] = g
                n += 1
    return all_max, peaks[:n].copy(), vals[:n].copy()


@njit(cache=True, nogil=True)
def _gauss_row(w, f, alpha, tab, out):
    """``out[k + w] = exp(-alpha (k - f)^2)`` for k = -w..w from ``tab[k + w] = exp(-alpha
    k^2)`` and three exponentials (exp(-alpha f^2) exp(2 alpha f)^k: a few ulp from the
    direct value)."""
    e0 = np.exp(-alpha * f * f)
    up = np.exp(2.0 * alpha * f)
    dn = 1.0 / up
    out[w] = tab[w] * e0
    p = e0
    m = e0
    for k in range(1, w + 1):
        p *= up
        m *= dn
        out[w + k] = tab[w + k] * p
        out[w - k] = tab[w - k] * m


@njit(cache=True, nogil=True)
def bead_mean_shift(img, win, voxel_um, d, sl, sz, taper_out, taper_w, n_iter, c):
    """Gaussian-weighted, laterally tapered mean shift of bead centres (in place).

    The weights of ``centerline._bead_mean_shift_python`` (the reference): a window of
    ``2 win + 1`` voxels per axis around the voxel nearest the centre, zero beyond the crop,
    negative intensities as zero; each iteration moves a centre to the weighted mean (a step
    of at most 0.3 d per axis, kept inside the crop), until it moves less than 1e-3 voxels or
    ``n_iter`` times. The Gaussian's factors per axis are tabulated once per iteration
    (:func:`_gauss_row`), the lateral weights only where the taper is non-zero, and the sums
    are taken about the window's centre voxel, over z first per lateral voxel: the same
    weights and the same sums to rounding (~1e-15 relative). (On ordinary chains the 1e-3
    stop is not reached in 10 iterations: along the chain the fixed point is approached
    linearly, by a factor ~0.79 per iteration, the neighbours' light under the taper.)

    Parameters
    ----------
    img : (nz, ny, nx) float32, the crop
    win : (3,) int64, the window's half-size (z, y, x), voxels
    voxel_um : (3,) float64
    d, sl, sz, taper_out, taper_w : float
        Bead diameter, lateral / axial window sigma (um), taper radius and width (units of d).
    n_iter : int
    c : (b, 3) float64, centres in voxel coordinates (z, y, x), updated in place (kept inside
        the crop)
    """
    nz, ny, nx = img.shape
    wz, wy, wx = win[0], win[1], win[2]
    vz, vy, vx = voxel_um[0], voxel_um[1], voxel_um[2]
    az = vz * vz / (2.0 * sz * sz)
    ay = vy * vy / (2.0 * sl * sl)
    ax_ = vx * vx / (2.0 * sl * sl)
    tz, ty, tx = np.empty(2 * wz + 1), np.empty(2 * wy + 1), np.empty(2 * wx + 1)
    for k in range(-wz, wz + 1):
        tz[k + wz] = np.exp(-az * k * k)
    for k in range(-wy, wy + 1):
        ty[k + wy] = np.exp(-ay * k * k)
    for k in range(-wx, wx + 1):
        tx[k + wx] = np.exp(-ax_ * k * k)
    ez, ey, ex = np.empty(2 * wz + 1), np.empty(2 * wy + 1), np.empty(2 * wx + 1)
    col_a, col_z, col_w = np.empty(2 * wx + 1), np.empty(2 * wx + 1), np.empty(2 * wx + 1)
    limits = (nz - 1.0, ny - 1.0, nx - 1.0)
    big_r = taper_out * d
    big_r2 = big_r * big_r
    inv_tw = 1.0 / (taper_w * d)
    for q in range(c.shape[0]):
        for _ in range(n_iter):
            b0 = int(np.rint(c[q, 0]))
            b1 = int(np.rint(c[q, 1]))
            b2 = int(np.rint(c[q, 2]))
            f0, f1, f2 = c[q, 0] - b0, c[q, 1] - b1, c[q, 2] - b2
            _gauss_row(wz, f0, az, tz, ez)
            _gauss_row(wy, f1, ay, ty, ey)
            _gauss_row(wx, f2, ax_, tx, ex)
            z_lo = max(b0 - wz, 0)
            z_hi = min(b0 + wz, nz - 1)
            den = 0.0
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for i1 in range(max(b1 - wy, 0), min(b1 + wy, ny - 1) + 1):
                dy = (i1 - c[q, 1]) * vy
                if dy * dy > big_r2 * (1.0 + 2e-9):
                    continue  # the taper is zero beyond big_r laterally
                # the columns within big_r (floor / ceil: a column left out has |dx| within
                # rounding of big_r, a weight of ~1e-30; each weight still computed)
                half = np.sqrt(max(big_r2 - dy * dy, 0.0)) / vx
                lo_x = max(b2 - wx, 0, int(np.floor(c[q, 2] - half)))
                hi_x = min(b2 + wx, nx - 1, int(np.ceil(c[q, 2] + half)))
                gy = ey[i1 - b1 + wy]
                nc = hi_x - lo_x + 1
                # over z at each column of the row (element-wise: vectorised), negative
                # intensities weighing 0
                for k in range(nc):
                    col_a[k] = 0.0
                    col_z[k] = 0.0
                for i0 in range(z_lo, z_hi + 1):
                    e = ez[i0 - b0 + wz]
                    ek = e * (i0 - b0)
                    row = img[i0, i1, lo_x : hi_x + 1]
                    for k in range(nc):
                        m = max(np.float64(row[k]), 0.0)
                        col_a[k] += e * m
                        col_z[k] += ek * m
                # the weights (branch-free: vectorised; a zero weight adds exact zeros)
                for k in range(nc):
                    dx = (lo_x + k - c[q, 2]) * vx
                    t = min(max((big_r - np.sqrt(dy * dy + dx * dx)) * inv_tw, 0.0), 1.0)
                    col_w[k] = t * t * (gy * ex[lo_x + k - b2 + wx])
                rd = 0.0
                rx = 0.0
                rz = 0.0
                for k in range(nc):
                    w = col_w[k]
                    wa = w * col_a[k]
                    rd += wa
                    rx += wa * (lo_x + k - b2)
                    rz += w * col_z[k]
                den += rd
                s0 += rz
                s1 += rd * (i1 - b1)
                s2 += rx
            if den <= 0.0:
                break
            moved = 0.0
            new = (b0 + s0 / den, b1 + s1 / den, b2 + s2 / den)
            for ax in range(3):
                lim = 0.3 * d / voxel_um[ax]
                step = min(max(new[ax] - c[q, ax], -lim), lim)
                val2 = min(max(c[q, ax] + step, 0.0), limits[ax])
                moved = max(moved, abs(val2 - c[q, ax]))
                c[q, ax] = val2
            if moved < 1e-3:
                break


@njit(cache=True, nogil=True)
def merge_close(xyz, order, dist, keep):
    """Greedy merge of points closer than ``dist``: in ``order``, a point is kept unless a kept
    one lies within ``dist`` (``keep`` (n,) bool, written)."""
    keep[:] = False
    for i in order:
        ok = True
        for j in range(xyz.shape[0]):
            if not keep[j]:
                continue
            dx = xyz[i, 0] - xyz[j, 0]
            dy = xyz[i, 1] - xyz[j, 1]
            dz = xyz[i, 2] - xyz[j, 2]
            if np.sqrt(dx * dx + dy * dy + dz * dz) < dist:
                ok = False
                break
        keep[i] = ok


@njit(cache=True, nogil=True)
def _interp_cubic_dense(pts, dense_um):
    """``centerline._interp_curve(pts)`` for 4 or more points at increasing arc length: the
    interpolating cubic B-spline (not-a-knot knots, SciPy's ``make_interp_spline``; chord-length
    parameter) sampled every ~``dense_um``. Returns (ok, dense); ok False where the points
    repeat or fewer than 4 are given (the caller runs the reference)."""
    n = pts.shape[0]
    if n < 4:
        return False, np.empty((0, 3))
    u = np.empty(n)
    _arclength(pts, u)
    for i in range(1, n):
        if not u[i] > u[i - 1]:
            return False, np.empty((0, 3))
    t = np.empty(n + 4)
    for i in range(4):
        t[i] = u[0]
        t[n + i] = u[n - 1]
    for i in range(2, n - 2):
        t[i + 2] = u[i]
    # the collocation matrix (4 non-zeros a row, a band), LU with partial pivoting
    A = np.zeros((n, n))
    N = np.empty(4)
    left = np.empty(4)
    right = np.empty(4)
    for i in range(n):
        span = _interval(t, n, u[i])
        _cubic_basis(t, span, u[i], N, left, right)
        for a in range(4):
            A[i, span - 3 + a] = N[a]
    coef = pts.copy()
    for j in range(n):
        p = j
        for i in range(j + 1, min(j + 4, n)):
            if abs(A[i, j]) > abs(A[p, j]):
                p = i
        if A[p, j] == 0.0:
            return False, np.empty((0, 3))
        if p != j:
            for c in range(j, n):
                A[j, c], A[p, c] = A[p, c], A[j, c]
            for c in range(3):
                coef[j, c], coef[p, c] = coef[p, c], coef[j, c]
        hi = min(j + 8, n)  # the band and its fill from the row swaps
        for i in range(j + 1, min(j + 4, n)):
            f = A[i, j] / A[j, j]
            if f == 0.0:
                continue
            for c in range(j, hi):
                A[i, c] -= f * A[j, c]
            for c in range(3):
                coef[i, c] -= f * coef[j, c]
    for i in range(n - 1, -1, -1):
        for c in range(3):
            s = coef[i, c]
            for m in range(i + 1, min(i + 8, n)):
                s -= A[i, m] * coef[m, c]
            coef[i, c] = s / A[i, i]
    nq = max(int(u[n - 1] / dense_um), 2) + 1
    q = np.empty(nq)
    _linspace(0.0, u[n - 1], nq, q)
    dense = np.empty((nq, 3))
    # de Boor's algorithm at increasing q, span by span, with the reciprocals of the span's
    # knot differences (the same curve to rounding as SciPy's evaluation)
    span = -1
    inv = np.empty(6)
    dd = np.empty((4, 3))
    for i in range(nq):
        x = q[i]
        s_new = 3 if span < 0 else span
        while s_new < n - 1 and x >= t[s_new + 1]:
            s_new += 1
        if s_new != span:
            span = s_new
            p = 0
            for r in range(1, 4):
                for j in range(3, r - 1, -1):
                    inv[p] = 1.0 / (t[j + 1 + span - r] - t[j + span - 3])
                    p += 1
        for j in range(4):
            for c in range(3):
                dd[j, c] = coef[j + span - 3, c]
        p = 0
        for r in range(1, 4):
            for j in range(3, r - 1, -1):
                alpha = (x - t[j + span - 3]) * inv[p]
                p += 1
                for c in range(3):
                    dd[j, c] = (1.0 - alpha) * dd[j - 1, c] + alpha * dd[j, c]
        for c in range(3):
            dense[i, c] = dd[3, c]
    return True, dense


@njit(cache=True, nogil=True)
def _end_tangent(poly, i_end, i_in):
    """The unit vector from vertex ``i_in`` to the end vertex ``i_end`` of ``poly``."""
    t = np.empty(3)
    for c in range(3):
        t[c] = poly[i_end, c] - poly[i_in, c]
    norm = np.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
    for c in range(3):
        t[c] /= norm
    return t


@njit(cache=True, nogil=True)
def bead_curve(beads, d, ext_um, dense_um, step_um, tips):
    """The bead route's centre line (``centerline._bead_centerline``'s curve; the reference is
    its Python path): the interpolating cubic spline through the bead centres, sampled every
    ~``dense_um``; its length with both ends extended by ``ext_um`` along the end tangents
    (``centerline._end_extension``); points every ~``step_um`` along it (``_resample``).

    Parameters
    ----------
    beads : (n, 3) float64, bead centres in order, um
    d, ext_um, dense_um, step_um : float, um
    tips : (2, 3) float64, written: the ends of the extended curve

    Returns
    -------
    ok : bool
        False where the spline kernel declines (see :func:`_interp_cubic_dense`): nothing else
        is then written or meaningful.
    points : (m, 3) float64
    s : (m,) float64, their arc length from the first, um
    length : float, the extended curve's length, um
    """
    ok, dense = _interp_cubic_dense(beads, dense_um)
    if not ok:
        return False, dense, np.empty(0), 0.0
    n = dense.shape[0]
    s = np.empty(n)
    _arclength(dense, s)
    w = min(0.3 * d, 0.4 * s[n - 1])
    i0 = max(np.searchsorted(s, w), 1)
    i1 = min(np.searchsorted(s, s[n - 1] - w), n - 2)
    t0 = _end_tangent(dense, 0, i0)
    t1 = _end_tangent(dense, n - 1, i1)
    ne = max(int(np.ceil((ext_um + dense_um / 2 - dense_um) / dense_um)), 0)
    e = np.empty(ne)
    for i in range(ne):
        e[i] = dense_um + i * dense_um
    # the extended polyline's length, segment by segment in its order
    length = 0.0
    prev = np.empty(3)
    cur = np.empty(3)
    for i in range(ne + n + ne):
        if i < ne:
            for c in range(3):
                cur[c] = dense[0, c] + e[ne - 1 - i] * t0[c]
        elif i < ne + n:
            for c in range(3):
                cur[c] = dense[i - ne, c]
        else:
            for c in range(3):
                cur[c] = dense[n - 1, c] + e[i - ne - n] * t1[c]
        if i > 0:
            dx = cur[0] - prev[0]
            dy = cur[1] - prev[1]
            dz = cur[2] - prev[2]
            length += np.sqrt(dx * dx + dy * dy + dz * dz)
        if i == 0:
            for c in range(3):
                tips[0, c] = cur[c]
        for c in range(3):
            prev[c] = cur[c]
    for c in range(3):
        tips[1, c] = prev[c]
    points = _resample_step(dense, step_um)
    sp = np.empty(points.shape[0])
    _linspace(0.0, s[n - 1], points.shape[0], sp)
    return True, points, sp, length


@njit(cache=True, nogil=True)
def ring_median_ratio(img, origin_vox, voxel_um, beads, u, is2d):
    """``centerline._ring_like_between``'s statistic (its Python path is the reference): across
    each pair of neighbouring beads, at their midpoint along the in-plane normal of their
    axis (``_normals``' rule), the smoothed image at the offsets ``u`` (um, trilinear, zero
    outside, float32 as SciPy's ``map_coordinates`` gives it); each profile's middle sample
    over its largest (at least 1e-12); returns the median of these (float32, as NumPy's).

    img : (nz, ny, nx) float32; origin_vox, voxel_um : (3,) float64 (as :func:`ridge_moments`);
    beads : (n, 3) float64 um, n >= 2; u : (k,) float64, odd k, symmetric.
    """
    nb = beads.shape[0] - 1
    ratio = np.empty(nb, dtype=np.float32)
    for b in range(nb):
        t0 = beads[b + 1, 0] - beads[b, 0]
        t1 = beads[b + 1, 1] - beads[b, 1]
        t2 = beads[b + 1, 2] - beads[b, 2]
        norm = np.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        t0, t1, t2 = t0 / norm, t1 / norm, t2 / norm
        n0, n1, n2 = t1, -t0, 0.0
        if np.sqrt(n0 * n0 + n1 * n1) < 0.2:  # steep: t x ey
            n0, n1, n2 = -t2, 0.0, t0
        nn = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        # the midpoint and the normal in voxel coordinates (z, y, x): the samples along a line
        # (the same points to rounding)
        cz = 0.5 * (beads[b + 1, 2] + beads[b, 2]) / voxel_um[0] - origin_vox[0]
        cy = 0.5 * (beads[b + 1, 1] + beads[b, 1]) / voxel_um[1] - origin_vox[1]
        cx = 0.5 * (beads[b + 1, 0] + beads[b, 0]) / voxel_um[2] - origin_vox[2]
        dz = n2 / nn / voxel_um[0]
        dy = n1 / nn / voxel_um[1]
        dx = n0 / nn / voxel_um[2]
        top = np.float32(-np.inf)
        mid = np.float32(0.0)
        for k in range(u.size):
            val = np.float32(_trilinear_fast(img, cz + u[k] * dz, cy + u[k] * dy, cx + u[k] * dx))
            top = max(top, val)
            if k == u.size // 2:
                mid = val
        ratio[b] = mid / max(top, np.float32(1e-12))
    ratio.sort()
    h = nb // 2
    if nb % 2:
        return ratio[h]
    return (ratio[h - 1] + ratio[h]) / np.float32(2.0)


@njit(cache=True, nogil=True, inline="always")
def _rows_pass(src, axis, k, j, x0, pos, n, w, row, dst):
    """One pass of :func:`masked_gaussian` for one row: ``dst`` (c,) = the correlation of
    ``src`` (., ., .) along ``axis`` (0 or 1) at row (k, j), columns ``x0 : x0 + c``, whose
    position in the box along it is ``pos`` of ``n`` (zeros beyond: not read), as
    :func:`_correlate_zy` sums it; ``row``: a float64 work array of at least c."""
    r = (w.size - 1) // 2
    nc = dst.size
    x1 = x0 + nc
    out = row[:nc]
    s = src[k, j, x0:x1]
    for i in range(nc):
        out[i] = np.float64(s[i]) * w[r]
    for m in range(r, 0, -1):
        has_lo = pos >= m
        has_hi = pos + m < n
        d_lo = m if has_lo else 0
        d_hi = m if has_hi else 0
        s_lo = src[k - d_lo, j, x0:x1] if axis == 0 else src[k, j - d_lo, x0:x1]
        s_hi = src[k + d_hi, j, x0:x1] if axis == 0 else src[k, j + d_hi, x0:x1]
        wm = w[r - m]
        if has_lo and has_hi:
            for i in range(nc):
                out[i] += (np.float64(s_lo[i]) + np.float64(s_hi[i])) * wm
        elif has_lo:
            for i in range(nc):
                out[i] += np.float64(s_lo[i]) * wm
        elif has_hi:
            for i in range(nc):
                out[i] += np.float64(s_hi[i]) * wm
    for i in range(nc):
        dst[i] = out[i]


@njit(cache=True, nogil=True)
def masked_gaussian(img, lo, hi, mask, bbox, wz, wy, wx, G, P1, P2):
    """:func:`gaussian_separable` (``constant``) of the box ``lo:hi`` of ``img``, at the
    ``mask`` voxels (and between them along x) only: the same sums (z, y, x passes, each
    rounded to float32, zeros beyond the box), each pass only where a later one reads it.

    Parameters
    ----------
    img : (nz, ny, nx) float32, the crop
    lo, hi : (3,) int64, the box (crop voxels, half-open)
    mask : (nz, ny, nx) bool
    bbox : (6,) int64, the mask's bounding box (:func:`mask_bbox`), inside the box
    wz, wy, wx : (2 r + 1,) float64, the symmetric weights per axis ([1.0]: no pass)
    G : (gz, gy, gx) float32, the box's smoothing, written from the first to the last mask
        voxel of each row (others untouched)
    P1, P2 : (gz, gy, gx) float32 work arrays (the z and the z-y passes)
    """
    gz, gy, gx = hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]
    ry, rx = (wy.size - 1) // 2, (wx.size - 1) // 2
    z0, z1 = bbox[0], bbox[1]
    nzr = z1 - z0
    # per box row (z in the mask's range, y): the mask's first and last column, the columns
    # the z-y pass must give (x reach), those the z pass must give (hull over the y reach)
    ga = np.full((nzr, gy), gx, dtype=np.int64)
    gb = np.full((nzr, gy), -1, dtype=np.int64)
    nm = bbox[5] - bbox[4]
    for k in range(z0, z1):
        for j in range(bbox[2], bbox[3]):
            mrow = mask[k, j, bbox[4] : bbox[5]]
            i = 0
            while i < nm and not mrow[i]:
                i += 1
            if i == nm:
                continue
            ga[k - z0, j - lo[1]] = bbox[4] + i - lo[2]
            i = nm - 1
            while not mrow[i]:
                i -= 1
            gb[k - z0, j - lo[1]] = bbox[4] + i - lo[2]
    pa = np.empty((nzr, gy), dtype=np.int64)
    pb = np.empty((nzr, gy), dtype=np.int64)
    row = np.empty(gx)
    line = np.empty(gx + 2 * rx)
    for a in range(nzr):
        for b in range(gy):
            if gb[a, b] >= 0:
                pa[a, b] = max(ga[a, b] - rx, 0)
                pb[a, b] = min(gb[a, b] + rx, gx - 1)
            else:
                pa[a, b] = gx
                pb[a, b] = -1
    for a in range(nzr):
        kz = a + z0 - lo[0]
        for b in range(gy):
            qa = gx
            qb = -1
            for m in range(max(b - ry, 0), min(b + ry, gy - 1) + 1):
                if pb[a, m] >= 0:
                    qa = min(qa, pa[a, m])
                    qb = max(qb, pb[a, m])
            # z pass (whole rows: contiguous in x; each voxel's sum in the same order)
            if qb >= qa:
                dst = P1[kz, b, qa : qb + 1]
                _rows_pass(img, 0, lo[0] + kz, lo[1] + b, lo[2] + qa, kz, gz, wz, row, dst)
        # y pass
        for b in range(gy):
            ia, ib = pa[a, b], pb[a, b]
            if ib >= ia:
                _rows_pass(P1, 1, kz, b, ia, b, gy, wy, row, P2[kz, b, ia : ib + 1])
        # x pass, over each row's span of mask voxels (rows at once, zeros beyond the box)
        for b in range(gy):
            ia, ib = ga[a, b], gb[a, b]
            if ib < ia:
                continue
            c0 = ia - rx  # line[q] holds the box column c0 + q
            nl = ib - ia + 1 + 2 * rx
            q0 = max(-c0, 0)
            q1 = min(gx - c0, nl)
            src = P2[kz, b]
            for q in range(q0):
                line[q] = 0.0
            for q in range(q0, q1):
                line[q] = np.float64(src[c0 + q])
            for q in range(q1, nl):
                line[q] = 0.0
            out = row[: ib - ia + 1]
            for i in range(out.size):
                out[i] = line[i + rx] * wx[rx]
            for m in range(rx, 0, -1):
                wm = wx[rx - m]
                for i in range(out.size):
                    out[i] += (line[i + rx - m] + line[i + rx + m]) * wm
            dst = G[kz, b, ia : ib + 1]
            for i in range(out.size):
                dst[i] = out[i]


# --------------------------------------------------------------------------- small glue
# Steps of the object path that were a handful of NumPy calls each (their overhead, under the
# GIL, was a good part of an object's time); the references are the NumPy expressions named.


@njit(cache=True, nogil=True)
def _block_sum(a, lo, n):
    """NumPy's pairwise sum of a[lo:lo + n] for n <= 128: 8 running sums, the rest in order."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def numpy_sum(a, lo, n):
    """``np.sum(a[lo:lo + n])`` of a contiguous float64 array with NumPy's own rounding: its
    pairwise summation (:func:`_block_sum` up to 128 values; above, the sum of the two halves,
    the first a multiple of 8 long), the halving tree walked with a stack (numba's cache
    cannot hold recursive functions)."""
    if n <= 128:
        return _block_sum(a, lo, n)
    seg = np.empty((64, 3), dtype=np.int64)  # (start, length, stage); depth <= log2(n / 128)
    vals = np.empty(64)
    top, nv = 0, 0
    seg[0, 0], seg[0, 1], seg[0, 2] = lo, n, 0
    while top >= 0:
        st, m = seg[top, 0], seg[top, 1]
        if m <= 128:
            vals[nv] = _block_sum(a, st, m)
            nv += 1
            top -= 1
            continue
        n2 = m // 2
        n2 -= n2 % 8
        stage = seg[top, 2]
        seg[top, 2] = stage + 1
        if stage == 0:
            top += 1
            seg[top, 0], seg[top, 1], seg[top, 2] = st, n2, 0
        elif stage == 1:
            top += 1
            seg[top, 0], seg[top, 1], seg[top, 2] = st + n2, m - n2, 0
        else:
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
            top -= 1
    return vals[0]


@njit(cache=True, nogil=True)
def gap_rms(beads, d):
    """The scatter of the neighbour distances of ordered bead centres about ``d``, divided by
    sqrt 2: ``sqrt(mean((|b[i+1] - b[i]| - d)**2) / 2)`` (``centerline._bead_centerline``);
    NaN for fewer than two beads. beads : (n, 3) float64, um; d : float, um."""
    n = beads.shape[0]
    if n < 2:
        return np.nan
    sq = np.empty(n - 1)
    for i in range(n - 1):
        dx = beads[i + 1, 0] - beads[i, 0]
        dy = beads[i + 1, 1] - beads[i, 1]
        dz = beads[i + 1, 2] - beads[i, 2]
        e = np.sqrt(dx * dx + dy * dy + dz * dz) - d
        sq[i] = e * e
    return np.sqrt(numpy_sum(sq, 0, n - 1) / (n - 1) / 2)


@njit(cache=True, nogil=True)
def path_points(path, m, ny, nx, origin_vox, voxel_um, out):
    """Voxels of a path, given as flat raster indices into a (nz, ny, nx) box whose first voxel
    is ``origin_vox`` (3,) float64 (z, y, x) of the stack, in um: ``out`` (m, 3) float64,
    written (x, y, z) (``np.unravel_index``, then (index + origin) * voxel)."""
    for q in range(m):
        p = path[q]
        i = p % nx
        j = (p // nx) % ny
        k = p // (nx * ny)
        out[q, 0] = (i + origin_vox[2]) * voxel_um[2]
        out[q, 1] = (j + origin_vox[1]) * voxel_um[1]
        out[q, 2] = (k + origin_vox[0]) * voxel_um[0]


@njit(cache=True, nogil=True)
def _sym3_eigen(A, lam, V):
    """Eigenvalues ``lam`` (3,) and eigenvectors (the columns of ``V`` (3, 3)) of the symmetric
    3 x 3 matrix ``A`` (overwritten) by cyclic Jacobi rotations, unsorted."""
    for a in range(3):
        for b in range(3):
            V[a, b] = 1.0 if a == b else 0.0
    for _ in range(60):
        off = A[0, 1] * A[0, 1] + A[0, 2] * A[0, 2] + A[1, 2] * A[1, 2]
        scale = A[0, 0] * A[0, 0] + A[1, 1] * A[1, 1] + A[2, 2] * A[2, 2]
        if off <= 1e-36 * scale or off == 0.0:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            if A[p, q] == 0.0:
                continue
            theta = (A[q, q] - A[p, p]) / (2.0 * A[p, q])
            t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
            if theta < 0:
                t = -t
            cs = 1.0 / np.sqrt(t * t + 1.0)
            sn = t * cs
            for k in range(3):  # columns p, q
                akp, akq = A[k, p], A[k, q]
                A[k, p] = cs * akp - sn * akq
                A[k, q] = sn * akp + cs * akq
            for k in range(3):  # rows p, q
                apk, aqk = A[p, k], A[q, k]
                A[p, k] = cs * apk - sn * aqk
                A[q, k] = sn * apk + cs * aqk
            for k in range(3):
                vkp, vkq = V[k, p], V[k, q]
                V[k, p] = cs * vkp - sn * vkq
                V[k, q] = sn * vkp + cs * vkq
    for a in range(3):
        lam[a] = A[a, a]


@njit(cache=True, nogil=True)
def chain_plane(c, out):
    """The plane of a centred curve: the right singular vectors of ``c`` (m, 3) float64, here
    the eigenvectors of its scatter matrix c^T c (:func:`_sym3_eigen`).

    ``out`` (4,) float64, written: 1.0 where the curve is planar (its second singular value
    above 0.01 of the first) else 0.0, then the unit normal (the singular vector of the
    smallest singular value; its sign as found: the caller orients it). The reference is
    ``np.linalg.svd`` (``measure._measure``); the normal agrees to ~1e-15 / (gap between the
    two smaller squared singular values, relative to the largest).
    """
    A = np.zeros((3, 3))
    for i in range(c.shape[0]):
        for a in range(3):
            for b in range(a, 3):
                A[a, b] += c[i, a] * c[i, b]
    A[1, 0], A[2, 0], A[2, 1] = A[0, 1], A[0, 2], A[1, 2]
    lam = np.empty(3)
    V = np.empty((3, 3))
    _sym3_eigen(A, lam, V)
    for a in range(3):
        lam[a] = max(lam[a], 0.0)
    i0 = 0
    for a in range(1, 3):
        if lam[a] > lam[i0]:
            i0 = a
    i2 = 0 if i0 != 0 else 1
    for a in range(3):
        if a != i0 and lam[a] < lam[i2]:
            i2 = a
    i1 = 3 - i0 - i2
    out[0] = 1.0 if np.sqrt(lam[i1]) > 0.01 * np.sqrt(lam[i0]) else 0.0
    for a in range(3):
        out[1 + a] = V[a, i2]


@njit(cache=True, nogil=True)
def object_moments(mask, dt, z0, y0, x0, voxel_um, out):
    """The measures of one object that ``segment._measure_object`` takes from its voxels.

    Parameters
    ----------
    mask : (bz, by, bx) bool, the object's voxels in its box, whose first voxel is (z0, y0, x0)
        of the stack; dt : (bz, by, bx) float64, their distance to the surface, um
    voxel_um : (3,) float64, (z, y, x) um
    out : (6,) float64, written: the number of voxels n; the centroid (x, y, z) um (the mean
        summed in raster order, as NumPy's column means); the spread along the principal axis
        (the eigenvector of the largest eigenvalue of the voxels' covariance, ``np.cov``), max -
        min of the projections, um (0 for n < 3); the largest ``dt``, um.

    Notes
    -----
    The reference is the NumPy path of ``segment._measure_object`` (``np.argwhere``, ``np.cov``,
    ``np.linalg.eigh``); the covariance is summed in raster order (NumPy leaves it to BLAS), so
    the spread agrees to rounding.
    """
    bz, by, bx = mask.shape
    vz, vy, vx = voxel_um[0], voxel_um[1], voxel_um[2]
    n = 0
    sx, sy, sz = 0.0, 0.0, 0.0
    dmax = 0.0
    for k in range(bz):
        for j in range(by):
            for i in range(bx):
                if mask[k, j, i]:
                    n += 1
                    sx += (i + x0) * vx
                    sy += (j + y0) * vy
                    sz += (k + z0) * vz
                    if dt[k, j, i] > dmax:
                        dmax = dt[k, j, i]
    out[0] = n
    out[5] = dmax
    if n == 0:
        out[1], out[2], out[3], out[4] = np.nan, np.nan, np.nan, 0.0
        return
    cx, cy, cz = sx / n, sy / n, sz / n
    out[1], out[2], out[3] = cx, cy, cz
    if n < 3:
        out[4] = 0.0
        return
    A = np.zeros((3, 3))
    for k in range(bz):
        for j in range(by):
            for i in range(bx):
                if mask[k, j, i]:
                    px = (i + x0) * vx - cx
                    py = (j + y0) * vy - cy
                    pz = (k + z0) * vz - cz
                    A[0, 0] += px * px
                    A[0, 1] += px * py
                    A[0, 2] += px * pz
                    A[1, 1] += py * py
                    A[1, 2] += py * pz
                    A[2, 2] += pz * pz
    for a in range(3):
        for b in range(a, 3):
            A[a, b] /= n - 1
    A[1, 0], A[2, 0], A[2, 1] = A[0, 1], A[0, 2], A[1, 2]
    lam = np.empty(3)
    V = np.empty((3, 3))
    _sym3_eigen(A, lam, V)
    top = 0
    for a in range(1, 3):
        if lam[a] > lam[top]:
            top = a
    ex, ey, ez = V[0, top], V[1, top], V[2, top]
    lo, hi = np.inf, -np.inf
    for k in range(bz):
        for j in range(by):
            for i in range(bx):
                if mask[k, j, i]:
                    p = ((i + x0) * vx - cx) * ex + ((j + y0) * vy - cy) * ey
                    p += ((k + z0) * vz - cz) * ez
                    lo = min(lo, p)
                    hi = max(hi, p)
    out[4] = hi - lo


# --------------------------------------------------------------------------- bead stage glue
# (bead2: the bead stage of the contour speed work). The object's boxes and the end of
# locate_beads' numba path (um, order, merge); their reference is locate_beads(...,
# engine="python") (_bead_box, _bead_xyz, np.argsort, the greedy merge).


@njit(cache=True, nogil=True)
def bead_box(mask, reach, box):
    """The object's bounding box and the box of its bead-scale smoothing, into ``box`` (12,)
    int64: the bounding box (:func:`mask_bbox`: z0, z1, y0, y1, x0, x1), then the first and
    the last + 1 voxel (z, y, x) of it grown by ``reach`` (3,) int64 voxels within the crop.
    Returns False where ``mask`` is empty (``box`` not written)."""
    if not mask_bbox(mask, box[:6]):
        return False
    for a in range(3):
        box[6 + a] = max(box[2 * a] - reach[a], 0)
        box[9 + a] = min(box[2 * a + 1] + reach[a], mask.shape[a])
    return True


@njit(cache=True, nogil=True)
def merged_centres(c, gval, origin_vox, voxel_um, is2d, dist):
    """Bead centres from crop voxels (z, y, x) to um (x, y, z) (in 2D at the crop's plane);
    of centres closer than ``dist`` the one of the brighter seed (:func:`merge_close`).

    Parameters
    ----------
    c : (k, 3) float64, the centres, crop voxels (z, y, x)
    gval : (k,) float, the seeds' smoothed intensity (the brightest is kept first; equal
        ones in the seeds' order)
    origin_vox : (3,) float64, the crop's first voxel in the stack (z, y, x)
    voxel_um : (3,) float64
    is2d : bool
    dist : float, um

    Returns
    -------
    (m, 3) float64, the kept centres (x, y, z) um, in the seeds' order
    """
    n = c.shape[0]
    xyz = np.empty((n, 3))
    for i in range(n):
        xyz[i, 0] = (c[i, 2] + origin_vox[2]) * voxel_um[2]
        xyz[i, 1] = (c[i, 1] + origin_vox[1]) * voxel_um[1]
        if is2d:
            xyz[i, 2] = origin_vox[0] * voxel_um[0]
        else:
            xyz[i, 2] = (c[i, 0] + origin_vox[0]) * voxel_um[0]
    order = np.empty(n, dtype=np.int64)
    for i in range(n):  # by gval, largest first (a stable insertion sort: k is tens)
        j = i
        while j > 0 and gval[order[j - 1]] < gval[i]:
            order[j] = order[j - 1]
            j -= 1
        order[j] = i
    keep = np.empty(n, dtype=np.bool_)
    merge_close(xyz, order, dist, keep)
    m = 0
    for i in range(n):
        if keep[i]:
            xyz[m] = xyz[i]
            m += 1
    return xyz[:m].copy()


# --------------------------------------------------------------------------- path: object crop,
# distance transform and initial path of the ridge route (the "path" part of issue 14).
# References: distance_inside and object_mask_distance, segment._distance_python (SciPy's
# distance_transform_edt) and segment._labels_window; medial_path (stride 1),
# centerline._geodesic_python (SciPy's dijkstra); far_fraction, above, a k-d tree.


@njit(cache=True, nogil=True)
def distance_inside(mask, voxel_um, pad_z, dt):
    """Exact Euclidean distance (um) of each voxel of ``mask`` to the nearest voxel outside it,
    as ``scipy.ndimage.distance_transform_edt(np.pad(mask, 1), sampling=voxel_um)`` gives it
    (with ``pad_z`` False: slice by slice in 2D, ``mask.shape[0] == 1``).

    Parameters
    ----------
    mask : (nz, ny, nx) bool
    voxel_um : (3,) float64, (z, y, x) um
    pad_z : bool, the slices beyond the first and last are background (3D); else no z pass
    dt : (nz, ny, nx) float64, written (0 outside the mask)

    Notes
    -----
    Separable passes along z, y, x (Saito & Toriwaki's decomposition of the squared distance),
    the squares summed in the order z, y, x, as SciPy sums the components of its feature
    transform; slice by slice, the z pass into a plane, then row by row the y pass into a row
    and the x pass into ``dt``. Each object voxel takes the least ``g[p] + ((q - p) s)**2`` of
    the previous pass's ``g`` (0 on the background and beyond the box) along its line,
    searched outward until ``(k s)**2`` reaches the best value (the voxels beyond the nearest
    background ones cannot do better).
    """
    nz, ny, nx = mask.shape
    sz, sy, sx = voxel_um[0], voxel_um[1], voxel_um[2]
    plane = np.empty((ny, nx))
    # one row of the y pass between margins of background, as far as any x search reaches
    row = np.zeros(3 * nx + 1)
    for k in range(nz):
        # the z pass of the slice: the squared distance to the nearest background voxel of the
        # column (inf in 2D, before the y pass)
        for j in range(ny):
            mrow = mask[k, j]
            prow = plane[j]
            for i in range(nx):
                if not mrow[i]:
                    prow[i] = 0.0
                elif not pad_z:
                    prow[i] = np.inf
                else:
                    step = 1
                    while True:
                        lo = k - step
                        hi = k + step
                        if lo < 0 or not mask[lo, j, i] or hi >= nz or not mask[hi, j, i]:
                            dk = step * sz
                            prow[i] = dk * dk
                            break
                        step += 1
        for j in range(ny):
            mrow = mask[k, j]
            prow = plane[j]
            for i in range(nx):
                if not mrow[i]:
                    row[nx + i] = 0.0
                    continue
                best = prow[i]
                q = 1
                while True:
                    dq = q * sy
                    d2 = dq * dq
                    if d2 >= best:
                        break
                    c = plane[j - q, i] + d2 if j - q >= 0 else d2
                    best = c if c < best else best
                    c = plane[j + q, i] + d2 if j + q < ny else d2
                    best = c if c < best else best
                    q += 1
                row[nx + i] = best
            out = dt[k, j]
            for i in range(nx):
                if not mrow[i]:
                    out[i] = 0.0
                    continue
                best = row[nx + i]
                q = 1
                while True:
                    dq = q * sx
                    d2 = dq * dq
                    if d2 >= best:
                        break
                    c = row[nx + i - q] + d2
                    best = c if c < best else best
                    c = row[nx + i + q] + d2
                    best = c if c < best else best
                    q += 1
                out[i] = np.sqrt(best)


@njit(cache=True, nogil=True)
def object_mask_distance(labels, b, z0, y0, x0, label, voxel_um, pad_z, mask, dt):
    """The voxels of one object in a box of the full grid, from labels on a laterally b x b
    binned grid (edge rows / columns repeated), and their :func:`distance_inside`.

    labels : (nz, my, mx) int32, the binned grid's labels; b : int; z0, y0, x0 : int, first
    voxel of the box on the full grid; label : int; voxel_um : (3,) float64; pad_z : bool;
    mask : (bz, by, bx) bool, written; dt : (bz, by, bx) float64, written.
    """
    bz, by, bx = mask.shape
    ii = _binned_index(x0, bx, b, labels.shape[2])
    for k in range(bz):
        for j in range(by):
            jb = min((y0 + j) // b, labels.shape[1] - 1)
            out = mask[k, j]
            if j > 0 and jb == min((y0 + j - 1) // b, labels.shape[1] - 1):
                prev = mask[k, j - 1]  # the same binned row
                for i in range(bx):
                    out[i] = prev[i]
            else:
                lab = labels[z0 + k, jb]
                for i in range(bx):
                    out[i] = lab[ii[i]] == label
    distance_inside(mask, voxel_um, pad_z, dt)


@njit(cache=True, nogil=True)
def _binned_index(x0, n, b, m):
    """Column of the b-binned grid (of m columns, the last one repeated) of full-grid columns
    x0 .. x0 + n - 1."""
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = min((x0 + i) // b, m - 1)
    return out


@njit(cache=True, nogil=True, inline="always")
def _before(ka, na, kb, nb):
    """Heap order: cost ``ka`` of node ``na`` before cost ``kb`` of node ``nb`` (the lower
    node number first of equal costs)."""
    return (ka < kb) | ((ka == kb) & (na < nb))


@njit(cache=True, nogil=True, inline="always")
def _sift_up(hkey, hnode, pos, h, key, node):
    """Place ``node`` with cost ``key`` at slot ``h`` of the 4-ary heap of
    :func:`_dijkstra_rows`, then up towards the root while it comes before its parent."""
    while h > 0:
        parent = (h - 1) >> 2
        hp = hnode[parent]
        if not _before(key, node, hkey[parent], hp):
            break
        hnode[h] = hp
        hkey[h] = hkey[parent]
        pos[hp] = h
        h = parent
    hnode[h] = node
    hkey[h] = key
    pos[node] = h


@njit(cache=True, nogil=True)
def _dijkstra_rows(nbr, wt, deg, start, dist, pred, hnode, hkey, pos):
    """Shortest paths from node ``start`` of a graph given by rows of neighbours (Dijkstra with
    an indexed 4-ary heap; of equal costs the lower node number first).

    nbr : (n, w) int64, the neighbours of node a in ``nbr[a, :deg[a]]``; wt : (n, w) float64,
    their step costs (> 0); deg : (n,) int64; dist : (n,) float64, written: cost from ``start``
    (inf where unreached); pred : (n,) int64, written: the previous node (-1 at the source and
    where unreached); hnode : (n + 3,) int64, hkey : (n + 3,) float64 and pos : (n,) int64,
    work arrays (the heap's nodes, their costs and each node's place in it).

    Returns
    -------
    (far, reached) : the reached node of the largest cost (the lowest number of equal ones),
    as ``argmax`` of ``dist`` over the reached nodes gives it, and the number of reached nodes
    """
    n = deg.size
    for a in range(n):
        dist[a] = np.inf
        pred[a] = -1
        pos[a] = -1
    # entries from ``size`` on are sentinels (inf), so that each node has four children
    for h in range(hkey.size):
        hkey[h] = np.inf
        hnode[h] = n
    dist[start] = 0.0
    hnode[0] = start
    hkey[0] = 0.0
    pos[start] = 0
    size = 1
    far = start
    top = -1.0
    reached = 0
    while size > 0:
        f = hnode[0]
        dcur = hkey[0]
        size -= 1
        pos[f] = -1
        node = hnode[size]
        dn = hkey[size]
        hkey[size] = np.inf
        hnode[size] = n
        if size > 0:
            # the hole at the root down to a leaf along the first children, then the last
            # entry into it and up
            h = 0
            while True:
                c = 4 * h + 1
                if c >= size:
                    break
                c1 = c + _before(hkey[c + 1], hnode[c + 1], hkey[c], hnode[c])
                c2 = c + 2 + _before(hkey[c + 3], hnode[c + 3], hkey[c + 2], hnode[c + 2])
                if _before(hkey[c2], hnode[c2], hkey[c1], hnode[c1]):
                    c1 = c2
                hc = hnode[c1]
                hnode[h] = hc
                hkey[h] = hkey[c1]
                pos[hc] = h
                h = c1
            _sift_up(hkey, hnode, pos, h, dn, node)
        reached += 1
        if dcur > top or (dcur == top and f < far):
            top = dcur
            far = f
        rn = nbr[f]
        rw = wt[f]
        for e in range(deg[f]):
            g = rn[e]
            # no test of a settled g: its dist[g] <= dcur <= nd
            nd = dcur + rw[e]
            if nd < dist[g]:
                dist[g] = nd
                pred[g] = f
                # a new entry at the end, or a lower cost: up towards the root
                h = pos[g]
                if h < 0:
                    h = size
                    size += 1
                _sift_up(hkey, hnode, pos, h, nd, g)
    return far, reached


@njit(cache=True, nogil=True)
def medial_path(mask, dt, voxel_um, origin, stride, path):
    """The initial path of the ridge route on a sub-lattice of the object's voxels: from the
    node deepest inside (largest ``dt``, first in raster order) the farthest node a, then the
    farthest node b from a and the shortest path a -> b, with step costs
    ``length / (DT_mean**2 + 1e-3)``, DT_mean the mean of ``dt`` at the step's two ends.

    Parameters
    ----------
    mask : (nz, ny, nx) bool
    dt : (nz, ny, nx) float64, distance to the object surface, um (inside the mask)
    voxel_um : (3,) float64, (z, y, x) um
    origin : (3,) int64, stack voxel (z, y, x) of mask[0, 0, 0]
    stride : (3,) int64, the sub-lattice: the voxels whose stack indices are multiples of
        ``stride``, linked to their 26 neighbours on it when both ends and, for steps longer
        than one voxel, the voxels half-way between them lie in the mask (so that no step
        jumps across a gap)
    path : (n_voxels,) int64, written: flat (raster) indices of the path's voxels, a first

    Returns
    -------
    int, the number of path voxels; 0 for no node, -1 when the sub-lattice does not connect
    all its nodes (the caller then takes stride 1, on which the object is connected)

    Notes
    -----
    The graph is built once (nodes numbered in raster order: ties between equal costs go to
    the first voxel in raster order) and searched twice by :func:`_dijkstra_rows`. With stride
    1 it is the 26-connected voxel graph of :func:`chainshape.contour.centerline._geodesic_python`
    (the reference).
    """
    nz, ny, nx = mask.shape
    sz, sy, sx = stride[0], stride[1], stride[2]
    # first sub-lattice index along each axis, and the sub-lattice's size
    k0 = (-origin[0]) % sz
    j0 = (-origin[1]) % sy
    i0 = (-origin[2]) % sx
    lz = max(0, (nz - k0 + sz - 1) // sz)
    ly = max(0, (ny - j0 + sy - 1) // sy)
    lx = max(0, (nx - i0 + sx - 1) // sx)
    # node numbers on the sub-lattice (-1: not in the mask), with a margin of -1 beyond its
    # last plane and round each plane, so that no neighbour needs a bounds test
    py, px = ly + 2, lx + 2
    node = np.full((lz + 1) * py * px, -1, dtype=np.int64)
    flat = np.empty(lz * ly * lx, dtype=np.int64)
    dtn = np.empty(lz * ly * lx)
    n = 0
    start = 0
    top = -np.inf
    for kl in range(lz):
        k = k0 + kl * sz
        for jl in range(ly):
            j = j0 + jl * sy
            mrow = mask[k, j]
            drow = dt[k, j]
            l0 = (kl * py + jl + 1) * px + 1
            for il in range(lx):
                i = i0 + il * sx
                if mrow[i]:
                    node[l0 + il] = n
                    flat[n] = (k * ny + j) * nx + i
                    dtn[n] = drow[i]
                    if drow[i] > top:
                        top = drow[i]
                        start = n
                    n += 1
    if n == 0:
        return 0
    steps = np.empty(27)
    for dz in range(-1, 2):
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                steps[(dz + 1) * 9 + (dy + 1) * 3 + dx + 1] = np.sqrt(
                    (dz * sz * voxel_um[0]) ** 2
                    + (dy * sy * voxel_um[1]) ** 2
                    + (dx * sx * voxel_um[2]) ** 2
                )
    # the voxels half-way along each step longer than one voxel (both roundings of an odd
    # offset), other than its ends, as flat offsets: such a step is taken only where they lie
    # in the mask
    half = np.zeros((27, 8, 3), dtype=np.int64)
    hoff = np.zeros((27, 8), dtype=np.int64)
    n_half = np.zeros(27, dtype=np.int64)
    for dz in range(-1, 2):
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                o = (dz + 1) * 9 + (dy + 1) * 3 + dx + 1
                oz, oy, ox = dz * sz, dy * sy, dx * sx
                if max(abs(oz), abs(oy), abs(ox)) <= 1:
                    continue  # a step to a 26-neighbour voxel
                for hz in (oz // 2, -((-oz) // 2)):
                    for hy in (oy // 2, -((-oy) // 2)):
                        for hx in (ox // 2, -((-ox) // 2)):
                            if (hz == 0 and hy == 0 and hx == 0) or (
                                hz == oz and hy == oy and hx == ox
                            ):
                                continue
                            new = True
                            for h in range(n_half[o]):
                                if (
                                    half[o, h, 0] == hz
                                    and half[o, h, 1] == hy
                                    and half[o, h, 2] == hx
                                ):
                                    new = False
                            if new:
                                half[o, n_half[o], 0] = hz
                                half[o, n_half[o], 1] = hy
                                half[o, n_half[o], 2] = hx
                                hoff[o, n_half[o]] = (hz * ny + hy) * nx + hx
                                n_half[o] += 1
    # the 13 offsets after (0, 0, 0) in (z, y, x) order, on the margined sub-lattice
    loff = np.empty(13, dtype=np.int64)
    lo = np.empty(13, dtype=np.int64)
    t = 0
    for dz in range(0, 2):
        for dy in range(-1 if dz > 0 else 0, 2):
            for dx in range(-1 if dz > 0 or dy > 0 else 1, 2):
                loff[t] = (dz * py + dy) * px + dx
                lo[t] = (dz + 1) * 9 + (dy + 1) * 3 + dx + 1
                t += 1
    # the graph's edges, each found once from its first node (in raster order) along those
    # offsets and put in the rows of both ends (the step costs are symmetric; the searches do
    # not depend on the neighbours' order)
    mflat = mask.ravel()
    nbr = np.empty((n, 26), dtype=np.int64)
    wt = np.empty((n, 26))
    deg = np.zeros(n, dtype=np.int64)
    for kl in range(lz):
        for jl in range(ly):
            l0 = (kl * py + jl + 1) * px + 1
            for la in range(l0, l0 + lx):
                a = node[la]
                if a < 0:
                    continue
                fa = flat[a]
                da = dtn[a]
                for t in range(13):
                    b = node[la + loff[t]]
                    if b < 0:
                        continue
                    o = lo[t]
                    ok = True
                    for h in range(n_half[o]):
                        if not mflat[fa + hoff[o, h]]:
                            ok = False
                            break
                    if not ok:
                        continue
                    dd = 0.5 * (da + dtn[b])
                    w = steps[o] / (dd**2 + 1e-3)
                    nbr[a, deg[a]] = b
                    wt[a, deg[a]] = w
                    deg[a] += 1
                    nbr[b, deg[b]] = a
                    wt[b, deg[b]] = w
                    deg[b] += 1
    dist = np.empty(n)
    pred = np.empty(n, dtype=np.int64)
    hnode = np.empty(n + 3, dtype=np.int64)
    hkey = np.empty(n + 3)
    pos = np.empty(n, dtype=np.int64)
    a, reached = _dijkstra_rows(nbr, wt, deg, start, dist, pred, hnode, hkey, pos)
    if reached < n and sz * sy * sx > 1:
        return -1
    b, reached = _dijkstra_rows(nbr, wt, deg, a, dist, pred, hnode, hkey, pos)
    m = 1
    g = b
    while g != a and pred[g] >= 0:
        g = pred[g]
        m += 1
    g = b
    for t in range(m - 1, -1, -1):
        path[t] = flat[g]
        g = pred[g]
    return m


# =========================================================================== object crop (crop2)
# The crop of one object for the contour stage: the box of the residual with the other objects
# zeroed and the object's voxels marked (object_crop), and its light smoothing
# (smooth_nearest). Reference: extract._crop(..., engine="python") (the labels' window and
# SciPy's gaussian_filter, mode="nearest") and gaussian_separable(..., parallel=False); the
# smoothing's sums are those of _correlate_x / _correlate_zy term by term (float64, SciPy's
# order, float32 between the passes), taken over long runs of the flattened crop so that
# the inner loops are plain vectorisable sweeps.

_TAPS_CHUNK = 512  # float64 accumulators of one sweep (4 KiB: they stay in L1)


@njit(cache=True, nogil=True)
def _taps_run(src, c, lo, hi, w, dst, o, n, acc):
    """``dst[o + t] = float32(src[c + t] w[r] + sum over m = r .. 1 of (src[lo[r - m] + t] +
    src[hi[r - m] + t]) w[r - m])`` for t in 0 .. n - 1, the float64 sum in that order (SciPy's
    for a symmetric kernel). src : 1D float32, or float64 holding float32 values; dst : 1D
    float32 or float64 (float32-rounded values either way), not ``src``; c, o : int; lo, hi :
    (r,) int64, the starts of the neighbours' runs; w : (2 r + 1,) float64; acc : 1D float64,
    work (its size is the chunk; unused for r = 2)."""
    r = lo.size
    wr = w[r]
    if r == 2:
        # the crops' kernel (sigma 0.5 voxel, truncate 4): the same sum with the taps unrolled
        w0, w1 = w[0], w[1]
        s = src[c : c + n]
        a0, b0_ = src[lo[0] : lo[0] + n], src[hi[0] : hi[0] + n]
        a1, b1 = src[lo[1] : lo[1] + n], src[hi[1] : hi[1] + n]
        d = dst[o : o + n]
        for t in range(n):
            v = np.float64(s[t]) * wr
            v += (np.float64(a0[t]) + np.float64(b0_[t])) * w0
            v += (np.float64(a1[t]) + np.float64(b1[t])) * w1
            d[t] = np.float32(v)
        return
    b0 = 0
    while b0 < n:
        m = min(acc.size, n - b0)
        s = src[c + b0 : c + b0 + m]
        for t in range(m):
            acc[t] = np.float64(s[t]) * wr
        for q in range(r):
            a = src[lo[q] + b0 : lo[q] + b0 + m]
            b = src[hi[q] + b0 : hi[q] + b0 + m]
            wq = w[q]
            for t in range(m):
                acc[t] += (np.float64(a[t]) + np.float64(b[t])) * wq
        d = dst[o + b0 : o + b0 + m]
        for t in range(m):
            d[t] = np.float32(acc[t])
        b0 += m


@njit(cache=True, nogil=True)
def _plane_y(src, w, ny, nx, dst, lo, hi, acc):
    """The y pass of :func:`smooth_nearest` on one flattened plane (edges extended): its inner
    rows in one run, then the ``r`` rows at either edge one by one."""
    r = (w.size - 1) // 2
    if ny > 2 * r:
        for q in range(r):
            lo[q] = q * nx
            hi[q] = (2 * r - q) * nx
        _taps_run(src, r * nx, lo, hi, w, dst, r * nx, (ny - 2 * r) * nx, acc)
    for e in range(min(2 * r, ny)):
        j = e if e < r or ny <= 2 * r else ny - 2 * r + e
        for q in range(r):
            m = r - q
            lo[q] = max(j - m, 0) * nx
            hi[q] = min(j + m, ny - 1) * nx
        _taps_run(src, j * nx, lo, hi, w, dst, j * nx, nx, acc)


@njit(cache=True, nogil=True)
def _pass_x(src, w, nx, dst, lo, hi, acc):
    """One pass along x of :func:`smooth_nearest` on flattened arrays (rows of ``nx``, edges
    extended): the whole array as one run, then the ``r`` voxels at either end of each row
    (which that run took from the neighbouring rows) again with their own edge's values."""
    n = src.size
    r = (w.size - 1) // 2
    if n > 2 * r:
        for q in range(r):
            lo[q] = q
            hi[q] = 2 * r - q
        _taps_run(src, r, lo, hi, w, dst, r, n - 2 * r, acc)
    n_edge = min(2 * r, nx)
    for base in range(0, n, nx):
        for e in range(n_edge):
            i = e if e < r or nx <= 2 * r else nx - 2 * r + e
            s = np.float64(src[base + i]) * w[r]
            for m in range(r, 0, -1):
                a = np.float64(src[base + max(i - m, 0)])
                b = np.float64(src[base + min(i + m, nx - 1)])
                s += (a + b) * w[r - m]
            dst[base + i] = np.float32(s)


@njit(cache=True, nogil=True)
def _smooth_plane(src, wz, wy, wx, shape, k, res, p1, p2, lo, hi, acc):
    """Plane k of :func:`smooth_nearest` (flattened ``src`` and ``res``): its z pass from the
    planes k - r .. k + r of ``src`` into ``p1``, the y pass into ``p2``, the x pass into
    ``res``; p1, p2 : (ny nx,) float64 (they hold float32-rounded values exactly, so the next
    pass needs no conversion)."""
    nz, ny, nx = shape
    plane = ny * nx
    base = k * plane
    rz, ry, rx = wz.size // 2, wy.size // 2, wx.size // 2
    if wz.size > 0:
        for q in range(rz):
            m = rz - q
            lo[q] = max(k - m, 0) * plane
            hi[q] = min(k + m, nz - 1) * plane
        _taps_run(src, base, lo[:rz], hi[:rz], wz, p1, 0, plane, acc)
    else:
        s = src[base : base + plane]
        for t in range(plane):
            p1[t] = s[t]
    a = p1
    if wy.size > 0:
        _plane_y(p1, wy, ny, nx, p2, lo[:ry], hi[:ry], acc)
        a = p2
    o = res[base : base + plane]
    if wx.size > 0:
        _pass_x(a, wx, nx, o, lo[:rx], hi[:rx], acc)
    else:
        for t in range(plane):
            o[t] = a[t]


@njit(cache=True, nogil=True)
def _smooth_work(wz, wy, wx, plane):
    """Work arrays of :func:`_smooth_plane`: lo, hi, acc, p1, p2."""
    r_max = max(wz.size, wy.size, wx.size) // 2
    return (
        np.empty(r_max, dtype=np.int64),
        np.empty(r_max, dtype=np.int64),
        np.empty(_TAPS_CHUNK),
        np.empty(plane),
        np.empty(plane),
    )


@njit(cache=True, nogil=True)
def smooth_nearest(img, wz, wy, wx, out):
    """Separable Gaussian of a float32 crop, edges extended (SciPy ``mode="nearest"``): the
    values of :func:`gaussian_separable` (serial), to the bit.

    img : (nz, ny, nx) float32, C-ordered; wz, wy, wx : (2 r + 1,) float64 weights, an empty
    array to skip an axis; out : (nz, ny, nx) float32, C-ordered, written. Each pass rounds
    to float32.

    Notes
    -----
    Plane by plane (:func:`_smooth_plane`): the z pass of plane k, then its y and x passes,
    the passes between kept in two cache-resident float64 planes (all the planes of
    :func:`smooth_planes`).
    """
    smooth_planes(img, wz, wy, wx, out, 0, img.shape[0])


@njit(cache=True, nogil=True)
def smooth_planes(img, wz, wy, wx, out, k0, k1):
    """Planes ``k0 .. k1 - 1`` of :func:`smooth_nearest` (the same values). A plane's three
    passes read only the input's planes k - r .. k + r and write only plane k of ``out``:
    runs of planes may be made in threads at once (the GIL released)."""
    nz, ny, nx = img.shape
    lo, hi, acc, p1, p2 = _smooth_work(wz, wy, wx, ny * nx)
    src, res = img.ravel(), out.ravel()
    for k in range(max(k0, 0), min(k1, nz)):
        _smooth_plane(src, wz, wy, wx, img.shape, k, res, p1, p2, lo, hi, acc)


@njit(cache=True, nogil=True)
def _mark_plane(labels, b, z0, y0, x0, label, boxes, k, img, mask):
    """Plane k of :func:`object_crop`."""
    bz, by, bx = img.shape
    # indices known to be >= 0 (numba then drops its negative-index wrap, so that the inner
    # loops vectorise); no array views per line (each costs two reference-count updates)
    z0, y0, x0, k = max(z0, 0), max(y0, 0), max(x0, 0), max(k, 0)
    my, mx = labels.shape[1], labels.shape[2]
    for q in range(boxes.shape[0]):
        if not (boxes[q, 0] <= z0 + k < boxes[q, 1]):
            continue
        # the box's part in the crop, in the crop's voxels
        j_lo, j_hi = max(boxes[q, 2] - y0, 0), min(boxes[q, 3] - y0, by)
        i_lo, i_hi = max(boxes[q, 4] - x0, 0), min(boxes[q, 5] - x0, bx)
        if i_lo >= i_hi:
            continue
        c0 = max(min((x0 + i_lo) // b, mx - 1), 0)
        c1 = min((x0 + i_hi - 1) // b, mx - 1) + 1
        jb_last = -1
        n_lab = 0
        for j in range(j_lo, j_hi):
            jb = min((y0 + j) // b, my - 1)
            if jb != jb_last:  # up to b lines of the box share a row of labels
                n_lab = 0
                for c in range(c0, c1):
                    n_lab += labels[z0 + k, jb, c] != 0
                jb_last = jb
            if n_lab == 0:
                continue
            for c in range(c0, c1):
                lab = labels[z0 + k, jb, c]
                if lab == 0:
                    continue
                i0 = max(c * b - x0, i_lo)
                i1 = i_hi if c == mx - 1 else min((c + 1) * b - x0, i_hi)
                if lab == label:
                    for i in range(i0, i1):
                        mask[k, j, i] = True
                else:
                    for i in range(i0, i1):
                        img[k, j, i] = 0.0


@njit(cache=True, nogil=True)
def object_crop(labels, b, z0, y0, x0, label, boxes, wz, wy, wx, img, mask, smooth):
    """The crop of one object, the box of the stack whose first voxel is (z0, y0, x0): in
    ``img`` (its residual on entry) the voxels of the other objects zeroed, the object's voxels
    marked (``mask``), from labels on a laterally b x b binned grid (edge rows / columns
    repeated), and :func:`smooth_nearest` of ``img`` (``smooth``).

    labels : (nz, my, mx) int32, the binned grid's labels; b : int; z0, y0, x0 : int; label :
    int; boxes : (n, 6) int64, boxes of the stack (z0, z1, y0, y1, x0, x1, half-open, voxels)
    that hold every voxel of a non-zero label in the crop: the labels are read only where they
    overlap the crop (the objects' boxes; one box holding the crop: all of it); wz, wy, wx : as
    :func:`smooth_nearest`; img : (bz, by, bx) float32, C-ordered, the crop's residual, updated;
    mask : (bz, by, bx) bool, all False on entry, written; smooth : (bz, by, bx) float32,
    written.

    Notes
    -----
    Each binned label covers a run of up to ``b`` voxels of a line (the last column all the
    rest): the runs are written whole. The planes of ``img`` are marked just before the
    smoothing of plane k reads them (k + r), while they are in cache.
    """
    bz, by, bx = img.shape
    lo, hi, acc, p1, p2 = _smooth_work(wz, wy, wx, by * bx)
    src, res = img.ravel(), smooth.ravel()
    rz = wz.size // 2
    done = 0
    for k in range(bz):
        while done <= min(k + rz, bz - 1):
            _mark_plane(labels, b, z0, y0, x0, label, boxes, done, img, mask)
            done += 1
        _smooth_plane(src, wz, wy, wx, img.shape, k, res, p1, p2, lo, hi, acc)


# =========================================================================== measures (meas)
# Per-chain measures of :mod:`chainshape.contour.measure` (serial, nogil: they run in the object
# threads). References: ``measure_chain(...)`` / ``_measure(..., engine="python")`` for
# :func:`chain_profiles`, :func:`chainshape.shapes.classify_shape` for :func:`shape_measures`,
# :func:`chainshape.contour.measure.undulation` for :func:`undulation_fit`.


@njit(cache=True, nogil=True)
def chain_profiles(P, s, F, eh, cxy, u, kappa, cen, out):
    """Deflection and curvature profiles of one centre line.

    Parameters
    ----------
    P : (m, 3) float64, centre line (x, y, z), um; s : (m,) float64, its arc length, um
    F : (m, 3) float64, the centre line in the chain frame, um
    eh : (3,) float64, unit end-to-end vector; cxy : (2,) float64, unit chord in the frame xy
    u : (m,) float64, written: signed deflection from the chord in the frame xy plane, um
    kappa : (m,) float64, written: curvature |r' x r''| / |r'|^3 (np.gradient along s), 1/um
    cen : (m, 3) float64, written: P less its mean (the mean summed in order, as NumPy's
        reduction over rows does), um
    out : (3,) float64, written: max 3D distance from the chord (um), max kappa, its
        trapezoid integral over s (1/um * um)

    Notes
    -----
    Element for element the NumPy expressions of the reference (np.gradient with edge_order
    1, np.cross, the norms summed in axis order); the projections on the chord and the integral
    are summed in order (NumPy's BLAS and pairwise sums may round differently).
    """
    m = P.shape[0]
    best = 0.0
    for j in range(m):
        r0 = P[j, 0] - P[0, 0]
        r1 = P[j, 1] - P[0, 1]
        r2 = P[j, 2] - P[0, 2]
        pr = r0 * eh[0] + r1 * eh[1] + r2 * eh[2]
        q0 = r0 - pr * eh[0]
        q1 = r1 - pr * eh[1]
        q2 = r2 - pr * eh[2]
        dist = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
        if j == 0 or dist > best:
            best = dist
        u[j] = (F[j, 0] - F[0, 0]) * (-cxy[1]) + (F[j, 1] - F[0, 1]) * cxy[0]
    ds = np.empty(m)
    d1 = np.empty((m, 3))
    d2 = np.empty((m, 3))
    _gradient(s.reshape(m, 1), ds.reshape(m, 1))
    _gradient(P, d1)
    for j in range(m):
        for c in range(3):
            d1[j, c] = d1[j, c] / ds[j]
    _gradient(d1, d2)
    kmax = 0.0
    for j in range(m):
        for c in range(3):
            d2[j, c] = d2[j, c] / ds[j]
        a0, a1, a2 = d1[j, 0], d1[j, 1], d1[j, 2]
        b0, b1, b2 = d2[j, 0], d2[j, 1], d2[j, 2]
        x0 = a1 * b2 - a2 * b1
        x1 = a2 * b0 - a0 * b2
        x2 = a0 * b1 - a1 * b0
        sp = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        kj = np.sqrt(x0 * x0 + x1 * x1 + x2 * x2) / max(sp, 1e-12) ** 3.0
        kappa[j] = kj
        if j == 0 or kj > kmax:
            kmax = kj
    area = 0.0
    for j in range(m - 1):
        area += (s[j + 1] - s[j]) * (kappa[j + 1] + kappa[j]) / 2.0
    mean = np.zeros(3)
    for j in range(m):
        for k in range(3):
            mean[k] += P[j, k]
    for k in range(3):
        mean[k] = mean[k] / m
    for j in range(m):
        for k in range(3):
            cen[j, k] = P[j, k] - mean[k]
    out[0] = best
    out[1] = kmax
    out[2] = area


@njit(cache=True, nogil=True)
def _gradient(f, out):
    """np.gradient(f, axis=0) of an (m, k) array (unit spacing, edge_order 1, m >= 2)."""
    m, k = f.shape
    for c in range(k):
        out[0, c] = f[1, c] - f[0, c]
        out[m - 1, c] = f[m - 1, c] - f[m - 2, c]
        for j in range(1, m - 1):
            out[j, c] = (f[j + 1, c] - f[j - 1, c]) / 2.0


@njit(cache=True, nogil=True)
def _first_at_least(v, lo, x):
    """The first index i >= lo of the non-decreasing v with v[i] >= x (v.size if none)."""
    hi = v.size
    while lo < hi:
        mid = (lo + hi) // 2
        if v[mid] < x:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, nogil=True)
def shape_measures(x, y, c, sn, d, tol, gap_tol_d, fold_along_d, fold_step_d, out):
    """The measures of :func:`chainshape.shapes.classify_shape` of one chain.

    Parameters
    ----------
    x, y : (m,) float64, the chain's points in order, um
    c, sn : float, cos and sin of ``field_angle_deg - 90`` (the rotation into the chain frame)
    d : float, bead diameter, um; tol : float, deflection tolerance, um
    gap_tol_d, fold_along_d, fold_step_d : float, GAP_TOL_D, FOLD_ALONG_D, FOLD_STEP_D
    out : (9,) float64, written: psi_deg, max_deflection_um, n_lobes, turning_deg,
        end_to_end_um, length_um, n_pieces, max_gap_um, fold_contact_d

    Returns
    -------
    bool, False (nothing written) for fewer than 2 points or non-finite ones (the reference
    raises).

    Notes
    -----
    The same expressions in the same order as the reference, except the deflection (a
    projection NumPy may leave to BLAS) and the length (NumPy sums pairwise): those agree to
    rounding.
    """
    m = x.size
    if m < 2 or y.size != m:
        return False
    for j in range(m):
        if not (np.isfinite(x[j]) and np.isfinite(y[j])):
            return False
    px = np.empty(m)
    py = np.empty(m)
    for j in range(m):
        px[j] = c * x[j] + sn * y[j]
        py[j] = -sn * x[j] + c * y[j]
    seg = np.empty(m - 1)
    length = 0.0
    n_gaps = 0
    max_gap = -np.inf
    for j in range(m - 1):
        seg[j] = math.hypot(px[j + 1] - px[j], py[j + 1] - py[j])
        length += seg[j]
        g = seg[j] - d
        if g > gap_tol_d * d:
            n_gaps += 1
        max_gap = max(max_gap, g)
    e0 = px[m - 1] - px[0]
    e1 = py[m - 1] - py[0]
    e2e = math.hypot(e0, e1)
    psi = math.degrees(math.atan2(e1, e0))
    psi = (psi + 90.0) % 180.0 - 90.0  # numba's float % is Python's (and np.mod's)
    if psi == -90.0:
        psi = 90.0
    t0, t1 = (e0 / e2e, e1 / e2e) if e2e > 0 else (1.0, 0.0)
    u = np.empty(m)
    umax = 0.0
    for j in range(m):
        u[j] = (px[j] - px[0]) * (-t1) + (py[j] - py[0]) * t0
        umax = max(umax, abs(u[j]))
    # lobes: runs of one sign whose peak exceeds tol, counted when the sign alternates
    n_lobes = 0
    last = 0.0
    i = 0
    while i < m:
        si = np.sign(u[i])
        j = i
        peak = abs(u[i])
        while j + 1 < m and np.sign(u[j + 1]) == si:
            j += 1
            peak = max(peak, abs(u[j]))
        if si != 0 and peak > tol and si != last:
            n_lobes += 1
            last = si
        i = j + 1
    # turning: range of the unwrapped tangent angle (np.gradient, np.unwrap)
    nt = m if m > 2 else m - 1
    theta = np.empty(nt)
    if m > 2:
        tg = np.empty((m, 2))
        pp = np.empty((m, 2))
        pp[:, 0] = px
        pp[:, 1] = py
        _gradient(pp, tg)
        for j in range(m):
            theta[j] = math.atan2(tg[j, 1], tg[j, 0])
    else:
        theta[0] = math.atan2(py[1] - py[0], px[1] - px[0])
    corr = 0.0
    prev = theta[0]
    for j in range(1, nt):
        dd = theta[j] - prev
        prev = theta[j]
        ddmod = (dd + np.pi) % (2.0 * np.pi) - np.pi
        if ddmod == -np.pi and dd > 0:
            ddmod = np.pi
        ph = ddmod - dd
        if abs(dd) < np.pi:
            ph = 0.0
        corr += ph
        theta[j] = theta[j] + corr
    turning = (theta.max() - theta.min()) * (180.0 / np.pi)
    # fold contact: points thinned to fold_step_d apart along the chain, far pairs only
    sd = np.empty(m)
    acc = 0.0
    sd[0] = 0.0
    for j in range(m - 1):
        acc += seg[j]
        sd[j + 1] = acc
    keep = np.empty(m, dtype=np.int64)
    nk = 0
    for j in range(m):
        sd[j] = sd[j] / d
    for j in range(m):
        if j == 0 or math.floor(sd[j] / fold_step_d) != math.floor(sd[j - 1] / fold_step_d):
            keep[nk] = j
            nk += 1
    if keep[nk - 1] != m - 1:
        keep[nk] = m - 1
        nk += 1
    sk = np.empty(nk)
    for a in range(nk):
        sk[a] = sd[keep[a]]
    # closest pair >= fold_along_d apart along the chain (b > a; the pairs are symmetric). The
    # triangle inequality along the polyline skips points: from b at distance r, no point
    # less than r - best further along can come closer than best (margin for rounding)
    margin = 1e-9 * d
    best2 = np.inf
    best = np.inf
    for a in range(nk):
        ia = keep[a]
        b = _first_at_least(sk, a + 1, sk[a] + fold_along_d)
        while b > a + 1 and abs(sk[a] - sk[b - 1]) >= fold_along_d:
            b -= 1  # the first partner by the reference's own test (rounding of the sum)
        while b < nk and abs(sk[a] - sk[b]) < fold_along_d:
            b += 1
        while b < nk:
            ib = keep[b]
            dx = px[ia] - px[ib]
            dy = py[ia] - py[ib]
            r2 = dx * dx + dy * dy
            if r2 < best2:
                best2 = r2
                best = np.sqrt(r2)
            gap = np.sqrt(r2) - best - margin
            if gap > 0:
                b = max(b + 1, _first_at_least(sk, b + 1, sk[b] + gap / d))
            else:
                b += 1
    out[0] = psi
    out[1] = umax
    out[2] = n_lobes
    out[3] = turning
    out[4] = e2e
    out[5] = length
    out[6] = 1 + n_gaps
    out[7] = max_gap
    out[8] = np.sqrt(best2) / d
    return True


@njit(cache=True, nogil=True)
def chain_measures(
    P,
    s,
    F,
    eh,
    cxy,
    u,
    kappa,
    cen,
    out,
    c,
    sn,
    d,
    tol,
    gap_tol_d,
    fold_along_d,
    fold_step_d,
    out_shape,
):
    """:func:`chain_profiles` (arguments up to ``out``) and :func:`shape_measures` of the frame
    coordinates ``F[:, 0], F[:, 1]`` (arguments from ``c``) in one call; returns the latter's
    flag (nothing written to ``out_shape`` for non-finite points)."""
    if not shape_measures(
        F[:, 0], F[:, 1], c, sn, d, tol, gap_tol_d, fold_along_d, fold_step_d, out_shape
    ):
        return False
    chain_profiles(P, s, F, eh, cxy, u, kappa, cen, out)
    return True


@njit(cache=True, nogil=True)
def _solve4(M, v, x, floor):
    """Solve the 4 x 4 system M x = v by Gaussian elimination with partial pivoting (M and v
    overwritten); False when a pivot is not above ``floor`` (singular to working accuracy)."""
    for c in range(4):
        p = c
        for r in range(c + 1, 4):
            if abs(M[r, c]) > abs(M[p, c]):
                p = r
        if not abs(M[p, c]) > floor:
            return False
        if p != c:
            for k in range(4):
                M[c, k], M[p, k] = M[p, k], M[c, k]
            v[c], v[p] = v[p], v[c]
        for r in range(c + 1, 4):
            f = M[r, c] / M[c, c]
            for k in range(c, 4):
                M[r, k] -= f * M[c, k]
            v[r] -= f * v[c]
    for c in range(3, -1, -1):
        acc = v[c]
        for k in range(c + 1, 4):
            acc -= M[c, k] * x[k]
        x[c] = acc / M[c, c]
    return True


@njit(cache=True, nogil=True)
def _solve_normal(m00, m01, m02, m03, m11, m12, m13, v0, v1, n, fixed, ridge, coef):
    """Solve the normal equations of the 4-parameter fit (``fixed``: the sums that do not
    depend on the wavelength, see :func:`undulation_fit`), ``ridge`` added to the diagonal;
    coef (4,) written. False when singular to working accuracy."""
    M = np.empty((4, 4))
    M[0, 0], M[0, 1], M[0, 2], M[0, 3] = m00, m01, m02, m03
    M[1, 1], M[1, 2], M[1, 3] = m11, m12, m13
    M[2, 2], M[2, 3], M[3, 3] = n, fixed[0], fixed[1]
    for r in range(4):
        for c in range(r):
            M[r, c] = M[c, r]
    scale = max(max(m00, m11), max(float(n), fixed[1]))
    for r in range(4):
        M[r, r] += ridge
    v = np.empty(4)
    v[0], v[1], v[2], v[3] = v0, v1, fixed[2], fixed[3]
    return _solve4(M, v, coef, 1e-13 * scale)


@njit(cache=True, nogil=True)
def _sine_fit(s, u, sc, fixed, k, period, sn, cs, coef):
    """Least-squares fit u ~ a sin(k s) + b cos(k s) + c + e sc by its normal equations.

    The sines are exact at every ``period``-th point and rotated by k h in between (uniform s,
    spacing h: rounding ~period eps; 1: exact everywhere); they are left in ``sn``, ``cs``;
    coef (4,) is written. Returns the residual sum of squares (summed from the residuals), NaN
    when the normal matrix is singular.
    """
    n = s.size
    h = (s[n - 1] - s[0]) / (n - 1)
    ch = math.cos(k * h)
    sh = math.sin(k * h)
    m00 = m01 = m02 = m03 = m11 = m12 = m13 = v0 = v1 = 0.0
    a = b = 0.0
    left = 0  # rotations left before the next exact point
    for j in range(n):
        if left == 0:
            a = math.sin(k * s[j])
            b = math.cos(k * s[j])
            left = period - 1
        else:
            a, b = a * ch + b * sh, b * ch - a * sh
            left -= 1
        sn[j] = a
        cs[j] = b
        x = sc[j]
        y = u[j]
        m00 += a * a
        m01 += a * b
        m02 += a
        m03 += a * x
        m11 += b * b
        m12 += b
        m13 += b * x
        v0 += a * y
        v1 += b * y
    if not _solve_normal(m00, m01, m02, m03, m11, m12, m13, v0, v1, n, fixed, 0.0, coef):
        return np.nan
    c0, c1, c2, c3 = coef[0], coef[1], coef[2], coef[3]
    res = 0.0
    for j in range(n):
        r = u[j] - (c0 * sn[j] + c1 * cs[j] + c2 + c3 * sc[j])
        res += r * r
    return res


@njit(cache=True, nogil=True)
def _grid_residuals(s, u, sc, fixed, grid, uniform, res):
    """Residual sums of squares of the fit at every grid wavelength (ridge 1e-12), as
    u.u - coef.(A^T u); False when a normal matrix is singular.

    All wavelengths at once along s, so that the loops over the grid vectorise; for uniform s
    the sines are rotated from the first point (rounding ~n eps), else exact. Both roundings
    (and that of the closed-form residual, ~n eps u.u) only rank the grid.
    """
    n = s.size
    G = grid.size
    h = (s[n - 1] - s[0]) / (n - 1)
    k = np.empty(G)
    ch = np.empty(G)
    sh = np.empty(G)
    a = np.empty(G)
    b = np.empty(G)
    acc = np.zeros((9, G))
    for g in range(G):
        k[g] = 2 * np.pi / grid[g]
        ch[g] = math.cos(k[g] * h)
        sh[g] = math.sin(k[g] * h)
    for j in range(n):
        x = sc[j]
        y = u[j]
        if j == 0 or not uniform:
            for g in range(G):
                a[g] = math.sin(k[g] * s[j])
                b[g] = math.cos(k[g] * s[j])
        else:
            for g in range(G):
                ag = a[g]
                bg = b[g]
                a[g] = ag * ch[g] + bg * sh[g]
                b[g] = bg * ch[g] - ag * sh[g]
        for g in range(G):
            ag = a[g]
            bg = b[g]
            acc[0, g] += ag * ag
            acc[1, g] += ag * bg
            acc[2, g] += ag
            acc[3, g] += ag * x
            acc[4, g] += bg * bg
            acc[5, g] += bg
            acc[6, g] += bg * x
            acc[7, g] += ag * y
            acc[8, g] += bg * y
    coef = np.empty(4)
    for g in range(G):
        c = acc[:, g]
        if not _solve_normal(
            c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7], c[8], n, fixed, 1e-12, coef
        ):
            return False
        res[g] = fixed[4] - (
            coef[0] * c[7] + coef[1] * c[8] + coef[2] * fixed[2] + coef[3] * fixed[3]
        )
    return True


@njit(cache=True, nogil=True)
def undulation_fit(s, u, grid, xatol, out, res):
    """Undulation wavelength and amplitude of u(s) (:func:`chainshape.contour.measure.undulation`).

    The residual of the fit ``u ~ a sin(2 pi s / lam) + b cos(..) + c + e (s - L/2) / L`` on
    the wavelength grid (:func:`_grid_residuals`), then a golden-section search
    (:func:`_golden_section`, to ``xatol``, the tolerance the reference gives SciPy's bounded
    minimiser) between the grid neighbours of the best one, and the fit there.

    Parameters
    ----------
    s : (n,) float64, arc length, um (n >= 8, s[-1] > 0); u : (n,) float64, deflection, um
    grid : (G,) float64, increasing wavelengths, um; xatol : float, absolute tolerance, um
    out : (2,) float64, written: wavelength_um, amplitude_um
    res : (G,) float64, written: the grid residuals, um^2

    Returns
    -------
    bool, False when a normal matrix was singular (then the reference should decide).

    Notes
    -----
    The fits of the minimisation rotate their sines over at most 4 points (uniform s): their
    residuals agree with the reference's least squares to ~1e-15. The minimisers differ
    (golden section here, SciPy's bounded Brent there), both stopped at ``xatol``: the
    wavelengths agree to ~xatol, not to rounding.
    """
    n = s.size
    L = s[n - 1]
    sc = np.empty(n)
    fixed = np.zeros(5)  # sum sc, sum sc^2, sum u, sum sc u, sum u^2
    h = (s[n - 1] - s[0]) / (n - 1)
    dev = 0.0
    for j in range(n):
        x = (s[j] - 0.5 * L) / L
        sc[j] = x
        fixed[0] += x
        fixed[1] += x * x
        fixed[2] += u[j]
        fixed[3] += x * u[j]
        fixed[4] += u[j] * u[j]
        dev = max(dev, abs(s[j] - (s[0] + j * h)))
    # linspace-like arc lengths (the resampled centre lines): sines by rotation
    uniform = dev <= 16 * 2.220446049250313e-16 * max(abs(s[0]), abs(s[n - 1]))
    if not _grid_residuals(s, u, sc, fixed, grid, uniform, res):
        return False
    G = grid.size
    ibest = 0
    for g in range(G):
        if res[g] < res[ibest]:
            ibest = g
    period = 4 if uniform else 1
    sn = np.empty(n)
    cs = np.empty(n)
    coef = np.empty(4)
    a = grid[max(ibest - 1, 0)]
    b = grid[min(ibest + 1, G - 1)]
    if b > a:
        lam = _golden_section(s, u, sc, fixed, sn, cs, coef, a, b, xatol, period)
    else:
        lam = grid[ibest]
    if not lam == lam:
        return False
    f = _sine_fit(s, u, sc, fixed, 2 * np.pi / lam, period, sn, cs, coef)
    if not f == f:
        return False
    out[0] = lam
    out[1] = math.hypot(coef[0], coef[1])
    return True


@njit(cache=True, nogil=True)
def _golden_section(s, u, sc, fixed, sn, cs, coef, a, b, xatol, period):
    """The wavelength in [a, b] of least fit residual by golden-section search (Kiefer 1953:
    the bracket shrinks by 1 / phi per evaluation, keeping the better interior point), until
    the bracket is narrower than 2 ``xatol``; the best point evaluated. NaN where a fit was
    singular. (SciPy's bounded Brent, the reference's, stops at the same tolerance: the two
    minima agree to about ``xatol``.)"""
    g = 0.5 * (math.sqrt(5.0) - 1.0)  # 1 / phi
    c = b - g * (b - a)
    e = a + g * (b - a)
    fc = _sine_fit(s, u, sc, fixed, 2 * np.pi / c, period, sn, cs, coef)
    fe = _sine_fit(s, u, sc, fixed, 2 * np.pi / e, period, sn, cs, coef)
    if not (fc == fc and fe == fe):
        return np.nan
    for _ in range(200):
        if b - a <= 2.0 * xatol:
            break
        if fc <= fe:  # the minimum lies in [a, e]
            b, e, fe = e, c, fc
            c = b - g * (b - a)
            fc = _sine_fit(s, u, sc, fixed, 2 * np.pi / c, period, sn, cs, coef)
            if not fc == fc:
                return np.nan
        else:  # in [c, b]
            a, c, fc = c, e, fe
            e = a + g * (b - a)
            fe = _sine_fit(s, u, sc, fixed, 2 * np.pi / e, period, sn, cs, coef)
            if not fe == fe:
                return np.nan
    return c if fc <= fe else e
