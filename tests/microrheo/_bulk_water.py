"""The trackpy walkthrough's tracking of the bulk_water video, run once per pytest process.

``bulk_water_tracking(folder)`` is cached, so the tracking test and the analysis engineer's
bulk-water MSD test share one run (about 10-20 s on two cores).
"""

from __future__ import annotations

import functools
from pathlib import Path

from microrheo.track import TrackingResult, track

#: published calibration (README of the data): 100/285 um per pixel, 24 frames per second
PIXEL_SIZE_UM = 100 / 285
FRAME_INTERVAL_S = 1 / 24
#: the walkthrough's parameters (search range 5 px, given here in um)
WALKTHROUGH = dict(
    channel=1,  # green channel of the RGBA PNGs (gives the published counts; luminance does not)
    diameter_px=11,
    minmass=20,
    invert=True,
    search_range_um=5 * PIXEL_SIZE_UM,
    memory=3,
    min_length=25,
    min_mass=50,
    max_size_px=2.6,
    max_ecc=0.3,
    drift_correction=True,
    processes=2,
)


@functools.cache
def _cached(folder: Path) -> TrackingResult:
    return track(
        folder, pixel_size_um=PIXEL_SIZE_UM, frame_interval_s=FRAME_INTERVAL_S, **WALKTHROUGH
    )


def bulk_water_tracking(folder) -> TrackingResult:
    """Track ``folder`` (the bulk_water frames) with the walkthrough parameters, once per process.

    Returns
    -------
    TrackingResult
        Drift-corrected tracks of the 1 059 trajectories that pass the walkthrough's filters.
    """
    return _cached(Path(folder).resolve())
