"""Saving a matplotlib Figure as PNG, atomically: the one place figures become files."""

from __future__ import annotations

import io
from pathlib import Path

from labframe.records import atomic_write_bytes

__all__ = ["save_figure"]


def save_figure(fig, path, *, dpi: float | None = None) -> Path:
    """Write a matplotlib ``Figure`` as PNG to ``path``, atomically (no pyplot state involved).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    path : path-like
        Destination (``.png``); parent folders are created.
    dpi : float, optional
        Default: the figure's own.

    Returns
    -------
    Path
    """
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi if dpi is not None else "figure")
    return atomic_write_bytes(path, buf.getvalue())
