"""The shape of the simulated chains: contours and the per-chain table (``chains.csv``) of a
system, shared by the run epilogue (:mod:`.frame`) and the regime checks (:mod:`.regime`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from chainshape.shapes import classify_shape

if TYPE_CHECKING:
    from .system import System

__all__ = ["chain_tables"]


def chain_tables(
    system: System, *, field_angle_deg: float = 90.0
) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Contours (bead centres in um) and the per-chain table of a system.

    chains.csv columns: ``chain, n_beads, length_um`` (n d), ``end_to_end_um``, ``psi_deg``
    (direction of the end-to-end vector from the undeformed axis, perpendicular to
    ``field_angle_deg``; default 90: from +x, the chains' initial direction in the paper's
    geometry; folded into (-90, 90]),
    ``max_deflection_um`` (largest distance of a bead centre from the end-to-end line),
    ``wavelength_um`` (2 x the mean distance between sign changes of the deflection along the
    chain; NaN when it does not change sign inside the chain), ``max_gap_um`` (largest
    surface-to-surface gap between consecutive beads), ``n_pieces`` (pieces separated by gaps >
    0.2 d), ``shape_class`` (:func:`chainshape.shapes.classify_shape`, the classifier of the
    contour extractor, compare and sweep: broken, hairpin, straight, rotated, s-shape, buckled).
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
        if len(xy) < 2:  # a lone bead: nothing to classify but a straight "chain"
            xy = np.vstack([xy, xy + [d_um, 0.0]])
        cls = classify_shape(
            xy[:, 0], xy[:, 1], bead_diameter_um=d_um, field_angle_deg=field_angle_deg
        )
        le, shape = cls.end_to_end_um, cls.shape_class
        wavelength = _sign_change_wavelength(xy, le, d_um)
        rows.append(
            {
                "chain": c,
                "n_beads": len(idx),
                "length_um": len(idx) * d_um,
                "end_to_end_um": le,
                "psi_deg": cls.psi_deg,
                "max_deflection_um": cls.max_deflection_um,
                "wavelength_um": wavelength,
                "max_gap_um": cls.max_gap_um if len(idx) > 1 else 0.0,
                "n_pieces": cls.n_pieces,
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


def _sign_change_wavelength(xy: np.ndarray, le: float, d_um: float) -> float:
    """2 x the mean distance between sign changes of the deflection from the end-to-end line
    (signs counted where |deflection| > 0.05 d); NaN without a sign change inside the chain."""
    if le <= 0:
        return math.nan
    t = (xy[-1] - xy[0]) / le
    dev = (xy - xy[0]) @ np.array([-t[1], t[0]])
    sgn = np.sign(dev[1:-1])
    sgn = sgn[np.abs(dev[1:-1]) > 0.05 * d_um]
    changes = np.flatnonzero(np.diff(sgn) != 0)
    return 2.0 * le / (len(changes) + 1) if len(changes) else math.nan
