"""Bead diameter from straight chains of touching beads (SI 2.1): ``d = <L / N>``.

Input: a table with ``length_um, n_beads`` (``chainshape contour``'s ``chains.csv`` has them;
where it also has ``n_beads_counted``, only chains whose beads were counted are used, since the
others' counts were estimated from an assumed diameter).
Each chain gives ``d_i = L_i / N_i`` (tip-to-tip length; ``L_i / (N_i - 1)`` for a centre-to-
centre length); the result is their mean with standard error ``sd / sqrt(n)``. The SI reports
1.48 +- 0.13 um over 20 chains; its 0.13 is most likely the chain-to-chain standard deviation
(reported here as ``sd_um``), not the standard error of the mean (0.13 / sqrt(20) = 0.03).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from calib._io import read_table, require_columns
from labframe.errors import InputError
from labframe.plausibility import check_plausible

__all__ = ["DiameterResult", "bead_diameter_from_chains"]


@dataclass(frozen=True)
class DiameterResult:
    """Bead diameter from chains.

    Attributes
    ----------
    diameter_um, stderr_um : float
        Mean of ``L_i / N_i`` and its standard error.
    sd_um : float
        Chain-to-chain standard deviation of ``L_i / N_i``.
    n_chains : int
    per_chain_um : ndarray
    convention : str
    warnings : tuple of str
    """

    diameter_um: float
    stderr_um: float
    sd_um: float
    n_chains: int
    per_chain_um: np.ndarray = field(repr=False)
    convention: str = "tip-to-tip"
    warnings: tuple[str, ...] = ()

    def report(self) -> str:
        s = (
            f"bead diameter {self.diameter_um:.4g} +- {self.stderr_um:.2g} um (stderr; sd "
            f"{self.sd_um:.2g} um over {self.n_chains} chains, {self.convention} lengths)"
        )
        return "\n".join([s] + [f"WARNING: {w}" for w in self.warnings])


def bead_diameter_from_chains(
    table, *, convention: str = "tip-to-tip", file=None
) -> DiameterResult:
    """Bead diameter from chain lengths and bead counts.

    Parameters
    ----------
    table : DataFrame or path
        ``length_um`` (um) and ``n_beads`` (integer >= 1, >= 2 centre-to-centre).
    convention : "tip-to-tip" or "center-to-center"
        How the lengths were measured: ``L = N d`` or ``L = (N - 1) d``.
    """
    if not isinstance(table, pd.DataFrame):
        file = str(table)
        table = read_table(table, what="chain table")
    notes = []
    if "n_beads_counted" in table.columns:
        # chainshape contour: a bead count not counted was estimated as round(L / d_assumed),
        # which would return the assumed diameter; use counted chains only
        counted = (
            table["n_beads_counted"].astype(str).str.strip().str.lower().isin(["true", "1", "yes"])
        )
        if not counted.any():
            raise InputError(
                "no chain has counted beads (n_beads_counted is false everywhere):"
                " the counts were estimated from an assumed diameter",
                file=file,
                key="n_beads_counted",
                expected="chains with resolved beads",
            )
        if (~counted).any():
            notes.append(
                f"{int((~counted).sum())} chain(s) without counted beads "
                "(n_beads_counted false) were left out"
            )
        table = table[counted.to_numpy()]
    d = require_columns(table, ["length_um", "n_beads"], file=file)
    L, N = d["length_um"], d["n_beads"]
    if np.any(N != np.round(N)) or np.any(N < 1):
        i = int(np.flatnonzero((N != np.round(N)) | (N < 1))[0])
        raise InputError(
            f"bead count {float(N[i]):g} in data row {i + 1}",
            file=file,
            key="n_beads",
            expected="integers >= 1",
        )
    if np.any(L <= 0):
        i = int(np.flatnonzero(L <= 0)[0])
        raise InputError(
            f"length {float(L[i]):g} um in data row {i + 1}",
            file=file,
            key="length_um",
            expected="positive lengths",
        )
    if convention == "tip-to-tip":
        per = L / N
    elif convention == "center-to-center":
        if np.any(N < 2):
            raise InputError(
                "a centre-to-centre length needs at least 2 beads",
                file=file,
                key="n_beads",
                expected="n_beads >= 2",
            )
        per = L / (N - 1)
    else:
        raise InputError(
            f"convention {convention!r}",
            key="convention",
            expected="'tip-to-tip' or 'center-to-center'",
        )
    if (
        "frame" in table.columns
        and "chain" in table.columns
        and table["frame"].nunique(dropna=True) > 1
    ):
        # a time series (chainshape contour on TZYX): the same chain in every frame is one
        # measurement, not one per frame; average each chain over its frames
        ids = table["chain"].to_numpy()
        per = pd.Series(per).groupby(ids, sort=True).mean().to_numpy()
        notes.append(
            f"time series ({table['frame'].nunique()} frames): L/N averaged per chain over the "
            f"frames, {per.size} chains counted once each"
        )
    n = per.size
    if n < 2:
        raise InputError(
            f"{n} chain",
            file=file,
            key="length_um",
            expected="at least 2 chains for a standard error",
        )
    mean = float(per.mean())
    sd = float(per.std(ddof=1))
    warns = list(notes)
    if n < 10:
        warns.append(f"only {n} chains: the standard error is itself uncertain (the SI used 20)")
    # the shared rule: a diameter outside the physical range stops, outside the typical warns
    check_plausible(
        "bead_diameter", mean, key="bead_diameter_um (mean)", file=file, notes=warns, warn=False
    )
    if sd > 0.3 * mean:
        warns.append(
            f"chain-to-chain spread {sd:.3g} um is {sd / mean:.0%} of the mean: gaps, "
            "miscounted beads or mixed convention?"
        )
    return DiameterResult(mean, sd / math.sqrt(n), sd, n, per, convention, tuple(warns))


def plot_diameter(res: DiameterResult, *, ax=None):
    """Histogram of the per-chain diameters.

    Parameters
    ----------
    res : DiameterResult
    ax : matplotlib Axes, optional
        Axes for the histogram (default: a new figure).

    Returns
    -------
    Figure
        The histogram, in ``ax.figure`` when ``ax`` is given; the caller saves it
        (:func:`labframe.figures.save_figure`).
    """
    from labframe.figures import new_axes, pm_label  # matplotlib (~0.5 s) only when plotting

    fig, ax = new_axes(ax, figsize=(6.0, 3.6))
    ax.hist(
        res.per_chain_um,
        bins=max(5, int(math.sqrt(res.n_chains)) + 2),
        color="#66aa55",
        edgecolor="white",
    )
    ax.axvline(res.diameter_um, color="k", lw=1)
    ax.set_xlabel("length / n_beads (um)")
    ax.set_ylabel("chains")
    ax.set_title(
        pm_label("bead diameter d", res.diameter_um, res.stderr_um, "um")
        + f" ({res.n_chains} chains)",
        fontsize=9,
    )
    return fig
