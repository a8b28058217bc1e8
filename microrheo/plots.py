"""PNG figures of the microrheology steps (matplotlib, Agg canvas: no display needed).

Each function draws one figure and writes it to ``path``; none touches pyplot's global state.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from labframe import columns as C
from labframe.figures import new_axes, save_figure

__all__ = ["plot_moduli", "plot_msd", "plot_trajectories"]


def plot_trajectories(
    tracks: pd.DataFrame,
    image,
    path,
    *,
    pixel_size_um: float | None = None,
    max_tracks: int = 2000,
    title: str | None = None,
) -> Path:
    """Trajectories drawn over a frame.

    Parameters
    ----------
    tracks : DataFrame
        ``particle, frame`` and either pixel positions ``x, y`` (as located) or ``x_um, y_um``
        together with ``pixel_size_um``.
    image : (ny, nx) ndarray or None
        The frame to draw under the tracks (e.g. the first one); None draws no image.
    path : str or Path
        PNG to write.
    pixel_size_um : float, optional
        Needed only when the tracks have no pixel columns.
    max_tracks : int
        Longest trajectories drawn at most (for legibility and speed).
    """
    fig, ax = new_axes(figsize=(6.0, 6.0 * 0.75))
    if image is not None:
        img = np.asarray(image, dtype=float)
        if img.ndim == 3:  # (z, y, x): maximum projection
            img = img.max(axis=0)
        ax.imshow(img, cmap="gray", origin="upper", interpolation="nearest")
    if C.X_LOCATED_PX in tracks.columns and C.Y_LOCATED_PX in tracks.columns:
        # as located, so the trajectories lie on the image (x, y are drift-corrected)
        xs, ys = tracks[C.X_LOCATED_PX].to_numpy(float), tracks[C.Y_LOCATED_PX].to_numpy(float)
    elif C.X_PX in tracks.columns and C.Y_PX in tracks.columns:
        xs, ys = tracks[C.X_PX].to_numpy(float), tracks[C.Y_PX].to_numpy(float)
    elif pixel_size_um:
        xs = tracks[C.X_UM].to_numpy(float) / pixel_size_um
        ys = tracks[C.Y_UM].to_numpy(float) / pixel_size_um
    else:
        raise ValueError("tracks need pixel columns x, y or a pixel_size_um")
    t = pd.DataFrame(
        {"p": tracks[C.PARTICLE].to_numpy(), "f": tracks[C.FRAME].to_numpy(), "x": xs, "y": ys}
    ).sort_values(["p", "f"])
    sizes = t.groupby("p").size().sort_values(ascending=False)
    keep = set(sizes.index[:max_tracks])
    for _, g in t[t["p"].isin(keep)].groupby("p"):
        ax.plot(g["x"], g["y"], lw=0.8)
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    if image is None:
        ax.invert_yaxis()
        ax.set_aspect("equal")
    ax.set_title(
        title
        or f"{len(sizes)} trajectories"
        + (f" ({max_tracks} longest drawn)" if len(sizes) > max_tracks else "")
    )
    return save_figure(fig, path)


def plot_msd(
    msd_table: pd.DataFrame,
    path,
    *,
    noise_floor_um2: float | None = None,
    fit=None,
    title: str | None = None,
) -> Path:
    """Ensemble MSD with error bars, the uncorrected MSD and the fitted noise floor.

    Parameters
    ----------
    msd_table : DataFrame
        ``lag_s, msd_um2[, msd_sem_um2, msd_uncorrected_um2]``.
    path : str or Path
    noise_floor_um2 : float, optional
        ``2 d sigma^2`` subtracted, drawn as a horizontal line.
    fit : :class:`microrheo.msd.PowerLawFit`, optional
        Drawn as a line.
    """
    fig, ax = new_axes()
    lag = msd_table[C.LAG_S].to_numpy(float)
    m = msd_table[C.MSD_UM2].to_numpy(float)
    pos = m > 0
    sem = msd_table[C.MSD_SEM_UM2].to_numpy(float) if C.MSD_SEM_UM2 in msd_table.columns else None
    ax.errorbar(
        lag[pos],
        m[pos],
        yerr=None if sem is None else sem[pos],
        fmt="o",
        ms=3,
        capsize=2,
        label="MSD (static error subtracted)",
    )
    if "msd_uncorrected_um2" in msd_table.columns and noise_floor_um2:
        ax.plot(
            lag,
            msd_table["msd_uncorrected_um2"].to_numpy(float),
            ".",
            color="0.6",
            label="MSD as measured",
        )
    if noise_floor_um2 and noise_floor_um2 > 0:
        ax.axhline(
            noise_floor_um2,
            color="tab:red",
            ls="--",
            label=f"noise floor 2 d sigma^2 = {noise_floor_um2:.2g} um^2",
        )
    if fit is not None:
        tt = np.geomspace(*fit.lag_range_s, 50)
        ax.plot(
            tt,
            fit.A_um2_per_s_n * tt**fit.n,
            "k-",
            lw=1,
            label=f"A tau^n: n = {fit.n:.3f}, A = {fit.A_um2_per_s_n:.3g} um^2/s^n",
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("lag time (s)")
    ax.set_ylabel("MSD (um^2)")
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title)
    return save_figure(fig, path)


def plot_moduli(
    moduli: pd.DataFrame, path, *, summary: dict | None = None, title: str | None = None
) -> Path:
    """G'(w) and G''(w) with their bootstrap bands (when present) on log axes.

    Parameters
    ----------
    moduli : DataFrame
        ``omega_rad_s, G_storage_Pa, G_loss_Pa`` and optionally the band columns.
    path : str or Path
    summary : dict, optional
        The GSER summary; its plateau is drawn as a line.
    """
    fig, ax = new_axes()
    w = moduli[C.OMEGA_RAD_S].to_numpy(float)
    for col, lo, hi, lab, colr in (
        (C.G_STORAGE_PA, C.G_STORAGE_LOW_PA, C.G_STORAGE_HIGH_PA, "G'", "tab:blue"),
        (C.G_LOSS_PA, C.G_LOSS_LOW_PA, C.G_LOSS_HIGH_PA, "G''", "tab:orange"),
    ):
        g = moduli[col].to_numpy(float)
        ok = g > 0
        ax.plot(w[ok], g[ok], "o-", ms=3, color=colr, label=lab)
        if lo in moduli.columns and hi in moduli.columns:
            low = moduli[lo].to_numpy(float)
            high = moduli[hi].to_numpy(float)
            okb = np.isfinite(low) & np.isfinite(high) & (high > 0)
            ax.fill_between(
                w[okb],
                np.clip(low[okb], high[okb] * 1e-3, None),
                high[okb],
                color=colr,
                alpha=0.25,
                lw=0,
            )
    if summary:
        p = summary.get("plateau_G_storage_Pa")
        if p is not None and math.isfinite(p):
            ax.axhline(p, color="tab:blue", ls=":", label=f"plateau G' = {p:.3g} Pa")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("angular frequency (rad/s)")
    ax.set_ylabel("modulus (Pa)")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return save_figure(fig, path)
