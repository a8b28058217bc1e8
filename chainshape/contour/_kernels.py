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

import heapq
import math

import numpy as np
from numba import njit, prange

# --------------------------------------------------------------------------- segmentation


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
    nz, gy, gx = med.shape
    ny = iy.size
    nx = ix.size
    for k in prange(nz):
        row = np.empty(gx, dtype=np.float64)
        for j in range(ny):
            j0 = iy[j]
            j1 = min(j0 + 1, gy - 1)
            for h in range(gx):
                row[h] = (1.0 - ty[j]) * med[k, j0, h] + ty[j] * med[k, j1, h]
            for i in range(nx):
                i0 = ix[i]
                i1 = min(i0 + 1, gx - 1)
                out[k, j, i] = (1.0 - tx[i]) * row[i0] + tx[i] * row[i1]


@njit(cache=True, parallel=True)
def bin_mean(img, b, out):
    """Lateral b x b binning by the mean: ``out[k, j, i]`` = mean of ``img[k, bj:bj+b, bi:bi+b]``.

    img : (nz, ny, nx) float32; out : (nz, ny // b, nx // b) float32, written.
    """
    nz, my, mx = out.shape
    inv = np.float32(1.0 / (b * b))
    for t in prange(nz * my):
        k = t // my
        j = t % my
        for i in range(mx):
            acc = np.float32(0.0)
            for q in range(b):
                for p in range(b):
                    acc += img[k, j * b + q, i * b + p]
            out[k, j, i] = acc * inv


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


@njit(cache=True)
def hysteresis_label26(img, low, high, labels, bbox):
    """26-connected regions of ``img > low`` that hold a voxel ``> high``, numbered 1..n in raster
    order of their first voxel (two-pass union-find).

    Parameters
    ----------
    img : (nz, ny, nx) float32
    low, high : float
    labels : (nz, ny, nx) int32, written (0 = background)
    bbox : (m, 6) int64, m >= the number of regions above ``low`` (e.g. the voxel count + 1);
        rows 0..n-1 written with ``z0, z1, y0, y1, x0, x1`` (half-open) of region i + 1

    Returns
    -------
    n : int, the number of kept regions
    """
    nz, ny, nx = img.shape
    parent = np.empty(bbox.shape[0] + 1, dtype=np.int64)
    parent[0] = 0
    n_prov = 0
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
                if not img[k, j, i] > low:
                    labels[k, j, i] = 0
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
                                    cur = r
                                else:
                                    parent[r] = cur
                if cur == 0:
                    n_prov += 1
                    parent[n_prov] = n_prov
                    cur = n_prov
                labels[k, j, i] = cur
    # which roots reach high
    hit = np.zeros(n_prov + 1, dtype=np.bool_)
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
                lab = labels[k, j, i]
                if lab != 0 and img[k, j, i] > high:
                    hit[_find(parent, lab)] = True
    final = np.zeros(n_prov + 1, dtype=np.int32)
    n = 0
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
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
    return n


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


@njit(cache=True, nogil=True)
def ridge_moments(img, origin_vox, voxel_um, P, n1, n2, u, v, W, out):
    """Weighted intensity moments in the normal plane of each curve point.

    Parameters
    ----------
    img : (nz, ny, nx) float32
    origin_vox : (3,) float64, voxel index (z, y, x) of img[0, 0, 0]
    voxel_um : (3,) float64, (z, y, x) um
    P, n1, n2 : (m, 3) float64, points and unit normals, (x, y, z) um
    u, v : (nu,), (nv,) float64 offsets along n1 and n2, um
    W : (nu, nv) float64 weights
    out : (m, 3) float64, written: sum w f, sum w f u, sum w f v
    """
    m = P.shape[0]
    nz, ny, nx = img.shape
    for p in range(m):
        den = 0.0
        su = 0.0
        sv = 0.0
        z0 = P[p, 2] / voxel_um[0] - origin_vox[0]
        y0 = P[p, 1] / voxel_um[1] - origin_vox[1]
        x0 = P[p, 0] / voxel_um[2] - origin_vox[2]
        az, ay, ax = n1[p, 2] / voxel_um[0], n1[p, 1] / voxel_um[1], n1[p, 0] / voxel_um[2]
        bz, by, bx = n2[p, 2] / voxel_um[0], n2[p, 1] / voxel_um[1], n2[p, 0] / voxel_um[2]
        for a in range(u.size):
            # voxel coordinates (z, y, x) of P + u n1 + v n2, summed in that order
            za = z0 + u[a] * az
            ya = y0 + u[a] * ay
            xa = x0 + u[a] * ax
            for b in range(v.size):
                zz = za + v[b] * bz
                yy = ya + v[b] * by
                xx = xa + v[b] * bx
                wf = W[a, b] * _trilinear_fast(img, zz, yy, xx)
                den += wf
                su += wf * u[a]
                sv += wf * v[b]
        out[p, 0] = den
        out[p, 1] = su
        out[p, 2] = sv


