"""Fitting the minimal chain model to measured chains: C_b/W and C_d/W with uncertainties.

Two routes:

1. **Rotation of straight chains vs length** (SI Fig. S9). A straight chain ``y = x tan psi`` of
   length L has ``E = W L cos^2 psi + C_d L^3 tan^2 psi / 12`` (``E_bend = 0``), minimal at
   ``cos^4 psi = C_d L^2 / (12 W)`` for ``L < L_c = sqrt(12 W / C_d)`` and ``psi = 0`` beyond.
   Fitting measured ``psi(L)`` gives ``C_d / W`` (C_b does not enter).
   :func:`fit_psi_vs_length`.
2. **Buckled contours.** Least squares between measured contours and the equilibrium shapes of
   the discretised chain (:func:`chainshape.model.solve`, ``ansatz="none"``) for the chain's bead
   count; the model shape is aligned onto the data (translation, plus rotation unless the field
   direction in the image is given, plus the model's symmetries y -> -y, x -> -x and reversed
   traversal). :func:`fit_contours`. Gives ``C_b / W`` and ``C_d / W`` (or ``C_b / W`` alone
   with ``C_d / W`` fixed from route 1).

With W from the calibration (:func:`chainshape.model.W_from_moment`), ``C_b`` (J m) and ``C_d``
(Pa) follow; their uncertainties combine those of the ratio and of W (``s_W / W = 2 s_m / m``).

Uncertainties are the usual least-squares ones: ``s^2 (J^T J)^-1`` with ``s^2`` the residual
variance (or the stated measurement error). For contours the residuals are taken at one point
per bead; neighbouring residuals of a smooth misfit are still correlated, so these errors are a
lower bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy import optimize

from chainshape.curves import interp_along, kabsch_2d, rotation_2d
from labframe.errors import InputError, check_finite_columns

from .energy import ChainModel, chain_positions, straight_chain_psi_rad
from .equilibrium import solve

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)

__all__ = [
    "BUCKLED_CLASSES",
    "STRAIGHT_CLASSES",
    "ContourFit",
    "PsiFit",
    "chain_summary",
    "fit_contours",
    "fit_psi_vs_length",
    "plot_fit",
    "prepare_chain",
    "synthetic_buckled_contours",
    "synthetic_psi_data",
]


# --------------------------------------------------------------------------- psi(L)


@dataclass(frozen=True)
class PsiFit:
    """Fit of ``psi(L)`` of straight chains.

    Attributes
    ----------
    Cd_over_W_per_um2, Cd_over_W_stderr_per_um2 : float, 1/um^2
        ``C_d / W`` (maximum likelihood) and half the width of its 68 % likelihood-ratio
        interval; stderr None when the data do not bound it.
    Cd_over_W_interval_per_um2 : (lo, hi)
        The 68 % profile-likelihood interval (asymmetric; ``(None, None)`` when unbounded).
    L_critical_um, L_critical_stderr_um : float, um
        ``sqrt(12 W / C_d)``: chains longer than this do not rotate.
    residual_sd_deg : float
        RMS residual of psi, degrees.
    sigma_deg : float
        Per-point psi error (given, or its maximum-likelihood estimate).
    sigma_source : str
    n_chains : int
    length_um, psi_deg : ndarray
        The data (|psi|).
    warnings : tuple of str
    """

    Cd_over_W_per_um2: float
    Cd_over_W_stderr_per_um2: float | None
    Cd_over_W_interval_per_um2: tuple
    L_critical_um: float
    L_critical_stderr_um: float | None
    residual_sd_deg: float
    sigma_deg: float
    sigma_source: str
    n_chains: int
    length_um: np.ndarray
    psi_deg: np.ndarray
    warnings: tuple = ()

    def predict_deg(self, length_um) -> np.ndarray:
        """Model psi (degrees) at ``length_um``."""
        return np.degrees(straight_chain_psi_rad(length_um, self.Cd_over_W_per_um2))

    def to_dict(self) -> dict[str, Any]:
        return {
            "Cd_over_W_per_um2": self.Cd_over_W_per_um2,
            "Cd_over_W_stderr_per_um2": self.Cd_over_W_stderr_per_um2,
            "Cd_over_W_interval68_per_um2": list(self.Cd_over_W_interval_per_um2),
            "L_critical_um": self.L_critical_um,
            "L_critical_stderr_um": self.L_critical_stderr_um,
            "residual_sd_deg": self.residual_sd_deg,
            "sigma_deg": self.sigma_deg,
            "sigma_source": self.sigma_source,
            "n_chains": self.n_chains,
            "warnings": list(self.warnings),
        }

    def _interval_text(self) -> str:
        lo, hi = self.Cd_over_W_interval_per_um2
        return "unbounded" if lo is None else f"[{lo:.4g}, {hi:.4g}] 1/um^2"

    def report(self) -> str:
        err = (
            "uncertainty could not be estimated"
            if self.Cd_over_W_stderr_per_um2 is None
            else f"+- {self.Cd_over_W_stderr_per_um2:.3g}"
        )
        lines = [
            f"psi(L) fit of {self.n_chains} straight chains:",
            f"  C_d/W = {self.Cd_over_W_per_um2:.4g} {err} 1/um^2 "
            f"(L_c = sqrt(12 W/C_d) = {self.L_critical_um:.4g} um)",
            f"  residual SD {self.residual_sd_deg:.3g} deg; psi error "
            f"{self.sigma_deg:.3g} deg ({self.sigma_source}); 68 % interval "
            f"{self._interval_text()}",
        ]
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def synthetic_psi_data(Cd_over_W_per_um2, length_um, *, noise_deg=0.0, seed=0) -> np.ndarray:
    """Rotation angles (degrees) of straight chains from the model plus Gaussian noise.

    Angles are folded to ``|psi|`` (a measured rotation angle is non-negative).
    """
    rng = np.random.default_rng(seed)
    psi = np.degrees(straight_chain_psi_rad(length_um, Cd_over_W_per_um2))
    return np.abs(psi + noise_deg * rng.standard_normal(np.shape(psi)))


def fit_psi_vs_length(length_um, psi_deg, *, psi_sigma_deg: float | None = None) -> PsiFit:
    """Fit ``C_d / W`` to rotation angles of straight chains vs their length.

    Parameters
    ----------
    length_um : (n,) array_like, um
        Chain contour lengths.
    psi_deg : (n,) array_like, degrees
        Rotation angles of the chains' end-to-end vectors from the undeformed axis; the sign is
        dropped (|psi| is fitted).
    psi_sigma_deg : float, optional
        Known measurement error of psi. Without it the error is estimated with ``C_d / W``
        (then at least 3 chains are needed).

    Notes
    -----
    Maximum likelihood with a folded normal error model: a measured ``|psi|`` is
    ``|psi_model + e|``, ``e ~ N(0, sigma^2)``. Folding matters for chains longer than ``L_c``
    (model psi = 0), whose measured angles are all positive; a plain least-squares fit is biased
    by them and its Jacobian error bars undercover (about 58 % instead of 68 % on synthetic data
    with L up to 1.6 L_c). The interval is the profile-likelihood one (``2 delta log L = 1``,
    sigma profiled out): the model has a kink at ``L_c`` and is steep just below it, where a
    linearised error is unreliable.

    Returns
    -------
    PsiFit

    Examples
    --------
    >>> L = np.linspace(5, 40, 20)
    >>> fit = fit_psi_vs_length(L, synthetic_psi_data(0.02, L, noise_deg=2, seed=1))
    >>> abs(fit.Cd_over_W_per_um2 - 0.02) < 3 * fit.Cd_over_W_stderr_per_um2
    True
    """
    L = np.asarray(length_um, dtype=float).ravel()
    psi = np.asarray(psi_deg, dtype=float).ravel()
    if L.shape != psi.shape:
        raise InputError("length and psi arrays differ in size", key="psi_deg")
    if not (np.all(np.isfinite(L)) and np.all(L > 0)):
        raise InputError(
            "lengths must be finite and > 0", key="length_um", expected="chain lengths in um"
        )
    if not np.all(np.isfinite(psi)) or np.any(np.abs(psi) > 90):
        raise InputError("angles must be finite with |psi| <= 90 deg", key="psi_deg")
    psi = np.abs(psi)
    n_min = 1 if psi_sigma_deg is not None else 3
    if L.size < n_min:
        raise InputError(
            f"{L.size} straight chain(s)",
            key="psi_deg",
            expected=f"at least {n_min} chains for the psi(L) fit",
        )
    if psi_sigma_deg is not None:
        psi_sigma_deg = float(psi_sigma_deg)
        if not (math.isfinite(psi_sigma_deg) and psi_sigma_deg > 0):
            raise InputError(f"{psi_sigma_deg!r}", key="psi_sigma_deg", expected="> 0 deg")
    warns = []
    inner = (psi > 0.5) & (psi < 89.5)
    if not inner.any():
        raise InputError(
            "no chain with 0.5 < psi < 89.5 deg: C_d/W is not determined",
            key="psi_deg",
            expected="straight chains that rotate partly towards the field",
        )
    # initial guess: invert cos^4 psi = a L^2 / 12 point by point
    a0 = float(np.median(12 * np.cos(np.radians(psi[inner])) ** 4 / L[inner] ** 2))
    fixed_ls = None if psi_sigma_deg is None else math.log(psi_sigma_deg)

    def nll(p, ls):
        # folded normal: the measured |psi| of a chain at model angle m with error sigma
        m = np.degrees(straight_chain_psi_rad(L, math.exp(p)))
        sig = math.exp(ls)
        lik = np.logaddexp(-0.5 * ((psi - m) / sig) ** 2, -0.5 * ((psi + m) / sig) ** 2)
        return float(-np.sum(lik) + L.size * (ls + _HALF_LOG_2PI))

    def profile(p):
        if fixed_ls is not None:
            return nll(p, fixed_ls), fixed_ls
        r = optimize.minimize_scalar(
            lambda ls: nll(p, ls), bounds=(-9.0, 5.0), method="bounded", options={"xatol": 1e-7}
        )
        return float(r.fun), float(r.x)

    grid = math.log(a0) + np.linspace(-4.0, 4.0, 17)
    vals = [profile(g)[0] for g in grid]
    j = int(np.clip(np.argmin(vals), 1, grid.size - 2))
    r = optimize.minimize_scalar(
        lambda q: profile(q)[0], bracket=(grid[j - 1], grid[j], grid[j + 1]), tol=1e-10
    )
    p = float(r.x)
    nmin, ls_hat = profile(p)
    a = math.exp(p)
    sigma = math.exp(ls_hat)
    source = "given" if fixed_ls is not None else "maximum likelihood"
    m_hat = np.degrees(straight_chain_psi_rad(L, a))
    rsd = float(np.sqrt(np.mean((psi - m_hat) ** 2)))

    def excess(q):
        return profile(q)[0] - nmin - 0.5  # likelihood-ratio 68 % interval

    def edge(sign):
        step = 0.02
        q = p + sign * step
        while excess(q) < 0:
            step *= 1.6
            q = p + sign * step
            if step > 20:
                return None
        return optimize.brentq(excess, min(p, q), max(p, q), xtol=1e-9)

    lo, hi = edge(-1.0), edge(+1.0)
    Lc = math.sqrt(12.0 / a)
    if lo is None or hi is None:
        s_a = s_Lc = None
        interval = (None, None)
        warns.append("the psi data do not bound C_d/W on one side; no uncertainty")
    else:
        interval = (math.exp(lo), math.exp(hi))
        s_a = 0.5 * (interval[1] - interval[0])
        s_Lc = 0.5 * (math.sqrt(12.0 / interval[0]) - math.sqrt(12.0 / interval[1]))
    if np.count_nonzero(inner) < 3:
        warns.append(f"only {np.count_nonzero(inner)} chain(s) with 0.5 < psi < 89.5 deg")
    if fixed_ls is not None and L.size > 1:
        chi2 = float(np.sum((psi - m_hat) ** 2)) / psi_sigma_deg**2 / (L.size - 1)
        if chi2 > 4:
            warns.append(
                f"reduced chi^2 = {chi2:.3g} with the given psi error: the model or "
                "the error is off"
            )
    return PsiFit(
        Cd_over_W_per_um2=a,
        Cd_over_W_stderr_per_um2=s_a,
        Cd_over_W_interval_per_um2=interval,
        L_critical_um=Lc,
        L_critical_stderr_um=s_Lc,
        residual_sd_deg=rsd,
        sigma_deg=sigma,
        sigma_source=source,
        n_chains=int(L.size),
        length_um=L,
        psi_deg=psi,
        warnings=tuple(warns),
    )


# --------------------------------------------------------------------------- buckled contours


def _resample(s: np.ndarray, xy: np.ndarray, n_nodes: int) -> tuple[np.ndarray, float]:
    """Nodes at equal steps of the given arclength ``s`` (a polyline through noisy points is
    longer than the chain, so its own length is not used)."""
    sk = np.linspace(s[0], s[-1], n_nodes)
    return interp_along(s, xy[:, :2], sk), float(s[-1] - s[0])


@dataclass
class _Chain:
    cid: Any
    data: np.ndarray  # (n_nodes, 2) resampled data, um (image frame)
    n_beads: int
    d_um: float  # effective bead length from the measured length
    span: str  # "tips": nodes incl. both chain ends; "centres": bead centres
    theta_data: np.ndarray  # (n_beads,) segment angles in the chain frame
    frame: np.ndarray  # rotation image -> chain frame
    last_theta: np.ndarray | None = None

    def model_points(self, Q: np.ndarray) -> np.ndarray:
        """Model nodes (n + 1, 2) -> the points compared with the data."""
        return Q if self.span == "tips" else 0.5 * (Q[1:] + Q[:-1])


SPANS = ("auto", "tips", "centres")


def prepare_chain(
    s_um, xy_um, n_beads: int, *, field_angle_deg: float | None = None, span: str = "tips"
) -> _Chain:
    """Resample one measured contour at the model's points (internal use).

    ``span="tips"``: the contour runs from chain end to chain end (length ``n d``) and is
    compared at the ``n + 1`` segment ends; ``"centres"``: it runs from the first to the last
    bead centre (length ``(n - 1) d``) and is compared at the ``n`` bead centres.
    """
    if span not in ("tips", "centres"):
        raise InputError(f"unknown span {span!r}", key="span", expected="tips or centres")
    xy = np.asarray(xy_um, dtype=float)
    n_nodes = n_beads + 1 if span == "tips" else n_beads
    nodes, length = _resample(np.asarray(s_um, dtype=float), xy, n_nodes)
    d_eff = length / (n_nodes - 1)
    if field_angle_deg is not None:
        frame = rotation_2d(-math.radians(field_angle_deg - 90.0))  # field -> +y, chain axis -> x
    else:
        c = nodes - nodes.mean(axis=0)
        _, v = np.linalg.eigh(c.T @ c)
        ax = v[:, -1]
        frame = rotation_2d(-math.atan2(ax[1], ax[0]))
    loc = (nodes - nodes.mean(axis=0)) @ frame.T
    if loc[-1, 0] < loc[0, 0]:
        loc = loc[::-1]
    phi = np.angle(np.exp(1j * np.arctan2(np.diff(loc[:, 1]), np.diff(loc[:, 0]))))
    if span == "centres":  # chords between bead centres -> segment angles
        phi = np.concatenate([phi[:1], 0.5 * (phi[:-1] + phi[1:]), phi[-1:]])
    th = np.clip(phi, -0.5 * np.pi + 0.05, 0.5 * np.pi - 0.05)
    return _Chain(None, nodes, int(n_beads), d_eff, span, th, frame)


def _align(P: np.ndarray, Q: np.ndarray, rotate: bool, frame: np.ndarray):
    """Best rigid placement of model nodes Q onto data nodes P; returns (placed Q, residual)."""
    best = None
    variants = []
    for sx, sy in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        if rotate and sx == -1:
            continue  # (-x, -y) is a rotation by pi; (-x, y) equals (x, -y) rotated
        Qv = Q * np.array([sx, sy])
        variants += [Qv, Qv[::-1]]
    for Qv in variants:
        if rotate:
            R, t, _ = kabsch_2d(P, Qv)
            placed = Qv @ R.T + t
        else:  # chain frame -> image, centroids matched
            placed = (Qv - Qv.mean(axis=0)) @ frame + P.mean(axis=0)
        r = (P - placed).ravel()
        ss = float(r @ r)
        if best is None or ss < best[2]:
            best = (placed, r, ss)
    return best[0], best[1]


@dataclass(frozen=True)
class ContourFit:
    """Least-squares fit of model shapes to buckled contours.

    Attributes
    ----------
    Cb_over_W_um2, Cb_over_W_stderr_um2 : float, um^2
    Cd_over_W_per_um2, Cd_over_W_stderr_per_um2 : float, 1/um^2
        (stderr None when fixed or not estimable)
    correlation : float or None
        Correlation of the two log-parameters.
    Cd_fixed : bool
    rms_residual_um : float
        Over all nodes of all chains.
    per_chain : DataFrame
        ``chain, n_beads, bead_length_um, span, rms_residual_um, model_psi_deg,
        model_energy_over_W_um`` (the model energy divided by W, um).
    model_contours : DataFrame
        ``chain, s_um, x_um, y_um, z_um`` model shapes placed onto the data (image frame).
    data_nodes : DataFrame
        ``chain, s_um, x_um, y_um`` the data resampled at the model nodes.
    n_evaluations : int
    success : bool
    warnings : tuple of str
    """

    Cb_over_W_um2: float
    Cb_over_W_stderr_um2: float | None
    Cd_over_W_per_um2: float
    Cd_over_W_stderr_per_um2: float | None
    correlation: float | None
    Cd_fixed: bool
    rms_residual_um: float
    per_chain: pd.DataFrame
    model_contours: pd.DataFrame
    data_nodes: pd.DataFrame
    n_evaluations: int
    success: bool
    warnings: tuple = field(default=())

    def to_dict(self) -> dict[str, Any]:
        return {
            "Cb_over_W_um2": self.Cb_over_W_um2,
            "Cb_over_W_stderr_um2": self.Cb_over_W_stderr_um2,
            "Cd_over_W_per_um2": self.Cd_over_W_per_um2,
            "Cd_over_W_stderr_per_um2": self.Cd_over_W_stderr_per_um2,
            "correlation_log": self.correlation,
            "Cd_fixed": self.Cd_fixed,
            "rms_residual_um": self.rms_residual_um,
            "n_chains": int(len(self.per_chain)),
            "n_evaluations": self.n_evaluations,
            "success": self.success,
            "warnings": list(self.warnings),
        }

    def report(self) -> str:
        def fmt(v, s, unit):
            return (
                f"{v:.4g} {unit} (uncertainty not estimated)"
                if s is None
                else f"{v:.4g} +- {s:.2g} {unit}"
            )

        lines = [
            f"contour fit of {len(self.per_chain)} buckled chain(s), RMS residual "
            f"{self.rms_residual_um:.3g} um:",
            f"  C_b/W = {fmt(self.Cb_over_W_um2, self.Cb_over_W_stderr_um2, 'um^2')}",
            "  C_d/W = "
            + (
                f"{self.Cd_over_W_per_um2:.4g} 1/um^2 (fixed)"
                if self.Cd_fixed
                else fmt(self.Cd_over_W_per_um2, self.Cd_over_W_stderr_per_um2, "1/um^2")
            ),
        ]
        if self.correlation is not None:
            lines.append(f"  correlation of log C_b/W and log C_d/W: {self.correlation:.3f}")
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _contour_groups(contours: pd.DataFrame, file=None) -> dict:
    need = ["chain", "s_um", "x_um", "y_um"]
    for col in need:
        if col not in contours.columns:
            raise InputError(
                "column missing",
                file=file,
                key=col,
                expected="contours.csv columns chain, s_um, x_um, y_um, z_um",
            )
    check_finite_columns(contours, ["s_um", "x_um", "y_um"], file=file)
    out = {}
    for cid, g in contours.groupby("chain", sort=True):
        g = g.sort_values("s_um")
        xy = g[["x_um", "y_um"]].to_numpy(float)
        s = g["s_um"].to_numpy(float)
        if len(xy) < 3:
            raise InputError(
                f"chain {cid!r} has {len(xy)} contour point(s)",
                file=file,
                key="chain",
                expected=">= 3 points per chain",
            )
        if np.any(np.diff(s) <= 0):
            raise InputError(
                f"chain {cid!r}: repeated s_um values",
                file=file,
                key="s_um",
                expected="strictly increasing arclength along each chain",
            )
        out[cid] = (s, xy)
    return out


_N_REFINE = 3  # grid points refined by least squares in fit_contours


def fit_contours(
    contours: pd.DataFrame,
    *,
    n_beads: dict | None = None,
    bead_diameter_um: float | None = None,
    field_angle_deg: float | None = None,
    Cd_over_W_per_um2: float | None = None,
    initial: tuple[float, float] | None = None,
    span: str = "auto",
    lengths_um: dict | None = None,
    displacement: str = "paper",
    file=None,
) -> ContourFit:
    """Fit ``C_b / W`` and ``C_d / W`` to buckled contours with the discrete chain model.

    Parameters
    ----------
    contours : DataFrame
        ``chain, s_um, x_um, y_um[, z_um]`` (z is ignored: the model is planar).
    n_beads : dict chain -> int, optional
        Bead counts; otherwise ``round(length / bead_diameter_um)``.
    bead_diameter_um : float, optional, um
        Needed when ``n_beads`` is not given for a chain. The model's segment length is the
        measured contour length divided by the bead count.
    field_angle_deg : float, optional
        Direction of the field in the image (degrees from image x). Given: the model's axis is
        kept perpendicular to it (its rotation psi is then fitted too). None: the model shape may
        rotate freely onto the data (only the shape is fitted).
    Cd_over_W_per_um2 : float, optional, 1/um^2
        Fix ``C_d / W`` (e.g. from :func:`fit_psi_vs_length`) and fit ``C_b / W`` only.
    initial : (Cb_over_W_um2, Cd_over_W_per_um2), optional
        Starting point; default from a coarse grid around the linear wavenumber of the data.
    span : {"auto", "tips", "centres"}
        Whether a contour runs tip to tip (length ``n d``) or between the outer bead centres
        (``(n - 1) d``). ``"auto"``: the one closer to ``lengths_um[chain]`` (the chain length
        ``n d`` from chains.csv), else ``"tips"``.
    lengths_um : dict chain -> float, optional
        Chain lengths ``n d`` (um) for ``span="auto"``.

    Returns
    -------
    ContourFit
    """
    groups = _contour_groups(contours, file=file)
    chains: list[_Chain] = []
    warns: list[str] = []
    if span not in SPANS:
        raise InputError(f"unknown span {span!r}", key="span", expected=", ".join(SPANS))
    for cid, (s_arr, xy) in groups.items():
        length = float(s_arr[-1] - s_arr[0])
        if n_beads is not None and cid in n_beads:
            n = int(n_beads[cid])
        elif bead_diameter_um is not None:
            n = int(round(length / bead_diameter_um)) + (1 if span == "centres" else 0)
        else:
            raise InputError(
                f"no bead count for chain {cid!r}",
                file=file,
                key="n_beads",
                expected="chains.csv with n_beads or a bead diameter",
            )
        if n < 4:
            raise InputError(
                f"chain {cid!r} has {n} bead(s)",
                file=file,
                key="n_beads",
                expected=">= 4 beads for a contour fit",
            )
        sp = span
        if sp == "auto":
            sp = "tips"
            if lengths_um is not None and cid in lengths_um and n > 1:
                Ln = float(lengths_um[cid])
                if abs(length - Ln * (n - 1) / n) < abs(length - Ln):
                    sp = "centres"
        ch = prepare_chain(s_arr, xy, n, field_angle_deg=field_angle_deg, span=sp)
        ch.cid = cid
        if bead_diameter_um is not None and abs(ch.d_um / bead_diameter_um - 1) > 0.15:
            warns.append(
                f"chain {cid!r}: length/n_beads = {ch.d_um:.3g} um differs by more "
                f"than 15 % from the bead diameter {bead_diameter_um:.3g} um"
            )
        chains.append(ch)
    rotate = field_angle_deg is None
    fix_cd = Cd_over_W_per_um2 is not None
    n_eval = [0]

    def shapes(logp):
        cb = math.exp(logp[0])
        cd = Cd_over_W_per_um2 if fix_cd else math.exp(logp[1])
        out = []
        for ch in chains:
            model = ChainModel.dimensionless(
                cb / ch.d_um**2,
                cd * ch.d_um**2,
                ch.n_beads,
                bead_diameter_um=ch.d_um,
                displacement=displacement,
            )
            starts = [ch.theta_data] + ([ch.last_theta] if ch.last_theta is not None else [])
            sol = solve(model, theta0=starts, n_starts=len(starts), n_hops=0)
            ch.last_theta = sol.theta_rad
            Q = (
                np.column_stack(chain_positions(sol.theta_rad, sol.parameters["yc_um"] / ch.d_um))
                * ch.d_um
            )
            placed, r = _align(ch.data, ch.model_points(Q), rotate, ch.frame)
            out.append((placed, r, sol))
        n_eval[0] += 1
        return out

    def resid(logp):
        return np.concatenate([r for _, r, _ in shapes(logp)])

    if initial is not None:
        if len(initial) != 2 or not all(math.isfinite(v) and v > 0 for v in initial):
            raise InputError(f"{initial!r}", key="initial", expected="two positive numbers")
        p0 = np.log(np.asarray(initial, dtype=float))
    if initial is None:
        # linear wavenumber guess: one wavelength over the median chain length
        Lm = float(np.median([ch.n_beads * ch.d_um for ch in chains]))
        q = 2 * math.pi / Lm
        base = np.log([1.0 / (2 * q**2), q**2 / 2])
        steps = np.linspace(-2.5, 2.5, 5)
        if fix_cd:
            grid = [np.array([base[0] + i, 0.0]) for i in np.linspace(-3, 3, 9)]
        else:
            grid = [base + np.array([i, j]) for i in steps for j in steps]
        costs = []
        for g in grid:
            for ch in chains:
                ch.last_theta = None
            r = resid(g)
            costs.append(float(r @ r))
        # refine the best few grid points: the lowest grid cost alone can sit in the basin of a
        # distant local minimum (a noise-free 26-bead model contour was missed by 3 um RMS)
        order = np.argsort(costs)
        candidates = [grid[int(k)] for k in order[:_N_REFINE]]
    else:
        candidates = [p0]

    def refine(start):
        for ch in chains:
            ch.last_theta = None
        x0 = start[:1] if fix_cd else start
        out = optimize.least_squares(
            (lambda p: resid(np.array([p[0], 0.0]))) if fix_cd else resid,
            x0,
            method="trf",
            diff_step=1e-3,
            x_scale=1.0,
            xtol=1e-8,
            ftol=1e-10,
            max_nfev=200,
        )
        return out, 2.0 * float(out.cost)

    res, best_cost, best_thetas = None, math.inf, None
    for start in candidates:
        out, cost = refine(start)
        if cost < best_cost:
            res, best_cost = out, cost
            best_thetas = [ch.last_theta for ch in chains]
    for ch, th in zip(chains, best_thetas, strict=True):
        ch.last_theta = th  # the final shapes follow the branch the best refinement ended on
    pbest = np.array([res.x[0], 0.0]) if fix_cd else res.x
    final = shapes(pbest)
    r = np.concatenate([x[1] for x in final])
    n_res = r.size
    n_par = 1 if fix_cd else 2
    ssr = float(r @ r)
    s2 = ssr / max(n_res - n_par, 1)
    J = res.jac
    cb = math.exp(pbest[0])
    cd = Cd_over_W_per_um2 if fix_cd else math.exp(pbest[1])
    s_cb = s_cd = corr = None
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
        if np.all(np.isfinite(cov)) and np.all(np.diag(cov) > 0):
            s_cb = cb * math.sqrt(cov[0, 0])
            if not fix_cd:
                s_cd = cd * math.sqrt(cov[1, 1])
                corr = float(cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1]))
    except np.linalg.LinAlgError:
        pass
    if s_cb is None:
        warns.append("the Jacobian is singular: uncertainties could not be estimated")
    rows, mc, dn = [], [], []
    for ch, (placed, rr, sol) in zip(chains, final, strict=True):
        s = np.arange(len(ch.data)) * ch.d_um + (0.0 if ch.span == "tips" else 0.5 * ch.d_um)
        rows.append(
            {
                "chain": ch.cid,
                "n_beads": ch.n_beads,
                "bead_length_um": ch.d_um,
                "span": ch.span,
                "rms_residual_um": float(np.sqrt(np.mean(rr**2) * 2)),
                "model_psi_deg": sol.psi_deg,
                "model_energy_over_W_um": sol.energy_J / sol.model.W_J_per_m * 1e6,
            }
        )
        mc.append(
            pd.DataFrame(
                {
                    "chain": ch.cid,
                    "s_um": s,
                    "x_um": placed[:, 0],
                    "y_um": placed[:, 1],
                    "z_um": 0.0,
                }
            )
        )
        dn.append(
            pd.DataFrame({"chain": ch.cid, "s_um": s, "x_um": ch.data[:, 0], "y_um": ch.data[:, 1]})
        )
    return ContourFit(
        Cb_over_W_um2=cb,
        Cb_over_W_stderr_um2=s_cb,
        Cd_over_W_per_um2=cd,
        Cd_over_W_stderr_per_um2=s_cd,
        correlation=corr,
        Cd_fixed=fix_cd,
        rms_residual_um=float(math.sqrt(ssr / (n_res / 2))),
        per_chain=pd.DataFrame(rows),
        model_contours=pd.concat(mc, ignore_index=True),
        data_nodes=pd.concat(dn, ignore_index=True),
        n_evaluations=n_eval[0],
        success=bool(res.success),
        warnings=tuple(warns),
    )


def synthetic_buckled_contours(
    Cb_over_W_um2: float,
    Cd_over_W_per_um2: float,
    n_beads_list,
    *,
    bead_diameter_um: float,
    noise_um: float = 0.0,
    points_per_bead: int = 3,
    rotate: bool = True,
    seed: int = 0,
) -> pd.DataFrame:
    """Model equilibrium shapes as a contours.csv table, randomly placed, plus noise.

    Each chain is solved with :func:`chainshape.model.solve`, resampled at ``points_per_bead``
    points per bead, rotated by a random angle (if ``rotate``) and shifted, and Gaussian noise of
    SD ``noise_um`` is added to x and y.
    """
    rng = np.random.default_rng(seed)
    d = float(bead_diameter_um)
    frames = []
    for i, n in enumerate(n_beads_list):
        m = ChainModel.dimensionless(
            Cb_over_W_um2 / d**2, Cd_over_W_per_um2 * d**2, int(n), bead_diameter_um=d
        )
        sol = solve(m, n_starts=6, seed=seed + i)
        s = np.linspace(0.0, sol.s_um[-1], int(n) * points_per_bead + 1)
        x = np.interp(s, sol.s_um, sol.x_um)
        y = np.interp(s, sol.s_um, sol.y_um)
        phi = rng.uniform(0, 2 * np.pi) if rotate else 0.0
        xy = np.column_stack([x, y]) @ rotation_2d(phi).T + rng.uniform(0, 100, 2)
        xy = xy + noise_um * rng.standard_normal(xy.shape)
        frames.append(
            pd.DataFrame({"chain": i, "s_um": s, "x_um": xy[:, 0], "y_um": xy[:, 1], "z_um": 0.0})
        )
    return pd.concat(frames, ignore_index=True)


# --------------------------------------------------------------------------- plot


def plot_fit(
    *,
    psi_fit: PsiFit | None = None,
    contour_fit: ContourFit | None = None,
    title: str | None = None,
    axes=None,
):
    """Figure of data vs model: psi(L) with the fitted curve and +-1 sigma band; contours with
    their fitted model shapes.

    Parameters
    ----------
    psi_fit : PsiFit, optional
    contour_fit : ContourFit, optional
        At least one of them.
    title : str, optional
    axes : sequence of matplotlib Axes, optional
        One per panel (psi fit first), default: a new Figure.

    Returns
    -------
    matplotlib.figure.Figure
        The caller saves it.
    """
    # matplotlib is imported only when a figure is drawn (heavy; not needed to fit)
    from matplotlib.figure import Figure

    n_pan = int(psi_fit is not None) + int(contour_fit is not None)
    if n_pan == 0:
        raise InputError("nothing to plot", key="psi_fit, contour_fit")
    if axes is None:
        fig = Figure(figsize=(5.5 * n_pan, 4.2), dpi=120)
        axes = list(fig.subplots(1, n_pan, squeeze=False)[0])
    else:
        axes = list(axes)
        if len(axes) != n_pan:
            raise InputError(f"{len(axes)} axes for {n_pan} panels", key="axes")
        fig = axes[0].figure
    k = 0
    if psi_fit is not None:
        ax = axes[k]
        k += 1
        ax.plot(psi_fit.length_um, psi_fit.psi_deg, "o", ms=4, label="straight chains")
        Lg = np.linspace(0.0, max(psi_fit.length_um.max(), psi_fit.L_critical_um) * 1.1, 300)
        a = psi_fit.Cd_over_W_per_um2
        ax.plot(
            Lg,
            np.degrees(straight_chain_psi_rad(Lg, a)),
            "-",
            label=f"model, $C_d/W$ = {a:.3g} um$^{{-2}}$",
        )
        s = psi_fit.Cd_over_W_stderr_per_um2
        if s is not None and s < a:
            ax.fill_between(
                Lg,
                np.degrees(straight_chain_psi_rad(Lg, a + s)),
                np.degrees(straight_chain_psi_rad(Lg, a - s)),
                alpha=0.25,
                label=r"$\pm 1\sigma$",
            )
        ax.set_xlabel("chain length L (um)")
        ax.set_ylabel(r"rotation angle $\psi$ (deg)")
        ax.set_ylim(0, 92)
        ax.legend(fontsize=8)
    if contour_fit is not None:
        ax = axes[k]
        offset = 0.0
        for cid, g in contour_fit.data_nodes.groupby("chain", sort=True):
            mdl = contour_fit.model_contours[contour_fit.model_contours["chain"] == cid]
            P = g[["x_um", "y_um"]].to_numpy(float)
            c0 = P.mean(axis=0)
            _, v = np.linalg.eigh((P - c0).T @ (P - c0))
            R = rotation_2d(-math.atan2(v[1, -1], v[0, -1]))
            Pd = (P - c0) @ R.T
            Md = (mdl[["x_um", "y_um"]].to_numpy(float) - c0) @ R.T
            top = float(Pd[:, 1].max())
            ax.plot(Pd[:, 0], Pd[:, 1] + offset - top, "o", ms=3, color="k")
            ax.plot(Md[:, 0], Md[:, 1] + offset - top, "-", color="C3")
            ax.text(Pd[:, 0].max(), offset - top, f" {cid}", fontsize=7, va="center")
            offset -= float(np.ptp(Pd[:, 1])) + 2 * contour_fit.per_chain["bead_length_um"].max()
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_ylabel("across the chain axis (um), chains offset")
        ax.set_xlabel("along the chain axis (um)")
        ax.set_title(
            f"buckled chains: data (dots) vs model; C_b/W = {contour_fit.Cb_over_W_um2:.3g} um$^2$",
            fontsize=9,
        )
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- chains

#: shape classes of chains.csv whose psi feeds the psi(L) fit, and those fitted by contour
STRAIGHT_CLASSES = frozenset({"straight", "rotated"})
#: deformed chains for the contour fit: the two-lobed s-shape is the minimal model's own
#: equilibrium shape (chainshape.shapes classes)
BUCKLED_CLASSES = frozenset({"buckled", "s-shape"})


def chain_summary(
    contours: pd.DataFrame,
    *,
    chains: pd.DataFrame | None = None,
    bead_diameter_um: float | None = None,
    field_angle_deg: float | None = None,
    straight_max_deviation_beads: float = 0.5,
) -> pd.DataFrame:
    """Per chain: ``chain, length_um, n_beads, psi_deg, shape_class, psi_source, class_source``.

    Values come from ``chains`` (chains.csv) where it has them; otherwise length = s range,
    ``n_beads = round(length / bead_diameter_um)``, ``psi_deg`` = angle of the end-to-end vector
    to the axis perpendicular to the field (needs ``field_angle_deg``), and the class
    ``straight`` when no contour point is farther than ``straight_max_deviation_beads`` bead
    diameters (2 % of the length without a diameter) from the end-to-end line, else ``buckled``.
    """
    groups = _contour_groups(contours)
    idx = {}
    if chains is not None:
        for _, row in chains.iterrows():
            idx[row["chain"]] = row
    rows = []
    for cid, (s, xy) in groups.items():
        row = idx.get(cid)

        def get(col, row=row):
            if row is None or col not in row.index:
                return None
            v = row[col]
            return None if (isinstance(v, float) and not math.isfinite(v)) or pd.isna(v) else v

        length = get("length_um")
        length = float(length) if length is not None else float(s[-1] - s[0])
        n = get("n_beads")
        if n is None and bead_diameter_um is not None:
            n = int(round(length / bead_diameter_um))
        psi, psi_src = get("psi_deg"), "chains.csv"
        if psi is None and field_angle_deg is not None:
            e = xy[-1] - xy[0]
            ang = math.degrees(math.atan2(e[1], e[0])) - (field_angle_deg - 90.0)
            psi = (ang + 90.0) % 180.0 - 90.0
            psi_src = "contour end-to-end vector"
        elif psi is None:
            psi_src = None
        cls, cls_src = get("shape_class"), "chains.csv"
        if cls is None:
            e = xy[-1] - xy[0]
            ne = float(np.hypot(*e))
            v = xy - xy[0]
            dev = np.abs(e[0] * v[:, 1] - e[1] * v[:, 0]) / ne if ne > 0 else np.inf
            tol = (
                straight_max_deviation_beads * bead_diameter_um
                if bead_diameter_um
                else 0.02 * length
            )
            cls = "straight" if float(np.max(dev)) <= tol else "buckled"
            cls_src = "max deviation from the end-to-end line"
        rows.append(
            {
                "chain": cid,
                "length_um": length,
                "n_beads": None if n is None else int(n),
                "psi_deg": None if psi is None else float(psi),
                "shape_class": str(cls),
                "psi_source": psi_src,
                "class_source": cls_src,
            }
        )
    return pd.DataFrame(rows)
