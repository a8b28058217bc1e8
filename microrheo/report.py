"""Interactive (zoomable) plots of the microrheology outputs for the HTML reports.

:func:`msd_plot` and :func:`moduli_plot` turn an MSD table or a moduli table into a
:class:`labframe.htmlreport.InteractivePlot`, which a report puts into a
:class:`~labframe.htmlreport.Section` (``section.plots``): the data travel inside the page and a
reader zooms into the lags or frequencies they care about. No matplotlib is imported.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from labframe import columns as C
from labframe.htmlreport import InteractivePlot, Series

__all__ = ["moduli_plot", "msd_plot"]

_BLUE, _ORANGE, _GREY = "#1f77b4", "#ff7f0e", "#8c8c8c"


def _col(df: pd.DataFrame, name: str) -> list[float]:
    return df[name].to_numpy(float).tolist()


def msd_plot(
    msd_table: pd.DataFrame,
    per_particle: pd.DataFrame | None = None,
    *,
    title: str = "Mean squared displacement",
    max_particles: int = 100,
) -> InteractivePlot:
    """The ensemble MSD (+- its standard error) over faint per-particle MSDs, log-log.

    Parameters
    ----------
    msd_table : DataFrame
        ``lag_s, msd_um2[, msd_sem_um2]``.
    per_particle : DataFrame, optional
        ``particle, lag_s, msd_um2``; at most ``max_particles`` curves (the first by id).
    title : str

    Returns
    -------
    InteractivePlot
        With slope-1 and slope-0 guides (see :func:`microrheo.plots.plot_msd`).
    """
    series: list[Series] = []
    if per_particle is not None and len(per_particle):
        ids = pd.unique(per_particle[C.PARTICLE])[:max_particles]
        for k, (_, g) in enumerate(
            per_particle[per_particle[C.PARTICLE].isin(ids)].groupby(C.PARTICLE)
        ):
            series.append(
                Series(
                    f"single particles ({len(ids)})",
                    _col(g, C.LAG_S),
                    _col(g, C.MSD_UM2),
                    color=_GREY,
                    width=0.8,
                    alpha=0.3,
                    legend=k == 0,
                )
            )
    lag, m = msd_table[C.LAG_S].to_numpy(float), msd_table[C.MSD_UM2].to_numpy(float)
    low = high = None
    if C.MSD_SEM_UM2 in msd_table.columns:
        sem = msd_table[C.MSD_SEM_UM2].to_numpy(float)
        low, high = (m - sem).tolist(), (m + sem).tolist()
    series.append(
        Series(
            "ensemble MSD +- stderr",
            lag.tolist(),
            m.tolist(),
            kind="points",
            low=low,
            high=high,
            color=_BLUE,
            width=3,
        )  # fmt: skip
    )
    pos = (lag > 0) & (m > 0) & np.isfinite(m)
    if pos.sum() >= 2:
        lo, hi = float(lag[pos].min()), float(lag[pos].max())
        m0 = float(m[pos][np.argmin(lag[pos])])
        series.append(Series("slope 1 (free diffusion)", [lo, hi], [0.5 * m0, 0.5 * m0 * hi / lo],
                             color="#333333", width=1, alpha=0.7))  # fmt: skip
        top = 2.0 * float(m[pos].max())
        series.append(Series("slope 0 (elastic plateau)", [lo, hi], [top, top],
                             color="#999999", width=1, alpha=0.9))  # fmt: skip
    return InteractivePlot(title, "lag time τ (s)", "MSD (µm²)", series, xlog=True, ylog=True)


def moduli_plot(
    moduli: pd.DataFrame, summary: dict | None = None, *, title: str = "G'(ω) and G''(ω)"
) -> InteractivePlot:
    """G' and G'' with their bootstrap bands, the crossover(s) and the plateau, log-log.

    Parameters
    ----------
    moduli : DataFrame
        ``omega_rad_s, G_storage_Pa, G_loss_Pa`` and optionally the band columns.
    summary : dict, optional
        The GSER summary (plateau G').

    Returns
    -------
    InteractivePlot
    """
    from microrheo.plots import crossovers

    d = moduli.sort_values(C.OMEGA_RAD_S)
    w = _col(d, C.OMEGA_RAD_S)
    series: list[Series] = []
    for col, lo, hi, lab, colr in (
        (C.G_STORAGE_PA, C.G_STORAGE_LOW_PA, C.G_STORAGE_HIGH_PA, "G'", _BLUE),
        (C.G_LOSS_PA, C.G_LOSS_LOW_PA, C.G_LOSS_HIGH_PA, "G''", _ORANGE),
    ):
        if lo in d.columns and hi in d.columns:
            series.append(Series(f"{lab} bootstrap band", w, kind="band", low=_col(d, lo),
                                 high=_col(d, hi), color=colr, alpha=0.2))  # fmt: skip
        series.append(Series(lab, w, _col(d, col), color=colr, width=1.8))
    vlines = [(wc, f"crossover ω = {wc:.3g} rad/s", "#444444") for wc in crossovers(d)]
    hlines = []
    p = (summary or {}).get("plateau_G_storage_Pa")
    if p is not None and math.isfinite(p):
        hlines.append((p, f"plateau G' = {p:.3g} Pa", _BLUE))
    return InteractivePlot(title, "angular frequency ω (rad/s)", "G', G'' (Pa)", series,
                           xlog=True, ylog=True, vlines=vlines, hlines=hlines)  # fmt: skip
