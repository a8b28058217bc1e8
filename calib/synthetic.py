"""Synthetic calibration data with known truth: VSM curves, magnetophoresis tracks, percolation
tables, field scans, chain tables. Every generator takes a ``seed`` and returns a DataFrame in the
column format the corresponding ``calib`` step reads.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from labframe.constants import K_B_J_PER_K, MU0_T_M_PER_A

__all__ = [
    "chain_table",
    "field_grid_scan",
    "field_line_scan",
    "lognormal_moments",
    "magnetophoresis_tracks",
    "percolation_table",
    "separation_curve",
    "vsm_curve",
]


def vsm_curve(
    *,
    Ms_Am2_per_kg: float,
    core_moment_Am2: float,
    temperature_K: float = 295.0,
    H_max_kA_per_m: float = 900.0,
    n_per_branch: int = 60,
    noise_sd_Am2_per_kg: float = 0.0,
    chi_m3_per_kg: float = 0.0,
    loop_offset_Am2_per_kg: float = 0.0,
    seed: int = 0,
) -> pd.DataFrame:
    """A VSM sweep 0 -> H_max -> 0 (as in SI Fig. S1b): columns ``H_kA_per_m, M_Am2_per_kg``.

    ``loop_offset_Am2_per_kg`` adds ``+offset * (1 - H/H_max)`` on the down branch (a remanence-
    like hysteresis) to test the hysteresis check.
    """
    rng = np.random.default_rng(seed)
    up = np.linspace(0.0, H_max_kA_per_m, n_per_branch)
    down = up[::-1][1:]
    H = np.concatenate([up, down])
    a = core_moment_Am2 * MU0_T_M_PER_A / (K_B_J_PER_K * temperature_K)
    x = a * H * 1e3
    with np.errstate(divide="ignore", invalid="ignore"):
        L = np.where(np.abs(x) < 1e-6, x / 3, 1 / np.tanh(x) - 1 / x)
    M = Ms_Am2_per_kg * L + chi_m3_per_kg * H * 1e3
    M[n_per_branch:] += loop_offset_Am2_per_kg * (1 - down / H_max_kA_per_m)
    M = M + rng.normal(0, noise_sd_Am2_per_kg, M.size) if noise_sd_Am2_per_kg > 0 else M
    return pd.DataFrame({"H_kA_per_m": H, "M_Am2_per_kg": M})


def lognormal_moments(n: int, mean: float, spread_rel: float, rng) -> np.ndarray:
    """``n`` log-normal values with the given mean and relative standard deviation."""
    s = math.sqrt(math.log1p(spread_rel**2))
    return mean * np.exp(rng.normal(-s * s / 2, s, n))


def magnetophoresis_tracks(
    *,
    n_particles: int,
    moment_mean_Am2: float,
    moment_spread_rel: float,
    viscosity_Pa_s: float,
    gradient_T_per_m: float,
    bead_diameter_um: float,
    frame_interval_s: float,
    n_frames: int,
    temperature_K: float = 295.0,
    axis: str = "x",
    direction_sign: float = 1.0,
    background_flow_um_per_s: tuple[float, float] = (0.0, 0.0),
    localization_sd_um: float = 0.0,
    field_of_view_um: float = 200.0,
    seed: int = 0,
    return_truth: bool = False,
):
    """Tracks of beads pulled along ``axis`` by ``F = m |grad B|`` in a Newtonian liquid.

    Each bead drifts at ``v_i = m_i |grad B| / (6 pi eta R)`` (moments log-normal with the given
    mean and relative spread) plus ``background_flow_um_per_s`` (common to all), and diffuses
    with ``D = kT / (6 pi eta R)``; Gaussian localisation noise is added to every position.
    Columns: ``frame, particle, t_s, x_um, y_um``. With ``return_truth`` also returns the
    per-bead moments (A m^2) and velocities (um/s).
    """
    rng = np.random.default_rng(seed)
    R = bead_diameter_um * 0.5e-6
    drag = 6 * math.pi * viscosity_Pa_s * R
    m = lognormal_moments(n_particles, moment_mean_Am2, moment_spread_rel, rng)
    v_um_s = m * gradient_T_per_m / drag * 1e6 * direction_sign
    D_um2_s = K_B_J_PER_K * temperature_K / drag * 1e12
    ax = 0 if axis == "x" else 1
    rows = []
    t = np.arange(n_frames) * frame_interval_s
    for i in range(n_particles):
        start = rng.uniform(0, field_of_view_um, 2)
        steps = rng.normal(0, math.sqrt(2 * D_um2_s * frame_interval_s), (n_frames - 1, 2))
        pos = np.vstack([start, start + np.cumsum(steps, axis=0)])
        pos[:, ax] += v_um_s[i] * t
        pos[:, 0] += background_flow_um_per_s[0] * t
        pos[:, 1] += background_flow_um_per_s[1] * t
        if localization_sd_um > 0:
            pos = pos + rng.normal(0, localization_sd_um, pos.shape)
        rows.append(
            pd.DataFrame(
                {
                    "frame": np.arange(n_frames),
                    "particle": i,
                    "t_s": t,
                    "x_um": pos[:, 0],
                    "y_um": pos[:, 1],
                }
            )
        )
    tracks = pd.concat(rows, ignore_index=True)
    if return_truth:
        return tracks, m, v_um_s
    return tracks


def percolation_table(
    *,
    G0_Pa: float,
    c_star_wt_percent: float,
    t: float,
    c_wt_percent,
    rel_noise: float = 0.1,
    with_errors: bool = True,
    seed: int = 0,
) -> pd.DataFrame:
    """``G' = G0 (c - c*)^t`` with log-normal noise of relative size ``rel_noise``.

    Columns ``c_wt_percent, G_storage_Pa[, G_storage_err_Pa]`` (the error column is the
    noise's standard deviation, ``rel_noise * G_true``).
    """
    rng = np.random.default_rng(seed)
    c = np.asarray(c_wt_percent, dtype=float)
    G = G0_Pa * (c - c_star_wt_percent) ** t
    Gn = G * np.exp(rng.normal(0, rel_noise, c.size))
    df = pd.DataFrame({"c_wt_percent": c, "G_storage_Pa": Gn})
    if with_errors:
        df["G_storage_err_Pa"] = rel_noise * Gn
    return df


def field_line_scan(
    *,
    B0_mT: float,
    curvature_per_mm2: float,
    x_mm,
    center_mm: float = 0.0,
    noise_mT: float = 0.0,
    seed: int = 0,
) -> pd.DataFrame:
    """``B(x) = B0 (1 + k (x - x0)^2)`` plus noise: columns ``x_mm, B_mT``."""
    rng = np.random.default_rng(seed)
    x = np.asarray(x_mm, dtype=float)
    B = B0_mT * (1 + curvature_per_mm2 * (x - center_mm) ** 2)
    return pd.DataFrame(
        {"x_mm": x, "B_mT": B + rng.normal(0, noise_mT, x.size) if noise_mT > 0 else B}
    )


def field_grid_scan(
    *,
    B0_mT: float,
    kx_per_mm2: float,
    ky_per_mm2: float,
    x_mm,
    y_mm,
    noise_mT: float = 0.0,
    seed: int = 0,
) -> pd.DataFrame:
    """``B = B0 (1 + kx x^2 + ky y^2)`` on a grid: columns ``x_mm, y_mm, B_mT``."""
    rng = np.random.default_rng(seed)
    X, Y = np.meshgrid(np.asarray(x_mm, float), np.asarray(y_mm, float))
    B = B0_mT * (1 + kx_per_mm2 * X**2 + ky_per_mm2 * Y**2)
    if noise_mT > 0:
        B = B + rng.normal(0, noise_mT, B.shape)
    return pd.DataFrame({"x_mm": X.ravel(), "y_mm": Y.ravel(), "B_mT": B.ravel()})


def separation_curve(
    *,
    separation_mm,
    B_max_mT: float = 101.0,
    decay_mm: float = 8.0,
    noise_mT: float = 0.0,
    seed: int = 0,
) -> pd.DataFrame:
    """A four-magnet array's centre field falling with separation: ``separation_mm, B_mT``."""
    rng = np.random.default_rng(seed)
    s = np.asarray(separation_mm, dtype=float)
    B = B_max_mT / (1 + (s / decay_mm) ** 2) ** 1.5
    if noise_mT > 0:
        B = B + rng.normal(0, noise_mT, s.size)
    return pd.DataFrame({"separation_mm": s, "B_mT": B})


def chain_table(
    *,
    bead_diameter_um: float,
    bead_sd_um: float,
    n_chains: int,
    n_beads_range: tuple[int, int] = (5, 40),
    length_noise_um: float = 0.0,
    seed: int = 0,
) -> pd.DataFrame:
    """Chains of touching beads: ``chain, length_um, n_beads`` (length = sum of diameters)."""
    rng = np.random.default_rng(seed)
    n = rng.integers(n_beads_range[0], n_beads_range[1] + 1, n_chains)
    L = np.array([rng.normal(bead_diameter_um, bead_sd_um, k).sum() for k in n])
    if length_noise_um > 0:
        L = L + rng.normal(0, length_noise_um, n_chains)
    return pd.DataFrame({"chain": np.arange(n_chains), "length_um": L, "n_beads": n})
