"""Overlays: maximum projection with centre lines, bead centres, chain ids, rejected objects."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_overlay"]


def plot_overlay(chainset, *, frame: int = 0, ax=None):
    """The overlay of one frame of a :class:`~chainshape.contour.ChainSet`.

    Parameters
    ----------
    chainset : ChainSet
    frame : int
        Frame of a time series (0 for a single stack).
    ax : matplotlib Axes, optional
        Axes to draw into (default: a new Figure).

    Returns
    -------
    matplotlib.figure.Figure
        The caller saves it.
    """
    # matplotlib is imported only when a figure is drawn (heavy; not needed by the extraction)
    from matplotlib import colormaps
    from matplotlib.figure import Figure

    img = np.asarray(chainset.projections[frame], dtype=float)
    vz, vy, vx = chainset.voxel_um
    ny, nx = img.shape
    lo, hi = np.percentile(img, [1.0, 99.8])
    if hi <= lo:
        hi = lo + 1.0
    if ax is None:
        fig = Figure(figsize=(7.0, 7.0 * ny / nx + 0.6), dpi=150)
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    ax.imshow(
        img,
        cmap="gray",
        vmin=lo,
        vmax=hi,
        origin="upper",
        extent=(-0.5 * vx, (nx - 0.5) * vx, (ny - 0.5) * vy, -0.5 * vy),
    )
    ch = chainset.chains
    co = chainset.contours
    bd = chainset.beads
    if "frame" in ch.columns:
        ch = ch[ch.frame == frame]
        co = co[co.frame == frame]
        bd = bd[bd.frame == frame] if len(bd) else bd
    colours = colormaps["tab10"]
    for i, row in enumerate(ch.itertuples(index=False)):
        c = colours(i % 10)
        pts = co[co.chain == row.chain]
        ax.plot(pts.x_um, pts.y_um, "-", color=c, lw=1.2)
        if len(bd):
            b = bd[bd.chain == row.chain]
            ax.plot(b.x_um, b.y_um, "o", ms=3, mfc="none", mec=c, mew=0.8)
        label = f"{row.chain}: {row.shape_class}"
        if row.touches_border:
            label += " (border)"
        ax.text(
            row.center_x_um,
            row.center_y_um - 1.0,
            label,
            color=c,
            fontsize=7,
            ha="center",
            va="bottom",
        )
    rej = chainset.rejected
    if len(rej):
        if "frame" in rej.columns:
            rej = rej[rej.frame == frame]
        for r in rej.itertuples(index=False):
            ax.plot(r.x_um, r.y_um, "x", color="red", ms=6)
            ax.text(
                r.x_um,
                r.y_um + 0.6,
                str(r.reason).split(":")[0],
                color="red",
                fontsize=6,
                ha="center",
                va="top",
            )
    ax.set_xlabel("x (um)")
    ax.set_ylabel("y (um)")
    ax.set_title(
        f"maximum projection, frame {frame}: {len(ch)} chains, {len(rej)} rejected", fontsize=9
    )
    fig.tight_layout()
    return fig
