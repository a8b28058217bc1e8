"""Numba kernels of the MD step (private; array-only signatures, outputs preallocated).

The mesh is structured, so the bulk uses neighbour index offsets (``mesh.OFFSETS_EVEN/ODD``)
instead of neighbour lists, and every site computes its own force by *gathering* from its
neighbours (no scattered writes, so ``prange`` over row blocks is race-free). One step is

1. per row j, :func:`_row_coeffs` (pass 1): for each site s and direction k the angle
   coefficient ``c[k, i] = dV/dtheta`` of the angle between springs k and k + 1 at s and, for
   k < 3, the bond coefficient ``g[k, i] = (-dV/dr) / r`` and ``1 / r^2`` of the bond to
   neighbour k, into a rolling 3-row buffer with the row's bond vectors and spring directions
   of k < 3 (those of k >= 3 are the neighbours' k - 3, read from the buffer, not copied);
2. in :func:`step_mesh`, per row (gather): the force on s is
   ``sum_k g_k e_k + A_k (e_ky, -e_kx) / r_k^2`` with ``e_k = r_s - r_{n_k}`` and
   ``A_k = c[n, k' - 1] - c[n, k'] + c[s, k - 1] - c[s, k]``, ``k' = (k + 3) % 6`` (the four
   angles that contain the bond s-n_k: two at n_k with s as an end, two at s); free sites are then
   advanced (Langevin leapfrog form of the velocity Verlet) into a second position buffer,
   virtual sites' forces are stored for
3. :func:`step_bodies` (serial, small): force and torque on each body from its 7 sites, dipole
   and WCA between bodies, Langevin update, new virtual-site positions.

Speed (see ``benchmarks/bench_md_kernels.py``): the row buffers are structure-of-arrays
``(k, i)`` and every hot loop runs over the columns i of a row through column-shifted views
(non-negative, affine indices), with ``error_model="numpy"`` (no zero-division branch) and
the fast-math flags ``_FM`` (reassociation/contraction only, NaN checks intact), so that LLVM
vectorises them. The (S22) terms are evaluated in closed form in registers (no table gathers),
on the table's domain for ``potential_form="table"`` (so a term is past its limit exactly where
the SI's table ends); the SI's linearly interpolated table differs from it by the
interpolation error only (:func:`chainshape.sim.potentials.fene_on_table`, bounded in the
tests). The vectorised domain tests compare the argument itself with the domain's ends
(:func:`_domain_top`: the same sets as the scalar test), and the angles are not wrapped there
(an undeformed mesh's are +60 deg, far from +-pi; an angle that would need the wrap lies outside
the domain). Boundary sites and rows with a term past its limit take the scalar
:func:`_lookup_site`, which reports the error.

The random stream is counter based: the number for degree of freedom q at step n is a keyed
32-bit integer hash of q under two keys drawn per step from a splitmix64 hash of (seed, n)
(:func:`step_keys`, :func:`centred_uniform`), independent of threads and chunking, so runs are
reproducible and restartable bit for bit, and its 32-bit arithmetic vectorises. Noise is
uniform with the variance of (S24), ``<F_r^2> = 2 gamma kT / dt`` (as ESPResSo does).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

#: fast-math flags of the mesh kernels: reassociation and FMA contraction only; no nnan/ninf
#: (NaN detection must keep working)
_FM = {"contract", "reassoc", "nsz", "arcp"}

# error codes written into err_code
ERR_NONE, ERR_BOND, ERR_ANGLE, ERR_NAN = 0, 1, 2, 3

# splitmix64 (multipliers, golden-ratio increment, shifts) for the per-step keys
_M1, _M2, _GOLD = (
    np.uint64(c) for c in (0xBF58476D1CE4E5B9, 0x94D049BB133111EB, 0x9E3779B97F4A7C15)
)
_S30, _S27, _S31, _S32 = (np.uint64(c) for c in (30, 27, 31, 32))
_LO32 = np.uint64(0xFFFFFFFF)
# 32-bit integer hash (xorshift-multiply, constants of C. Wellons' "lowbias32" search, bias 0.11)
_H1, _H2, _U16, _U15 = (np.uint32(c) for c in (0x21F0AAAD, 0x735A2D97, 16, 15))
_INV32 = 1.0 / 4294967296.0


@njit(cache=True, inline="always")
def _mix(z):
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@njit(cache=True)
def seed_key_of(seed):
    return _mix(np.uint64(seed) + _GOLD)


@njit(cache=True, inline="always")
def step_keys(seed_key, step):
    """The two 32-bit keys of one step: halves of a splitmix64 hash of (seed, step)."""
    z = _mix(seed_key ^ _mix(np.uint64(step) * _GOLD))
    return np.uint32(z & _LO32), np.uint32(z >> _S32)


@njit(cache=True, inline="always")
def _hash32(x):
    x = np.uint32(x ^ (x >> _U16))
    x = np.uint32(x * _H1)
    x = np.uint32(x ^ (x >> _U15))
    x = np.uint32(x * _H2)
    return np.uint32(x ^ (x >> _U15))


@njit(cache=True, inline="always")
def centred_uniform(k1, k2, q):
    """Uniform on (-1/2, 1/2) for degree of freedom q (< 2^32) under the step keys (k1, k2):
    two keyed rounds of a 32-bit hash (a bijection of q for fixed keys), the 32-bit result read
    as a signed integer s and mapped to (s + 1/2) / 2^32 (2^32 levels, mean 0, variance
    (1 - 2^-64) / 12). 32-bit integer arithmetic only, so that loops over q vectorise."""
    z = _hash32(np.uint32(np.uint32(q) + k1))
    z = _hash32(np.uint32(z ^ k2))
    return (np.float64(np.int32(z)) + 0.5) * _INV32


@njit(cache=True)
def uniform_block(seed, step, q0, n, out):
    """out[i] = 1/2 + centred_uniform of dof q0 + i at step (test helper; in (0, 1))."""
    k1, k2 = step_keys(seed_key_of(seed), step)
    for i in range(n):
        out[i] = centred_uniform(k1, k2, q0 + i) + 0.5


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
def _fene_q(x, p1, p2, p3, x_first, inv_h, n, analytic):
    """``(x - x0, Delta, q = (x - x0) / Delta, inside)`` of (S22) at x (parameters x0, xmin,
    xmax); inside: before the singularity (analytic) or in the table's domain, ``t = (x -
    x_first) inv_h`` in ``[0, n - 1)`` (the nodes of :func:`chainshape.sim.potentials.make_table`)."""
    dx = x - p1
    d = p1 - p2 if dx < 0.0 else p3 - p1
    q = dx / d
    if analytic:
        inside = q * q < 1.0
    else:
        t = (x - x_first) * inv_h
        inside = t >= 0.0 and t < n - 1
    return dx, d, q, inside


@njit(cache=True, inline="always")
def _fene_coef(x, p0, p1, p2, p3, x_first, inv_h, n, analytic):
    """-dV/dx of (S22) at x (parameters K, x0, xmin, xmax) in closed form; NaN past a limit
    (:func:`_fene_q`)."""
    dx, d, q, inside = _fene_q(x, p1, p2, p3, x_first, inv_h, n, analytic)
    return -p0 * dx / (1.0 - q * q) if inside else np.nan


@njit(cache=True, inline="always")
def _fene_energy(x, p0, p1, p2, p3, x_first, inv_h, n, analytic):
    """V of (S22) at x in closed form; inf past a limit (:func:`_fene_q`)."""
    dx, d, q, inside = _fene_q(x, p1, p2, p3, x_first, inv_h, n, analytic)
    return -0.5 * p0 * d * d * math.log1p(-q * q) if inside else np.inf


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


@njit(error_model="numpy", fastmath=_FM, cache=True, inline="always")
def _area_force(ux, uy, wx, wy, area_c, area0):
    """Force on the vertex s of the triangle (s, s + u, s + w) from the area term,
    ``-p dA/dr_s`` with ``p = area_c (A - area0)``, ``A = (u x w) / 2``,
    ``dA/dr_s = (u_y - w_y, w_x - u_x) / 2``."""
    p = area_c * (0.5 * (ux * wy - uy * wx) - area0)
    return -0.5 * p * (uy - wy), -0.5 * p * (wx - ux)


# neighbour (column, row) steps per direction k for even / odd rows (see mesh.py)
_DI = np.array([[1, 0, -1, -1, -1, 0], [1, 1, 0, -1, 0, 1]], dtype=np.int64)
_DJ = np.array([0, 1, 1, 0, -1, -1], dtype=np.int64)


@njit(error_model="numpy", fastmath=_FM, cache=True, inline="always")
def _lookup_site(
    i,
    s,
    neighbors,
    dir_kind,
    bparams,
    bx0,
    binvh,
    aparams,
    ax0,
    ainvh,
    n_tab,
    analytic,
    th,
    rr,
    c_out,
    g_out,
    err_code,
    err_site,
    err_val,
    eslot,
):
    """Scalar (S22) coefficients of site s (column i) into c_out (6, nx), g_out (3, nx),
    recording a past-limit term in err_* (slot eslot); missing neighbours give 0."""
    for k in range(3):
        if neighbors[s, k] >= 0:
            r = rr[k, i]
            kind = dir_kind[s, k]
            f = _fene_coef(
                r,
                bparams[kind, 0],
                bparams[kind, 1],
                bparams[kind, 2],
                bparams[kind, 3],
                bx0[kind],
                binvh[kind],
                n_tab,
                analytic,
            )
            if not (f == f):
                err_code[eslot] = ERR_BOND
                err_site[eslot] = s
                err_val[eslot] = r
                f = 0.0
            g_out[k, i] = f / r
        else:
            g_out[k, i] = 0.0
    for k in range(6):
        k1 = k + 1 if k < 5 else 0
        if neighbors[s, k] >= 0 and neighbors[s, k1] >= 0:
            t = th[k, i]
            f = _fene_coef(
                t, aparams[0], aparams[1], aparams[2], aparams[3], ax0, ainvh, n_tab, analytic
            )
            if not (f == f):
                err_code[eslot] = ERR_ANGLE
                err_site[eslot] = s
                err_val[eslot] = t
                f = 0.0
            c_out[k, i] = -f
        else:
            c_out[k, i] = 0.0


@njit(error_model="numpy", fastmath=_FM, cache=True, inline="always")
def _wrapped_angle(pa, pb, shift):
    """The signed angle ``(pb - pa) + shift`` wrapped into (-pi, pi]."""
    d = (pb - pa) + shift
    d = d - 2.0 * math.pi if d > math.pi else d
    return d + 2.0 * math.pi if d <= -math.pi else d


@njit(error_model="numpy", fastmath=_FM, cache=True, inline="always")
def _site_geometry(x, s, i, neighbors, ux, uy, ph, th, dp, ir_out):
    """Scalar geometry of site s (column i) through the neighbour lists (a missing neighbour
    counts as the vector (1, 0)): bond vectors and directions of the springs k < 3 into ux, uy,
    ph (3, nx), the six angles into th (6, nx) (the directions first, in place), lengths into
    dp and 1 / r^2 into ir_out (3, nx). The direction of spring k >= 3 is atan2(-u_k), the
    neighbour's own direction k - 3 bit for bit (-u_k is its u_{k - 3})."""
    for k in range(6):
        nb = neighbors[s, k]
        a = x[nb, 0] - x[s, 0] if nb >= 0 else 1.0
        b = x[nb, 1] - x[s, 1] if nb >= 0 else 0.0
        if k < 3:
            ux[k, i] = a
            uy[k, i] = b
            th[k, i] = _atan2_branchless(b, a)
            ph[k, i] = th[k, i]
            r2 = a * a + b * b
            dp[k, i] = math.sqrt(r2)
            ir_out[k, i] = 1.0 / r2
        else:
            th[k, i] = _atan2_branchless(-b, -a)
    d0 = th[0, i]
    for k in range(5):
        th[k, i] = _wrapped_angle(th[k, i], th[k + 1, i], math.pi if k == 2 else 0.0)
    th[5, i] = _wrapped_angle(th[5, i], d0, math.pi)


