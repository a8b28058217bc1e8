"""Percolation power law of the gel modulus (SI S4): ``G' = G0 (c - c*)^t`` for ``c > c*``.

The fit is done in log space, ``ln G' = a + t ln(c - c*)`` with ``a = ln G0``, weights
``1 / s_i^2`` with ``s_i = G_err_i / G_i`` (the relative error; equal weights when no errors are
given), and ``c*`` constrained to ``0 <= c* < min(c)``. For a fixed ``c*`` the model is linear in
``(a, t)``, so the residual sum of squares ``S(c*)`` is known in closed form; everything else is
derived from it on a dense grid of ``c*`` (log-spaced distance below ``min(c)``):

* the best fit minimises ``S(c*)`` (grid, then a bounded 1-D refinement);
* profile-likelihood 95 % intervals: ``{theta : S_profile(theta) <= S_min + Delta}``, with
  ``Delta = chi2_1(0.95) = 3.84`` for absolute errors, or
  ``S_min * F_{1, n-3}(0.95) / (n - 3)`` when the error scale is estimated from the scatter.
  For fixed ``c*``, the RSS is an exact quadratic in ``t`` (or ``a``), so each profile interval
  is the union over ``c*`` of closed-form intervals;
* the covariance (Wald, from the Jacobian at the optimum) gives standard errors and the
  correlation matrix, which the SI's strongly correlated parameters make essential to report.

References
----------
Stauffer & Aharony, Introduction to Percolation Theory (1994); Venzon & Moolgavkar, Appl. Stat.
37, 87 (1988), doi:10.2307/2347496 (profile-likelihood intervals).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, stats

from calib._io import read_table, require_columns
from labframe.errors import InputError

__all__ = ["MAX_EXTRAPOLATION_FACTOR", "PercolationFit", "fit_percolation", "read_percolation"]

_N_GRID = 4000


#: the largest ratio of a modulus to the fitted range (above its max or below its min) that
#: :meth:`PercolationFit.invert` converts; further out it refuses
MAX_EXTRAPOLATION_FACTOR = 10.0


def read_percolation(path):
    """Read ``c_wt_percent, G_storage_Pa[, G_storage_err_Pa]``; returns ``(c, G, G_err|None)``."""
    df = read_table(path, what="percolation table")
    cols = ["c_wt_percent", "G_storage_Pa"]
    has_err = "G_storage_err_Pa" in df.columns
    d = require_columns(df, cols + (["G_storage_err_Pa"] if has_err else []), file=path)
    return d["c_wt_percent"], d["G_storage_Pa"], d.get("G_storage_err_Pa")


@dataclass(frozen=True)
class PercolationFit:
    """Fit of ``G' = G0 (c - c*)^t``.

    Attributes
    ----------
    G0_Pa, c_star_wt_percent, t : float
        Best-fit values (``G0`` is in Pa for ``c`` in wt%).
    G0_stderr_Pa, c_star_stderr_wt_percent, t_stderr : float
        Wald standard errors.
    ci95 : dict of str -> (low, high)
        Profile-likelihood 95 % intervals for ``G0``, ``c_star``, ``t``. An end that the data do
        not bound is the constraint (``min(c)`` or 0 for ``c_star``) and is listed in ``open_ends``.
    corr : (3, 3) ndarray
        Correlation of ``(ln G0, c*, t)``.
    cov : (3, 3) ndarray
        Covariance of ``(ln G0, c*, t)``.
    n_points, dof : int
    chi2 : float
        Weighted RSS (a chi-square when the errors are absolute).
    absolute_errors : bool
    c_wt_percent, G_storage_Pa : ndarray
        The data.
    warnings : tuple of str
    """

    G0_Pa: float
    G0_stderr_Pa: float
    c_star_wt_percent: float
    c_star_stderr_wt_percent: float
    t: float
    t_stderr: float
    ci95: dict
    open_ends: tuple[str, ...]
    corr: np.ndarray
    cov: np.ndarray
    n_points: int
    dof: int
    chi2: float
    absolute_errors: bool
    c_wt_percent: np.ndarray = field(repr=False)
    G_storage_Pa: np.ndarray = field(repr=False)
    G_storage_err_Pa: np.ndarray | None = field(repr=False, default=None)
    warnings: tuple[str, ...] = ()

    @property
    def ln_G0(self) -> float:
        return math.log(self.G0_Pa)

    def G_storage_at(self, c_wt_percent):
        """``G'`` in Pa at concentrations ``c_wt_percent`` (0 at or below c*)."""
        c = np.asarray(c_wt_percent, dtype=float)
        dc = np.clip(c - self.c_star_wt_percent, 0, None)
        return self.G0_Pa * dc**self.t

    def concentration_at(
        self, G_storage_Pa: float, G_storage_err_Pa: float | None = None
    ) -> tuple[float, float]:
        """Invert the law: ``c = c* + (G' / G0)^(1/t)`` with its standard error (wt%).

        The error propagates the parameter covariance (delta method) and, if given, the error of
        ``G'``.
        """
        G = float(G_storage_Pa)
        if not (math.isfinite(G) and G > 0):
            raise InputError(
                f"G' = {G_storage_Pa!r} Pa", key="G_storage_Pa", expected="a positive modulus"
            )
        a, cs, t = self.ln_G0, self.c_star_wt_percent, self.t
        q = (math.log(G) - a) / t
        u = math.exp(q)
        c = cs + u
        g = np.array([-u / t, 1.0, -u * q / t])
        var = float(g @ self.cov @ g)
        if G_storage_err_Pa is not None:
            var += (u / t * float(G_storage_err_Pa) / G) ** 2
        return c, math.sqrt(max(var, 0.0))

    def invert(self, G_storage_Pa: float, G_storage_err_Pa: float | None = None) -> dict:
        """:meth:`concentration_at` with its extrapolation flagged or refused.

        A modulus outside the fitted range ``[min G', max G']`` gives ``extrapolated: True``
        and ``extrapolation_factor_rel`` (how far outside, as a ratio of moduli, >= 1); beyond
        :data:`MAX_EXTRAPOLATION_FACTOR` (one decade of G' beyond the data, where
        ``c - c*`` moves by 10^(1/t), a factor 3.4 at t = 1.9) it is an InputError.

        Returns
        -------
        dict
            ``G_storage_Pa, G_storage_err_Pa, c_wt_percent, c_stderr_wt_percent,
            extrapolated, extrapolation_factor_rel``.
        """
        G = float(G_storage_Pa)
        c, se = self.concentration_at(G, G_storage_err_Pa)
        lo, hi = float(np.min(self.G_storage_Pa)), float(np.max(self.G_storage_Pa))
        factor = max(G / hi, lo / G, 1.0)
        if factor > MAX_EXTRAPOLATION_FACTOR:
            raise InputError(
                f"G' = {G:g} Pa is {factor:.3g} x outside the fitted range {lo:.3g}-{hi:.3g} Pa "
                f"(the law would give c = {c:.4g} wt%, an extrapolation)",
                key="G_storage_Pa",
                expected=f"a modulus within {MAX_EXTRAPOLATION_FACTOR:g} x of the fitted range "
                f"({lo / MAX_EXTRAPOLATION_FACTOR:.3g}-{hi * MAX_EXTRAPOLATION_FACTOR:.3g} Pa)",
            )
        return {
            "G_storage_Pa": G,
            "G_storage_err_Pa": G_storage_err_Pa,
            "c_wt_percent": c,
            "c_stderr_wt_percent": se,
            "extrapolated": bool(factor > 1.0),
            "extrapolation_factor_rel": factor,
        }

    def report(self) -> str:
        lo = self.ci95
        s = [
            f"percolation fit G' = G0 (c - c*)^t, {self.n_points} points, "
            f"{'absolute' if self.absolute_errors else 'scatter-estimated'} errors, "
            f"chi2 = {self.chi2:.3g} for {self.dof} dof",
            f"  G0 = {self.G0_Pa:.4g} +- {self.G0_stderr_Pa:.2g} Pa  95% [{lo['G0'][0]:.4g}, "
            f"{lo['G0'][1]:.4g}]",
            f"  c* = {self.c_star_wt_percent:.5g} +- {self.c_star_stderr_wt_percent:.2g} wt%  "
            f"95% [{lo['c_star'][0]:.5g}, {lo['c_star'][1]:.5g}]",
            f"  t = {self.t:.4g} +- {self.t_stderr:.2g}  95% [{lo['t'][0]:.4g}, {lo['t'][1]:.4g}]",
            "  correlation (ln G0, c*, t): "
            + "; ".join(" ".join(f"{v:+.3f}" for v in row) for row in self.corr),
        ]
        s += [f"WARNING: {w}" for w in self.warnings]
        return "\n".join(s)


