"""The shape of the simulated chains: contours and the per-chain table (``chains.csv``) of a
system, shared by the run epilogue (:mod:`.frame`) and the regime checks (:mod:`.regime`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

if TYPE_CHECKING:
    from .system import System

__all__ = ["chain_tables"]


def chain_tables(system: System) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Contours (bead centres in um) and the per-chain table of a system.

    chains.csv columns: ``chain, n_beads, length_um`` (n d), ``end_to_end_um``, ``psi_deg``
    (direction of the end-to-end vector, counter-clockwise from +x, folded into (-90, 90]),
    ``max_deflection_um`` (largest distance of a bead centre from the end-to-end line),
    ``wavelength_um`` (2 x the mean distance between sign changes of the deflection along the
    chain; NaN when it does not change sign inside the chain), ``max_gap_um`` (largest
    surface-to-surface gap between consecutive beads), ``n_pieces`` (pieces separated by gaps >
    0.2 d), ``shape_class`` ("broken" if more than one piece, "buckled" if the deflection exceeds
    d / 2, "straight" otherwise).
    """
    L = system.length_unit_um
    d_um = system.bead_diameter * L
    crow, rows = [], []
    for c in range(system.n_chains):
        idx = np.flatnonzero(system.body_chain == c)
        idx = idx[np.argsort(system.body_bead[idx])]
        xy = system.body_positions[idx] * L
        seg = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        for k in range(len(xy)):
            crow.append((c, s[k], xy[k, 0], xy[k, 1], 0.0))
        e2e = xy[-1] - xy[0]
        le = float(np.hypot(*e2e))
        if le > 0:
            t = e2e / le
            dev = (xy - xy[0]) @ np.array([-t[1], t[0]])
            psi = math.degrees(math.atan2(t[1], t[0]))
            psi = (psi + 90.0) % 180.0 - 90.0
            if psi == -90.0:
                psi = 90.0
        else:
            dev = np.zeros(len(xy))
            psi = 0.0
        maxdev = float(np.max(np.abs(dev))) if len(dev) else 0.0
        sgn = np.sign(dev[1:-1])
        sgn = sgn[np.abs(dev[1:-1]) > 0.05 * d_um]
        changes = np.flatnonzero(np.diff(sgn) != 0)
        wavelength = 2.0 * le / (len(changes) + 1) if len(changes) else math.nan
        gaps = seg - d_um
        n_pieces = 1 + int(np.sum(gaps > 0.2 * d_um))
        shape = "broken" if n_pieces > 1 else ("buckled" if maxdev > 0.5 * d_um else "straight")
        rows.append(
            {
                "chain": c,
                "n_beads": len(idx),
                "length_um": len(idx) * d_um,
                "end_to_end_um": le,
                "psi_deg": psi,
                "max_deflection_um": maxdev,
                "wavelength_um": wavelength,
                "max_gap_um": float(gaps.max()) if len(gaps) else 0.0,
                "n_pieces": n_pieces,
                "shape_class": shape,
            }
        )
    contours = pd.DataFrame(crow, columns=["chain", "s_um", "x_um", "y_um", "z_um"])
    chains = pd.DataFrame(
        rows,
        columns=[
            "chain",
            "n_beads",
            "length_um",
            "end_to_end_um",
            "psi_deg",
            "max_deflection_um",
            "wavelength_um",
            "max_gap_um",
            "n_pieces",
            "shape_class",
        ],
    )
    return contours, chains