@njit(cache=True, nogil=True)
def bead_mean_shift(
    img_padded, pad, off, voxel_um, d, sl, sz, taper_out, taper_w, n_iter, limits, c
):
    """Gaussian-weighted, laterally tapered mean shift of bead centres (in place).

    Parameters
    ----------
    img_padded : (nz + 2 pz, ny + 2 py, nx + 2 px) float32, zero padded
    pad : (3,) int64
    off : (k, 3) int64 window offsets (z, y, x)
    voxel_um : (3,) float64
    d, sl, sz, taper_out, taper_w : float
        Bead diameter, lateral / axial window sigma (um), taper radius and width (units of d).
    n_iter : int
    limits : (3,) float64, the largest voxel index per axis
    c : (b, 3) float64, centres in voxel coordinates (z, y, x), updated in place
    """
    nb = c.shape[0]
    for q in range(nb):
        for _ in range(n_iter):
            b0 = np.rint(c[q, 0])
            b1 = np.rint(c[q, 1])
            b2 = np.rint(c[q, 2])
            den = 0.0
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            for o in range(off.shape[0]):
                i0 = int(b0) + off[o, 0]
                i1 = int(b1) + off[o, 1]
                i2 = int(b2) + off[o, 2]
                val = img_padded[i0 + pad[0], i1 + pad[1], i2 + pad[2]]
                if val <= 0.0:
                    continue
                dz = (i0 - c[q, 0]) * voxel_um[0]
                dy = (i1 - c[q, 1]) * voxel_um[1]
                dx = (i2 - c[q, 2]) * voxel_um[2]
                r = np.sqrt(dy * dy + dx * dx)
                t = (taper_out * d - r) / (taper_w * d)
                if t <= 0.0:
                    continue
                if t > 1.0:
                    t = 1.0
                w = t * t * np.exp(-(dy * dy + dx * dx) / (2 * sl * sl) - dz * dz / (2 * sz * sz))
                wf = w * val
                den += wf
                s0 += wf * i0
                s1 += wf * i1
                s2 += wf * i2
            if den <= 0.0:
                break
            moved = 0.0
            new = (s0 / den, s1 / den, s2 / den)
            for ax in range(3):
                lim = 0.3 * d / voxel_um[ax]
                step = new[ax] - c[q, ax]
                if step > lim:
                    step = lim
                elif step < -lim:
                    step = -lim
                val2 = c[q, ax] + step
                if val2 < 0.0:
                    val2 = 0.0
                elif val2 > limits[ax]:
                    val2 = limits[ax]
                if abs(val2 - c[q, ax]) > moved:
                    moved = abs(val2 - c[q, ax])
                c[q, ax] = val2
            if moved < 1e-3:
                break


