"""Nonlinear least squares with a covariance matrix: the fitter every calib step uses.

The fit minimises ``sum(((y - f(x, p)) / sigma)**2)`` with MINPACK's Levenberg-Marquardt
(``scipy.optimize.least_squares(method="lm")``) or, with bounds, the trust-region reflective
method. The covariance is ``(J^T W J)^-1`` from the Jacobian at the optimum (through an SVD, so a
singular problem is detected rather than inverted), scaled by the reduced chi-square unless the
``sigma`` are absolute (``absolute_sigma=True``).

Validated on NIST StRD nonlinear regression problems (tests/test_calib_fitting.py).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import optimize

from labframe.errors import InputError

__all__ = ["FitError", "FitResult", "fit_least_squares"]


class FitError(InputError):
    """The fit did not converge or its parameters are not determined by the data."""


@dataclass(frozen=True)
class FitResult:
    """Result of :func:`fit_least_squares`.

    Attributes
    ----------
    names : tuple of str
        Parameter names.
    params : (p,) ndarray
        Best-fit values.
    stderr : (p,) ndarray
        Standard errors (sqrt of the covariance diagonal); NaN where not determined.
    cov : (p, p) ndarray
        Covariance matrix of the parameters.
    residuals : (n,) ndarray
        ``y - f(x, p)`` (unweighted).
    rss : float
        Weighted residual sum of squares (chi-square when sigma are absolute).
    dof : int
        Degrees of freedom ``n - p``.
    converged : bool
        True when the optimiser reported convergence.
    message : str
        The optimiser's message.
    nfev : int
        Number of function evaluations.
    absolute_sigma : bool
        Whether ``cov`` used the sigma as absolute errors.
    """

    names: tuple[str, ...]
    params: np.ndarray
    stderr: np.ndarray
    cov: np.ndarray
    residuals: np.ndarray
    rss: float
    dof: int
    converged: bool
    message: str
    nfev: int
    absolute_sigma: bool

    @property
    def reduced_chi2(self) -> float:
        """``rss / dof`` (NaN when dof = 0)."""
        return self.rss / self.dof if self.dof > 0 else float("nan")

    @property
    def residual_sd(self) -> float:
        """Residual standard deviation ``sqrt(rss / dof)`` (NIST's "residual standard deviation")."""
        return float(np.sqrt(self.reduced_chi2))

    @property
    def corr(self) -> np.ndarray:
        """Correlation matrix of the parameters."""
        d = np.sqrt(np.diag(self.cov))
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.cov / np.outer(d, d)

    def as_dict(self) -> dict[str, float]:
        """``{name: value}``."""
        return {n: float(v) for n, v in zip(self.names, self.params, strict=True)}

    def report(self) -> str:
        """Plain-text summary; says so when uncertainties could not be estimated."""
        lines = [
            f"least-squares fit: {'converged' if self.converged else 'NOT converged'} "
            f"({self.message}); n - p = {self.dof}; rss = {self.rss:.6g}"
        ]
        for n, v, s in zip(self.names, self.params, self.stderr, strict=True):
            err = f"{s:.4g}" if np.isfinite(s) else "not determined"
            lines.append(f"  {n} = {v:.8g} +- {err}")
        if not np.all(np.isfinite(self.stderr)):
            lines.append("  uncertainties could not be estimated for all parameters")
        return "\n".join(lines)


def fit_least_squares(
    model: Callable[[np.ndarray, np.ndarray], np.ndarray],
    x: np.ndarray,
    y: np.ndarray,
    p0: Sequence[float],
    *,
    names: Sequence[str] | None = None,
    sigma: np.ndarray | None = None,
    absolute_sigma: bool = False,
    jac: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    bounds: tuple[Sequence[float], Sequence[float]] | None = None,
    x_scale: Sequence[float] | str = "jac",
    max_nfev: int | None = None,
    tol: float = 1e-15,
    file: str | None = None,
) -> FitResult:
    """Weighted nonlinear least squares with a covariance matrix.

    Parameters
    ----------
    model : callable ``model(x, p) -> (n,) ndarray``
        The model, vectorised over ``x``.
    x, y : (n,) ndarray
        Independent and dependent data.
    p0 : sequence of float, length p
        Starting values.
    names : sequence of str, optional
        Parameter names (default ``p0, p1, ...``).
    sigma : (n,) ndarray, optional
        Standard errors of ``y``; weights are ``1 / sigma**2``.
    absolute_sigma : bool
        If True, the covariance is ``(J^T W J)^-1``; otherwise it is scaled by ``rss / dof``.
    jac : callable ``jac(x, p) -> (n, p) ndarray``, optional
        Analytic Jacobian of the model (default: finite differences).
    bounds : (lower, upper), optional
        Parameter bounds; switches to the trust-region reflective method.
    x_scale : sequence or "jac"
        Characteristic parameter scales for the optimiser.
    max_nfev : int, optional
        Evaluation budget.
    tol : float
        ``ftol = xtol = gtol`` of the optimiser (tight, so certified digits are reached).
    file : str, optional
        Input file named in errors.

    Returns
    -------
    FitResult

    Raises
    ------
    FitError
        Fewer points than parameters, non-finite data, no convergence, or a singular Jacobian.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    p0 = np.asarray(p0, dtype=float)
    npar = p0.size
    names = tuple(names) if names is not None else tuple(f"p{i}" for i in range(npar))
    if len(names) != npar:
        raise ValueError("names and p0 differ in length")
    if y.size < npar:
        raise FitError(
            f"{y.size} data points cannot determine {npar} parameters",
            file=file,
            key="data",
            expected=f"at least {npar} points",
        )
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise FitError("non-finite data", file=file, key="data", expected="finite numbers")
    if sigma is None:
        w = np.ones_like(y)
    else:
        sigma = np.asarray(sigma, dtype=float)
        if sigma.shape != y.shape or not np.all(np.isfinite(sigma)) or np.any(sigma <= 0):
            raise FitError(
                "sigma must be positive and finite for every point",
                file=file,
                key="sigma",
                expected="sigma > 0",
            )
        w = 1.0 / sigma

    def fun(p):
        return (y - model(x, p)) * w

    jac_fun = "2-point"
    if jac is not None:

        def jac_fun(p):
            return -jac(x, p) * w[:, None]

    kwargs = dict(ftol=tol, xtol=tol, gtol=tol, x_scale=x_scale)
    if bounds is None:
        method = "lm"
        if jac is None:
            jac_fun = "2-point"
    else:
        method = "trf"
        kwargs["bounds"] = bounds
    if max_nfev is not None:
        kwargs["max_nfev"] = max_nfev
    with np.errstate(all="ignore"):
        try:
            res = optimize.least_squares(fun, p0, jac=jac_fun, method=method, **kwargs)
        except ValueError as exc:
            raise FitError(f"least-squares fit failed: {exc}", file=file, key="fit") from None
    if not np.all(np.isfinite(res.fun)) or res.status <= 0:
        raise FitError(
            f"fit did not converge: {res.message}",
            file=file,
            key="fit",
            expected="data the model can describe, or better starting values",
        )
    p = res.x
    J = res.jac if jac is None else jac_fun(p)
    if jac is None and method == "lm":
        # MINPACK's final Jacobian is finite-differenced; refine with central differences.
        J = _central_jacobian(fun, p)
    rss = float(np.sum(res.fun**2))
    dof = int(y.size - npar)
    cov = _covariance(J)
    if not absolute_sigma:
        cov = cov * (rss / dof if dof > 0 else np.nan)
    stderr = np.sqrt(np.where(np.diag(cov) >= 0, np.diag(cov), np.nan))
    with np.errstate(invalid="ignore"):
        resid = y - model(x, p)
    return FitResult(
        names=names,
        params=p.copy(),
        stderr=stderr,
        cov=cov,
        residuals=resid,
        rss=rss,
        dof=dof,
        converged=bool(res.success),
        message=str(res.message),
        nfev=int(res.nfev),
        absolute_sigma=bool(absolute_sigma),
    )


def _central_jacobian(fun, p: np.ndarray) -> np.ndarray:
    f0 = fun(p)
    J = np.empty((f0.size, p.size))
    for k in range(p.size):
        h = 1e-6 * max(abs(p[k]), 1e-12)
        dp = np.zeros_like(p)
        dp[k] = h
        J[:, k] = (fun(p + dp) - fun(p - dp)) / (2 * h)
    return J


def _covariance(J: np.ndarray) -> np.ndarray:
    """``(J^T J)^-1`` through an SVD; NaN-filled when J is rank-deficient."""
    _, s, vt = np.linalg.svd(J, full_matrices=False)
    if s.size == 0 or s[-1] <= s[0] * 1e-13:
        return np.full((J.shape[1], J.shape[1]), np.nan)
    return (vt.T / s**2) @ vt
