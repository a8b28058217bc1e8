"""PNG figures of the microrheology steps (matplotlib, Agg canvas: no display needed).

Each function draws one figure and returns it (a :class:`~matplotlib.figure.Figure`; the caller
saves it with :func:`labframe.figures.save_figure`), or, given a ``path``, writes it there and
returns the path. None touches pyplot's global state.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from labframe import columns as C
from labframe.figures import legible_log_axis, new_axes, pm_label, save_figure

__all__ = ["crossovers", "plot_moduli", "plot_msd", "plot_trajectories"]


def plot_trajectories(
    tracks: pd.DataFrame,
    image,
    path=None,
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
    path : str or Path, optional
        PNG to write; None returns the Figure unsaved.
    pixel_size_um : float, optional
        Needed only when the tracks have no pixel columns.
    max_tracks : int
        Longest trajectories drawn at most (for legibility and speed).

    Returns
    -------
    Figure or Path
        The Figure; the written PNG's path when ``path`` is given.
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
    return _finish(fig, path)


def _finish(fig, path):
    """The Figure, or (when a path is given) the PNG written from it."""
    return fig if path is None else save_figure(fig, path)


def _positive_log_limits(values) -> tuple[float, float] | None:
    v = np.asarray(values, float)
    v = v[np.isfinite(v) & (v > 0)]
    return (float(v.min()), float(v.max())) if v.size else None


def plot_msd(
    msd_table: pd.DataFrame,
    path=None,
    *,
    per_particle: pd.DataFrame | None = None,
    noise_floor_um2: float | None = None,
    fit=None,
    title: str | None = None,
    max_particles: int = 300,
    ax=None,
):
    """Ensemble MSD on log-log axes, per-particle MSDs faint behind it, slope-1 and slope-0 guides.

    Parameters
    ----------
    msd_table : DataFrame
        ``lag_s, msd_um2[, msd_sem_um2, msd_uncorrected_um2]``: the ensemble MSD, drawn with
        its standard error.
    path : str or Path, optional
        PNG to write; None returns the Figure unsaved.
    per_particle : DataFrame, optional
        ``particle, lag_s, msd_um2`` (``msd_per_particle.csv``): one faint grey line per
        particle (at most ``max_particles``, the first by id) behind the ensemble.
    noise_floor_um2 : float, optional
        ``2 d sigma^2`` subtracted, drawn as a horizontal line (with the MSD as measured).
    fit : :class:`microrheo.msd.PowerLawFit`, optional
        Drawn as a line, labelled with ``n`` and ``A`` and their standard errors.
    ax : Axes, optional
        Draw into these axes instead of a new figure.

    Returns
    -------
    Figure or Path
        The Figure; the written PNG's path when ``path`` is given.

    Notes
    -----
    The guides are the two limits of a passive medium: slope 1 (free diffusion, a viscous
    liquid: MSD = 2 d D tau) through the first lag, slope 0 (a solid: the MSD plateaus at
    2 d kT / (6 pi a G)) at the largest MSD. A measured MSD lies between them.
    """
    fig, ax = new_axes(ax)
    lag = msd_table[C.LAG_S].to_numpy(float)
    m = msd_table[C.MSD_UM2].to_numpy(float)
    pos = (m > 0) & np.isfinite(m) & (lag > 0)
    if per_particle is not None and len(per_particle):
        ids = pd.unique(per_particle[C.PARTICLE])[:max_particles]
        pp = per_particle[per_particle[C.PARTICLE].isin(ids)]
        first = True
        for _, g in pp.groupby(C.PARTICLE, sort=True):
            gl, gm = g[C.LAG_S].to_numpy(float), g[C.MSD_UM2].to_numpy(float)
            ok = (gm > 0) & (gl > 0)
            ax.plot(
                gl[ok],
                gm[ok],
                "-",
                color="0.55",
                lw=0.6,
                alpha=0.35,
                zorder=1,
                label=f"single particles ({len(ids)})" if first else None,
            )
            first = False
    sem = msd_table[C.MSD_SEM_UM2].to_numpy(float) if C.MSD_SEM_UM2 in msd_table.columns else None
    ax.errorbar(
        lag[pos],
        m[pos],
        yerr=None if sem is None else sem[pos],
        fmt="o",
        ms=3.5,
        capsize=2,
        color="tab:blue",
        zorder=3,
        label="ensemble MSD (static error subtracted)",
    )
    if "msd_uncorrected_um2" in msd_table.columns and noise_floor_um2:
        ax.plot(
            lag,
            msd_table["msd_uncorrected_um2"].to_numpy(float),
            ".",
            color="0.45",
            zorder=2,
            label="ensemble MSD as measured",
        )
    if noise_floor_um2 and noise_floor_um2 > 0:
        ax.axhline(
            noise_floor_um2,
            color="tab:red",
            ls="--",
            lw=1,
            label=f"noise floor 2 d sigma^2 = {noise_floor_um2:.2g} um^2",
        )
    if pos.sum() >= 2:
        lo, hi = lag[pos].min(), lag[pos].max()
        tt = np.geomspace(lo, hi, 20)
        m0 = m[pos][np.argmin(lag[pos])]
        ax.plot(tt, 0.5 * m0 * tt / lo, ls=(0, (6, 3)), color="k", lw=0.9, alpha=0.7,
                label="slope 1 (free diffusion)")  # fmt: skip
        ax.plot(tt, np.full_like(tt, 2.0 * m[pos].max()), ls=(0, (1, 2)), color="k", lw=1.2,
                alpha=0.7, label="slope 0 (elastic plateau)")  # fmt: skip
    if fit is not None:
        tt = np.geomspace(*fit.lag_range_s, 50)
        ax.plot(
            tt,
            fit.A_um2_per_s_n * tt**fit.n,
            "-",
            color="tab:green",
            lw=1.5,
            zorder=4,
            label="A tau^n: "
            + pm_label("n", fit.n, fit.n_stderr)
            + ", "
            + pm_label("A", fit.A_um2_per_s_n, fit.A_stderr_um2_per_s_n, "um^2/s^n"),
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("lag time τ (s)")
    ax.set_ylabel("mean squared displacement (um^2)")
    legible_log_axis(ax.xaxis)
    legible_log_axis(ax.yaxis)
    ax.legend(fontsize=7, loc="best", framealpha=0.85)
    if title:
        ax.set_title(title)
    return _finish(fig, path)


def crossovers(moduli: pd.DataFrame) -> list[float]:
    """Angular frequencies (rad/s) where G'(w) and G''(w) cross, interpolated in log-log.

    Parameters
    ----------
    moduli : DataFrame
        ``omega_rad_s, G_storage_Pa, G_loss_Pa``; rows with a non-positive modulus are skipped.

    Returns
    -------
    list of float
        Every crossing, lowest frequency first (empty when the curves do not cross).

    Examples
    --------
    >>> w = np.geomspace(0.1, 100, 31)
    >>> G = 1.0 * (w / 5) ** 2 / (1 + (w / 5) ** 2)  # Maxwell: G' = G'' at w = 1/tau = 5
    >>> Gpp = 1.0 * (w / 5) / (1 + (w / 5) ** 2)
    >>> [round(x, 6) for x in crossovers(pd.DataFrame(
    ...     {"omega_rad_s": w, "G_storage_Pa": G, "G_loss_Pa": Gpp}))]
    [5.0]
    """
    d = moduli.sort_values(C.OMEGA_RAD_S)
    w = d[C.OMEGA_RAD_S].to_numpy(float)
    gp, gpp = d[C.G_STORAGE_PA].to_numpy(float), d[C.G_LOSS_PA].to_numpy(float)
    ok = (w > 0) & (gp > 0) & (gpp > 0) & np.isfinite(gp) & np.isfinite(gpp)
    lw, r = np.log(w[ok]), np.log(gp[ok]) - np.log(gpp[ok])
    out = []
    for i in np.flatnonzero(np.sign(r[:-1]) * np.sign(r[1:]) < 0):
        out.append(float(np.exp(lw[i] + (lw[i + 1] - lw[i]) * r[i] / (r[i] - r[i + 1]))))
    out += [float(np.exp(x)) for x in lw[r == 0]]
    return sorted(out)


def plot_moduli(
    moduli: pd.DataFrame,
    path=None,
    *,
    summary: dict | None = None,
    title: str | None = None,
    ax=None,
):
    """G'(w) and G''(w) with their bootstrap bands, the crossover(s) and the plateau.

    Parameters
    ----------
    moduli : DataFrame
        ``omega_rad_s, G_storage_Pa, G_loss_Pa`` and optionally the band columns
        (``G_storage_low_Pa``... at the summary's ``band_level``), drawn as shaded bands.
    path : str or Path, optional
        PNG to write; None returns the Figure unsaved.
    summary : dict, optional
        The GSER summary: its plateau G' (with stderr) is drawn as a line, its viscosity as the
        line G'' = eta w.
    ax : Axes, optional

    Returns
    -------
    Figure or Path
        The Figure; the written PNG's path when ``path`` is given.
    """
    fig, ax = new_axes(ax)
    w = moduli[C.OMEGA_RAD_S].to_numpy(float)
    level = (summary or {}).get("band_level")
    for col, lo, hi, lab, colr, mk in (
        (C.G_STORAGE_PA, C.G_STORAGE_LOW_PA, C.G_STORAGE_HIGH_PA, "G' (storage)", "tab:blue", "o"),
        (C.G_LOSS_PA, C.G_LOSS_LOW_PA, C.G_LOSS_HIGH_PA, "G'' (loss)", "tab:orange", "s"),
    ):
        g = moduli[col].to_numpy(float)
        ok = g > 0
        ax.plot(w[ok], g[ok], mk + "-", ms=3, lw=1, color=colr, label=lab, zorder=3)
        if lo in moduli.columns and hi in moduli.columns:
            low = moduli[lo].to_numpy(float)
            high = moduli[hi].to_numpy(float)
            okb = np.isfinite(low) & np.isfinite(high) & (high > 0)
            band = f"{100 * level:.0f} % bootstrap band" if level else "bootstrap band"
            ax.fill_between(
                w[okb],
                np.clip(low[okb], high[okb] * 1e-3, None),
                high[okb],
                color=colr,
                alpha=0.22,
                lw=0,
                label=f"{lab.split()[0]} {band}",
                zorder=1,
            )
    for i, wc in enumerate(crossovers(moduli)):
        ax.axvline(wc, color="0.3", ls="-.", lw=0.9, zorder=2,
                   label=f"crossover G' = G'': ω = {wc:.3g} rad/s" if i == 0 else None)  # fmt: skip
    if summary:
        p = summary.get("plateau_G_storage_Pa")
        if p is not None and math.isfinite(p):
            se = summary.get("plateau_G_storage_stderr_Pa")
            ax.axhline(p, color="tab:blue", ls=":", label=pm_label("plateau G'", p, se, "Pa"))
        eta = summary.get("viscosity_Pa_s")
        if eta is not None and math.isfinite(eta) and eta > 0 and len(w):
            ww = np.geomspace(np.nanmin(w[w > 0]), np.nanmax(w), 20)
            se = summary.get("viscosity_stderr_Pa_s")
            ax.plot(ww, eta * ww, ls=":", color="tab:orange",
                    label="G'' = eta w, " + pm_label("eta", eta, se, "Pa s"))  # fmt: skip
    ax.set_xscale("log")
    ax.set_yscale("log")
    lim = _positive_log_limits(np.r_[moduli[C.G_STORAGE_PA], moduli[C.G_LOSS_PA]])
    if lim is not None:
        ax.set_ylim(lim[0] / 3, lim[1] * 3)  # a band reaching to zero must not squash the curves
    ax.set_xlabel("angular frequency ω (rad/s)")
    ax.set_ylabel("G', G'' (Pa)")
    legible_log_axis(ax.xaxis)
    legible_log_axis(ax.yaxis)
    ax.legend(fontsize=7)
    if title:
        ax.set_title(title)
    return _finish(fig, path)