@njit(cache=True, nogil=True)
def geodesic(mask, dt, voxel_um, start, dist, pred):
    """Shortest paths from one voxel through a mask, 26-connected, with step costs
    ``length / (DT_mean**2 + 1e-3)`` (Dijkstra with a binary heap).

    Parameters
    ----------
    mask : (nz, ny, nx) bool
    dt : (nz, ny, nx) float64, distance to the object surface, um (inside the mask)
    voxel_um : (3,) float64, (z, y, x) um
    start : int, flat (raster) index of the source voxel (inside the mask)
    dist : (nz * ny * nx,) float64, written: path cost from ``start`` (inf where unreachable)
    pred : (nz * ny * nx,) int64, written: flat index of the previous voxel (-1 at the source
        and where unreachable)
    """
    nz, ny, nx = mask.shape
    dist[:] = np.inf
    pred[:] = -1
    steps = np.empty(27)
    for dz in range(-1, 2):
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                steps[(dz + 1) * 9 + (dy + 1) * 3 + dx + 1] = np.sqrt(
                    (dz * voxel_um[0]) ** 2 + (dy * voxel_um[1]) ** 2 + (dx * voxel_um[2]) ** 2
                )
    done = np.zeros(nz * ny * nx, dtype=np.bool_)
    dist[start] = 0.0
    heap = [(0.0, start)]
    while len(heap) > 0:
        dcur, f = heapq.heappop(heap)
        if done[f]:
            continue
        done[f] = True
        k = f // (ny * nx)
        j = (f // nx) % ny
        i = f % nx
        for dz in range(-1, 2):
            kk = k + dz
            if kk < 0 or kk >= nz:
                continue
            for dy in range(-1, 2):
                jj = j + dy
                if jj < 0 or jj >= ny:
                    continue
                for dx in range(-1, 2):
                    ii = i + dx
                    if ii < 0 or ii >= nx or (dz == 0 and dy == 0 and dx == 0):
                        continue
                    if not mask[kk, jj, ii]:
                        continue
                    g = (kk * ny + jj) * nx + ii
                    if done[g]:
                        continue
                    dd = 0.5 * (dt[k, j, i] + dt[kk, jj, ii])
                    nd = dcur + steps[(dz + 1) * 9 + (dy + 1) * 3 + dx + 1] / (dd**2 + 1e-3)
                    if nd < dist[g]:
                        dist[g] = nd
                        pred[g] = f
                        heapq.heappush(heap, (nd, g))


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
    for i in range(q.size):
        span = _interval(t, n, q[i])
        _cubic_basis(t, span, q[i], N, left, right)
        for d in range(c):
            s = 0.0
            for a in range(4):
                s += N[a] * coef[span - 3 + a, d]
            out[i, d] = s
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
    img, origin_vox, voxel_um, poly, n_iter, knot_um, step_um, dense_um, u, v, W, lim, is2d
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

    Returns
    -------
    ok : bool
        False where a spline fit declines (fewer than 4 distinct points, singular normal
        equations): the caller runs the reference instead.
    pts : (m, 3) float64, the refined points
    dense : (p, 3) float64, the spline through them, every ~``dense_um``
    """
    pts = _resample_step(poly, step_um)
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
    for i in range(k):
        x = q[i]
        if x <= s[0]:
            px, py, pz = poly[0, 0], poly[0, 1], poly[0, 2]
        elif x >= s[n - 1]:
            px, py, pz = poly[n - 1, 0], poly[n - 1, 1], poly[n - 1, 2]
        else:
            j = _bisect(s, 0, n - 1, x)  # s[j] <= x < s[j + 1] (q runs either way)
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
    maximum on both sides; an empty array for fewer than 3 points).

    img : (nz, ny, nx) float32, the lightly smoothed crop; dense : (n, 3) float64 um.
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
    for p in range(m):
        # voxel coordinates of P + u n1, as in ridge_moments (equal to rounding)
        z0 = P[p, 2] / voxel_um[0] - origin_vox[0]
        y0 = P[p, 1] / voxel_um[1] - origin_vox[1]
        x0 = P[p, 0] / voxel_um[2] - origin_vox[2]
        az, ay, ax = n1[p, 2] / voxel_um[0], n1[p, 1] / voxel_um[1], n1[p, 0] / voxel_um[2]
        pmax = np.float32(-np.inf)
        for a in range(nu):
            prof[a] = np.float32(
                _trilinear_fast(img, z0 + u[a] * az, y0 + u[a] * ay, x0 + u[a] * ax)
            )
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
    vertex nearest to the previous voxel and stops at the first vertex within ``r``.
    """
    nz, ny, nx = mask.shape
    k = line.shape[0]
    n_tested = 0
    n_far = 0
    idx = 0
    j_prev = 0
    for a in range(nz):
        for b in range(ny):
            for c in range(nx):
                if not mask[a, b, c]:
                    continue
                take = idx % stride == 0
                idx += 1
                if not take:
                    continue
                n_tested += 1
                x = (c + origin_vox[2]) * voxel_um[2]
                y = (b + origin_vox[1]) * voxel_um[1]
                z = z_flat if np.isfinite(z_flat) else (a + origin_vox[0]) * voxel_um[0]
                best = np.inf
                j_best = j_prev
                near = False
                # outward from the previous nearest vertex, both ways
                for step in range(k):
                    for sgn in (1, -1):
                        if step == 0 and sgn == -1:
                            continue
                        j = j_prev + sgn * step
                        if j < 0 or j >= k:
                            continue
                        dx = x - line[j, 0]
                        dy = y - line[j, 1]
                        dz = z - line[j, 2]
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 < best:
                            best = d2
                            j_best = j
                        if np.sqrt(d2) <= r:
                            near = True
                            break
                    if near:
                        break
                j_prev = j_best
                if not near:
                    n_far += 1
    return n_far / n_tested if n_tested > 0 else 0.0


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
    the wavelength grid (:func:`_grid_residuals`), then Brent's bounded minimisation (golden
    section and parabolic steps, as SciPy's ``minimize_scalar(method="bounded")`` takes them)
    between the grid neighbours of the best one, and the fit there.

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
    residuals, and so Brent's steps, agree with the reference's least squares to ~1e-15, the
    wavelength and amplitude to ~1e-13 (relative).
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
        lam = _brent_bounded(s, u, sc, fixed, sn, cs, coef, a, b, xatol, period)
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
def _brent_bounded(s, u, sc, fixed, sn, cs, coef, a, b, xatol, period):
    """Brent's minimisation of the fit residual over [a, b] (golden section with parabolic
    interpolation, Forsythe, Malcolm & Moler's fmin), with SciPy's tolerances (sqrt(eps) |x|
    + xatol / 3) and its 500 evaluations at most. Returns the best wavelength (NaN when a fit
    was singular)."""
    sqrt_eps = math.sqrt(2.2e-16)
    gold = 0.5 * (3.0 - math.sqrt(5.0))
    v = a + gold * (b - a)  # third-best point
    w = v  # second best
    x = v  # best
    fx = _sine_fit(s, u, sc, fixed, 2 * np.pi / x, period, sn, cs, coef)
    if not fx == fx:
        return np.nan
    fv = fx
    fw = fx
    step = 0.0  # the step taken, d
    prev = 0.0  # the step before it, e
    nf = 1
    m = 0.5 * (a + b)
    tol1 = sqrt_eps * abs(x) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(x - m) > tol2 - 0.5 * (b - a):
        golden = True
        if abs(prev) > tol1:
            golden = False
            r = (x - w) * (fx - fv)
            q = (x - v) * (fx - fw)
            p = (x - v) * q - (x - w) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r = prev
            prev = step
            if abs(p) < abs(0.5 * q * r) and p > q * (a - x) and p < q * (b - x):
                step = (p + 0.0) / q
                t = x + step
                if (t - a) < tol2 or (b - t) < tol2:
                    sg = np.sign(m - x) + (1.0 if m - x == 0 else 0.0)
                    step = tol1 * sg
            else:
                golden = True
        if golden:
            prev = (a - x) if x >= m else (b - x)
            step = gold * prev
        sg = np.sign(step) + (1.0 if step == 0 else 0.0)
        t = x + sg * max(abs(step), tol1)
        ft = _sine_fit(s, u, sc, fixed, 2 * np.pi / t, period, sn, cs, coef)
        if not ft == ft:
            return np.nan
        nf += 1
        if ft <= fx:
            if t >= x:
                a = x
            else:
                b = x
            v, fv = w, fw
            w, fw = x, fx
            x, fx = t, ft
        else:
            if t < x:
                a = t
            else:
                b = t
            if ft <= fw or w == x:
                v, fv = w, fw
                w, fw = t, ft
            elif ft <= fv or v == x or v == w:
                v, fv = t, ft
        m = 0.5 * (a + b)
        tol1 = sqrt_eps * abs(x) + xatol / 3.0
        tol2 = 2.0 * tol1
        if nf >= 500:
            break
    return x
