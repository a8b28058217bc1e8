"""Published-answer test: the trackpy walkthrough on the real bulk_water video.

README of the data: 183 514 features, 13 715 raw trajectories, 1 505 after the stub filter,
1 059 after the appearance filter, drift at the last frame about (x, y) = (18.5, 5.6) px.
"""

from __future__ import annotations

import numpy as np
import pytest
from _bulk_water import PIXEL_SIZE_UM, bulk_water_tracking

from labframe import columns as C

pytestmark = pytest.mark.shared_data

PUBLISHED = {
    "n_features": 183_514,
    "n_raw_trajectories": 13_715,
    "n_after_stub_filter": 1_505,
    "n_after_appearance_filter": 1_059,
}


@pytest.fixture(scope="module")
def result(bulk_water_dir):
    return bulk_water_tracking(bulk_water_dir)


@pytest.mark.parametrize("key", list(PUBLISHED))
def test_counts_match_walkthrough(result, key):
    # the brief allows 1 %: trackpy versions differ slightly in tie-breaking
    assert result.counts[key] == pytest.approx(PUBLISHED[key], rel=0.01)


def test_drift_at_last_frame(result):
    d = result.drift_at_last_frame_um()
    # published "about (18.5, 5.6) px": quoted to 0.1 px
    assert d["x"] / PIXEL_SIZE_UM == pytest.approx(18.5, abs=0.1)
    assert d["y"] / PIXEL_SIZE_UM == pytest.approx(5.6, abs=0.1)
    assert len(result.drift) == 300
    assert result.drift[C.T_S].iloc[-1] == pytest.approx(299 / 24)


def test_tracks_are_drift_corrected_in_um(result):
    t = result.tracks
    drift_x = result.drift.set_index(C.FRAME)["drift_x_um"].reindex(t[C.FRAME]).to_numpy()
    np.testing.assert_allclose(t[C.X_UM], t[C.X_LOCATED_PX] * PIXEL_SIZE_UM - drift_x, atol=1e-9)
    assert t[C.PARTICLE].nunique() == result.counts["n_after_appearance_filter"]
    assert {C.MASS, C.SIZE, C.ECC, C.SIGNAL} <= set(t.columns)
    # the appearance filter is applied row by row
    assert (t[C.MASS] > 50).all()
    assert (t[C.SIZE] < 2.6).all()
    assert (t[C.ECC] < 0.3).all()
    assert result.warnings == []
