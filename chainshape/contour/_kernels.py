"""Numba kernels of the contour step (private; array-only signatures, preallocated outputs).

Each kernel has a NumPy / SciPy reference that ``tests/chainshape/test_contour_kernels.py``
checks it against: in :mod:`chainshape.contour.centerline` (``_ridge_moments_python``,
``_bead_mean_shift_python``, ``_geodesic_python``, ``_lsq_curve(..., "python")`` with SciPy's
``make_lsq_spline``; ``_refine_points``, ``_find_tip`` and ``_lateral_half_width`` with
``engine="python"`` for :func:`refine_ridge`, :func:`find_tip` and
:func:`lateral_half_widths`), :mod:`chainshape.contour.extract` (``_branched(...,
"python")``, a k-d tree, for :func:`far_fraction`) and :mod:`chainshape.contour.segment`
(``_bilinear_python``, ``_bin_python``, ``_gaussian_python``, ``_hysteresis_python``,
``_upsample_python``).

The whole-stack kernels of the segmentation are ``parallel`` (numba threads); the per-object
kernels are serial and release the GIL, so that objects can run in threads (never call a
parallel kernel from those threads: numba's default threading layer is not reentrant).
"""

from __future__ import annotations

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
    vertex nearest to the previous voxel and goes outward both ways until a vertex within ``r``.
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
                near = False
                best = np.inf
                j_best = j_prev
                # two cursors outward from the previous nearest vertex (hi starts on it)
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
                if not near:
                    n_far += 1
    return n_far / n_tested if n_tested > 0 else 0.0


# --------------------------------------------------------------------------- path: object crop,
# distance transform and initial path of the ridge route (the "path" part of issue 14).
# References: distance_inside and object_mask_distance, segment._distance_python (SciPy's
# distance_transform_edt) and segment._labels_window; mark_object and smooth_nearest,
# extract._crop(..., engine="python") and gaussian_separable; medial_path (stride 1),
# centerline._geodesic_python (SciPy's dijkstra); far_fraction, above, a k-d tree.


