"""Numba kernels of the MD step (private; array-only signatures, outputs preallocated).

The mesh is structured, so the bulk uses neighbour index offsets (``mesh.OFFSETS_EVEN/ODD``)
instead of neighbour lists, and every site computes its own force by *gathering* from its
neighbours (no scattered writes, so ``prange`` over rows is race-free). One step is

1. :func:`pass_angles` (parallel over rows, all sites): for each site s and direction k the
   angle coefficient ``c[s, k] = dV/dtheta`` of the angle between springs k and k + 1 at s and,
   for k < 3, the bond coefficient ``g[s, k] = (-dV/dr) / r`` of the bond to neighbour k;
2. :func:`pass_forces` (parallel over rows, interior sites): the force on s is
   ``sum_k g_k e_k + A_k (e_ky, -e_kx) / r_k^2`` with ``e_k = r_s - r_{n_k}`` and
   ``A_k = c[n, k' - 1] - c[n, k'] + c[s, k - 1] - c[s, k]``, ``k' = (k + 3) % 6`` (the four
   angles that contain the bond s-n_k: two at n_k with s as an end, two at s); free sites are then
   advanced (Langevin leapfrog form of the velocity Verlet) into a second position buffer,
   virtual sites' forces are stored for
3. :func:`step_bodies` (serial, small): force and torque on each body from its 7 sites, dipole
   and WCA between bodies, Langevin update, new virtual-site positions.

The random stream is counter based: the uniform number for degree of freedom q at step n is a
splitmix64 hash of (seed, n, q), independent of threads and chunking, so runs are reproducible and
restartable bit for bit. Noise is uniform with the variance of (S24), ``<F_r^2> = 2 gamma kT /
dt`` (as ESPResSo does).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# error codes written into err_code
ERR_NONE, ERR_BOND, ERR_ANGLE, ERR_NAN = 0, 1, 2, 3

_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_GOLD = np.uint64(0x9E3779B97F4A7C15)
_S30 = np.uint64(30)
_S27 = np.uint64(27)
_S31 = np.uint64(31)
_S11 = np.uint64(11)
_INV53 = 1.0 / 9007199254740992.0


@njit(cache=True, inline="always")
def _mix(z):
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True, inline="always")
def uniform01(seed_key, step, q):
    """Uniform in [0, 1) for (seed_key, step, q); seed_key = _mix(uint64(seed))."""
    z = _mix(seed_key ^ _mix(np.uint64(step) * _GOLD + np.uint64(q)))
    return np.float64(z >> _S11) * _INV53


@njit(cache=True)
def seed_key_of(seed):
    return _mix(np.uint64(seed) + _GOLD)


@njit(cache=True)
def uniform_block(seed, step, q0, n, out):
    """out[i] = uniform01(seed, step, q0 + i) (test helper)."""
    key = seed_key_of(seed)
    for i in range(n):
        out[i] = uniform01(key, step, q0 + i)


_TAN_PI_12 = 2.0 - math.sqrt(3.0)
_SQRT3 = math.sqrt(3.0)
# atan(u) = u P(u^2) on |u| <= tan(pi/12) = 0.268: P of degree 7, least squares on 400
# Chebyshev nodes (near-minimax; close to the Taylor series 1, -1/3, 1/5, ...): largest error
# 4e-16 rad against numpy.arctan on 2e5 points (tested in test_sim_forces)
_ATAN_C = np.array(
    [
        0.9999999999999994,
        -0.3333333333315465,
        0.19999999947869074,
        -0.14285708454788967,
        0.11110789861056211,
        -0.09081247868513616,
        0.07529677057074881,
        -0.05204289194327127,
    ]
)
_ATAN_N = 8


@njit(cache=True, inline="always")
def fast_atan2(y, x):
    """atan2(y, x) to ~1 ulp without libm: octant reduction, the identity
    atan t = pi/6 + atan((sqrt3 t - 1) / (t + sqrt3)) for t > tan(pi/12), and a polynomial."""
    ax = abs(x)
    ay = abs(y)
    swap = ay > ax
    if swap:
        num = ax
        den = ay
    else:
        num = ay
        den = ax
    if den == 0.0:
        return math.atan2(y, x)
    if num > _TAN_PI_12 * den:
        u = (_SQRT3 * num - den) / (num + _SQRT3 * den)
        off = math.pi / 6.0
    else:
        u = num / den
        off = 0.0
    u2 = u * u
    c = _ATAN_C
    p = c[_ATAN_N - 1]
    for n in range(_ATAN_N - 2, -1, -1):
        p = p * u2 + c[n]
    r = off + u * p
    if swap:
        r = math.pi / 2.0 - r
    if x < 0.0:
        r = math.pi - r
    return math.copysign(r, y)


@njit(cache=True)
def fast_atan2_array(y, x, out):
    """out[i] = fast_atan2(y[i], x[i]) (test helper)."""
    for i in range(y.size):
        out[i] = fast_atan2(y[i], x[i])


@njit(cache=True, inline="always")
def _fene_coef(x, p0, p1, p2, p3, tab, x_first, inv_h, n, analytic):
    """-dV/dx of (S22) at x (parameters K, x0, xmin, xmax or a table); NaN if past a limit."""
    if analytic:
        dx = x - p1
        if dx < 0.0:
            d = p1 - p2
        else:
            d = p3 - p1
        q = dx / d
        if not (q * q < 1.0):
            return np.nan
        return -p0 * dx / (1.0 - q * q)
    t = (x - x_first) * inv_h
    if not (t >= 0.0 and t < n - 1):
        return np.nan
    k = int(t)
    f = t - k
    return tab[k] + f * (tab[k + 1] - tab[k])


@njit(cache=True, inline="always")
def _fene_energy(x, p0, p1, p2, p3, tab, x_first, inv_h, n, analytic):
    if analytic:
        dx = x - p1
        if dx < 0.0:
            d = p1 - p2
        else:
            d = p3 - p1
        q = dx / d
        if not (q * q < 1.0):
            return np.inf
        return -0.5 * p0 * d * d * math.log1p(-q * q)
    t = (x - x_first) * inv_h
    if not (t >= 0.0 and t < n - 1):
        return np.inf
    k = int(t)
    f = t - k
    return tab[k] + f * (tab[k + 1] - tab[k])


@njit(cache=True, inline="always")
def _atan2_branchless(y, x):
    """fast_atan2 written with selects only, so that loops over it vectorise (SIMD)."""
    ax = abs(x)
    ay = abs(y)
    mx = max(ax, ay)
    mn = min(ax, ay)
    big = mn > _TAN_PI_12 * mx
    num = _SQRT3 * mn - mx if big else mn
    den = mn + _SQRT3 * mx if big else mx
    u = num / den
    u2 = u * u
    p = _ATAN_C[_ATAN_N - 1]
    for n in range(_ATAN_N - 2, -1, -1):
        p = p * u2 + _ATAN_C[n]
    r = u * p + (math.pi / 6.0 if big else 0.0)
    r = math.pi / 2.0 - r if ay > ax else r
    r = math.pi - r if x < 0.0 else r
    return math.copysign(r, y)


@njit(cache=True)
def _angle_row(
    x,
    j,
    nx,
    ny,
    neighbors,
    offsets,
    dir_kind,
    bparams,
    btab_f,
    bx0,
    binvh,
    aparams,
    atab_f,
    ax0,
    ainvh,
    analytic,
    crow,
    grow,
    irow,
    err_code,
    err_site,
    err_val,
    eslot,
    ux,
    uy,
    ok,
    cr,
    dp,
):
    """Pass 1 for row j: crow (nx, 6) = dV/dtheta of angle (k, k+1), grow (nx, 3) = -V'(r)/r,
    irow (nx, 6) = 1 / r_k^2 of the bond to neighbour k (1 where there is none).
    ux, uy, ok, cr, dp: scratch arrays of length 6 nx (preallocated by the caller).

    Staged over the whole row (bond vectors, then cross/dot products, then the arctangents and
    square roots in flat loops that vectorise, then the table look-ups).
    """
    nt = btab_f.shape[1]
    na = atab_f.shape[0]
    ak, a0, amin, amax = aparams[0], aparams[1], aparams[2], aparams[3]
    m = nx * 6  # ux, uy, ok, cr, dp: scratch arrays of length >= 6 nx
    par = j & 1
    interior_row = j > 0 and j < ny - 1
    base = j * nx
    for i in range(nx):
        s = base + i
        xs = x[s, 0]
        ys = x[s, 1]
        interior = interior_row and i > 0 and i < nx - 1
        for k in range(6):
            if interior:
                nb = s + offsets[par, k]
            else:
                nb = neighbors[s, k]
            q = 6 * i + k
            if nb >= 0:
                ux[q] = x[nb, 0] - xs
                uy[q] = x[nb, 1] - ys
                ok[q] = True
            else:
                ux[q] = 1.0
                uy[q] = 0.0
                ok[q] = False
    for i in range(nx):
        for k in range(6):
            q = 6 * i + k
            q1 = q + 1 if k < 5 else q - 5
            cr[q] = ux[q] * uy[q1] - uy[q] * ux[q1]
            dp[q] = ux[q] * ux[q1] + uy[q] * uy[q1]
    for q in range(m):  # vectorised: theta overwrites cr
        cr[q] = _atan2_branchless(cr[q], dp[q])
    for i in range(nx):  # vectorised: 1 / r^2 for the gather
        for k in range(6):
            q = 6 * i + k
            irow[i, k] = 1.0 / (ux[q] * ux[q] + uy[q] * uy[q])
    for i in range(nx):  # bond lengths, directions 0..2, into dp
        for k in range(3):
            q = 6 * i + k
            dp[q] = math.sqrt(ux[q] * ux[q] + uy[q] * uy[q])
    for i in range(nx):
        s = base + i
        for k in range(3):
            q = 6 * i + k
            if ok[q]:
                r = dp[q]
                kind = dir_kind[s, k]
                f = _fene_coef(
                    r,
                    bparams[kind, 0],
                    bparams[kind, 1],
                    bparams[kind, 2],
                    bparams[kind, 3],
                    btab_f[kind],
                    bx0[kind],
                    binvh[kind],
                    nt,
                    analytic,
                )
                if not (f == f):
                    err_code[eslot] = ERR_BOND
                    err_site[eslot] = s
                    err_val[eslot] = r
                    f = 0.0
                grow[i, k] = f / r
            else:
                grow[i, k] = 0.0
        for k in range(6):
            q = 6 * i + k
            q1 = q + 1 if k < 5 else q - 5
            if ok[q] and ok[q1]:
                th = cr[q]
                f = _fene_coef(th, ak, a0, amin, amax, atab_f, ax0, ainvh, na, analytic)
                if not (f == f):
                    err_code[eslot] = ERR_ANGLE
                    err_site[eslot] = s
                    err_val[eslot] = th
                    f = 0.0
                crow[i, k] = -f
            else:
                crow[i, k] = 0.0


@njit(cache=True, parallel=True)
def pass_angles(
    x,
    nx,
    ny,
    neighbors,
    offsets,
    dir_kind,
    bparams,
    btab_f,
    bx0,
    binvh,
    aparams,
    atab_f,
    ax0,
    ainvh,
    analytic,
    c,
    g,
    err_code,
    err_site,
    err_val,
):
    """Angle coefficients c (n_sites, 6) = dV/dtheta and bond coefficients g (n_sites, 3)
    (two-pass form, kept as the reference of the fused :func:`step_mesh`)."""
    for j in prange(ny):
        _angle_row(
            x,
            j,
            nx,
            ny,
            neighbors,
            offsets,
            dir_kind,
            bparams,
            btab_f,
            bx0,
            binvh,
            aparams,
            atab_f,
            ax0,
            ainvh,
            analytic,
            c[j * nx : (j + 1) * nx],
            g[j * nx : (j + 1) * nx],
            np.empty((nx, 6)),
            err_code,
            err_site,
            err_val,
            j,
            np.empty(6 * nx),
            np.empty(6 * nx),
            np.empty(6 * nx, dtype=np.bool_),
            np.empty(6 * nx),
            np.empty(6 * nx),
        )


# neighbour (column, row) steps per direction k for even / odd rows (see mesh.py)
_DI = np.array([[1, 0, -1, -1, -1, 0], [1, 1, 0, -1, 0, 1]], dtype=np.int64)
_DJ = np.array([0, 1, 1, 0, -1, -1], dtype=np.int64)


@njit(cache=True, parallel=True)
def step_mesh(
    x,
    x_new,
    v,
    v_new,
    nx,
    ny,
    neighbors,
    offsets,
    site_type,
    dir_kind,
    bparams,
    btab_f,
    bx0,
    binvh,
    aparams,
    atab_f,
    ax0,
    ainvh,
    analytic,
    f_virtual,
    dt,
    inv_mass,
    gamma,
    noise_amp,
    seed_key,
    step,
    want_ke,
    ke_rows,
    block_rows,
    err_code,
    err_site,
    err_val,
):
    """One fused mesh step: per block of rows, pass 1 into a rolling 3-row buffer, then the
    gather and the Langevin update of each interior site (x -> x_new, v in place); virtual sites'
    forces go to f_virtual. Each block recomputes the pass-1 rows just outside it, so blocks are
    independent (no shared writes). ke_rows[block] gets sum(v_n^2) when want_ke."""
    n_int = ny - 2
    nblocks = (n_int + block_rows - 1) // block_rows
    for blk in prange(nblocks):
        j0 = 1 + blk * block_rows
        j1 = min(j0 + block_rows, ny - 1)
        cb = np.empty((3, nx, 6))
        gb = np.empty((3, nx, 3))
        ib = np.empty((3, nx, 6))
        sux = np.empty(6 * nx)
        suy = np.empty(6 * nx)
        sok = np.empty(6 * nx, dtype=np.bool_)
        scr = np.empty(6 * nx)
        sdp = np.empty(6 * nx)
        for jj in (j0 - 1, j0):
            _angle_row(
                x,
                jj,
                nx,
                ny,
                neighbors,
                offsets,
                dir_kind,
                bparams,
                btab_f,
                bx0,
                binvh,
                aparams,
                atab_f,
                ax0,
                ainvh,
                analytic,
                cb[jj % 3],
                gb[jj % 3],
                ib[jj % 3],
                err_code,
                err_site,
                err_val,
                blk,
                sux,
                suy,
                sok,
                scr,
                sdp,
            )
        ke = 0.0
        for j in range(j0, j1):
            _angle_row(
                x,
                j + 1,
                nx,
                ny,
                neighbors,
                offsets,
                dir_kind,
                bparams,
                btab_f,
                bx0,
                binvh,
                aparams,
                atab_f,
                ax0,
                ainvh,
                analytic,
                cb[(j + 1) % 3],
                gb[(j + 1) % 3],
                ib[(j + 1) % 3],
                err_code,
                err_site,
                err_val,
                blk,
                sux,
                suy,
                sok,
                scr,
                sdp,
            )
            par = j & 1
            s0 = j % 3
            sp = (j + 1) % 3
            sm = (j + 2) % 3  # (j - 1) % 3
            cs = cb[s0]
            gs = gb[s0]
            iv = ib[s0]
            for i in range(1, nx - 1):
                s = j * nx + i
                st = site_type[s]
                if st == 1:
                    continue
                xs = x[s, 0]
                ys = x[s, 1]
                fx = 0.0
                fy = 0.0
                for k in range(6):
                    nb = s + offsets[par, k]
                    ni = i + _DI[par, k]
                    if k == 0 or k == 3:
                        sl = s0
                    elif k < 3:
                        sl = sp
                    else:
                        sl = sm
                    ex = xs - x[nb, 0]
                    ey = ys - x[nb, 1]
                    kp = k + 3 if k < 3 else k - 3
                    kpm = kp - 1 if kp > 0 else 5
                    km = k - 1 if k > 0 else 5
                    if k < 3:
                        gk = gs[i, k]
                    else:
                        gk = gb[sl, ni, kp]
                    a = (cb[sl, ni, kpm] - cb[sl, ni, kp] + cs[i, km] - cs[i, k]) * iv[i, k]
                    fx += gk * ex + a * ey
                    fy += gk * ey - a * ex
                if st == 2:
                    f_virtual[s, 0] = fx
                    f_virtual[s, 1] = fy
                    continue
                vx = v[s, 0]
                vy = v[s, 1]
                q = 2 * s
                fx += -gamma * vx + noise_amp * (uniform01(seed_key, step, q) - 0.5)
                fy += -gamma * vy + noise_amp * (uniform01(seed_key, step, q + 1) - 0.5)
                if want_ke:
                    hx = vx + 0.5 * dt * inv_mass * fx
                    hy = vy + 0.5 * dt * inv_mass * fy
                    ke += hx * hx + hy * hy
                vx += dt * inv_mass * fx
                vy += dt * inv_mass * fy
                v_new[s, 0] = vx
                v_new[s, 1] = vy
                x_new[s, 0] = xs + dt * vx
                x_new[s, 1] = ys + dt * vy
        ke_rows[blk] = ke


@njit(cache=True, inline="always")
def _site_force(x, s, par, offsets, c, g):
    xs = x[s, 0]
    ys = x[s, 1]
    fx = 0.0
    fy = 0.0
    for k in range(6):
        nb = s + offsets[par, k]
        ex = xs - x[nb, 0]
        ey = ys - x[nb, 1]
        r2 = ex * ex + ey * ey
        kp = k + 3 if k < 3 else k - 3
        kpm = kp - 1 if kp > 0 else 5
        km = k - 1 if k > 0 else 5
        if k < 3:
            gk = g[s, k]
        else:
            gk = g[nb, kp]
        a = (c[nb, kpm] - c[nb, kp] + c[s, km] - c[s, k]) / r2
        fx += gk * ex + a * ey
        fy += gk * ey - a * ex
    return fx, fy


@njit(cache=True, parallel=True)
def pass_forces(
    x,
    x_new,
    v,
    nx,
    ny,
    offsets,
    site_type,
    c,
    g,
    f_virtual,
    dt,
    inv_mass,
    gamma,
    noise_amp,
    seed_key,
    step,
    want_ke,
    ke_rows,
):
    """Forces on interior sites; advance free sites (x -> x_new, v in place); store virtual."""
    for j in prange(1, ny - 1):
        par = j & 1
        ke = 0.0
        for i in range(1, nx - 1):
            s = j * nx + i
            st = site_type[s]
            if st == 1:
                continue
            fx, fy = _site_force(x, s, par, offsets, c, g)
            if st == 2:
                f_virtual[s, 0] = fx
                f_virtual[s, 1] = fy
                continue
            vx = v[s, 0]
            vy = v[s, 1]
            q = 2 * s
            fx += -gamma * vx + noise_amp * (uniform01(seed_key, step, q) - 0.5)
            fy += -gamma * vy + noise_amp * (uniform01(seed_key, step, q + 1) - 0.5)
            if want_ke:
                hx = vx + 0.5 * dt * inv_mass * fx
                hy = vy + 0.5 * dt * inv_mass * fy
                ke += hx * hx + hy * hy
            vx += dt * inv_mass * fx
            vy += dt * inv_mass * fy
            v[s, 0] = vx
            v[s, 1] = vy
            x_new[s, 0] = x[s, 0] + dt * vx
            x_new[s, 1] = x[s, 1] + dt * vy
        ke_rows[j] = ke


@njit(cache=True)
def body_pair_forces(bpos, u0, d, field_angle, eps, sigma, bf):
    """Add dipole (S6) and WCA (S21) forces between bodies to bf; return (E_dipole, E_wca)."""
    nb = bpos.shape[0]
    ex = math.cos(field_angle)
    ey = math.sin(field_angle)
    d3 = d * d * d
    rc2 = 2.0 ** (1.0 / 3.0) * sigma * sigma
    e_dd = 0.0
    e_wca = 0.0
    for i in range(nb):
        for j in range(i + 1, nb):
            rx = bpos[i, 0] - bpos[j, 0]
            ry = bpos[i, 1] - bpos[j, 1]
            r2 = rx * rx + ry * ry
            fx = 0.0
            fy = 0.0
            if u0 != 0.0:
                r = math.sqrt(r2)
                r5 = r2 * r2 * r
                er = rx * ex + ry * ey
                e_dd += u0 * d3 * (1.0 / (r2 * r) - 3.0 * er * er / r5)
                cr = u0 * d3 * (-3.0 / r5 + 15.0 * er * er / (r5 * r2))
                ce = u0 * d3 * (-6.0 * er / r5)
                fx -= cr * rx + ce * ex
                fy -= cr * ry + ce * ey
            if r2 < rc2:
                s2 = sigma * sigma / r2
                s6 = s2 * s2 * s2
                e_wca += 4.0 * eps * (s6 * s6 - s6 + 0.25)
                fr = 24.0 * eps * (2.0 * s6 * s6 - s6) / r2
                fx += fr * rx
                fy += fr * ry
            bf[i, 0] += fx
            bf[i, 1] += fy
            bf[j, 0] -= fx
            bf[j, 1] -= fy
    return e_dd, e_wca


@njit(cache=True)
def step_bodies(
    x,
    x_new,
    f_virtual,
    body_sites,
    body_offsets,
    bpos,
    bphi,
    bvel,
    bomega,
    u0,
    d,
    field_angle,
    eps,
    sigma,
    dt,
    mass,
    inertia,
    gamma,
    noise_amp,
    noise_amp_rot,
    seed_key,
    step,
    q0,
    bf,
    btq,
    want_ke,
):
    """Advance the rigid bodies one step; write their virtual sites into x_new; return body KE."""
    nb = bpos.shape[0]
    for b in range(nb):
        fx = 0.0
        fy = 0.0
        tq = 0.0
        for m in range(7):
            s = body_sites[b, m]
            sx = f_virtual[s, 0]
            sy = f_virtual[s, 1]
            fx += sx
            fy += sy
            tq += (x[s, 0] - bpos[b, 0]) * sy - (x[s, 1] - bpos[b, 1]) * sx
        bf[b, 0] = fx
        bf[b, 1] = fy
        btq[b] = tq
    body_pair_forces(bpos, u0, d, field_angle, eps, sigma, bf)
    ke = 0.0
    for b in range(nb):
        q = q0 + 3 * b
        fx = bf[b, 0] - gamma * bvel[b, 0] + noise_amp * (uniform01(seed_key, step, q) - 0.5)
        fy = bf[b, 1] - gamma * bvel[b, 1] + noise_amp * (uniform01(seed_key, step, q + 1) - 0.5)
        tq = btq[b] - gamma * bomega[b] + noise_amp_rot * (uniform01(seed_key, step, q + 2) - 0.5)
        if want_ke:
            hx = bvel[b, 0] + 0.5 * dt * fx / mass
            hy = bvel[b, 1] + 0.5 * dt * fy / mass
            hw = bomega[b] + 0.5 * dt * tq / inertia
            ke += 0.5 * mass * (hx * hx + hy * hy) + 0.5 * inertia * hw * hw
        bvel[b, 0] += dt * fx / mass
        bvel[b, 1] += dt * fy / mass
        bomega[b] += dt * tq / inertia
        bpos[b, 0] += dt * bvel[b, 0]
        bpos[b, 1] += dt * bvel[b, 1]
        bphi[b] += dt * bomega[b]
        cs = math.cos(bphi[b])
        sn = math.sin(bphi[b])
        for m in range(7):
            s = body_sites[b, m]
            ox = body_offsets[b, m, 0]
            oy = body_offsets[b, m, 1]
            x_new[s, 0] = bpos[b, 0] + cs * ox - sn * oy
            x_new[s, 1] = bpos[b, 1] + sn * ox + cs * oy
    return ke


@njit(cache=True)
def run_steps(
    n_steps,
    step0,
    xa,
    xb,
    v,
    nx,
    ny,
    neighbors,
    offsets,
    site_type,
    dir_kind,
    bparams,
    btab_f,
    bx0,
    binvh,
    aparams,
    atab_f,
    ax0,
    ainvh,
    analytic,
    vb,
    block_rows,
    f_virtual,
    dt,
    site_mass,
    gamma,
    kT,
    seed,
    body_sites,
    body_offsets,
    bpos,
    bphi,
    bvel,
    bomega,
    u0_steps,
    angle_steps,
    d,
    eps,
    sigma,
    body_mass,
    body_inertia,
    bf,
    btq,
    err_code,
    err_site,
    err_val,
    ke_rows,
    ke_out,
):
    """Advance ``n_steps`` steps. Positions (velocities) alternate between xa and xb (v and
    vb); xa and v hold step0. On an error the step is abandoned before any state is changed.

    Returns ``(n_done, in_b)``: steps completed and whether the current positions are in xb.
    Stops early when a pass flags an error (err_code[row] != 0). ke_out[0] receives the
    kinetic energy (E) of the on-step velocities of the first step.
    """
    seed_key = seed_key_of(seed)
    inv_mass = 1.0 / site_mass
    amp = math.sqrt(24.0 * gamma * kT / dt)
    n_sites = xa.shape[0]
    cur = xa
    nxt = xb
    vcur = v
    vnxt = vb
    in_b = False
    for t in range(n_steps):
        step = step0 + t
        want_ke = t == 0
        step_mesh(
            cur,
            nxt,
            vcur,
            vnxt,
            nx,
            ny,
            neighbors,
            offsets,
            site_type,
            dir_kind,
            bparams,
            btab_f,
            bx0,
            binvh,
            aparams,
            atab_f,
            ax0,
            ainvh,
            analytic,
            f_virtual,
            dt,
            inv_mass,
            gamma,
            amp,
            seed_key,
            step,
            want_ke,
            ke_rows,
            block_rows,
            err_code,
            err_site,
            err_val,
        )
        bad = False
        for j in range(err_code.shape[0]):
            if err_code[j] != 0:
                bad = True
        if bad:
            return t, in_b
        kb = step_bodies(
            cur,
            nxt,
            f_virtual,
            body_sites,
            body_offsets,
            bpos,
            bphi,
            bvel,
            bomega,
            u0_steps[t],
            d,
            angle_steps[t],
            eps,
            sigma,
            dt,
            body_mass,
            body_inertia,
            gamma,
            amp,
            amp,
            seed_key,
            step,
            2 * n_sites,
            bf,
            btq,
            want_ke,
        )
        if want_ke:
            ke = 0.0
            for j in range(ny):
                ke += ke_rows[j]
            ke_out[0] = 0.5 * site_mass * ke + kb
        tmp = cur
        cur = nxt
        nxt = tmp
        tmp = vcur
        vcur = vnxt
        vnxt = tmp
        in_b = not in_b
    return n_steps, in_b


@njit(cache=True, parallel=True)
def mesh_energy(
    x,
    nx,
    ny,
    neighbors,
    dir_kind,
    bparams,
    btab_e,
    bx0,
    binvh,
    aparams,
    atab_e,
    ax0,
    ainvh,
    analytic,
    e_rows,
):
    """Bond and angle energy per row, e_rows (ny, 2); inf where past a limit."""
    nt = btab_e.shape[1]
    na = atab_e.shape[0]
    for j in prange(ny):
        eb = 0.0
        ea = 0.0
        for i in range(nx):
            s = j * nx + i
            for k in range(6):
                nb = neighbors[s, k]
                k1 = k + 1 if k < 5 else 0
                nb1 = neighbors[s, k1]
                if nb < 0:
                    continue
                ux = x[nb, 0] - x[s, 0]
                uy = x[nb, 1] - x[s, 1]
                if k < 3:
                    kind = dir_kind[s, k]
                    r = math.sqrt(ux * ux + uy * uy)
                    eb += _fene_energy(
                        r,
                        bparams[kind, 0],
                        bparams[kind, 1],
                        bparams[kind, 2],
                        bparams[kind, 3],
                        btab_e[kind],
                        bx0[kind],
                        binvh[kind],
                        nt,
                        analytic,
                    )
                if nb1 >= 0:
                    wx = x[nb1, 0] - x[s, 0]
                    wy = x[nb1, 1] - x[s, 1]
                    th = fast_atan2(ux * wy - uy * wx, ux * wx + uy * wy)
                    ea += _fene_energy(
                        th,
                        aparams[0],
                        aparams[1],
                        aparams[2],
                        aparams[3],
                        atab_e,
                        ax0,
                        ainvh,
                        na,
                        analytic,
                    )
        e_rows[j, 0] = eb
        e_rows[j, 1] = ea


@njit(cache=True, parallel=True)
def local_strain(x, x0, nx, ny, neighbors, out):
    """Max relative bond-length change |r / r0 - 1| over the 6 bonds of each site (n_sites,)."""
    for j in prange(ny):
        for i in range(nx):
            s = j * nx + i
            m = 0.0
            for k in range(6):
                nb = neighbors[s, k]
                if nb < 0:
                    continue
                r = math.hypot(x[nb, 0] - x[s, 0], x[nb, 1] - x[s, 1])
                r0 = math.hypot(x0[nb, 0] - x0[s, 0], x0[nb, 1] - x0[s, 1])
                e = abs(r / r0 - 1.0)
                if e > m:
                    m = e
            out[s] = m