@njit(error_model="numpy", fastmath=_FM, cache=True)
def _row_dirs(x, j, nx, ny, neighbors, offsets, ux, uy, ph, th, dp, ir_out):
    """Bond vectors u_k = r_nb - r_s and directions ph_k of the springs k < 3 of row j into
    ux, uy, ph (3, nx); for the sites that take :func:`_site_geometry` (boundary rows, first and
    last column) also their angles th (6, nx), lengths dp and 1 / r^2 ir_out (3, nx)."""
    if j == 0 or j == ny - 1:
        for i in range(nx):
            _site_geometry(x, j * nx + i, i, neighbors, ux, uy, ph, th, dp, ir_out)
        return
    _site_geometry(x, j * nx, 0, neighbors, ux, uy, ph, th, dp, ir_out)
    _site_geometry(x, j * nx + nx - 1, nx - 1, neighbors, ux, uy, ph, th, dp, ir_out)
    n_in = nx - 2
    b1 = j * nx + 1
    xc = x[b1 : b1 + n_in]
    for k in range(3):
        o = offsets[j & 1, k]
        xo = x[b1 + o : b1 + o + n_in]
        uxk = ux[k, 1 : nx - 1]
        uyk = uy[k, 1 : nx - 1]
        phk = ph[k, 1 : nx - 1]
        # two loops: fused with the directions, the vectors' strided loads keep it scalar
        for ii in range(n_in):
            uxk[ii] = xo[ii, 0] - xc[ii, 0]
            uyk[ii] = xo[ii, 1] - xc[ii, 1]
        for ii in range(n_in):
            phk[ii] = _atan2_branchless(uyk[ii], uxk[ii])


