"""Magnetization curves from a VSM: branches, hysteresis, Langevin fit, M(H) for any field.

A curve is a table with a field column (``H_kA_per_m``, ``H_A_per_m``, ``H_Oe``, ``B_mT`` or
``B_T``) and a mass-magnetization column (``M_Am2_per_kg`` or ``M_emu_per_g``), in the order
the instrument recorded it. Runs of increasing field are "up" branches, runs of decreasing field
"down" branches. Up and down branches are compared on their common field range: the largest gap
is reported and compared with the measurement noise (estimated from the scatter of each point
about the straight line through its neighbours, independent of any model).

The Langevin fit is ``M(H) = Ms L(mu_p mu0 H / (k_B T)) [+ chi H]`` with ``L(x) = coth x - 1/x``;
``mu_p`` is the moment of one superparamagnetic core (the bead holds many), ``Ms`` the saturation
mass magnetization of the bead material (A m^2/kg).

References
----------
Chantrell, Popplewell & Charles, IEEE Trans. Magn. 14, 975 (1978), doi:10.1109/TMAG.1978.1059918
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import interpolate, special

from calib._io import read_table, require_columns
from calib.fitting import FitResult, fit_least_squares
from calib.units import (
    field_to_A_per_m,
    find_field_column,
    find_magnetization_column,
    magnetization_to_Am2_per_kg,
)
from labframe.constants import K_B_J_PER_K, MU0_T_M_PER_A
from labframe.errors import InputError, check_range

__all__ = [
    "HysteresisCheck",
    "LangevinFit",
    "MagnetizationAnalysis",
    "MagnetizationData",
    "analyze_magnetization",
    "compare_branches",
    "fit_langevin",
    "langevin",
    "read_magnetization",
    "split_branches",
]


# --------------------------------------------------------------------------- Langevin function


def langevin(x):
    """``L(x) = coth(x) - 1/x``, accurate near 0 (series) and for large ``|x|``."""
    x = np.asarray(x, dtype=float)
    out = np.empty_like(x)
    small = np.abs(x) < 1e-3
    xs = x[small]
    out[small] = xs / 3 - xs**3 / 45
    xl = x[~small]
    with np.errstate(over="ignore"):
        out[~small] = 1.0 / np.tanh(xl) - 1.0 / xl
    return out


def _langevin_prime(x):
    """``dL/dx = 1/x^2 - 1/sinh^2 x``."""
    x = np.asarray(x, dtype=float)
    out = np.empty_like(x)
    small = np.abs(x) < 1e-2
    xs = x[small]
    out[small] = 1 / 3 - xs**2 / 15 + 2 * xs**4 / 189
    xl = x[~small]
    big = np.abs(xl) > 300
    with np.errstate(over="ignore"):
        inv_sinh2 = np.where(big, 0.0, 1.0 / np.sinh(np.where(big, 1.0, xl)) ** 2)
    out[~small] = 1.0 / xl**2 - inv_sinh2
    return out


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class MagnetizationData:
    """A measured M(H) curve in SI units, in recording order.

    Attributes
    ----------
    H_A_per_m : (n,) ndarray, A/m
    M_Am2_per_kg : (n,) ndarray, A m^2/kg
    branch : (n,) ndarray of int
        Branch index of each point (0, 1, ...), in recording order.
    direction : tuple of str
        ``"up"`` or ``"down"`` for each branch.
    source : str or None
    field_column, field_unit, magnetization_column, magnetization_unit : str
        What the input declared.
    """

    H_A_per_m: np.ndarray
    M_Am2_per_kg: np.ndarray
    branch: np.ndarray
    direction: tuple[str, ...]
    source: str | None = None
    field_column: str = "H_A_per_m"
    field_unit: str = "A/m"
    magnetization_column: str = "M_Am2_per_kg"
    magnetization_unit: str = "A m^2/kg"


def split_branches(H, *, file=None) -> tuple[np.ndarray, tuple[str, ...]]:
    """Split a recorded field sequence into monotonic branches.

    Parameters
    ----------
    H : (n,) ndarray
        Field in recording order.

    Returns
    -------
    branch : (n,) int ndarray
        Branch index per point; the turning point belongs to both neighbours but is assigned to
        the earlier branch.
    direction : tuple of str
        ``"up"``/``"down"`` per branch.

    Raises
    ------
    InputError
        Repeated field values within a branch, or branches of fewer than 3 points (a field
        that goes back and forth point by point is not a magnetization curve).
    """
    H = np.asarray(H, dtype=float)
    if H.size < 3:
        raise InputError(
            f"only {H.size} points", file=file, key="field", expected="at least 3 points"
        )
    dH = np.diff(H)
    if np.any(dH == 0):
        i = int(np.flatnonzero(dH == 0)[0])
        raise InputError(
            f"duplicated field value {float(H[i]):g} A/m in data rows {i + 1} and {i + 2} "
            "(within a branch)",
            file=file,
            key="field",
            expected="strictly monotonic field within each branch",
        )
    sign = np.sign(dH)
    starts = [0] + [int(i) + 1 for i in np.flatnonzero(sign[1:] != sign[:-1])]
    ends = starts[1:] + [dH.size]
    branch = np.zeros(H.size, dtype=int)
    direction = []
    for b, (s, e) in enumerate(zip(starts, ends, strict=True)):
        # segment of steps s..e-1 covers points s..e
        npts = e - s + 1
        if npts < 3:
            raise InputError(
                f"the field reverses direction at data row {s + 1} after only {npts - 1} step(s)",
                file=file,
                key="field",
                expected="monotonic branches of at least 3 points (non-monotonic "
                "field within a branch)",
            )
        branch[s + 1 : e + 1] = b
        direction.append("up" if sign[s] > 0 else "down")
    return branch, tuple(direction)


#: no laboratory magnet reaches this (the DC record is 45 T): a larger field is a unit slip
MAX_FIELD_T = 50.0
#: VSM / SQUID magnets reach 1-2 T (electromagnets) up to ~16 T (superconducting)
VSM_FIELD_T = 16.0
#: moment of one superparamagnetic iron-oxide core, A m^2: magnetite (4.8e5 A/m) cores of
#: ~2 nm (2e-21) to ~50 nm (3e-17, already blocked at room temperature)
CORE_MOMENT_RANGE_AM2 = (1e-21, 1e-16)


def _check_field_range(H, column: str, unit: str, path) -> None:
    """InputError naming the likely unit slip when the largest field is beyond any magnet."""
    B = MU0_T_M_PER_A * float(np.nanmax(np.abs(H))) if len(H) else 0.0
    if B > MAX_FIELD_T:
        factor = 1e3 ** math.ceil(math.log10(B / VSM_FIELD_T) / 3)
        hint = " (A/m written under a kA/m header?)" if unit == "kA/m" else ""
        raise InputError(
            f"largest field {B:.4g} T (|H| = {B / MU0_T_M_PER_A:.4g} A/m) is beyond any "
            f"laboratory magnet (VSMs reach 1-16 T): the values look {factor:g}x too large for "
            f"the declared unit {unit}{hint}; {B:.4g} T / {factor:g} = {B / factor:.4g} T",
            file=path,
            key=column,
            expected=f"fields up to ~{VSM_FIELD_T:g} T in the unit the header names",
        )


def read_magnetization(
    path, *, field_unit: str | None = None, magnetization_unit: str | None = None
) -> MagnetizationData:
    """Read a VSM export (CSV/TSV) into SI units.

    Parameters
    ----------
    path : str or Path
        Table with a field column and a magnetization column, units in the header
        (``H_kA_per_m``/``H_A_per_m``/``H_Oe``/``B_mT``/``B_T`` and
        ``M_Am2_per_kg``/``M_emu_per_g``) or bare ``H``/``B`` and ``M`` with the units given.
    field_unit : str, optional
        ``kA/m``, ``A/m``, ``Oe``, ``mT`` or ``T`` for a bare field column.
    magnetization_unit : str, optional
        ``A m^2/kg`` or ``emu/g`` for a bare ``M`` column.
    """
    df = read_table(path, what="magnetization curve")
    fcol, funit = find_field_column(df.columns, unit=field_unit, file=path)
    mcol, munit = find_magnetization_column(df.columns, unit=magnetization_unit, file=path)
    cols = require_columns(df, [fcol, mcol], file=path)
    H = field_to_A_per_m(cols[fcol], funit, file=path, key=fcol)
    _check_field_range(H, fcol, funit, path)
    M = magnetization_to_Am2_per_kg(cols[mcol], munit, file=path, key=mcol)
    branch, direction = split_branches(H, file=path)
    return MagnetizationData(H, M, branch, direction, str(path), fcol, funit, mcol, munit)


# --------------------------------------------------------------------------- hysteresis


@dataclass(frozen=True)
class HysteresisCheck:
    """Comparison of the up and down branches.

    Attributes
    ----------
    n_branches : int
    max_gap_Am2_per_kg : float
        Largest ``|M_up - M_down|`` on the common field range (NaN with one branch direction).
    field_at_gap_A_per_m : float
    noise_sd_Am2_per_kg : float
        Point-to-point measurement noise (model-free estimate).
    threshold_Am2_per_kg : float
        Gap expected from noise alone at 1 % false-alarm probability over the compared points.
    superparamagnetic : bool or None
        True when the gap is within the noise; None when only one direction was measured.
    """

    n_branches: int
    max_gap_Am2_per_kg: float
    field_at_gap_A_per_m: float
    noise_sd_Am2_per_kg: float
    threshold_Am2_per_kg: float
    superparamagnetic: bool | None
    n_compared: int


def _noise_sd(H, M, branch) -> float:
    """Model-free noise: each point against the cubic through its four neighbours, per branch.

    The prediction error of the Lagrange cubic through points i-2, i-1, i+1, i+2 has variance
    ``sigma^2 (1 + sum l_k^2)``; a smooth curve (up to cubic locally) contributes nothing.
    """
    z = []
    for b in np.unique(branch):
        idx = np.flatnonzero(branch == b)
        if idx.size < 5:
            continue
        h, m = H[idx], M[idx]
        for i in range(2, h.size - 2):
            nb = [i - 2, i - 1, i + 1, i + 2]
            hk = h[nb]
            lk = np.array(
                [
                    np.prod([(h[i] - hk[j]) / (hk[k] - hk[j]) for j in range(4) if j != k])
                    for k in range(4)
                ]
            )
            z.append((m[i] - float(lk @ m[nb])) / math.sqrt(1.0 + float(lk @ lk)))
    if len(z) < 3:
        return float("nan")
    # median absolute deviation: robust to the few points where the curve bends faster than
    # a local cubic follows (steep low-field part of a coarse sweep)
    return float(np.median(np.abs(z)) / 0.6744897501960817)


def _branch_points(data: MagnetizationData, b: int):
    idx = np.flatnonzero(data.branch == b)
    # include the turning point shared with the previous branch
    if idx[0] > 0:
        idx = np.concatenate([[idx[0] - 1], idx])
    h, m = data.H_A_per_m[idx], data.M_Am2_per_kg[idx]
    order = np.argsort(h)
    return h[order], m[order]


def compare_branches(data: MagnetizationData) -> HysteresisCheck:
    """Compare every up branch with every down branch on their common field range.

    The down branch is interpolated (cubic spline) at the up branch's fields inside the overlap. The
    noise threshold is ``sqrt(2) sigma z`` with ``z`` the two-sided normal quantile at
    ``0.01 / n_compared`` (Bonferroni), so a superparamagnetic sample passes with 99 %.
    """
    sigma = _noise_sd(data.H_A_per_m, data.M_Am2_per_kg, data.branch)
    ups = [b for b, d in enumerate(data.direction) if d == "up"]
    downs = [b for b, d in enumerate(data.direction) if d == "down"]
    best_gap, best_h, n_cmp = float("nan"), float("nan"), 0
    for bu in ups:
        hu, mu = _branch_points(data, bu)
        for bd in downs:
            hd, md = _branch_points(data, bd)
            lo, hi = max(hu[0], hd[0]), min(hu[-1], hd[-1])
            sel = (hu >= lo) & (hu <= hi)
            if sel.sum() < 2:
                continue
            down = (
                interpolate.CubicSpline(hd, md)
                if hd.size >= 4
                else (lambda h, hd=hd, md=md: np.interp(h, hd, md))
            )
            gap = np.abs(mu[sel] - down(hu[sel]))
            n_cmp += int(sel.sum())
            k = int(np.argmax(gap))
            if not (gap[k] <= best_gap):
                best_gap, best_h = float(gap[k]), float(hu[sel][k])
    if n_cmp == 0:
        return HysteresisCheck(
            len(data.direction), float("nan"), float("nan"), sigma, float("nan"), None, 0
        )
    z = float(special.ndtri(1 - 0.01 / (2 * n_cmp)))
    thr = math.sqrt(2) * sigma * z
    return HysteresisCheck(
        len(data.direction), best_gap, best_h, sigma, thr, bool(best_gap <= thr), n_cmp
    )


# --------------------------------------------------------------------------- Langevin fit


@dataclass(frozen=True)
class LangevinFit:
    """Langevin fit ``M(H) = Ms L(mu_p mu0 H / kT) + chi H``; callable as ``fit(H_A_per_m)``.

    Attributes
    ----------
    Ms_Am2_per_kg, Ms_stderr_Am2_per_kg : float
        Saturation mass magnetization and its standard error, A m^2/kg.
    core_moment_Am2, core_moment_stderr_Am2 : float
        Moment ``mu_p`` of one superparamagnetic core, A m^2.
    chi_m3_per_kg, chi_stderr_m3_per_kg : float
        Linear high-field term (A m^2/kg per A/m = m^3/kg); 0 when not fitted.
    temperature_K : float
    linear_term : bool
    cov : (p, p) ndarray
        Covariance of ``(Ms, a, chi)`` (``a = mu_p mu0 / kT`` in m/A; ``chi`` only with the
        linear term).
    residual_rms_Am2_per_kg, residual_max_Am2_per_kg : float
    n_points : int
    H_max_A_per_m : float
        Largest ``|H|`` measured (the fit is an extrapolation beyond it).
    """

    Ms_Am2_per_kg: float
    Ms_stderr_Am2_per_kg: float
    core_moment_Am2: float
    core_moment_stderr_Am2: float
    chi_m3_per_kg: float
    chi_stderr_m3_per_kg: float
    temperature_K: float
    linear_term: bool
    cov: np.ndarray = field(repr=False)
    residual_rms_Am2_per_kg: float = float("nan")
    residual_max_Am2_per_kg: float = float("nan")
    n_points: int = 0
    H_max_A_per_m: float = float("nan")

    @property
    def a_m_per_A(self) -> float:
        """Langevin argument per unit field, ``mu_p mu0 / (k_B T)``, m/A."""
        return self.core_moment_Am2 * MU0_T_M_PER_A / (K_B_J_PER_K * self.temperature_K)

    def _params(self):
        p = [self.Ms_Am2_per_kg, self.a_m_per_A]
        if self.linear_term:
            p.append(self.chi_m3_per_kg)
        return np.array(p)

    def __call__(self, H_A_per_m):
        """M in A m^2/kg at fields ``H_A_per_m`` (any value; scalar or array)."""
        return _model(np.asarray(H_A_per_m, dtype=float), self._params())

    def magnetization_at(self, H_A_per_m) -> tuple[np.ndarray, np.ndarray]:
        """``(M, stderr)`` in A m^2/kg at ``H_A_per_m``, stderr from the fit covariance."""
        H = np.atleast_1d(np.asarray(H_A_per_m, dtype=float))
        J = _jac(H, self._params())
        var = np.einsum("ij,jk,ik->i", J, self.cov, J)
        return _model(H, self._params()), np.sqrt(np.maximum(var, 0))

    def to_dict(self) -> dict[str, Any]:
        """The ``magnetization_curve`` entry of ``parameters.json``."""
        names = ["Ms_Am2_per_kg", "a_m_per_A"] + (["chi_m3_per_kg"] if self.linear_term else [])
        return {
            "model": "langevin+linear" if self.linear_term else "langevin",
            "formula": "M = Ms * L(a * H) + chi * H, L(x) = coth(x) - 1/x, H in A/m, M in "
            "A m^2/kg, a = mu_p mu0 / (k_B T)",
            "parameters": dict(zip(names, [float(v) for v in self._params()], strict=True)),
            "covariance": [[float(v) for v in row] for row in self.cov],
            "parameter_order": names,
            "core_moment_Am2": self.core_moment_Am2,
            "temperature_K": self.temperature_K,
            "H_max_A_per_m": self.H_max_A_per_m,
            "field_unit": "A/m",
            "magnetization_unit": "A m^2/kg",
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, file=None) -> LangevinFit:
        """Rebuild from :meth:`to_dict` output (validated)."""
        try:
            model = d["model"]
            pars = d["parameters"]
            cov = np.asarray(d["covariance"], dtype=float)
            T = float(d["temperature_K"])
            linear = model == "langevin+linear"
            if model not in ("langevin", "langevin+linear"):
                raise ValueError(f"unknown model {model!r}")
            Ms, a = float(pars["Ms_Am2_per_kg"]), float(pars["a_m_per_A"])
            chi = float(pars["chi_m3_per_kg"]) if linear else 0.0
            npar = 3 if linear else 2
            if cov.shape != (npar, npar):
                raise ValueError("covariance has the wrong shape")
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(
                f"bad magnetization_curve entry: {exc}",
                file=file,
                key="magnetization_curve",
                expected="model, parameters, covariance, temperature_K",
            ) from None
        scale = K_B_J_PER_K * T / MU0_T_M_PER_A
        se = np.sqrt(np.maximum(np.diag(cov), 0))
        return cls(
            Ms,
            se[0],
            a * scale,
            se[1] * scale,
            chi,
            se[2] if linear else 0.0,
            T,
            linear,
            cov,
            n_points=0,
            H_max_A_per_m=float(d.get("H_max_A_per_m", "nan")),
        )

    def report(self) -> str:
        """Plain-text summary."""
        s = (
            f"Langevin fit ({'with' if self.linear_term else 'without'} linear term, "
            f"T = {self.temperature_K:g} K, {self.n_points} points): "
            f"Ms = {self.Ms_Am2_per_kg:.5g} +- {self.Ms_stderr_Am2_per_kg:.2g} A m^2/kg, "
            f"core moment = {self.core_moment_Am2:.4g} +- {self.core_moment_stderr_Am2:.2g} "
            f"A m^2"
        )
        if self.linear_term:
            s += f", chi = {self.chi_m3_per_kg:.4g} +- {self.chi_stderr_m3_per_kg:.2g} m^3/kg"
        return s + f"; residual rms {self.residual_rms_Am2_per_kg:.3g} A m^2/kg"


def _model(H, p):
    out = p[0] * langevin(p[1] * H)
    if len(p) > 2:
        out = out + p[2] * H
    return out


def _jac(H, p):
    cols = [langevin(p[1] * H), p[0] * _langevin_prime(p[1] * H) * H]
    if len(p) > 2:
        cols.append(H)
    return np.column_stack(cols)


def fit_langevin(
    H_A_per_m, M_Am2_per_kg, *, temperature_K: float, linear_term: bool = False, file=None
) -> LangevinFit:
    """Fit ``M = Ms L(mu_p mu0 H / kT) [+ chi H]`` by least squares.

    Parameters
    ----------
    H_A_per_m : (n,) ndarray, A/m
    M_Am2_per_kg : (n,) ndarray, A m^2/kg
    temperature_K : float
        Temperature of the VSM measurement (sets ``mu_p`` from the fitted argument scale).
    linear_term : bool
        Add ``chi H`` (para-/diamagnetic matrix, non-saturating high-field slope).

    Returns
    -------
    LangevinFit

    Raises
    ------
    FitError
        Too few points, or no convergence.
    """
    H = np.asarray(H_A_per_m, dtype=float)
    M = np.asarray(M_Am2_per_kg, dtype=float)
    npar = 3 if linear_term else 2
    if H.size < npar + 1:
        raise InputError(
            f"{H.size} points cannot determine {npar} parameters with a residual",
            file=file,
            key="data",
            expected=f"at least {npar + 1} points",
        )
    if np.ptp(H) == 0 or np.max(np.abs(M)) == 0:
        raise InputError(
            "field or magnetization is constant",
            file=file,
            key="data",
            expected="a magnetization curve",
        )
    absH = np.abs(H)
    Ms0 = float(np.max(np.abs(M)))
    # starting argument scale: x = 3 (L = 0.67) at the field where |M| reaches 2/3 of its max
    ref = absH[np.abs(M) >= 0.67 * Ms0]
    h23 = float(np.min(ref[ref > 0])) if np.any(ref > 0) else float(np.max(absH))
    p0 = [Ms0 * math.copysign(1, float(np.sum(M * H))), 3.0 / h23]
    if linear_term:
        p0.append(0.0)
    names = ("Ms_Am2_per_kg", "a_m_per_A", "chi_m3_per_kg")[:npar]
    res: FitResult = fit_least_squares(_model, H, M, p0, names=names, jac=_jac, file=file)
    p, se = res.params, res.stderr
    if p[1] < 0:  # L is odd: (Ms, a) and (-Ms, -a) are the same curve
        flip = np.diag([-1.0, -1.0] + ([1.0] if linear_term else []))
        p = flip @ p
        cov = flip @ res.cov @ flip
    else:
        cov = res.cov
    scale = K_B_J_PER_K * temperature_K / MU0_T_M_PER_A
    return LangevinFit(
        Ms_Am2_per_kg=float(p[0]),
        Ms_stderr_Am2_per_kg=float(se[0]),
        core_moment_Am2=float(p[1] * scale),
        core_moment_stderr_Am2=float(se[1] * scale),
        chi_m3_per_kg=float(p[2]) if linear_term else 0.0,
        chi_stderr_m3_per_kg=float(se[2]) if linear_term else 0.0,
        temperature_K=float(temperature_K),
        linear_term=linear_term,
        cov=cov,
        residual_rms_Am2_per_kg=float(np.sqrt(np.mean(res.residuals**2))),
        residual_max_Am2_per_kg=float(np.max(np.abs(res.residuals))),
        n_points=int(H.size),
        H_max_A_per_m=float(np.max(absH)),
    )


# --------------------------------------------------------------------------- analysis


@dataclass(frozen=True)
class MagnetizationAnalysis:
    """Everything ``calib magnetization`` computes.

    Attributes
    ----------
    data : MagnetizationData
    hysteresis : HysteresisCheck
    fit : LangevinFit
    warnings : tuple of str
    """

    data: MagnetizationData
    hysteresis: HysteresisCheck
    fit: LangevinFit
    warnings: tuple[str, ...]

    def interpolant(self):
        """M(H) callable (A/m -> A m^2/kg): a monotone PCHIP through the branch-averaged data
        inside the measured range, the Langevin fit outside it."""
        H, M = self.data.H_A_per_m, self.data.M_Am2_per_kg
        grid = np.unique(H)
        # average branches: bin every point onto the unique-field grid by nearest value
        if grid.size > 400:
            grid = np.linspace(H.min(), H.max(), 400)
        Mi = np.mean(
            [
                np.interp(grid, *_sorted(H[self.data.branch == b], M[self.data.branch == b]))
                for b in np.unique(self.data.branch)
            ],
            axis=0,
        )
        pchip = interpolate.PchipInterpolator(grid, Mi, extrapolate=False)
        fit = self.fit

        def M_of_H(H_A_per_m):
            h = np.asarray(H_A_per_m, dtype=float)
            out = pchip(h)
            return np.where(np.isnan(out), fit(h), out)

        return M_of_H

    def report(self) -> str:
        """Plain-text summary."""
        h = self.hysteresis
        lines = [self.fit.report()]
        if h.superparamagnetic is None:
            lines.append("hysteresis: only one sweep direction measured, not checked")
        else:
            lines.append(
                f"hysteresis: largest up/down gap {h.max_gap_Am2_per_kg:.3g} A m^2/kg at "
                f"H = {h.field_at_gap_A_per_m / 1e3:.4g} kA/m; noise {h.noise_sd_Am2_per_kg:.2g}"
                f"; superparamagnetic within noise: {'yes' if h.superparamagnetic else 'NO'}"
            )
        lines += [f"WARNING: {w}" for w in self.warnings]
        return "\n".join(lines)


def _sorted(h, m):
    o = np.argsort(h)
    return h[o], m[o]


def analyze_magnetization(
    source,
    *,
    temperature_K: float = 295.0,
    linear_term: bool = False,
    field_unit: str | None = None,
    magnetization_unit: str | None = None,
) -> MagnetizationAnalysis:
    """Read, check and fit a VSM magnetization curve (the ``calib magnetization`` step).

    Parameters
    ----------
    source : path or MagnetizationData
    temperature_K : float
        Measurement temperature (only ``mu_p`` depends on it); recorded in the outputs.
    linear_term : bool
        Fit the linear high-field term too.
    field_unit, magnetization_unit : str, optional
        Units for bare ``H``/``B``/``M`` columns.

    Examples
    --------
    >>> from calib.synthetic import vsm_curve
    >>> df = vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05)
    >>> H = df.H_kA_per_m.to_numpy() * 1e3
    >>> b, d = split_branches(H)
    >>> an = analyze_magnetization(MagnetizationData(H, df.M_Am2_per_kg.to_numpy(), b, d))
    >>> round(an.fit.Ms_Am2_per_kg, 1), an.hysteresis.superparamagnetic
    (20.0, True)
    """
    data = (
        source
        if isinstance(source, MagnetizationData)
        else read_magnetization(
            source, field_unit=field_unit, magnetization_unit=magnetization_unit
        )
    )
    file = data.source
    check_range("temperature_K", temperature_K, 1.0, 1000.0, "K", file=file)
    hyst = compare_branches(data)
    fit = fit_langevin(
        data.H_A_per_m,
        data.M_Am2_per_kg,
        temperature_K=temperature_K,
        linear_term=linear_term,
        file=file,
    )
    warns = []
    if temperature_K < 150.0:
        warns.append(
            f"temperature {temperature_K:g} K: a cryogenic measurement, or a temperature in "
            f"Celsius (then use {temperature_K + 273.15:g} K); the core moment scales with T"
        )
    if not np.isfinite(fit.Ms_stderr_Am2_per_kg) or not np.isfinite(fit.core_moment_stderr_Am2):
        warns.append(
            "the Langevin parameters are not determined by the data (singular fit): "
            "uncertainties unavailable"
        )
    if hyst.superparamagnetic is None:
        warns.append("only one sweep direction measured: hysteresis not checked")
    elif not hyst.superparamagnetic:
        warns.append(
            f"hysteresis: the up and down branches differ by {hyst.max_gap_Am2_per_kg:.3g} "
            f"A m^2/kg at H = {hyst.field_at_gap_A_per_m / 1e3:.4g} kA/m, more than the noise "
            f"allows ({hyst.threshold_Am2_per_kg:.2g}); the sample is not superparamagnetic "
            "within noise and M(H) depends on the field history"
        )
    x_max = fit.a_m_per_A * fit.H_max_A_per_m
    if x_max < 3:
        warns.append(
            f"the curve does not approach saturation (Langevin argument {x_max:.2g} "
            "at the largest field): Ms is an extrapolation"
        )
    if np.isfinite(hyst.noise_sd_Am2_per_kg) and (
        fit.residual_rms_Am2_per_kg > 3 * hyst.noise_sd_Am2_per_kg
        and fit.residual_rms_Am2_per_kg > 1e-3 * abs(fit.Ms_Am2_per_kg)
    ):
        warns.append(
            f"the Langevin model leaves residuals ({fit.residual_rms_Am2_per_kg:.2g} A m^2/kg "
            f"rms) well above the noise ({hyst.noise_sd_Am2_per_kg:.2g}): it is a smooth "
            "interpolant here, not a description of the cores (polydisperse cores?)"
            + ("" if linear_term else "; try the linear high-field term")
        )
    mu = fit.core_moment_Am2
    lo, hi = CORE_MOMENT_RANGE_AM2
    if np.isfinite(mu) and not (lo <= mu <= hi):
        side = "below" if mu < lo else "above"
        slip = (
            "the field column is probably 1000x too large (A/m under a kA/m header?)"
            if mu < lo
            else "the field column is probably 1000x too small (kA/m under an A/m header?)"
        )
        warns.append(
            f"core moment {mu:.3g} A m^2 is {side} the range of superparamagnetic iron-oxide "
            f"cores ({lo:g}-{hi:g} A m^2, 2-50 nm magnetite): {slip}; the moment scales as "
            "1/field unit"
        )
    if fit.H_max_A_per_m * MU0_T_M_PER_A > VSM_FIELD_T:
        warns.append(
            f"largest field {fit.H_max_A_per_m * MU0_T_M_PER_A:.3g} T is above what VSMs reach "
            f"(~{VSM_FIELD_T:g} T): check the field unit"
        )
    if not (0.1 <= fit.Ms_Am2_per_kg <= 250):
        warns.append(
            f"Ms = {fit.Ms_Am2_per_kg:.3g} A m^2/kg is implausible for iron-oxide "
            "beads (expected 0.1-250; magnetite is 92): check the units"
        )
    return MagnetizationAnalysis(data, hyst, fit, tuple(warns))


def plot_magnetization(analysis: MagnetizationAnalysis, *, ax=None):
    """The magnetization curve with its fit (top) and the residuals (bottom).

    Parameters
    ----------
    analysis : MagnetizationAnalysis
    ax : sequence of two matplotlib Axes, optional
        Two Axes of one figure (curve, residuals). None: a new figure.

    Returns
    -------
    Figure
        Curve and residuals, in ``ax.figure`` when ``ax`` is given; the caller saves it
        (:func:`labframe.figures.save_figure`).
    """
    from labframe.figures import new_axes, pm_label  # matplotlib (~0.5 s) only when plotting

    d, fit = analysis.data, analysis.fit
    fig, (ax, axr) = new_axes(
        ax, figsize=(6.4, 5.6), nrows=2, sharex=True, gridspec_kw={"height_ratios": [3, 1]}
    )
    for b, direc in enumerate(d.direction):
        sel = d.branch == b
        ax.plot(
            d.H_A_per_m[sel] / 1e3,
            d.M_Am2_per_kg[sel],
            "o" if direc == "up" else "s",
            ms=3,
            mfc="none" if direc == "down" else None,
            label=f"branch {b} ({direc})",
        )
    hh = np.linspace(d.H_A_per_m.min(), d.H_A_per_m.max(), 400)
    ax.plot(
        hh / 1e3,
        fit(hh),
        "k-",
        lw=1,
        label="Langevin fit",
    )
    ax.set_title(
        "Langevin fit: "
        + pm_label("Ms", fit.Ms_Am2_per_kg, fit.Ms_stderr_Am2_per_kg, "A m$^2$/kg")
        + ", "
        + pm_label("core moment", fit.core_moment_Am2, fit.core_moment_stderr_Am2, "A m$^2$"),
        fontsize=9,
    )
    ax.set_ylabel("M (A m$^2$/kg)")
    ax.legend(fontsize=8)
    axr.plot(d.H_A_per_m / 1e3, d.M_Am2_per_kg - fit(d.H_A_per_m), ".", ms=3)
    axr.axhline(0, color="k", lw=0.5)
    axr.set_xlabel("H (kA/m)")
    axr.set_ylabel("residual")
    return fig
