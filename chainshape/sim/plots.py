"""Pictures of the mesh and the chains (as the paper's Figs. 9-10) and of the energies.

The plot functions draw into a given matplotlib ``Axes`` (or a new ``Figure``) and return the
Figure; the caller saves it. They never change matplotlib's global state (backend, pyplot).
"""

from __future__ import annotations

import numpy as np
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from .mesh import build_mesh
from .system import System

__all__ = ["mesh_triangles", "plot_energies", "plot_mesh", "triangle_strain"]


def mesh_triangles(system: System) -> np.ndarray:
    """All elementary triangles of the mesh once: (s, n_0, n_1) and (s, n_1, n_2), (n_tri, 3)."""
    nb = system.neighbors
    s = np.arange(system.n_sites)
    tri = []
    for k in (0, 1):
        t = np.column_stack([s, nb[:, k], nb[:, k + 1]])
        tri.append(t[(t >= 0).all(axis=1)])
    return np.concatenate(tri)


def triangle_strain(system: System, tri: np.ndarray | None = None) -> np.ndarray:
    """Shear-strain magnitude of each triangle: half the difference of the principal Green
    strains, from the deformation gradient relative to the unstrained lattice, (n_tri,)."""
    tri = mesh_triangles(system) if tri is None else tri
    ref, _, _ = build_mesh(system.nx, system.ny, system.lattice_constant)
    p = system.positions
    d1 = p[tri[:, 1]] - p[tri[:, 0]]
    d2 = p[tri[:, 2]] - p[tri[:, 0]]
    r1 = ref[tri[:, 1]] - ref[tri[:, 0]]
    r2 = ref[tri[:, 2]] - ref[tri[:, 0]]
    D = np.stack([d1, d2], axis=-1)  # columns
    R = np.stack([r1, r2], axis=-1)
    F = D @ np.linalg.inv(R)
    C = np.swapaxes(F, 1, 2) @ F
    E = 0.5 * (C - np.eye(2))
    tr = 0.5 * (E[:, 0, 0] + E[:, 1, 1])
    dev = np.sqrt((E[:, 0, 0] - tr) ** 2 + E[:, 0, 1] ** 2)
    return dev


def plot_mesh(system: System, *, ax=None, window_beads: float = 6.0, vmax: float | None = None):
    """Mesh coloured by local shear strain, particles as circles of diameter sigma.

    The view is the bounding box of the particles plus ``window_beads`` bead diameters (the whole
    mesh when there are no particles).

    Parameters
    ----------
    system : System
    ax : matplotlib Axes, optional
        Draw there (default: a new Figure of a size fitted to the view).
    window_beads : float
        Margin around the particles, bead diameters.
    vmax : float, optional
        Top of the colour scale (default: the 99.5th percentile of the strain in view).

    Returns
    -------
    matplotlib.figure.Figure
    """
    L = system.length_unit_um
    tri = mesh_triangles(system)
    strain = triangle_strain(system, tri)
    p = system.positions * L
    if system.n_bodies:
        bp = system.body_positions * L
        m = window_beads * system.bead_diameter * L
        lo, hi = bp.min(axis=0) - m, bp.max(axis=0) + m
    else:
        lo, hi = p.min(axis=0), p.max(axis=0)
    cen = p[tri].mean(axis=1)
    sel = ((cen >= lo) & (cen <= hi)).all(axis=1)
    if ax is None:
        fig = Figure(figsize=(8, 8 * (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-9) + 0.8))
        ax = fig.add_subplot()
    fig = ax.figure
    vm = vmax if vmax is not None else max(float(np.percentile(strain[sel], 99.5)), 1e-6)
    tpc = ax.tripcolor(
        p[:, 0],
        p[:, 1],
        tri[sel],
        facecolors=strain[sel],
        cmap="viridis",
        vmin=0.0,
        vmax=vm,
        edgecolors="face",
        linewidth=0.0,
    )
    ax.triplot(p[:, 0], p[:, 1], tri[sel], color="k", lw=0.15, alpha=0.4)
    if system.n_bodies:
        circles = [Circle(xy, system.wca_sigma * L / 2.0) for xy in system.body_positions * L]
        ax.add_collection(
            PatchCollection(circles, facecolor="tab:red", edgecolor="k", alpha=0.85, lw=0.5)
        )
        e = np.array([np.cos(system.field_angle_rad), np.sin(system.field_angle_rad)])
        c = lo + 0.08 * (hi - lo)
        ax.annotate(
            "",
            xy=c + e * 0.06 * (hi - lo).max(),
            xytext=c,
            arrowprops={"arrowstyle": "->", "color": "w", "lw": 2},
        )
        ax.text(c[0], c[1], " B", color="w", va="center")
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (um)")
    ax.set_ylabel("y (um)")
    ax.set_title(f"step {system.step}, {system.boundary_layer} boundary layer")
    fig.colorbar(tpc, ax=ax, label="local shear strain", shrink=0.8)
    return fig


def plot_energies(df, *, ax=None):
    """Energy terms (E = kT) and the kinetic temperature against time.

    Parameters
    ----------
    df : DataFrame
        ``energies.csv`` columns (:data:`chainshape.sim.frame.ENERGY_COLUMNS`).
    ax : matplotlib Axes or pair of Axes, optional
        One Axes: the energies only; a pair: energies and temperature. Default a new Figure
        with both panels sharing the time axis.

    Returns
    -------
    matplotlib.figure.Figure
    """
    if ax is None:
        fig = Figure(figsize=(7, 6))
        a1 = fig.add_subplot(2, 1, 1)
        a2 = fig.add_subplot(2, 1, 2, sharex=a1)
    elif isinstance(ax, (tuple, list)):
        a1, a2 = ax
    else:
        a1, a2 = ax, None
    for col in ("E_bond", "E_angle", "E_dipole", "E_wca", "E_kinetic"):
        a1.plot(df["time_tau"], df[col], label=col)
    a1.set_ylabel("energy (kT)")
    a1.legend(fontsize=8)
    if a2 is None:
        a1.set_xlabel("time (tau)")
    else:
        a2.plot(df["time_tau"], df["temperature_kT"])
        a2.set_ylabel("kinetic temperature (kT)")
        a2.set_xlabel("time (tau)")
    return a1.figure