@njit(error_model="numpy", fastmath=_FM, cache=True, inline="always")
def _domain_top(x_first, inv_h, lim):
    """The largest x with ``(x - x_first) inv_h < lim`` (the test of :func:`_fene_q`, x >=
    x_first): both roundings are monotone in x, so ``x <= top`` is the same set of x."""
    x = x_first + lim / inv_h
    for _ in range(64):
        if (x - x_first) * inv_h < lim:
            break
        x = np.nextafter(x, -np.inf)
    for _ in range(64):
        nx_ = np.nextafter(x, np.inf)
        if not ((nx_ - x_first) * inv_h < lim):
            break
        x = nx_
    return x


@njit(cache=True, inline="always")
def _dir_view(ph, phm, k, par, lo, m):
    """Directions of spring k at the columns lo..lo+m-1 of a row: its own ph_k for k < 3, for
    k >= 3 the neighbour's ph_{k-3} (ph_0 of the left neighbour; ph_1, ph_2 of row j - 1 at
    its column shift)."""
    if k < 3:
        return ph[k, lo : lo + m]
    if k == 3:
        return ph[0, lo - 1 : lo - 1 + m]
    p = lo + _DI[par, k]
    return phm[k - 3, p : p + m]


@njit(error_model="numpy", fastmath=_FM, cache=True)
def _row_coeffs(
    x,
    j,
    nx,
    ny,
    neighbors,
    offsets,
    dir_kind,
    bparams,
    kind3,
    bx0,
    binvh,
    aparams,
    ax0,
    ainvh,
    n_tab,
    analytic,
    c_out,
    g_out,
    ir_out,
    err_code,
    err_site,
    err_val,
    eslot,
    ux,
    uy,
    ph,
    uxm,
    uym,
    phm,
    th,
    dp,
):
    """Pass 1 of row j in structure-of-arrays form (every loop runs over the columns i, so
    that it vectorises): c_out (6, nx) = dV/dtheta of the angle between springs k and k + 1,
    g_out (3, nx) = -V'(r) / r and ir_out (3, nx) = 1 / r^2 of the bonds k = 0..2 (1 where
    there is no neighbour; those of k = 3..5 are the neighbours' k - 3), and the row's bond
    vectors u_k = r_nb - r_s and spring directions ph_k (k < 3) into ux, uy, ph (3, nx). uxm,
    uym, phm: the same of row j - 1 (this step; read by interior rows only). Scratch: th (6,
    nx), dp (3, nx).

    An interior row's columns 1..nx-2 take loops with one or a few output streams each (more
    streams need more run-time alias checks than LLVM makes, and the loop stays scalar): bond
    vectors, directions, each angle with its coefficient, the bonds. The springs k >= 3 are the
    neighbours' springs k - 3 (``-u_3`` is u_0 of the left neighbour, ``-u_4``, ``-u_5`` are
    u_1, u_2 of row j - 1; their directions ph_0, ph_1, ph_2 there, bit for bit). (S22) is
    evaluated in closed form with selects only (no table gathers; the table form differs from
    the SI's linear interpolation of the table by its interpolation error, see
    :func:`chainshape.sim.potentials.fene_on_table`); the bond's division is shared with
    1 / r^2: ``w = 1 / (r^2 (1 - q^2))`` gives ``1 / r^2 = (1 - q^2) w`` and ``-V'(r) / r =
    -K x r w``. A term outside ``t = (x - x_first) inv_h in [0, n_tab - 1)`` (the table's nodes;
    the analytic form passes its limits as a one-cell domain; tested as ``x_first <= x <=``
    :func:`_domain_top`), an angle that would need wrapping into (-pi, pi], or ``1 - q^2 <= 0``
    sends the row to the scalar :func:`_lookup_site`, as do boundary sites (first/last column,
    first/last row); it records the error exactly as the site loop does.
    """
    par = j & 1
    base = j * nx
    _row_dirs(x, j, nx, ny, neighbors, offsets, ux, uy, ph, th, dp, ir_out)
    if j == 0 or j == ny - 1:
        n_scalar = nx
    else:
        n_in = nx - 2
        lim = n_tab - 1.0
        nbad = 0
        a_k = aparams[0]
        a_x0 = aparams[1]
        a_im = 1.0 / (aparams[1] - aparams[2])
        a_ip = 1.0 / (aparams[3] - aparams[1])
        kb0 = bparams[0, 0]
        kb1 = bparams[1, 0]
        r00 = bparams[0, 1]
        r01 = bparams[1, 1]
        im0 = 1.0 / (bparams[0, 1] - bparams[0, 2])
        im1 = 1.0 / (bparams[1, 1] - bparams[1, 2])
        ip0 = 1.0 / (bparams[0, 3] - bparams[0, 1])
        ip1 = 1.0 / (bparams[1, 3] - bparams[1, 1])
        x00 = bx0[0]
        x01 = bx0[1]
        # the domains as intervals of the argument itself (the same sets as the scalar test)
        b_hi0 = _domain_top(x00, binvh[0], lim)
        b_hi1 = _domain_top(x01, binvh[1], lim)
        a_lo = max(ax0, np.nextafter(-math.pi, 0.0))
        a_hi = min(_domain_top(ax0, ainvh, lim), math.pi)
        # interior columns (views: index ii >= 0, affine addresses, so that the loops vectorise)
        lo = 1
        m = n_in
        b1 = base + lo
        # angles theta_k from spring k to k + 1 and dV/dtheta = K x / (1 - q^2), x = theta -
        # theta0, one loop (one output stream) per angle. The direction of spring k >= 3 is
        # the neighbour's ph_{k-3} + pi, so pi enters theta_2 and theta_5 (+ pi for both keeps
        # an undeformed mesh's +60 deg off the wrap)
        for k in range(6):
            pa = _dir_view(ph, phm, k, par, lo, m)
            pb = _dir_view(ph, phm, k + 1 if k < 5 else 0, par, lo, m)
            shift = math.pi if (k == 2 or k == 5) else 0.0
            ck = c_out[k, lo : lo + m]
            for ii in range(m):
                # unwrapped: in the domain (inside (-pi, pi]) only where wrapping is a no-op
                t = (pb[ii] - pa[ii]) + shift
                dx = t - a_x0
                q = dx * (a_im if dx < 0.0 else a_ip)
                den = 1.0 - q * q
                good = (t >= a_lo) & (t <= a_hi) & (den > 0.0)
                ck[ii] = a_k * dx / den
                nbad += 0 if good else 1
        # bonds: kind 0 (bulk) or 1 (stiff layer), parameters by select
        for k in range(3):
            axk = ux[k, lo : lo + m]
            ayk = uy[k, lo : lo + m]
            irk = ir_out[k, lo : lo + m]
            gk = g_out[k, lo : lo + m]
            kk = kind3[k, b1 : b1 + m]
            for ii in range(m):
                r2 = axk[ii] * axk[ii] + ayk[ii] * ayk[ii]
                r = math.sqrt(r2)
                stiff = kk[ii] == 1
                dx = r - (r01 if stiff else r00)
                if stiff:
                    q = dx * (im1 if dx < 0.0 else ip1)
                else:
                    q = dx * (im0 if dx < 0.0 else ip0)
                den = 1.0 - q * q
                good = (r >= (x01 if stiff else x00)) & (r <= (b_hi1 if stiff else b_hi0))
                good = good & (den > 0.0)
                den = den if good else 1.0
                w = 1.0 / (r2 * den)
                irk[ii] = den * w
                gk[ii] = -(kb1 if stiff else kb0) * dx * r * w
                nbad += 0 if good else 1
        if nbad > 0:
            # the scalar path for the whole row: angles and lengths of the interior columns
            for k in range(6):
                pa = _dir_view(ph, phm, k, par, 1, n_in)
                pb = _dir_view(ph, phm, k + 1 if k < 5 else 0, par, 1, n_in)
                shift = math.pi if (k == 2 or k == 5) else 0.0
                for ii in range(n_in):
                    th[k, ii + 1] = _wrapped_angle(pa[ii], pb[ii], shift)
            for k in range(3):
                for i in range(1, nx - 1):
                    dp[k, i] = math.sqrt(ux[k, i] * ux[k, i] + uy[k, i] * uy[k, i])
        n_scalar = nx if nbad > 0 else 2
    for ib_ in range(n_scalar):
        i = ib_
        if n_scalar == 2 and ib_ == 1:
            i = nx - 1
        _lookup_site(
            i,
            base + i,
            neighbors,
            dir_kind,
            bparams,
            bx0,
            binvh,
            aparams,
            ax0,
            ainvh,
            n_tab,
            analytic,
            th,
            dp,
            c_out,
            g_out,
            err_code,
            err_site,
            err_val,
            eslot,
        )