def _linear(X, y, w):
    """Weighted LS of y = a + t X for each column of X: returns a, t, S, Sxx, kappa."""
    W = w.sum()
    mx = (w[:, None] * X).sum(0) / W
    my = float((w * y).sum() / W)
    dx = X - mx
    dy = (y - my)[:, None]
    Sxx = (w[:, None] * dx**2).sum(0)
    Sxy = (w[:, None] * dx * dy).sum(0)
    Syy = float((w * (y - my) ** 2).sum())
    t = Sxy / Sxx
    a = my - t * mx
    S = Syy - Sxy**2 / Sxx
    SX2 = (w[:, None] * X**2).sum(0)
    kappa = W - (w[:, None] * X).sum(0) ** 2 / SX2
    return a, t, np.maximum(S, 0.0), Sxx, kappa


def fit_percolation(
    c_wt_percent,
    G_storage_Pa,
    G_storage_err_Pa=None,
    *,
    c_star_min_wt_percent: float = 0.0,
    file=None,
) -> PercolationFit:
    """Fit ``G' = G0 (c - c*)^t`` with profile-likelihood intervals (see module docstring).

    Parameters
    ----------
    c_wt_percent : (n,) array, wt%
    G_storage_Pa : (n,) array, Pa
    G_storage_err_Pa : (n,) array, Pa, optional
        Standard errors of G'; used as absolute (in log space, ``err / G``).
    c_star_min_wt_percent : float
        Lower bound for c* (default 0).

    Raises
    ------
    InputError
        Fewer than 4 points, fewer than 3 distinct concentrations, non-positive moduli or
        errors, or a lower bound at/above min(c).

    Examples
    --------
    >>> from calib.synthetic import percolation_table
    >>> df = percolation_table(G0_Pa=600, c_star_wt_percent=2.74, t=1.9,
    ...                        c_wt_percent=[2.76, 2.78, 2.8, 2.85, 2.9, 3.0, 3.2, 3.4], seed=0)
    >>> fit = fit_percolation(df.c_wt_percent, df.G_storage_Pa, df.G_storage_err_Pa)
    >>> lo, hi = fit.ci95["c_star"]
    >>> bool(lo < 2.74 < hi < 2.76)
    True
    """
    c = np.asarray(c_wt_percent, dtype=float)
    G = np.asarray(G_storage_Pa, dtype=float)
    if c.shape != G.shape or c.ndim != 1:
        raise InputError("c and G' differ in length", file=file, key="G_storage_Pa")
    if c.size < 4:
        raise InputError(
            f"{c.size} points cannot fit 3 parameters with a residual",
            file=file,
            key="c_wt_percent",
            expected="at least 4 points",
        )
    if np.unique(c).size < 3:
        raise InputError(
            "fewer than 3 distinct concentrations",
            file=file,
            key="c_wt_percent",
            expected=">= 3 distinct concentrations",
        )
    if np.any(G <= 0):
        i = int(np.flatnonzero(G <= 0)[0])
        raise InputError(
            f"non-positive modulus {float(G[i]):g} Pa in data row {i + 1} (at or below "
            "c*, or a failed measurement)",
            file=file,
            key="G_storage_Pa",
            expected="G' > 0",
        )
    if np.any(c < 0):
        raise InputError(
            "negative concentration", file=file, key="c_wt_percent", expected="c >= 0 wt%"
        )
    absolute = G_storage_err_Pa is not None
    if absolute:
        e = np.asarray(G_storage_err_Pa, dtype=float)
        if e.shape != G.shape or np.any(~np.isfinite(e)) or np.any(e <= 0):
            raise InputError(
                "errors must be positive",
                file=file,
                key="G_storage_err_Pa",
                expected="G_storage_err_Pa > 0 for every row",
            )
        w = (G / e) ** 2
    else:
        e = None
        w = np.ones_like(G)
    y = np.log(G)
    n = c.size
    cmin = float(c.min())
    lo_bound = float(c_star_min_wt_percent)
    if lo_bound >= cmin:
        raise InputError(
            f"all concentrations must exceed the c* lower bound {lo_bound}",
            file=file,
            key="c_wt_percent",
            expected="c > c*",
        )
    span = float(c.max() - cmin) or cmin
    d_lo = span * 1e-7
    d_hi = cmin - lo_bound
    dgrid = np.geomspace(d_lo, d_hi, _N_GRID)
    cs_grid = cmin - dgrid

    def X_of(cs):
        return np.log(c[:, None] - np.atleast_1d(cs)[None, :])

    a_g, t_g, S_g, Sxx_g, kap_g = _linear(X_of(cs_grid), y, w)
    k = int(np.argmin(S_g))
    # refine the optimum in log(d)
    lo_k, hi_k = max(k - 1, 0), min(k + 1, _N_GRID - 1)

    def S_of_logd(ld):
        return float(_linear(X_of(cmin - math.exp(ld)), y, w)[2][0])

    if 0 < k < _N_GRID - 1:
        r = optimize.minimize_scalar(
            S_of_logd,
            bounds=(math.log(dgrid[lo_k]), math.log(dgrid[hi_k])),
            method="bounded",
            options={"xatol": 1e-10},
        )
        d_best = math.exp(r.x)
    else:
        d_best = float(dgrid[k])
    cs = cmin - d_best
    a1, t1, S1, _, _ = (v[0] if np.ndim(v) else v for v in _linear(X_of(cs), y, w))
    S_min = float(S1)
    dof = n - 3
    if absolute:
        delta = float(stats.chi2.ppf(0.95, 1))
    else:
        delta = S_min * float(stats.f.ppf(0.95, 1, dof)) / dof
    thr = S_min + delta
    warns: list[str] = []
    open_ends: list[str] = []

    # --- profile interval of c*
    inside = S_g <= thr
    if not inside.any():
        inside[k] = True

    def S_minus_thr(cs_val):
        return float(_linear(X_of(cs_val), y, w)[2][0]) - thr

    idx = np.flatnonzero(inside)
    # c* decreases with the grid index (d increases)
    i_hi, i_lo = idx[0], idx[-1]
    if i_hi == 0:
        cstar_hi = cmin
        open_ends.append("c_star upper")
    else:
        cstar_hi = optimize.brentq(S_minus_thr, cs_grid[i_hi], cs_grid[i_hi - 1], xtol=1e-12)
    if i_lo == _N_GRID - 1:
        cstar_lo = lo_bound
        open_ends.append("c_star lower")
    else:
        cstar_lo = optimize.brentq(S_minus_thr, cs_grid[i_lo + 1], cs_grid[i_lo], xtol=1e-12)

    # --- profile intervals of t and a: union over c* of closed-form intervals
    def profile_bounds(center, curv):
        ok = inside & (S_g <= thr)
        h = np.sqrt(np.clip(thr - S_g[ok], 0, None) / curv[ok])
        return float(np.min(center[ok] - h)), float(np.max(center[ok] + h))

    t_lo, t_hi = profile_bounds(t_g, Sxx_g)
    a_lo, a_hi = profile_bounds(a_g, kap_g)
    t_lo, t_hi = min(t_lo, t1), max(t_hi, t1)
    a_lo, a_hi = min(a_lo, a1), max(a_hi, a1)

    # --- Wald covariance of (a, c*, t)
    J = np.column_stack([np.ones(n), -t1 / (c - cs), np.log(c - cs)])
    JW = J * np.sqrt(w)[:, None]
    try:
        cov = np.linalg.inv(JW.T @ JW)
    except np.linalg.LinAlgError:
        cov = np.full((3, 3), np.nan)
    if not absolute:
        cov = cov * (S_min / dof)
    se = np.sqrt(np.clip(np.diag(cov), 0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)

    if t_lo <= 0.0:
        raise InputError(
            f"G' does not rise with concentration: t = {t1:.3g}, its 95 % interval "
            f"{t_lo:.3g} .. {t_hi:.3g} includes 0, so the data hold no power law to fit",
            file=file,
            key="G_storage_Pa",
            expected="moduli that grow with c above the threshold (a series spanning c*)",
        )

    # --- warnings
    if k == 0:
        warns.append(
            "the best fit puts c* at the smallest concentration (the constraint "
            "c* < min(c) is active): the law does not describe the lowest point, or "
            "the data cannot locate the threshold"
        )
    if open_ends:
        warns.append(
            "the data cannot pin c*: its 95 % interval is not closed ("
            + ", ".join(open_ends)
            + "); measure more concentrations just above the threshold"
        )
    near = int(np.sum(c - cs <= 0.25 * (c.max() - cs)))
    if near < 2 and not open_ends:
        warns.append(
            f"only {near} point(s) lie in the lowest quarter of the (c - c*) range: "
            "c* rests on too few points near the threshold"
        )
    if absolute and dof > 0:
        p = float(stats.chi2.sf(S_min, dof))
        if p < 1e-3:
            warns.append(
                f"chi2 = {S_min:.3g} for {dof} dof (p = {p:.1g}): the errors given are "
                "too small for the scatter, or the power law does not fit; the intervals "
                "are too narrow"
            )
    if float(np.max(c)) < 0.2:
        warns.append(
            f"all concentrations are below 0.2 wt% (max {float(np.max(c)):.3g}): given as mass "
            "fractions instead of wt%? (c_wt_percent = 100 x fraction)"
        )
    if not (1.0 <= t1 <= 5.0):
        warns.append(
            f"exponent t = {t1:.3g} is outside 1-5 (expected ~1.7-2.1, or ~3.5-3.8 "
            "for bond-bending networks)"
        )

    G0 = math.exp(a1)
    return PercolationFit(
        G0_Pa=G0,
        G0_stderr_Pa=G0 * float(se[0]),
        c_star_wt_percent=float(cs),
        c_star_stderr_wt_percent=float(se[1]),
        t=float(t1),
        t_stderr=float(se[2]),
        ci95={
            "G0": (math.exp(a_lo), math.exp(a_hi)),
            "c_star": (float(cstar_lo), float(cstar_hi)),
            "t": (t_lo, t_hi),
        },
        open_ends=tuple(open_ends),
        corr=corr,
        cov=cov,
        n_points=n,
        dof=dof,
        chi2=S_min,
        absolute_errors=absolute,
        c_wt_percent=c,
        G_storage_Pa=G,
        G_storage_err_Pa=e,
        warnings=tuple(warns),
    )


def plot_percolation(fit: PercolationFit, *, ax=None):
    """G' vs c (with the fit) and log G' vs log(c - c*), side by side.

    Parameters
    ----------
    fit : PercolationFit
    ax : sequence of two matplotlib Axes, optional
        Two Axes of one figure (linear panel, log-log panel). None: a new figure.

    Returns
    -------
    Figure
        Both panels, in ``ax.figure`` when ``ax`` is given; the caller saves it
        (:func:`labframe.figures.save_figure`).
    """
    from labframe.figures import legible_log_axis, new_axes, pm_label  # matplotlib: ~0.5 s

    c, G, e = fit.c_wt_percent, fit.G_storage_Pa, fit.G_storage_err_Pa
    fig, (a1, a2) = new_axes(ax, figsize=(9, 3.8), ncols=2)
    cc = np.linspace(fit.c_star_wt_percent, c.max() * 1.02, 300)
    fit_label = "G' = G0 (c - c*)^t"
    a1.errorbar(c, G, yerr=e, fmt="o", ms=4, capsize=2, label="measured")
    a1.plot(cc, fit.G_storage_at(cc), "k-", lw=1, label=fit_label)
    a1.axvline(
        fit.c_star_wt_percent,
        color="r",
        lw=0.8,
        ls="--",
        label=pm_label("c*", fit.c_star_wt_percent, fit.c_star_stderr_wt_percent, "wt%"),
    )
    a1.set_xlabel("concentration c (wt%)")
    a1.set_ylabel("storage modulus G' (Pa)")
    a1.legend(fontsize=8)
    dc = c - fit.c_star_wt_percent
    a2.errorbar(dc, G, yerr=e, fmt="o", ms=4, capsize=2)
    dd = np.geomspace(dc.min() * 0.8, dc.max() * 1.2, 100)
    a2.plot(dd, fit.G0_Pa * dd**fit.t, "k-", lw=1)
    a2.set_xscale("log")
    a2.set_yscale("log")
    a2.set_xlabel("distance to the gel point c - c* (wt%)")
    a2.set_ylabel("storage modulus G' (Pa)")
    legible_log_axis(a2.xaxis)
    legible_log_axis(a2.yaxis)
    fig.suptitle(
        f"{fit_label}:  "
        + ",  ".join(
            (
                pm_label("G0", fit.G0_Pa, fit.G0_stderr_Pa, "Pa"),
                pm_label("c*", fit.c_star_wt_percent, fit.c_star_stderr_wt_percent, "wt%"),
                pm_label("t", fit.t, fit.t_stderr),
            )
        ),
        fontsize=10,
    )
    return fig
