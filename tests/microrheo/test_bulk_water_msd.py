"""Real data with a published answer: the trackpy walkthrough's bulk_water MSD and its GSER.

Published (shared/data/README.md): the ensemble MSD's power-law fit over lags of 1-100 frames is
MSD = A tau^n with n = 1.080 and A = 1.602 um^2/s^n; A = 4 D for 2D tracking gives
eta ~ 1.07-1.09 mPa s; the GSER gives G''/w ~ 1.0 mPa s.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from _bulk_water import bulk_water_tracking

from labframe.constants import K_B_J_PER_K
from microrheo.gser import gser_analysis
from microrheo.msd import compute_msd, fit_power_law

pytestmark = pytest.mark.shared_data

BEAD_RADIUS_UM = 0.5  # 1 um diameter latex beads
T_K = 295.15  # the walkthrough does not say; 20-25 C


@pytest.fixture(scope="module")
def water_msd(bulk_water_dir):
    tracks = bulk_water_tracking(bulk_water_dir).tracks
    # trackpy's emsd: all lags 1..100 frames, no static-error subtraction
    return compute_msd(
        tracks, dims=2, lag_frames=range(1, 101), localization_error_um=None, n_bootstrap=100
    )


def test_published_power_law_fit(water_msd):
    fit = fit_power_law(water_msd.table)
    assert fit.n_points == 100
    assert water_msd.n_particles == 1059
    # published values to their 3-4 digits; 2 % is the task's tolerance (we get 0.1 %)
    assert fit.n == pytest.approx(1.080, rel=0.02)
    assert fit.A_um2_per_s_n == pytest.approx(1.602, rel=0.02)
    # A = 4 D (2D) -> eta = kT / (6 pi a D): 1.07-1.09 mPa s at 20-25 C
    D = fit.A_um2_per_s_n / 4 * 1e-12
    eta = K_B_J_PER_K * T_K / (6 * math.pi * BEAD_RADIUS_UM * 1e-6 * D)
    assert 1.05e-3 < eta < 1.11e-3


@pytest.mark.parametrize("method", ["mason", "crocker", "evans"])
def test_gser_gives_water_like_viscosity(water_msd, method):
    res = gser_analysis(
        water_msd,
        bead_radius_um=BEAD_RADIUS_UM,
        temperature_K=T_K,
        dims=2,
        method=method,
        n_bootstrap=100,
    )
    mod = res.moduli
    eta_w = np.median(mod.G_loss_Pa / mod.omega_rad_s)
    # published G''/w ~ 1.0 mPa s (we get 0.96-1.01 depending on the method); the MSD's
    # upward curvature (n = 1.08) makes it frequency dependent, hence 10 %
    assert eta_w == pytest.approx(1.0e-3, rel=0.1)
    s = res.summary
    assert s["viscosity_Pa_s"] == pytest.approx(1.0e-3, rel=0.1)
    assert 0 < s["viscosity_stderr_Pa_s"] < 0.1e-3
    # a fluid: no elastic plateau, and the super-diffusive slope is flagged
    assert math.isnan(s["plateau_G_storage_Pa"])
    assert any("leaves 0..1" in w for w in res.warnings)
    assert np.median(np.abs(mod.G_storage_Pa) / mod.G_loss_Pa) < 0.3  # small, noisy G'
