"""Synthetic inputs of every calib step, with known answers, shared by the calib test modules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from calib.magnetization import langevin
from calib.synthetic import (
    chain_table,
    field_grid_scan,
    field_line_scan,
    magnetophoresis_tracks,
    percolation_table,
    separation_curve,
    vsm_curve,
)
from labframe.constants import K_B_J_PER_K, MU0_T_M_PER_A


@pytest.fixture(scope="session")
def mp_moment_Am2() -> float:
    """Bead moment at 32.7 mT of 1.48 um beads, 1700 kg/m^3, Ms 20 A m^2/kg, mu_p 2e-19 A m^2."""
    H = 32.7e-3 / MU0_T_M_PER_A
    M = 20 * langevin(np.array([2e-19 * MU0_T_M_PER_A * H / (K_B_J_PER_K * 295)]))[0]
    return 4 / 3 * math.pi * (0.74e-6) ** 3 * 1700 * M


@pytest.fixture(scope="session")
def calib_inputs(tmp_path_factory, mp_moment_Am2):
    """A folder with vsm.csv, tracks.csv, perc.csv, line.csv, grid.csv, sep.csv, chains.csv."""
    d = tmp_path_factory.mktemp("calib")
    vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1).to_csv(
        d / "vsm.csv", index=False
    )
    magnetophoresis_tracks(
        n_particles=40,
        moment_mean_Am2=mp_moment_Am2,
        moment_spread_rel=0.2,
        viscosity_Pa_s=0.61,
        gradient_T_per_m=36.3,
        bead_diameter_um=1.48,
        frame_interval_s=1.0,
        n_frames=60,
        seed=2,
    ).to_csv(d / "tracks.csv", index=False)
    percolation_table(
        G0_Pa=600,
        c_star_wt_percent=2.74,
        t=1.9,
        c_wt_percent=[2.76, 2.78, 2.8, 2.85, 2.9, 3.0, 3.1, 3.25, 3.4, 3.6],
        rel_noise=0.1,
        seed=1,
    ).to_csv(d / "perc.csv", index=False)
    field_line_scan(
        B0_mT=216.4, curvature_per_mm2=-1e-3, x_mm=np.linspace(-5, 5, 41), noise_mT=0.02, seed=1
    ).to_csv(d / "line.csv", index=False)
    g = np.linspace(-3, 3, 13)
    field_grid_scan(
        B0_mT=216.4, kx_per_mm2=-1e-3, ky_per_mm2=-2e-3, x_mm=g, y_mm=g, noise_mT=0.02, seed=1
    ).to_csv(d / "grid.csv", index=False)
    separation_curve(separation_mm=np.linspace(0, 30, 11)).to_csv(d / "sep.csv", index=False)
    chain_table(bead_diameter_um=1.48, bead_sd_um=0.13, n_chains=20, seed=1).to_csv(
        d / "chains.csv", index=False
    )
    return d
