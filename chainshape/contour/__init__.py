"""Chain contours from confocal stacks: segmentation, centre lines, measures, overlays.

* :mod:`chainshape.contour.extract`: :func:`extract_chains` (the whole pipeline, stacks and
  time series) returning a :class:`ChainSet`;
* :mod:`chainshape.contour.segment`, :mod:`~chainshape.contour.centerline`,
  :mod:`~chainshape.contour.measure`: its stages; :mod:`~chainshape.contour.overlay`: the overlay
  figure;
* :mod:`chainshape.contour.microscopy`: synthetic confocal stacks of known chains.
"""

from __future__ import annotations

from .extract import (
    CHAINS_COLUMNS,
    CONTOURS_COLUMNS,
    ChainSet,
    calibrate_z_scale,
    extract_chains,
    parse_direction,
)
from .segment import REJECTED_COLUMNS, segment

__all__ = [
    "CHAINS_COLUMNS",
    "CONTOURS_COLUMNS",
    "REJECTED_COLUMNS",
    "ChainSet",
    "calibrate_z_scale",
    "extract_chains",
    "parse_direction",
    "segment",
]
