"""The hexagonal (triangular-lattice) bead-spring mesh and the placement of chains on it.

Site ``s = j * nx + i`` sits in row ``j`` (0 <= j < ny), column ``i`` (0 <= i < nx) at
``x = (i + (j % 2) / 2) a``, ``y = j (sqrt(3) / 2) a``. The six neighbours of a site are numbered
counter-clockwise from +x: direction k points at ``k * 60`` degrees. In an even row the index
offsets are ``(+1, +nx, +nx - 1, -1, -nx - 1, -nx)``, in an odd row
``(+1, +nx + 1, +nx, -1, -nx, -nx + 1)``; neighbour ``k`` of a site sees the site as its
neighbour ``(k + 3) % 6``. Sites in the first and last row and column are the fixed boundary.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from labframe.errors import InputError, check_finite_columns

__all__ = [
    "OFFSETS_EVEN",
    "OFFSETS_ODD",
    "body_lattice_offsets",
    "body_site_indices",
    "build_mesh",
    "chain_centres_from_contours",
    "mesh_centre",
    "snap_to_site",
]

SQRT3_2 = math.sqrt(3.0) / 2.0


def OFFSETS_EVEN(nx: int) -> np.ndarray:  # noqa: N802 - a constant-like function
    """Index offsets of the 6 neighbours of a site in an even row."""
    return np.array([1, nx, nx - 1, -1, -nx - 1, -nx], dtype=np.int64)


def OFFSETS_ODD(nx: int) -> np.ndarray:  # noqa: N802
    """Index offsets of the 6 neighbours of a site in an odd row."""
    return np.array([1, nx + 1, nx, -1, -nx, -nx + 1], dtype=np.int64)


def build_mesh(nx: int, ny: int, a: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unstrained mesh.

    Returns
    -------
    positions : (nx * ny, 2) ndarray, L
    neighbors : (nx * ny, 6) int64 ndarray
        Neighbour site in direction k, -1 where it would be outside the mesh.
    fixed : (nx * ny,) bool ndarray
        The boundary sites.
    """
    j, i = np.divmod(np.arange(nx * ny, dtype=np.int64), nx)
    pos = np.empty((nx * ny, 2), dtype=np.float64)
    pos[:, 0] = (i + 0.5 * (j % 2)) * a
    pos[:, 1] = j * (SQRT3_2 * a)
    odd = (j % 2).astype(bool)
    # (di, dj) per direction for even / odd rows
    di_even = np.array([1, 0, -1, -1, -1, 0])
    di_odd = np.array([1, 1, 0, -1, 0, 1])
    dj = np.array([0, 1, 1, 0, -1, -1])
    di = np.where(odd[:, None], di_odd[None, :], di_even[None, :])
    ni = i[:, None] + di
    nj = j[:, None] + dj[None, :]
    inside = (ni >= 0) & (ni < nx) & (nj >= 0) & (nj < ny)
    neighbors = np.where(inside, nj * nx + ni, -1).astype(np.int64)
    fixed = (i == 0) | (i == nx - 1) | (j == 0) | (j == ny - 1)
    return pos, neighbors, fixed


def mesh_centre(nx: int, ny: int, a: float) -> np.ndarray:
    """Centre of the mesh's bounding box, (2,) L."""
    return np.array([(nx - 1) * a / 2.0 + a / 4.0, (ny - 1) * SQRT3_2 * a / 2.0])


def snap_to_site(xy, nx: int, ny: int, a: float) -> int:
    """Index of the mesh site nearest to the point ``xy`` (L, mesh coordinates); -1 if outside."""
    x, y = float(xy[0]), float(xy[1])
    j0 = int(round(y / (SQRT3_2 * a)))
    best, best_d = -1, math.inf
    for j in (j0 - 1, j0, j0 + 1):
        if not 0 <= j < ny:
            continue
        i = int(round(x / a - 0.5 * (j % 2)))
        for ii in (i - 1, i, i + 1):
            if 0 <= ii < nx:
                d = (x - (ii + 0.5 * (j % 2)) * a) ** 2 + (y - j * SQRT3_2 * a) ** 2
                if d < best_d:
                    best, best_d = j * nx + ii, d
    if best < 0 or best_d > a * a:
        return -1
    return best


