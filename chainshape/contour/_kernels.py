"""Numba kernels of the contour step (private; array-only signatures, preallocated outputs).

Each kernel has a NumPy reference in :mod:`chainshape.contour.centerline` (``_ridge_moments_python``,
``_bead_mean_shift_python``); ``tests/test_contour_kernels.py`` checks that both agree.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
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


@njit(cache=True)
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
    for p in range(m):
        den = 0.0
        su = 0.0
        sv = 0.0
        for a in range(u.size):
            for b in range(v.size):
                w = W[a, b]
                if w == 0.0:
                    continue
                x = P[p, 0] + u[a] * n1[p, 0] + v[b] * n2[p, 0]
                y = P[p, 1] + u[a] * n1[p, 1] + v[b] * n2[p, 1]
                z = P[p, 2] + u[a] * n1[p, 2] + v[b] * n2[p, 2]
                f = _trilinear(
                    img,
                    z / voxel_um[0] - origin_vox[0],
                    y / voxel_um[1] - origin_vox[1],
                    x / voxel_um[2] - origin_vox[2],
                )
                wf = w * f
                den += wf
                su += wf * u[a]
                sv += wf * v[b]
        out[p, 0] = den
        out[p, 1] = su
        out[p, 2] = sv


@njit(cache=True)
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
