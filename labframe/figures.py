"""Figures without pyplot: a :class:`~matplotlib.figure.Figure` on its own Agg canvas.

Plot functions build their figure with :func:`new_axes` (or draw into the caller's axes) and
return the ``Figure``; the command layer writes it with :func:`save_figure`. Nothing here calls
``matplotlib.use`` or touches pyplot's global state, so a notebook keeps its backend.
Importing this module imports matplotlib (~0.5 s): science modules import it inside their plot
functions.
"""

from __future__ import annotations

import os
from pathlib import Path

from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["DPI", "new_axes", "new_figure", "save_figure"]

#: resolution of every PNG the toolkit writes, dots per inch
DPI = 110


def new_figure(figsize: tuple[float, float] = (6.0, 4.5)) -> Figure:
    """An empty figure (size in inches) attached to an Agg canvas, outside pyplot."""
    fig = Figure(figsize=figsize, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def new_axes(
    ax=None,
    *,
    figsize: tuple[float, float] = (6.0, 4.5),
    nrows: int = 1,
    ncols: int = 1,
    **subplots_kw,
):
    """The figure and axes to draw into: the caller's ``ax``, or a new figure's.

    Parameters
    ----------
    ax : Axes or sequence of Axes, optional
        Axes supplied by the caller (one, or ``nrows * ncols`` of them for a multi-panel plot,
        which must all belong to one figure). None: a new figure of ``figsize`` inches with
        ``nrows x ncols`` axes (``subplots_kw`` as for :meth:`Figure.subplots`).

    Returns
    -------
    (fig, axes) : Figure, Axes or ndarray of Axes
        ``axes`` has the shape :meth:`Figure.subplots` gives (a single Axes for 1 x 1).

    Examples
    --------
    >>> fig, ax = new_axes(figsize=(3, 2))
    >>> fig is ax.figure
    True
    >>> fig2, (a1, a2) = new_axes(figsize=(4, 2), ncols=2)
    >>> new_axes((a1, a2), ncols=2)[0] is fig2
    True
    """
    n = nrows * ncols
    if ax is None:
        fig = new_figure(figsize)
        return fig, fig.subplots(nrows, ncols, **subplots_kw)
    axes = [ax] if isinstance(ax, Axes) else list(ax)
    if len(axes) != n or not all(isinstance(a, Axes) for a in axes):
        raise ValueError(f"ax: expected {n} matplotlib Axes, got {ax!r}")
    fig = axes[0].figure
    if any(a.figure is not fig for a in axes):
        raise ValueError("ax: the axes must belong to one figure")
    return fig, axes[0] if n == 1 else axes


def save_figure(fig: Figure, path: str | os.PathLike) -> Path:
    """Lay out ``fig`` and write it as a PNG at :data:`DPI`; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fig.canvas is None or not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    fig.tight_layout()
    fig.savefig(path, format="png", dpi=DPI)
    return path