def body_lattice_offsets(sites_per_diameter: int = 3) -> np.ndarray:
    """Lattice steps of the mesh sites inside a particle of diameter d = n a centred on a site.

    The sites strictly within d / 2 of the centre (the SI: "the seven mesh sites within its
    area" for n = 3), ordered by distance, then by angle counter-clockwise from +x (so that
    for n = 3 the order is the centre, then directions 0..5).

    Returns
    -------
    (n_v, 2) float64 ndarray
        ``(dx, dy)`` in units of a (relative to the centre site).
    """
    n = int(sites_per_diameter)
    r2max = (0.5 * n) ** 2 * (1.0 - 1e-9)
    out = []
    for dj in range(-n, n + 1):
        for di in range(-n, n + 1):
            # a lattice vector: di e0 + dj e60
            dx, dy = di + 0.5 * dj, SQRT3_2 * dj
            if dx * dx + dy * dy < r2max:
                out.append(
                    (round(dx * dx + dy * dy, 9), math.atan2(dy, dx) % (2 * math.pi), dx, dy)
                )
    out.sort()
    return np.array([(o[2], o[3]) for o in out], dtype=np.float64)


def body_site_indices(
    centre: int, neighbors: np.ndarray, nx: int | None = None, sites_per_diameter: int = 3
) -> np.ndarray:
    """The sites of a particle centred on ``centre`` (order of :func:`body_lattice_offsets`).

    For the SI's n = 3 these are the centre and its 6 neighbours (directions 0..5, ``nx`` not
    needed). Entries are -1 where a site would be outside the mesh.
    """
    if sites_per_diameter == 3:
        return np.concatenate([[centre], neighbors[centre]]).astype(np.int64)
    if nx is None:
        raise ValueError("nx is needed for sites_per_diameter != 3")
    ny = neighbors.shape[0] // nx
    j0, i0 = divmod(int(centre), nx)
    off = body_lattice_offsets(sites_per_diameter)
    dj = np.rint(off[:, 1] / SQRT3_2).astype(np.int64)
    j = j0 + dj
    x = (i0 + 0.5 * (j0 % 2)) + off[:, 0]  # column coordinate in units of a
    i = np.rint(x - 0.5 * (j % 2)).astype(np.int64)
    ok = (j >= 0) & (j < ny) & (i >= 0) & (i < nx)
    return np.where(ok, j * nx + i, -1).astype(np.int64)


def chain_centres_from_contours(path: str | Path, *, bead_diameter_um: float) -> list[np.ndarray]:
    """Bead centres along measured contours (a ``contours.csv``), in um, centred on their mean.

    Beads are placed along each chain's contour (ordered by ``s_um``) at arc-length spacing
    ``bead_diameter_um``, as many as fit into the contour length (at least one), starting half a
    spare length from the first end. z is ignored (2D projection).

    Returns
    -------
    list of (n_beads, 2) ndarray, um
        One array per chain, in the order of the ``chain`` column; the set is shifted so that the
        mean of all bead centres is at (0, 0).
    """
    import pandas as pd  # only for reading a contours file: pandas is slow to import

    path = Path(path)
    if not path.is_file():
        raise InputError("contours file not found", file=path, key="chains_file")
    try:
        df = pd.read_csv(path)
    except Exception as exc:  # noqa: BLE001 - any parse error is bad input
        raise InputError(f"cannot read as CSV: {exc}", file=path) from None
    check_finite_columns(df, ["chain", "s_um", "x_um", "y_um"], file=path)
    chains = []
    for cid, g in df.groupby("chain", sort=True):
        g = g.sort_values("s_um")
        xy = g[["x_um", "y_um"]].to_numpy(dtype=float)
        seg = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        length = s[-1]
        n = max(1, int(math.floor(length / bead_diameter_um + 1e-9)))
        start = 0.5 * (length - (n - 1) * bead_diameter_um)
        si = start + bead_diameter_um * np.arange(n)
        if len(xy) == 1:
            pts = np.repeat(xy, n, axis=0)
            if n > 1:
                raise InputError(f"chain {cid} has one point", file=path, key="chain")
        else:
            pts = np.column_stack([np.interp(si, s, xy[:, 0]), np.interp(si, s, xy[:, 1])])
        chains.append(pts)
    if not chains:
        raise InputError("no chains in file", file=path, key="chain")
    mean = np.concatenate(chains).mean(axis=0)
    return [c - mean for c in chains]