@njit(error_model="numpy", fastmath=_FM, cache=True, parallel=True)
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
    kind3,
    bx0,
    binvh,
    aparams,
    ax0,
    ainvh,
    n_tab,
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
    area_K,
    area0,
):
    """One fused mesh step: per block of rows, pass 1 (:func:`_row_coeffs`) into a rolling
    3-row buffer, then, in one loop per row, the gather and the Langevin update of each
    interior site (x -> x_new, v -> v_new); the conservative forces of all interior sites go to
    f_virtual (step_bodies reads those of the virtual sites). Each block recomputes the pass-1
    rows just outside it (and the directions of the row below those, :func:`_row_dirs`), so
    blocks are independent (no shared writes) and every row is computed by the same code
    whatever the blocking (bit-identical results). ke_rows[block] gets sum(v_n^2) of the free
    sites when want_ke.

    The gather for site s: ``F = sum_k g_k e_k + A_k (e_ky, -e_kx) / r_k^2`` with
    ``e_k = r_s - r_{n_k}``, ``A_k = c[n, k' - 1] - c[n, k'] + c[s, k - 1] - c[s, k]``,
    ``k' = (k + 3) % 6`` (the four angles containing the bond s - n_k).

    With ``area_K > 0`` the area term adds ``-p_k dA_k/dr_s``, ``p_k = area_K (A_k - area0) /
    area0``, for the six triangles ``(s, n_k, n_{k+1})`` (:func:`_area_force`); with
    ``area_K == 0`` (the SI) it is skipped.
    """
    area_on = area_K > 0.0
    area_c = area_K / area0 if area_on else 0.0
    k1, k2 = step_keys(seed_key, step)
    n_int = ny - 2
    nblocks = (n_int + block_rows - 1) // block_rows
    for blk in prange(nblocks):
        j0 = 1 + blk * block_rows
        j1 = min(j0 + block_rows, ny - 1)
        cb = np.empty((3, 6, nx))
        gb = np.empty((3, 3, nx))
        ib = np.empty((3, 3, nx))
        sux = np.empty((3, 3, nx))  # bond vectors and spring directions of k < 3, per row
        suy = np.empty((3, 3, nx))
        sph = np.empty((3, 3, nx))
        sth = np.empty((6, nx))
        sdp = np.empty((3, nx))
        fr = np.empty((2, nx))
        nz = np.empty(2 * nx)  # the row's noise (x, y per site): its own loop, 8 int32 lanes
        ke = 0.0
        for jj in range(j0 - 1, j1 + 1):
            sl = jj % 3
            pr = (jj + 2) % 3  # (jj - 1) % 3
            if jj == j0 - 1 and jj > 0:
                # the first row's angles need the directions of the row below it
                _row_dirs(x, jj - 1, nx, ny, neighbors, offsets, sux[pr], suy[pr], sph[pr],
                          sth, sdp, ib[pr])  # fmt: skip
            _row_coeffs(
                x,
                jj,
                nx,
                ny,
                neighbors,
                offsets,
                dir_kind,
                bparams,
                kind3,
                bx0,
                binvh,
                aparams,
                ax0,
                ainvh,
                n_tab,
                analytic,
                cb[sl],
                gb[sl],
                ib[sl],
                err_code,
                err_site,
                err_val,
                blk,
                sux[sl],
                suy[sl],
                sph[sl],
                sux[pr],
                suy[pr],
                sph[pr],
                sth,
                sdp,
            )
            if jj < j0 + 1:
                continue
            j = jj - 1
            par = j & 1
            s0 = j % 3
            sp = (j + 1) % 3
            sm = (j + 2) % 3  # (j - 1) % 3
            base = j * nx
            c0 = cb[s0]
            cp = cb[sp]
            cm = cb[sm]
            g0 = gb[s0]
            gm = gb[sm]
            i0 = ib[s0]
            im = ib[sm]
            n2 = nx - 2
            # column-shifted views (index ii = i - 1 >= 0: affine addresses, no wrap-around
            # selects, so that the loop vectorises); neighbour column shifts 1 + DI >= 0
            p1 = 1 + _DI[par, 1]
            p2 = 1 + _DI[par, 2]
            p4 = 1 + _DI[par, 4]
            p5 = 1 + _DI[par, 5]
            b1 = base + 1
            # e_k = r_s - r_nb: -u_k of this row for k < 3; for k >= 3 the neighbours' own
            # u_{k-3} (u_0 of the left neighbour, u_1 and u_2 of row j - 1), exactly
            u0x = sux[s0, 0, 1 : 1 + n2]
            u1x = sux[s0, 1, 1 : 1 + n2]
            u2x = sux[s0, 2, 1 : 1 + n2]
            e3x = sux[s0, 0, 0:n2]
            e4x = sux[sm, 1, p4 : p4 + n2]
            e5x = sux[sm, 2, p5 : p5 + n2]
            u0y = suy[s0, 0, 1 : 1 + n2]
            u1y = suy[s0, 1, 1 : 1 + n2]
            u2y = suy[s0, 2, 1 : 1 + n2]
            e3y = suy[s0, 0, 0:n2]
            e4y = suy[sm, 1, p4 : p4 + n2]
            e5y = suy[sm, 2, p5 : p5 + n2]
            c00 = c0[0, 1 : 1 + n2]
            c01 = c0[1, 1 : 1 + n2]
            c02 = c0[2, 1 : 1 + n2]
            c03 = c0[3, 1 : 1 + n2]
            c04 = c0[4, 1 : 1 + n2]
            c05 = c0[5, 1 : 1 + n2]
            ce2 = c0[2, 2 : 2 + n2]
            ce3 = c0[3, 2 : 2 + n2]
            cw5 = c0[5, 0:n2]
            cw0 = c0[0, 0:n2]
            cp3 = cp[3, p1 : p1 + n2]
            cp4 = cp[4, p1 : p1 + n2]
            cq4 = cp[4, p2 : p2 + n2]
            cq5 = cp[5, p2 : p2 + n2]
            cm0 = cm[0, p4 : p4 + n2]
            cm1 = cm[1, p4 : p4 + n2]
            cn1 = cm[1, p5 : p5 + n2]
            cn2 = cm[2, p5 : p5 + n2]
            g00 = g0[0, 1 : 1 + n2]
            g01 = g0[1, 1 : 1 + n2]
            g02 = g0[2, 1 : 1 + n2]
            g0w = g0[0, 0:n2]
            gm1 = gm[1, p4 : p4 + n2]
            gm2 = gm[2, p5 : p5 + n2]
            # 1 / r^2 of the bonds k = 3, 4, 5 are those of the neighbours' bonds k - 3
            # (the same arithmetic on the negated vector: bit-identical)
            i00 = i0[0, 1 : 1 + n2]
            i01 = i0[1, 1 : 1 + n2]
            i02 = i0[2, 1 : 1 + n2]
            i0w = i0[0, 0:n2]
            im1 = im[1, p4 : p4 + n2]
            im2 = im[2, p5 : p5 + n2]
            stc = site_type[b1 : b1 + n2]
            xc = x[b1 : b1 + n2]
            vc = v[b1 : b1 + n2]
            vn = v_new[b1 : b1 + n2]
            xn = x_new[b1 : b1 + n2]
            fv = f_virtual[b1 : b1 + n2]
            frx = fr[0]
            fry = fr[1]
            for ii in range(n2):
                # k = 0: neighbour (i + 1, j)
                ex = -u0x[ii]
                ey = -u0y[ii]
                g = g00[ii]
                a = (ce2[ii] - ce3[ii] + c05[ii] - c00[ii]) * i00[ii]
                fx = g * ex + a * ey
                fy = g * ey - a * ex
                # k = 1: row j + 1
                ex = -u1x[ii]
                ey = -u1y[ii]
                g = g01[ii]
                a = (cp3[ii] - cp4[ii] + c00[ii] - c01[ii]) * i01[ii]
                fx += g * ex + a * ey
                fy += g * ey - a * ex
                # k = 2: row j + 1
                ex = -u2x[ii]
                ey = -u2y[ii]
                g = g02[ii]
                a = (cq4[ii] - cq5[ii] + c01[ii] - c02[ii]) * i02[ii]
                fx += g * ex + a * ey
                fy += g * ey - a * ex
                # k = 3: neighbour (i - 1, j)
                ex = e3x[ii]
                ey = e3y[ii]
                g = g0w[ii]
                a = (cw5[ii] - cw0[ii] + c02[ii] - c03[ii]) * i0w[ii]
                fx += g * ex + a * ey
                fy += g * ey - a * ex
                # k = 4: row j - 1
                ex = e4x[ii]
                ey = e4y[ii]
                g = gm1[ii]
                a = (cm0[ii] - cm1[ii] + c03[ii] - c04[ii]) * im1[ii]
                fx += g * ex + a * ey
                fy += g * ey - a * ex
                # k = 5: row j - 1
                ex = e5x[ii]
                ey = e5y[ii]
                g = gm2[ii]
                a = (cn1[ii] - cn2[ii] + c04[ii] - c05[ii]) * im2[ii]
                fx += g * ex + a * ey
                fy += g * ey - a * ex
                frx[ii] = fx
                fry[ii] = fy
            if area_on:
                for ii in range(n2):
                    ax, ay = _area_force(u0x[ii], u0y[ii], u1x[ii], u1y[ii], area_c, area0)
                    bx, by = _area_force(u1x[ii], u1y[ii], u2x[ii], u2y[ii], area_c, area0)
                    ax += bx
                    ay += by
                    bx, by = _area_force(u2x[ii], u2y[ii], -e3x[ii], -e3y[ii], area_c, area0)
                    ax += bx
                    ay += by
                    bx, by = _area_force(-e3x[ii], -e3y[ii], -e4x[ii], -e4y[ii], area_c, area0)
                    ax += bx
                    ay += by
                    bx, by = _area_force(-e4x[ii], -e4y[ii], -e5x[ii], -e5y[ii], area_c, area0)
                    ax += bx
                    ay += by
                    bx, by = _area_force(-e5x[ii], -e5y[ii], u0x[ii], u0y[ii], area_c, area0)
                    frx[ii] += ax + bx
                    fry[ii] += ay + by
            q0 = 2 * b1
            for qq in range(2 * n2):
                nz[qq] = centred_uniform(k1, k2, q0 + qq)
            for ii in range(n2):
                fx = frx[ii]
                fy = fry[ii]
                fv[ii, 0] = fx
                fv[ii, 1] = fy
                free = stc[ii] == 0
                vx = vc[ii, 0]
                vy = vc[ii, 1]
                fx += -gamma * vx + noise_amp * nz[2 * ii]
                fy += -gamma * vy + noise_amp * nz[2 * ii + 1]
                hx = vx + 0.5 * dt * inv_mass * fx
                hy = vy + 0.5 * dt * inv_mass * fy
                ke += (hx * hx + hy * hy) if (free and want_ke) else 0.0
                vnx = vx + dt * inv_mass * fx
                vny = vy + dt * inv_mass * fy
                vn[ii, 0] = vnx if free else vx
                vn[ii, 1] = vny if free else vy
                xn[ii, 0] = xc[ii, 0] + dt * vnx if free else xc[ii, 0]
                xn[ii, 1] = xc[ii, 1] + dt * vny if free else xc[ii, 1]
        ke_rows[blk] = ke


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
    nv = body_sites.shape[1]
    k1, k2 = step_keys(seed_key, step)
    for b in range(nb):
        fx = 0.0
        fy = 0.0
        tq = 0.0
        for m in range(nv):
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
        fx = bf[b, 0] - gamma * bvel[b, 0] + noise_amp * centred_uniform(k1, k2, q)
        fy = bf[b, 1] - gamma * bvel[b, 1] + noise_amp * centred_uniform(k1, k2, q + 1)
        tq = btq[b] - gamma * bomega[b] + noise_amp_rot * centred_uniform(k1, k2, q + 2)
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
        for m in range(nv):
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
    kind3,
    bx0,
    binvh,
    aparams,
    ax0,
    ainvh,
    n_tab,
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
    area_K,
    area0,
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
            kind3,
            bx0,
            binvh,
            aparams,
            ax0,
            ainvh,
            n_tab,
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
            area_K,
            area0,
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
    bx0,
    binvh,
    aparams,
    ax0,
    ainvh,
    n_tab,
    analytic,
    e_rows,
    area_K,
    area0,
):
    """Bond, angle and area energy per row, e_rows (ny, 3); inf where past a limit. Each
    triangle's area energy is shared by its three vertices (a third each)."""
    area_c = area_K / (6.0 * area0) if area0 > 0.0 else 0.0
    for j in prange(ny):
        eb = 0.0
        ea = 0.0
        et = 0.0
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
                        bx0[kind],
                        binvh[kind],
                        n_tab,
                        analytic,
                    )
                if nb1 >= 0:
                    wx = x[nb1, 0] - x[s, 0]
                    wy = x[nb1, 1] - x[s, 1]
                    cr = ux * wy - uy * wx
                    if area_K > 0.0:
                        da = 0.5 * cr - area0
                        et += area_c * da * da
                    th = fast_atan2(cr, ux * wx + uy * wy)
                    ea += _fene_energy(
                        th,
                        aparams[0],
                        aparams[1],
                        aparams[2],
                        aparams[3],
                        ax0,
                        ainvh,
                        n_tab,
                        analytic,
                    )
        e_rows[j, 0] = eb
        e_rows[j, 1] = ea
        e_rows[j, 2] = et
