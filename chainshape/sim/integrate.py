"""Langevin velocity Verlet for mesh sites and rigid bodies (S23, S24); NVE with gamma = 0.

The scheme (ESPResSo's form of the velocity Verlet with a Langevin thermostat): the friction
``-gamma v`` and the random force ``F_r`` (uniform, ``<F_r^2> = 2 gamma kT / dt`` per component,
S24) are part of the force evaluated at step n with the half-step velocity ``v(n - 1/2)``;
combining the second half-kick of step n with the first of step n + 1 gives the leapfrog form::

    F      = F_cons(x_n) - gamma v_{n-1/2} + F_r(n)
    v_{n+1/2} = v_{n-1/2} + dt F / m          (kinetic energy uses v_n = v_{n-1/2} + dt F / (2m))
    x_{n+1}   = x_n + dt v_{n+1/2}

The same for the bodies' centres (mass ``body_mass``) and rotations (``body_inertia``, torque,
rotational friction ``gamma``). Virtual sites follow their bodies. ``engine="python"`` runs the
same arithmetic with the NumPy reference forces (slow; for tests).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from labframe.kernel_cache import announce_compilation

from . import _kernels as K
from .mesh import OFFSETS_EVEN, OFFSETS_ODD
from .system import (
    FREE,
    VIRTUAL,
    SimulationError,
    System,
    compute_energy_forces,
    kernel_form,
    update_virtual_sites,
)

#: below this many sites the kernels run on one thread
PARALLEL_MIN_SITES = 40_000

__all__ = [
    "PARALLEL_MIN_SITES",
    "Workspace",
    "advance",
    "check_time_step",
    "energies",
    "kinetic_energy",
    "uniform_noise",
]


@dataclass
class Workspace:
    """Preallocated buffers of the numba engine (reused across calls)."""

    x_b: np.ndarray
    v_b: np.ndarray
    c: np.ndarray
    g: np.ndarray
    f_virtual: np.ndarray
    bf: np.ndarray
    btq: np.ndarray
    err_code: np.ndarray
    err_site: np.ndarray
    err_val: np.ndarray
    ke_rows: np.ndarray
    ke_out: np.ndarray
    e_rows: np.ndarray
    offsets: np.ndarray
    block_rows: int
    bx0: np.ndarray
    binvh: np.ndarray
    ax0: float
    ainvh: float
    n_tab: int
    kind3: np.ndarray

    @classmethod
    def for_system(cls, s: System) -> Workspace:
        n, nb = s.n_sites, s.n_bodies
        bx0, binvh, ax0, ainvh, n_tab = _domains(s)
        return cls(
            x_b=s.positions.copy(),
            v_b=s.velocities.copy(),
            c=np.zeros((n, 6)),
            g=np.zeros((n, 3)),
            f_virtual=np.zeros((n, 2)),
            bf=np.zeros((nb, 2)),
            btq=np.zeros(nb),
            err_code=np.zeros(s.ny, dtype=np.int64),
            err_site=np.zeros(s.ny, dtype=np.int64),
            err_val=np.zeros(s.ny),
            ke_rows=np.zeros(s.ny),
            ke_out=np.zeros(1),
            e_rows=np.zeros((s.ny, 3)),
            offsets=np.stack([OFFSETS_EVEN(s.nx), OFFSETS_ODD(s.nx)]),
            block_rows=_block_rows(s),
            bx0=bx0,
            binvh=binvh,
            ax0=ax0,
            ainvh=ainvh,
            n_tab=n_tab,
            kind3=np.ascontiguousarray(s.dir_kind[:, :3].T),
        )


def _domains(s: System):
    """Where the kernels evaluate (S22): ``t = (x - x_first) inv_h`` in ``[0, n_tab - 1)``.

    The table form: the tables' nodes (a term is past its limit where the SI's table ends). The
    analytic form: its limits as one cell (the kernels' vectorised path; its scalar path tests
    ``|q| < 1`` exactly). Returns ``(bx0 (2,), binvh (2,), ax0, ainvh, n_tab)``.
    """
    if s.potential_form == "analytic":
        bp, ap = s.bond_params, s.angle_params
        bx0 = np.ascontiguousarray(bp[:, 2], dtype=np.float64)
        return bx0, 1.0 / (bp[:, 3] - bp[:, 2]), float(ap[2]), 1.0 / float(ap[3] - ap[2]), 2
    t0, t1 = s.bond_tables
    ta = s.angle_table
    return (
        np.array([t0.x_first, t1.x_first]),
        np.array([1.0 / t0.h, 1.0 / t1.h]),
        ta.x_first,
        1.0 / ta.h,
        ta.n_points,
    )


def _block_rows(s: System) -> int:
    """Rows per block of the fused kernel: 2 blocks per thread (1 block below the parallel
    threshold); each block recomputes 2 rows of pass 1, so blocks should not be tiny."""
    if s.n_sites < PARALLEL_MIN_SITES:
        return max(1, s.ny - 2)
    n_blocks = 2 * numba.get_num_threads()
    return max(8, -(-(s.ny - 2) // n_blocks))


def uniform_noise(seed: int, step: int, q: np.ndarray) -> np.ndarray:
    """NumPy twin of the kernels' counter-based stream: uniform on (0, 1) for dofs ``q`` at
    ``step`` (``1/2 +`` :func:`chainshape.sim._kernels.centred_uniform`; subtracting 1/2 again
    is exact, so the reference integrator's noise is bit-identical to the kernels')."""
    m1, m2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
    gold = np.uint64(0x9E3779B97F4A7C15)

    def mix(z):
        z = (z ^ (z >> np.uint64(30))) * m1
        z = (z ^ (z >> np.uint64(27))) * m2
        return z ^ (z >> np.uint64(31))

    def hash32(x):
        x = x ^ (x >> np.uint32(16))
        x = x * np.uint32(0x21F0AAAD)
        x = x ^ (x >> np.uint32(15))
        x = x * np.uint32(0x735A2D97)
        return x ^ (x >> np.uint32(15))

    with np.errstate(over="ignore"):
        key = mix(np.array([seed], dtype=np.uint64) + gold)
        z = mix(key ^ mix(np.array([step], dtype=np.uint64) * gold))
        k1 = (z & np.uint64(0xFFFFFFFF)).astype(np.uint32)
        k2 = (z >> np.uint64(32)).astype(np.uint32)
        h = hash32(np.asarray(q, dtype=np.uint64).astype(np.uint32) + k1)
        h = hash32(h ^ k2)
    return (h.view(np.int32).astype(np.float64) + 0.5) * (1.0 / 4294967296.0) + 0.5


def _check_error(s: System, ws: Workspace, step: int):
    rows = np.flatnonzero(ws.err_code)
    if rows.size == 0:
        return
    j = rows[0]
    code, site, val = int(ws.err_code[j]), int(ws.err_site[j]), float(ws.err_val[j])
    ws.err_code[:] = 0
    i_row, i_col = divmod(site, s.nx)
    if code == K.ERR_BOND:
        bp = s.bond_params
        what = "bond length"
        unit = (
            f"L (limits: bulk {bp[0, 2]:.4g}..{bp[0, 3]:.4g} L, stiff layer "
            f"{max(bp[1, 2], 0.0):.4g}..{bp[1, 3]:.4g} L)"
        )
    else:
        what, unit = "angle", "rad (limits 0..pi)"
    raise SimulationError(
        f"step {step}: a {what} at site {site} (row {i_row}, column {i_col}) reached "
        f"{val:.6g} {unit}: past the potential's limit; the time step is too large or the "
        "forces too strong",
        step=step,
        site=site,
        quantity=what,
        value=val,
    )


def _schedule(s: System, n_steps: int, field_fn):
    if field_fn is None:
        ang = np.full(n_steps, s.field_angle_rad)
        u0 = np.full(n_steps, s.dipole_coupling * s.extra.get("field_strength", 1.0))
        return u0, ang
    if getattr(field_fn, "vectorized", False):
        a, st = field_fn(np.arange(s.step, s.step + n_steps))
        return s.dipole_coupling * np.asarray(st, dtype=float), np.asarray(a, dtype=float)
    u0 = np.empty(n_steps)
    ang = np.empty(n_steps)
    for t in range(n_steps):
        a, st = field_fn(s.step + t)
        ang[t] = a
        u0[t] = s.dipole_coupling * st
    return u0, ang


def advance(
    system: System,
    n_steps: int,
    *,
    engine: str = "numba",
    workspace: Workspace | None = None,
    field_fn=None,
) -> float:
    """Advance ``system`` in place by ``n_steps``; return the kinetic energy (E) at its first step.

    Parameters
    ----------
    engine : {"numba", "python", "auto"}
    field_fn : callable(step) -> (field_angle_rad, strength), optional
        Time-dependent field; default the system's constant field. With an attribute
        ``vectorized = True`` it is called once with the array of steps and returns arrays.

    Raises
    ------
    SimulationError
        A bond or angle past its limit (the system keeps the last good state of the step
        before), or NaN.
    """
    if n_steps <= 0:
        return float("nan")
    if engine == "auto":
        engine = "numba"
    if engine == "python":
        return _advance_python(system, n_steps, field_fn)
    if engine != "numba":
        raise ValueError(f"engine must be 'numba', 'python' or 'auto', got {engine!r}")
    announce_compilation(K, "simulation")
    s = system
    ws = workspace or Workspace.for_system(s)
    ws.x_b[:] = s.positions
    ws.v_b[:] = s.velocities
    u0, ang = _schedule(s, n_steps, field_fn)
    old_threads = numba.get_num_threads()
    # parallel regions cost a thread wake-up per pass: not worth it for small meshes
    if s.n_sites < PARALLEL_MIN_SITES:
        numba.set_num_threads(1)
    try:
        n_done, in_b = _run(s, ws, n_steps, u0, ang)
    finally:
        numba.set_num_threads(old_threads)
    if in_b:
        s.positions[:] = ws.x_b
        s.velocities[:] = ws.v_b
    s.step += int(n_done)
    if n_done > 0:
        s.field_angle_rad = float(ang[n_done - 1])
    _check_error(s, ws, s.step)
    if not np.isfinite(s.body_positions).all() or not np.isfinite(s.positions[::97]).all():
        raise SimulationError(
            f"step {s.step}: positions became NaN", step=s.step, quantity="position"
        )
    return float(ws.ke_out[0])


def _run(s, ws, n_steps, u0, ang):
    return K.run_steps(
        n_steps,
        s.step,
        s.positions,
        ws.x_b,
        s.velocities,
        s.nx,
        s.ny,
        s.neighbors,
        ws.offsets,
        s.site_type,
        s.dir_kind,
        s.bond_params,
        ws.kind3,
        ws.bx0,
        ws.binvh,
        s.angle_params,
        ws.ax0,
        ws.ainvh,
        ws.n_tab,
        s.potential_form == "analytic",
        ws.v_b,
        ws.block_rows,
        ws.f_virtual,
        s.dt,
        s.site_mass,
        s.gamma,
        s.kT,
        s.seed,
        s.body_sites,
        s.body_offsets,
        s.body_positions,
        s.body_orientations,
        s.body_velocities,
        s.body_angular_velocities,
        u0,
        ang,
        s.bead_diameter,
        s.wca_epsilon,
        s.wca_sigma,
        s.body_mass,
        s.body_inertia,
        ws.bf,
        ws.btq,
        ws.err_code,
        ws.err_site,
        ws.err_val,
        ws.ke_rows,
        ws.ke_out,
        s.area_K,
        s.area0,
    )


def _advance_python(s: System, n_steps: int, field_fn) -> float:
    """Reference integrator: NumPy forces, the same update and the same noise as the kernels."""
    free = np.flatnonzero(s.site_type == FREE)
    nb = s.n_bodies
    amp = math.sqrt(24.0 * s.gamma * s.kT / s.dt)
    ke_first = float("nan")
    u0, ang = _schedule(s, n_steps, field_fn)
    for t in range(n_steps):
        ef = compute_energy_forces(
            s, field_angle_rad=ang[t], dipole_coupling=u0[t], form=kernel_form(s)
        )
        if not np.isfinite(ef.site_forces).all():
            bad = int(np.flatnonzero(~np.isfinite(ef.site_forces).all(axis=1))[0])
            raise SimulationError(
                f"step {s.step}: a term past its limit near site {bad}",
                step=s.step,
                site=bad,
                quantity="bond or angle",
            )
        q = 2 * free
        noise = (
            np.column_stack(
                [uniform_noise(s.seed, s.step, q), uniform_noise(s.seed, s.step, q + 1)]
            )
            - 0.5
        )
        f = ef.site_forces[free] - s.gamma * s.velocities[free] + amp * noise
        v_on = s.velocities[free] + 0.5 * s.dt / s.site_mass * f
        ke = 0.5 * s.site_mass * float(np.sum(v_on**2))
        s.velocities[free] += s.dt / s.site_mass * f
        s.positions[free] += s.dt * s.velocities[free]
        if nb:
            qb = 2 * s.n_sites + 3 * np.arange(nb)
            nz = np.column_stack([uniform_noise(s.seed, s.step, qb + k) for k in range(3)]) - 0.5
            fb = ef.body_forces - s.gamma * s.body_velocities + amp * nz[:, :2]
            tb = ef.body_torques - s.gamma * s.body_angular_velocities + amp * nz[:, 2]
            hv = s.body_velocities + 0.5 * s.dt * fb / s.body_mass
            hw = s.body_angular_velocities + 0.5 * s.dt * tb / s.body_inertia
            ke += 0.5 * s.body_mass * float(np.sum(hv**2)) + 0.5 * s.body_inertia * float(
                np.sum(hw**2)
            )
            s.body_velocities += s.dt * fb / s.body_mass
            s.body_angular_velocities += s.dt * tb / s.body_inertia
            s.body_positions += s.dt * s.body_velocities
            s.body_orientations += s.dt * s.body_angular_velocities
            update_virtual_sites(s)
        if t == 0:
            ke_first = ke
        s.step += 1
        s.field_angle_rad = float(ang[t])
    return ke_first


def kinetic_energy(s: System) -> float:
    """Kinetic energy (E) of the stored half-step velocities of free sites and bodies."""
    free = s.site_type == FREE
    ke = 0.5 * s.site_mass * float(np.sum(s.velocities[free] ** 2))
    ke += 0.5 * s.body_mass * float(np.sum(s.body_velocities**2))
    ke += 0.5 * s.body_inertia * float(np.sum(s.body_angular_velocities**2))
    return ke


def energies(s: System, *, engine: str = "numba", workspace: Workspace | None = None) -> dict:
    """Potential energy per term (E): ``bond``, ``angle``, ``dipole``, ``wca`` (and ``area``
    when the area term is on)."""
    if engine == "python":
        return dict(compute_energy_forces(s, form=kernel_form(s)).energies)
    ws = workspace or Workspace.for_system(s)
    K.mesh_energy(
        s.positions,
        s.nx,
        s.ny,
        s.neighbors,
        s.dir_kind,
        s.bond_params,
        ws.bx0,
        ws.binvh,
        s.angle_params,
        ws.ax0,
        ws.ainvh,
        ws.n_tab,
        s.potential_form == "analytic",
        ws.e_rows,
        s.area_K,
        s.area0,
    )
    bf = np.zeros((s.n_bodies, 2))
    e_dd, e_wca = K.body_pair_forces(
        s.body_positions,
        s.dipole_coupling * s.extra.get("field_strength", 1.0),
        s.bead_diameter,
        s.field_angle_rad,
        s.wca_epsilon,
        s.wca_sigma,
        bf,
    )
    out = {
        "bond": float(ws.e_rows[:, 0].sum()),
        "angle": float(ws.e_rows[:, 1].sum()),
        "dipole": float(e_dd),
        "wca": float(e_wca),
    }
    if s.area_K > 0.0:
        out["area"] = float(ws.e_rows[:, 2].sum())
    return out


def check_time_step(s: System) -> dict:
    """Estimate the stiffest oscillation and compare with dt.

    The curvature of every term at the current configuration bounds the local stiffness: a free
    site with its bonds (curvature K_kind each, summed over its bonds: a Gershgorin bound) and
    angles (curvature K_theta / r^2 per angle end, 3 angles per bond end, and 6 more at the
    vertex), a body with its boundary bonds and the WCA contact curvature. Returns
    ``{"omega_max": 1/tau, "period_min": tau, "steps_per_period": float, "where": str}``;
    the velocity Verlet is unstable for omega dt >= 2 and inaccurate above ~0.5.
    """
    a = s.lattice_constant
    kb = s.bond_params[:, 0]
    kth = s.angle_params[0]
    kind = s.dir_kind
    kk = np.where(kind >= 0, kb[np.clip(kind, 0, 1)], 0.0)
    nbr_virtual = (s.site_type[np.clip(s.neighbors, 0, None)] == VIRTUAL) & (kind >= 0)
    # mass-weighted Gershgorin row sum: K (diagonal) + K sqrt(m_i / m_j) (off-diagonal)
    w = np.where(nbr_virtual, math.sqrt(s.site_mass / s.body_mass), 1.0)
    bond_sum = kk.sum(axis=1)
    angle_term = 12.0 * kth / a**2  # 6 angles as vertex (2 arms) + 12 as end, ~1/r^2 each
    site_k = (kk * (1.0 + w)).sum(axis=1) + angle_term
    free = s.site_type == FREE
    omega_site = math.sqrt(site_k[free].max() / s.site_mass) if free.any() else 0.0
    omega_body = 0.0
    if s.n_bodies:
        per_body = np.array([2.0 * bond_sum[s.body_sites[b]].sum() for b in range(s.n_bodies)])
        # WCA curvature at r = sigma * 1.0: 4 eps (156 - 42) / sigma^2 = 456 eps / sigma^2
        wca_k = 456.0 * s.wca_epsilon / s.wca_sigma**2 if s.n_bodies > 1 else 0.0
        omega_body = math.sqrt((per_body.max() + 2 * wca_k) / s.body_mass)
    omega = max(omega_site, omega_body)
    where = "mesh site" if omega_site >= omega_body else "particle"
    period = 2 * math.pi / omega if omega > 0 else math.inf
    return {
        "omega_max": omega,
        "period_min": period,
        "steps_per_period": period / s.dt,
        "omega_dt": omega * s.dt,
        "where": where,
    }