@njit(cache=True, nogil=True)
def _edt_line(g, m, s, buf):
    """One pass of the exact squared Euclidean distance transform along a line (in place).

    ``g``: squared distances so far (0 on the background, inf on the object before the first
    pass); ``m``: the object's voxels; ``s``: the voxel size along the line, um. Beyond both
    ends of the line lies background. Each object voxel takes the least ``g[p] + ((q - p) s)**2``
    over the voxels between the nearest background voxels on either side (those and everything
    beyond cannot do better), searched outward until ``(k s)**2`` reaches the best value.
    """
    n = g.shape[0]
    for q in range(n):
        buf[q] = g[q]
    for q in range(n):
        if not m[q]:
            continue
        best = buf[q]
        lo_open = True
        hi_open = True
        k = 1
        while lo_open or hi_open:
            dk = k * s
            d2 = dk * dk
            if d2 >= best:
                break
            if lo_open:
                p = q - k
                if p < 0 or not m[p]:
                    best = d2  # background: g = 0 (d2 < best here)
                    lo_open = False
                else:
                    c = buf[p] + d2
                    if c < best:
                        best = c
            if hi_open:
                p = q + k
                if p >= n or not m[p]:
                    if d2 < best:
                        best = d2
                    hi_open = False
                else:
                    c = buf[p] + d2
                    if c < best:
                        best = c
            k += 1
        g[q] = best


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
    each a search within the runs of object voxels of a line; the squares are summed in the
    order z, y, x, as SciPy sums the components of its feature transform.
    """
    nz, ny, nx = mask.shape
    if pad_z:
        # the first pass, along z (short lines, many of them): the squared distance to the
        # nearest background voxel of the column, as _edt_line gives it from inf inside
        sz = voxel_um[0]
        for k in range(nz):
            for j in range(ny):
                for i in range(nx):
                    if not mask[k, j, i]:
                        dt[k, j, i] = 0.0
                        continue
                    step = 1
                    while True:
                        lo = k - step
                        hi = k + step
                        if lo < 0 or not mask[lo, j, i] or hi >= nz or not mask[hi, j, i]:
                            dk = step * sz
                            dt[k, j, i] = dk * dk
                            break
                        step += 1
    else:
        for k in range(nz):
            for j in range(ny):
                for i in range(nx):
                    dt[k, j, i] = np.inf if mask[k, j, i] else 0.0
    buf = np.empty(ny)
    for k in range(nz):
        for i in range(nx):
            _edt_line(dt[k, :, i], mask[k, :, i], voxel_um[1], buf)
    buf = np.empty(nx)
    for k in range(nz):
        for j in range(ny):
            _edt_line(dt[k, j, :], mask[k, j, :], voxel_um[2], buf)
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
                if mask[k, j, i]:
                    dt[k, j, i] = np.sqrt(dt[k, j, i])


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
            row = labels[z0 + k, min((y0 + j) // b, labels.shape[1] - 1)]
            for i in range(bx):
                mask[k, j, i] = row[ii[i]] == label
    distance_inside(mask, voxel_um, pad_z, dt)


@njit(cache=True, nogil=True)
def _binned_index(x0, n, b, m):
    """Column of the b-binned grid (of m columns, the last one repeated) of full-grid columns
    x0 .. x0 + n - 1."""
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = min((x0 + i) // b, m - 1)
    return out


@njit(cache=True, nogil=True)
def mark_object(labels, b, z0, y0, x0, label, img, mask):
    """In a box of the full grid: zero the voxels of the other objects in ``img`` and mark the
    object's voxels in ``mask``, from labels on a laterally b x b binned grid (edge rows /
    columns repeated).

    labels : (nz, my, mx) int32, the binned grid's labels; b : int; z0, y0, x0 : int, the box's
    first voxel on the full grid; label : int; img : (bz, by, bx) float32, a copy of the box of
    the residual, changed in place; mask : (bz, by, bx) bool, all False on entry, written.
    Lines of the box without any labelled voxel are skipped.
    """
    bz, by, bx = img.shape
    my, mx = labels.shape[1], labels.shape[2]
    ii = _binned_index(x0, bx, b, mx)
    c0, c1 = ii[0], ii[bx - 1] + 1
    for k in range(bz):
        for j in range(by):
            row = labels[z0 + k, min((y0 + j) // b, my - 1)]
            empty = True
            for c in range(c0, c1):
                if row[c] != 0:
                    empty = False
                    break
            if empty:
                continue
            for i in range(bx):
                lab = row[ii[i]]
                if lab == label:
                    mask[k, j, i] = True
                elif lab != 0:
                    img[k, j, i] = 0.0


@njit(cache=True, nogil=True)
def _dijkstra_csr(indptr, nbr, wt, start, dist, pred, hnode, hkey, pos, done):
    """Shortest paths from node ``start`` of a graph in CSR form (Dijkstra with an indexed
    binary heap; of equal costs the lower node number first).

    indptr : (n + 1,) int64; nbr : (m,) int64, the neighbours of node a in
    ``nbr[indptr[a]:indptr[a + 1]]``; wt : (m,) float64, their step costs (>= 0); dist :
    (n,) float64, written: cost from ``start`` (inf where unreached); pred : (n,) int64, written:
    the previous node (-1 at the source and where unreached); hnode, pos : (n,) int64, hkey :
    (n,) float64 and done : (n,) bool, work arrays (the heap's nodes and their costs).
    """
    n = indptr.size - 1
    for a in range(n):
        dist[a] = np.inf
        pred[a] = -1
        pos[a] = -1
        done[a] = False
    dist[start] = 0.0
    hnode[0] = start
    hkey[0] = 0.0
    pos[start] = 0
    size = 1
    while size > 0:
        f = hnode[0]
        size -= 1
        pos[f] = -1
        if size > 0:
            # the last entry down from the root
            node = hnode[size]
            dn = hkey[size]
            h = 0
            while True:
                c = 2 * h + 1
                if c >= size:
                    break
                hc = hnode[c]
                dc = hkey[c]
                if c + 1 < size:
                    d2 = hkey[c + 1]
                    if d2 < dc or (d2 == dc and hnode[c + 1] < hc):
                        c += 1
                        hc = hnode[c]
                        dc = d2
                if not (dc < dn or (dc == dn and hc < node)):
                    break
                hnode[h] = hc
                hkey[h] = dc
                pos[hc] = h
                h = c
            hnode[h] = node
            hkey[h] = dn
            pos[node] = h
        done[f] = True
        dcur = dist[f]
        for e in range(indptr[f], indptr[f + 1]):
            g = nbr[e]
            if done[g]:
                continue
            nd = dcur + wt[e]
            if nd < dist[g]:
                dist[g] = nd
                pred[g] = f
                # a new entry at the end, or a lower cost: up towards the root
                h = pos[g]
                if h < 0:
                    h = size
                    size += 1
                while h > 0:
                    parent = (h - 1) // 2
                    dp = hkey[parent]
                    if not (nd < dp or (nd == dp and g < hnode[parent])):
                        break
                    hnode[h] = hnode[parent]
                    hkey[h] = dp
                    pos[hnode[h]] = h
                    h = parent
                hnode[h] = g
                hkey[h] = nd
                pos[g] = h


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
    the first voxel in raster order) and searched twice by :func:`_dijkstra_csr`. With stride
    1 it is the 26-connected voxel graph of :func:`chainshape.contour.centerline._geodesic_python`
    (the reference).
    """
    nz, ny, nx = mask.shape
    sz, sy, sx = stride[0], stride[1], stride[2]
    # first sub-lattice index along each axis
    k0 = (-origin[0]) % sz
    j0 = (-origin[1]) % sy
    i0 = (-origin[2]) % sx
    n = 0
    for k in range(k0, nz, sz):
        for j in range(j0, ny, sy):
            for i in range(i0, nx, sx):
                if mask[k, j, i]:
                    n += 1
    if n == 0:
        return 0
    flat = np.empty(n, dtype=np.int64)
    node = np.full(nz * ny * nx, -1, dtype=np.int64)
    q = 0
    start = 0
    top = -np.inf
    for k in range(k0, nz, sz):
        for j in range(j0, ny, sy):
            for i in range(i0, nx, sx):
                if mask[k, j, i]:
                    f = (k * ny + j) * nx + i
                    flat[q] = f
                    node[f] = q
                    if dt[k, j, i] > top:
                        top = dt[k, j, i]
                        start = q
                    q += 1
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
    # offset), other than its ends: such a step is taken only where they lie in the mask
    half = np.zeros((27, 8, 3), dtype=np.int64)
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
                                n_half[o] += 1
    # CSR graph: the 26-neighbours in the mask (z, y, x offsets from -1 to 1) and step costs
    indptr = np.empty(n + 1, dtype=np.int64)
    nbr = np.empty(26 * n, dtype=np.int64)
    wt = np.empty(26 * n)
    e = 0
    for a in range(n):
        indptr[a] = e
        f = flat[a]
        k = f // (ny * nx)
        j = (f // nx) % ny
        i = f % nx
        da = dt[k, j, i]
        for dz in range(-1, 2):
            kk = k + dz * sz
            if kk < 0 or kk >= nz:
                continue
            for dy in range(-1, 2):
                jj = j + dy * sy
                if jj < 0 or jj >= ny:
                    continue
                for dx in range(-1, 2):
                    ii = i + dx * sx
                    if ii < 0 or ii >= nx or (dz == 0 and dy == 0 and dx == 0):
                        continue
                    if not mask[kk, jj, ii]:
                        continue
                    o = (dz + 1) * 9 + (dy + 1) * 3 + dx + 1
                    ok = True
                    for h in range(n_half[o]):
                        if not mask[k + half[o, h, 0], j + half[o, h, 1], i + half[o, h, 2]]:
                            ok = False
                            break
                    if not ok:
                        continue
                    dd = 0.5 * (da + dt[kk, jj, ii])
                    nbr[e] = node[(kk * ny + jj) * nx + ii]
                    wt[e] = steps[o] / (dd**2 + 1e-3)
                    e += 1
    indptr[n] = e
    dist = np.empty(n)
    pred = np.empty(n, dtype=np.int64)
    hnode = np.empty(n, dtype=np.int64)
    hkey = np.empty(n)
    pos = np.empty(n, dtype=np.int64)
    done = np.empty(n, dtype=np.bool_)
    ends = np.empty(2, dtype=np.int64)
    for r in range(2):
        _dijkstra_csr(indptr, nbr, wt, start, dist, pred, hnode, hkey, pos, done)
        far = start
        best = -1.0
        for a in range(n):
            if not np.isfinite(dist[a]):
                if sz * sy * sx > 1:
                    return -1
                continue
            if dist[a] > best:
                best = dist[a]
                far = a
        ends[r] = far
        start = far
    a, b = ends[0], ends[1]
    m = 0
    g = b
    path[m] = flat[g]
    m += 1
    while g != a and pred[g] >= 0:
        g = pred[g]
        path[m] = flat[g]
        m += 1
    path[:m] = path[:m][::-1].copy()
    return m


@njit(cache=True, nogil=True)
def _smooth_pass(src, w, axis, dst, line, acc, plane):
    """One pass of :func:`smooth_nearest` along ``axis`` (1 or 2: ``dst`` may be ``src``): the
    sums of :func:`_correlate_x` and :func:`_correlate_zy` (edges extended), term by term in the
    same order, with preallocated work arrays ``line`` (at least nx + 2 r float64), ``acc`` (nx
    float64) and ``plane`` ((ny, nx) float32, a copy of each source plane along y)."""
    nz, ny, nx = src.shape
    r = (w.size - 1) // 2
    if axis == 2:
        for k in range(nz):
            for j in range(ny):
                s = src[k, j]
                d = dst[k, j]
                for q in range(nx):
                    line[q + r] = s[q]
                for q in range(r):
                    line[q] = line[r]
                    line[nx + r + q] = line[nx + r - 1]
                wr = w[r]
                for q in range(nx):
                    acc[q] = line[q + r] * wr
                for m in range(r, 0, -1):
                    wm = w[r - m]
                    a = line[r - m : r - m + nx]
                    b = line[r + m : r + m + nx]
                    for q in range(nx):
                        acc[q] += (a[q] + b[q]) * wm
                for q in range(nx):
                    d[q] = acc[q]
        return
    if axis == 1:
        for k in range(nz):
            plane[:, :] = src[k]
            for j in range(ny):
                for i in range(nx):
                    acc[i] = np.float64(plane[j, i]) * w[r]
                for m in range(r, 0, -1):
                    lo = plane[max(j - m, 0)]
                    hi = plane[min(j + m, ny - 1)]
                    wm = w[r - m]
                    for i in range(nx):
                        acc[i] += (np.float64(lo[i]) + np.float64(hi[i])) * wm
                for i in range(nx):
                    dst[k, j, i] = acc[i]
        return
    for k in range(nz):
        for j in range(ny):
            for i in range(nx):
                acc[i] = np.float64(src[k, j, i]) * w[r]
            for m in range(r, 0, -1):
                lo = max(k - m, 0)
                hi = min(k + m, nz - 1)
                wm = w[r - m]
                for i in range(nx):
                    acc[i] += (np.float64(src[lo, j, i]) + np.float64(src[hi, j, i])) * wm
            for i in range(nx):
                dst[k, j, i] = acc[i]


@njit(cache=True, nogil=True)
def smooth_nearest(img, wz, wy, wx, out):
    """Separable Gaussian of a float32 crop, edges extended (SciPy ``mode="nearest"``): the
    values of :func:`gaussian_separable` (serial), with no per-line allocations and the passes
    after the first in place.

    img : (nz, ny, nx) float32; wz, wy, wx : (2 r + 1,) float64 weights, an empty array to skip
    an axis; out : (nz, ny, nx) float32, written. Each pass rounds to float32.
    """
    nz, ny, nx = img.shape
    r_max = max(wz.size, wy.size, wx.size)
    line = np.empty(nx + r_max)
    acc = np.empty(nx)
    plane = np.empty((ny, nx), dtype=np.float32)
    if wz.size == 0:
        out[...] = img  # the y and x passes work in place
    for axis in range(3):
        w = wz if axis == 0 else (wy if axis == 1 else wx)
        if w.size == 0:
            continue
        _smooth_pass(img if axis == 0 else out, w, axis, out, line, acc, plane)
