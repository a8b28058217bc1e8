"""The minimal energy model of a paramagnetic bead chain in a soft gel (SI section 3).

A chain of ``n_beads`` beads of diameter ``d`` lies along x; the field (and every moment) points
along y. Its contour is ``y(x)`` on ``[x1, x2]`` or, more generally, a parametric curve
``(x(s), y(s))`` with arclength ``s`` and tangent angle ``theta`` to the x axis. The energy is

====================  ===========================================  ===============================
term                  graph form ``y(x)`` (physics.md section 4)   arclength form
====================  ===========================================  ===============================
``E_magn``            ``W int dx (1 + y'^2)^(-1/2)``               ``W int ds cos^2(theta)``
``E_bend``            ``C_b int dx y''^2 (1 + y'^2)^(-5/2)``       ``C_b int ds kappa^2``
``E_displ``           ``C_d int dx y^2 (1 + y'^2)^(3/2)``          ``C_d int ds y^2 / cos^2(theta)``
====================  ===========================================  ===============================

with ``W = 3 mu0 m^2 / (4 pi d^4)`` (S11), ``dx = cos(theta) ds``, ``y' = tan(theta)`` and
``kappa = y'' (1 + y'^2)^(-3/2)``. Units: W in J/m, C_b in J m, C_d in Pa (J/m^3). The chain is
inextensible: its contour length stays ``L = n_beads d``.

The arclength form of ``E_displ`` diverges where the tangent turns perpendicular to the chain axis
(``cos(theta) -> 0``): the paper's functional gives an overhang or a hairpin infinite energy.
``ChainModel(displacement="arclength")`` offers the regular alternative ``C_d int ds y^2``
(beyond the paper; identical to second order in the deflection).

Three ways to get a shape (:func:`solve`):

* ``ansatz="none"``: the discretised chain, one straight segment of length ``d`` per bead
  (bond angles ``theta_i``), contour length exactly ``L``, free ends, minimised with an analytic
  gradient from several starts. The displacement is measured from the undeformed chain axis
  ``y = 0``; the chain's centre (the point at ``s = L/2``) is fixed at ``x = 0`` (the energy does
  not depend on a shift along x) and its ``y`` is a free variable that the displacement term pulls
  to the axis.
* ``ansatz="cubic"`` (``y = S x + M x^3``), ``"odd5"`` (``+ P x^5``), ``"sine"`` (``A sin(k x)``):
  the graph form on ``[x1, x2]`` with the length constraint, minimised over the family's
  parameters and the offset ``(x1 + x2)/2`` of the interval (the paper's Eq. 5 in spirit; its exact
  form is not in our sources).

Internally lengths are in units of ``d`` and energies in units of ``W d``; the model then depends
on ``b = C_b / (W d^2)``, ``c = C_d d^2 / W`` and ``n_beads`` only.

Note on the onset: the inextensible chain with free ends undulates in its interior from
``W^2 = 4 C_b C_d`` on, not from the SI's ``W^2 = 16 C_b C_d`` (S19, S20 linearise the graph
functional on a fixed x-interval, without the length constraint); the critical wavenumber
``(C_d / C_b)^(1/4)`` is the same. Its free ends deflect earlier (near ``W^2 = C_b C_d``). See
:mod:`chainshape.onset`.

References
----------
Huang, Pessot, Menzel, Schmidt et al., "Buckling of paramagnetic chains in soft gels",
Soft Matter 12, 228 (2016), doi:10.1039/C5SM01814D, SI section 3.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize

from labframe.constants import MU0_T_M_PER_A
from labframe.errors import InputError

__all__ = [
    "ANSATZ_NAMES",
    "DISPLACEMENT_FORMS",
    "ChainModel",
    "ModelSolution",
    "W_from_moment",
    "W_from_parameters",
    "chain_energy",
    "chain_positions",
    "curve_energy",
    "curve_energy_terms",
    "dipole_pair_energy_J",
    "functional_derivative",
    "graph_energy",
    "graph_energy_terms",
    "plausibility_warnings",
    "solve",
    "solve_command",
    "straight_chain_energy",
    "straight_chain_psi_rad",
]

ANSATZ_NAMES = ("none", "cubic", "odd5", "sine")
DISPLACEMENT_FORMS = ("paper", "arclength")
#: bound on |theta| for the paper's displacement form, whose weight 1/cos^2 diverges at pi/2
_THETA_MAX = 0.5 * np.pi - 1e-6
_MAX_BEADS = 100_000


# --------------------------------------------------------------------------- validation


def _check_param(name: str, value, unit: str, *, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(
            f"not a number: {value!r}", key=name, expected=f"a positive number in {unit}"
        ) from None
    ok = math.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        what = "a finite number >= 0" if allow_zero else "a finite number > 0"
        raise InputError(f"unphysical value {value!r}", key=name, expected=f"{what} in {unit}")
    return v


def _check_n_beads(n) -> int:
    try:
        ok = float(n) == int(n)
        n_int = int(n)
    except (TypeError, ValueError, OverflowError):
        ok, n_int = False, 0
    if not ok or n_int < 2 or n_int > _MAX_BEADS:
        raise InputError(
            f"unphysical bead count {n!r}",
            key="n_beads",
            expected=f"an integer 2 <= n_beads <= {_MAX_BEADS}",
        )
    return n_int


# --------------------------------------------------------------------------- W, dipoles


def W_from_moment(moment_Am2: float, bead_diameter_um: float) -> float:
    """Magnetic line energy density ``W = 3 mu0 m^2 / (4 pi d^4)`` (S11), J/m.

    Parameters
    ----------
    moment_Am2 : float, A m^2
        Magnetic moment of one bead at the applied field.
    bead_diameter_um : float, um
        Bead diameter ``d`` (= centre-to-centre spacing of beads in contact).

    Returns
    -------
    float, J/m
        ``W``; ``W d`` is the nearest-neighbour dipole energy scale ``epsilon_m`` (S8).

    Examples
    --------
    >>> round(W_from_moment(1.45e-14, 1.48) * 1e12, 2)  # J/m -> pJ/m
    13.15
    """
    m = _check_param("moment_Am2", moment_Am2, "A m^2")
    d = _check_param("bead_diameter_um", bead_diameter_um, "um") * 1e-6
    return 3.0 * MU0_T_M_PER_A * m**2 / (4.0 * math.pi * d**4)


def dipole_pair_energy_J(moment_Am2, separation_um, angle_to_x_rad):
    """Full dipole-dipole energy (S6) of two equal moments along y, J.

    ``V = mu0 m^2 (1 - 3 sin^2(psi)) / (4 pi r^3)`` for centres joined by a vector of length
    ``r`` at angle ``psi`` to the x axis (perpendicular to the moments). No constant is dropped.
    """
    m = np.asarray(moment_Am2, dtype=float)
    r = np.asarray(separation_um, dtype=float) * 1e-6
    psi = np.asarray(angle_to_x_rad, dtype=float)
    return MU0_T_M_PER_A / (4.0 * np.pi) * m**2 * (1.0 - 3.0 * np.sin(psi) ** 2) / r**3


# --------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class ChainModel:
    """Parameters of the minimal chain model.

    Parameters
    ----------
    W_J_per_m : float, J/m
        Magnetic energy per unit length (S11), > 0; see :func:`W_from_moment`.
    Cb_J_m : float, J m
        Bending coefficient ``C_b`` (>= 0).
    Cd_Pa : float, Pa = J/m^3
        Displacement coefficient ``C_d`` (>= 0).
    bead_diameter_um : float, um
        Bead diameter ``d`` (> 0); the contour length is ``n_beads * d``.
    n_beads : int
        Number of beads, >= 2.
    displacement : {"paper", "arclength"}
        ``"paper"``: ``C_d int dx y^2 (1 + y'^2)^(3/2)``; ``"arclength"``: ``C_d int ds y^2``.

    Raises
    ------
    InputError
        For a negative, zero (W, d), NaN or non-numeric parameter or ``n_beads < 2``.
    """

    W_J_per_m: float
    Cb_J_m: float
    Cd_Pa: float
    bead_diameter_um: float
    n_beads: int
    displacement: str = "paper"

    def __post_init__(self):
        object.__setattr__(self, "W_J_per_m", _check_param("W_J_per_m", self.W_J_per_m, "J/m"))
        object.__setattr__(
            self, "Cb_J_m", _check_param("Cb_J_m", self.Cb_J_m, "J m", allow_zero=True)
        )
        object.__setattr__(self, "Cd_Pa", _check_param("Cd_Pa", self.Cd_Pa, "Pa", allow_zero=True))
        object.__setattr__(
            self,
            "bead_diameter_um",
            _check_param("bead_diameter_um", self.bead_diameter_um, "um"),
        )
        object.__setattr__(self, "n_beads", _check_n_beads(self.n_beads))
        if self.displacement not in DISPLACEMENT_FORMS:
            raise InputError(
                f"unknown displacement form {self.displacement!r}",
                key="displacement",
                expected=" or ".join(DISPLACEMENT_FORMS),
            )

    @classmethod
    def dimensionless(
        cls,
        b: float,
        c: float,
        n_beads: int,
        *,
        bead_diameter_um: float = 1.0,
        W_J_per_m: float = 1.0,
        displacement: str = "paper",
    ) -> ChainModel:
        """The model with ``C_b = b W d^2`` and ``C_d = c W / d^2``."""
        b = _check_param("b", b, "1", allow_zero=True)
        c = _check_param("c", c, "1", allow_zero=True)
        d_m = _check_param("bead_diameter_um", bead_diameter_um, "um") * 1e-6
        W = _check_param("W_J_per_m", W_J_per_m, "J/m")
        return cls(W, b * W * d_m**2, c * W / d_m**2, bead_diameter_um, n_beads, displacement)

    @property
    def d_m(self) -> float:
        """Bead diameter, m."""
        return self.bead_diameter_um * 1e-6

    @property
    def length_um(self) -> float:
        """Contour length ``n_beads d``, um."""
        return self.n_beads * self.bead_diameter_um

    @property
    def energy_unit_J(self) -> float:
        """``W d``, J: the internal energy unit (= epsilon_m of S8)."""
        return self.W_J_per_m * self.d_m

    @property
    def b(self) -> float:
        """``C_b / (W d^2)``, dimensionless bending stiffness."""
        return self.Cb_J_m / (self.W_J_per_m * self.d_m**2)

    @property
    def c(self) -> float:
        """``C_d d^2 / W``, dimensionless displacement stiffness."""
        return self.Cd_Pa * self.d_m**2 / self.W_J_per_m

    @property
    def onset_ratio(self) -> float:
        """``W^2 / (16 C_b C_d)`` (the S20 criterion reads ``> 1``); inf when ``C_b C_d = 0``."""
        den = 16.0 * self.Cb_J_m * self.Cd_Pa
        return math.inf if den == 0 else self.W_J_per_m**2 / den

    def to_dict(self) -> dict[str, Any]:
        return {
            "W_J_per_m": self.W_J_per_m,
            "Cb_J_m": self.Cb_J_m,
            "Cd_Pa": self.Cd_Pa,
            "bead_diameter_um": self.bead_diameter_um,
            "n_beads": self.n_beads,
            "displacement": self.displacement,
            "length_um": self.length_um,
            "b_dimensionless": self.b,
            "c_dimensionless": self.c,
            "onset_ratio_W2_over_16CbCd": self.onset_ratio,
        }


def plausibility_warnings(model: ChainModel) -> list[str]:
    """Plain-language warnings for parameters outside the range of these experiments.

    Ranges: beads 0.1-20 um, W 1e-16-1e-6 J/m (moments of 1e-17-1e-11 A m^2 on um beads),
    C_d 1e-4-1e3 Pa (gels of G' ~ 0.1-2 Pa), C_b 1e-30-1e-15 J m.
    """
    out = []
    checks = [
        ("bead_diameter_um", model.bead_diameter_um, 0.1, 20.0, "um"),
        ("W_J_per_m", model.W_J_per_m, 1e-16, 1e-6, "J/m"),
        ("Cd_Pa", model.Cd_Pa, 1e-4, 1e3, "Pa"),
        ("Cb_J_m", model.Cb_J_m, 1e-30, 1e-15, "J m"),
    ]
    for name, v, lo, hi, unit in checks:
        if not lo <= v <= hi:
            out.append(
                f"{name} = {v:.3g} {unit} is outside the plausible range {lo:g}-{hi:g} {unit} "
                "for micro-bead chains in soft gels"
            )
    return out


# --------------------------------------------------------------------------- graph form y(x)


def _graph_densities(y, yp, ypp, W, Cb, Cd):
    g = 1.0 + yp**2
    return W * g**-0.5, Cb * ypp**2 * g**-2.5, Cd * y**2 * g**1.5


def graph_energy_terms(
    y: Callable,
    dy: Callable,
    d2y: Callable,
    x1: float,
    x2: float,
    *,
    W: float,
    Cb: float,
    Cd: float,
    n_quad: int = 400,
    n_panels: int = 8,
) -> dict[str, float]:
    """The three energy terms of a graph ``y(x)`` on ``[x1, x2]`` in any consistent units.

    Composite Gauss-Legendre quadrature (``n_panels`` panels of ``n_quad / n_panels`` nodes).
    ``y, dy, d2y`` are vectorised callables of x. Returns ``magn, bend, displ, total, length``.
    """
    t, w = np.polynomial.legendre.leggauss(max(2, n_quad // n_panels))
    edges = np.linspace(x1, x2, n_panels + 1)
    half = 0.5 * np.diff(edges)
    x = (0.5 * (edges[:-1] + edges[1:]))[:, None] + half[:, None] * t[None, :]
    wx = (half[:, None] * w[None, :]).ravel()
    x = x.ravel()
    yp = np.asarray(dy(x), dtype=float)
    em, eb, ed = _graph_densities(
        np.asarray(y(x), dtype=float), yp, np.asarray(d2y(x), dtype=float), W, Cb, Cd
    )
    out = {"magn": float(wx @ em), "bend": float(wx @ eb), "displ": float(wx @ ed)}
    out["total"] = out["magn"] + out["bend"] + out["displ"]
    out["length"] = float(wx @ np.sqrt(1.0 + yp**2))
    return out


def graph_energy(
    model: ChainModel,
    y_um: Callable,
    x1_um: float,
    x2_um: float,
    *,
    dy: Callable,
    d2y_per_um: Callable,
    n_quad: int = 400,
) -> dict[str, float]:
    """Energy terms (J) of a graph ``y(x)`` given by callables of ``x`` in um.

    Parameters
    ----------
    y_um, dy, d2y_per_um : callable
        ``y`` in um, ``y'`` (1) and ``y''`` in 1/um as vectorised functions of ``x`` in um.
    x1_um, x2_um : float, um
        Chain ends. The length constraint is not imposed here; ``length_um`` is returned.

    Returns
    -------
    dict
        ``E_magn_J, E_bend_J, E_displ_J, energy_J, length_um``.
    """
    # work in um and convert: W [J/m] = 1e-6 J/um; Cb [J m] = 1e6 J um; Cd [J/m^3] = 1e-18 J/um^3
    t = graph_energy_terms(
        y_um,
        dy,
        d2y_per_um,
        x1_um,
        x2_um,
        W=model.W_J_per_m * 1e-6,
        Cb=model.Cb_J_m * 1e6,
        Cd=model.Cd_Pa * 1e-18,
        n_quad=n_quad,
    )
    return {
        "E_magn_J": t["magn"],
        "E_bend_J": t["bend"],
        "E_displ_J": t["displ"],
        "energy_J": t["total"],
        "length_um": t["length"],
    }


def functional_derivative(y, y1, y2, y3, y4, *, W, Cb, Cd, s18_as_printed: bool = False):
    """Euler-Lagrange expressions (S15)-(S18) of the graph functional, arrays.

    Parameters
    ----------
    y, y1, y2, y3, y4 : array_like
        ``y`` and its first four derivatives at the evaluation points.
    W, Cb, Cd : float
        Coefficients in consistent units.
    s18_as_printed : bool
        Evaluate (S18) with the SI's typo ``5 C_b (-1 + 6 y'^2) y'^3`` instead of the corrected
        ``... y''^3``.

    Returns
    -------
    dict of arrays
        ``S15`` (magnetic), ``S16`` (bending), ``S17`` (displacement), ``S15+S16+S17`` and
        ``S18`` (the SI's combined form; equal to the sum when corrected).
    """
    y, y1, y2, y3, y4 = (np.asarray(a, dtype=float) for a in (y, y1, y2, y3, y4))
    g = 1.0 + y1**2
    s15 = W * y2 * (1 - 2 * y1**2) * g**-2.5
    s16 = Cb * (5 * y2**3 * (6 * y1**2 - 1) - 20 * y1 * y2 * y3 * g + 2 * y4 * g**2) * g**-4.5
    s17 = Cd * (2 * y - 2 * y * y1**2 - 4 * y * y1**4 - 3 * y**2 * y2 - 6 * y**2 * y1**2 * y2)
    s17 = s17 * g**-0.5
    cube = y1**3 if s18_as_printed else y2**3
    s18 = g**-4.5 * (
        -g * y2 * (W * (-1 + y1**2 + 2 * y1**4) + 20 * Cb * y1 * y3)
        - 3 * Cd * y**2 * g**4 * (1 + 2 * y1**2) * y2
        + 5 * Cb * (-1 + 6 * y1**2) * cube
        - 2 * Cd * y * g**5 * (-1 + 2 * y1**2)
        + 2 * Cb * g**2 * y4
    )
    return {"S15": s15, "S16": s16, "S17": s17, "S15+S16+S17": s15 + s16 + s17, "S18": s18}


# --------------------------------------------------------------------------- parametric curves


def curve_energy_terms(x, y, *, W, Cb, Cd, displacement: str = "paper") -> dict[str, float]:
    """Energy terms of a polyline ``(x_i, y_i)`` in the arclength form, consistent units.

    Each segment ``i`` (length ``ds_i``, tangent angle ``theta_i``, midpoint height ``ym_i``)
    contributes ``W ds cos^2(theta)`` and ``C_d ds ym^2 / cos^2(theta)`` (``"paper"``) or
    ``C_d ds ym^2`` (``"arclength"``); each interior vertex ``C_b dtheta^2 / ds_vertex`` with
    ``ds_vertex`` the mean of its two segments. Overhangs and hairpins are allowed; with the
    paper's form a segment perpendicular to x gives ``inf``. For a polyline sampled from a
    smooth curve the segment terms converge at second order in the spacing, the bending term at
    first order (no vertex covers the outer half segments, as for a chain's end beads).
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.ndim != 1 or x.shape != y.shape or x.size < 2:
        raise InputError("need two equal 1-D arrays of >= 2 points", key="x, y")
    dx, dy = np.diff(x), np.diff(y)
    ds = np.hypot(dx, dy)
    if np.any(ds <= 0):
        raise InputError("repeated consecutive points", key="x, y", expected="distinct points")
    theta = np.arctan2(dy, dx)
    cos2 = (dx / ds) ** 2
    ym = 0.5 * (y[:-1] + y[1:])
    if displacement == "paper":
        with np.errstate(divide="ignore"):
            gw = np.where(cos2 > 0, 1.0 / np.where(cos2 > 0, cos2, 1.0), np.inf)
    elif displacement == "arclength":
        gw = np.ones_like(cos2)
    else:
        raise InputError(f"unknown form {displacement!r}", key="displacement")
    dth = np.angle(np.exp(1j * np.diff(theta)))
    magn = W * float(ds @ cos2)
    bend = Cb * float(np.sum(dth**2 / (0.5 * (ds[:-1] + ds[1:]))))
    with np.errstate(invalid="ignore"):
        terms = ds * ym**2 * gw
    displ = Cd * float(np.sum(np.where(ym == 0, 0.0, terms)))
    return {
        "magn": magn,
        "bend": bend,
        "displ": displ,
        "total": magn + bend + displ,
        "length": float(ds.sum()),
    }


def curve_energy(model: ChainModel, x_um, y_um) -> dict[str, float]:
    """Energy terms (J) of a polyline in um (arclength form, see :func:`curve_energy_terms`).

    ``y`` is measured from the undeformed chain axis. The contour length is not constrained here;
    ``length_um`` is returned for comparison with ``model.length_um``.
    """
    t = curve_energy_terms(
        x_um,
        y_um,
        W=model.W_J_per_m * 1e-6,
        Cb=model.Cb_J_m * 1e6,
        Cd=model.Cd_Pa * 1e-18,
        displacement=model.displacement,
    )
    return {
        "E_magn_J": t["magn"],
        "E_bend_J": t["bend"],
        "E_displ_J": t["displ"],
        "energy_J": t["total"],
        "length_um": t["length"],
    }


# --------------------------------------------------------------------------- straight chains


def straight_chain_energy(psi_rad, length, W, Cd):
    """Energy of a straight chain of length L rotated by psi: ``W L cos^2 psi + C_d L^3 tan^2 psi / 12``.

    Any consistent units. Derived from ``y = S x``, ``S = tan psi``, on ``[-X, X]`` with
    ``2 X = L cos psi`` (``E_bend = 0``).
    """
    psi = np.asarray(psi_rad, dtype=float)
    L = np.asarray(length, dtype=float)
    return W * L * np.cos(psi) ** 2 + Cd * L**3 * np.tan(psi) ** 2 / 12.0


def straight_chain_psi_rad(length, Cd_over_W):
    """Equilibrium rotation of a straight chain: ``cos^4 psi = C_d L^2 / (12 W)``, or 0 beyond.

    Minimising :func:`straight_chain_energy` over psi gives ``sin psi (C_d L^2 / (12 W cos^3 psi)
    - cos psi) = 0``: chains shorter than ``L_c = sqrt(12 W / C_d)`` turn towards the field,
    longer ones stay at ``psi = 0``. ``length`` and ``Cd_over_W`` in consistent units (um and
    1/um^2, say).
    """
    a = np.asarray(Cd_over_W, dtype=float) * np.asarray(length, dtype=float) ** 2 / 12.0
    return np.arccos(np.minimum(1.0, np.sqrt(np.sqrt(np.maximum(a, 0.0)))))


# --------------------------------------------------------------------------- discrete chain


def _centre_weights(n: int) -> np.ndarray:
    """Fraction of segment i lying before the chain centre s = n/2 (lengths in d)."""
    return np.clip(0.5 * n - np.arange(n), 0.0, 1.0)


def chain_positions(theta, yc: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Node positions (units of d) of a chain of unit segments with angles ``theta``.

    Returns ``(x, y)`` of the ``n + 1`` nodes (the two chain ends and the bead contacts); the
    point at ``s = n/2`` is at ``(0, yc)``. Bead centres are the segment midpoints.
    """
    th = np.asarray(theta, dtype=float)
    w = _centre_weights(th.size)
    ct, st = np.cos(th), np.sin(th)
    x = np.concatenate([[0.0], np.cumsum(ct)]) - w @ ct
    y = np.concatenate([[0.0], np.cumsum(st)]) - w @ st + yc
    return x, y


def chain_energy(
    theta, yc: float, b: float, c: float, *, displacement: str = "paper", gradient: bool = False
):
    """Dimensionless energy (units of W d) of the discrete chain, optionally with its gradient.

    ``e = sum_i cos^2 theta_i + b sum_i (theta_{i+1} - theta_i)^2 + c sum_i ym_i^2 g(theta_i)``,
    ``ym_i`` the segment midpoints' heights, ``g = 1/cos^2`` (paper) or 1 (arclength).

    Returns
    -------
    terms : dict
        ``magn, bend, displ, total``.
    grad : (n + 1,) ndarray, only with ``gradient=True``
        Derivatives with respect to ``(theta_0, ..., theta_{n-1}, yc)``.
    """
    z = np.concatenate([np.asarray(theta, dtype=float), [float(yc)]])
    e, g, terms = _chain_energy_grad(z, b, c, displacement, _centre_weights(z.size - 1))
    return (terms, g) if gradient else terms


def _chain_energy_grad(z, b, c, displacement, w):
    th, yc = z[:-1], z[-1]
    ct, st = np.cos(th), np.sin(th)
    ym = yc + np.cumsum(st) - 0.5 * st - w @ st
    if displacement == "paper":
        gw = 1.0 / ct**2
        gwp = 2.0 * st / ct**3
    else:
        gw = np.ones_like(ct)
        gwp = np.zeros_like(ct)
    dth = np.diff(th)
    e_m = float(ct @ ct)
    e_b = b * float(dth @ dth)
    e_d = c * float(ym**2 @ gw)
    grad = np.empty_like(z)
    gth = -2.0 * ct * st + c * ym**2 * gwp
    gth[:-1] -= 2.0 * b * dth
    gth[1:] += 2.0 * b * dth
    u = 2.0 * c * ym * gw  # d e_d / d ym_k
    total_u = u.sum()
    after = np.cumsum(u[::-1])[::-1] - u  # sum over k > j
    gth += ct * (after + 0.5 * u - w * total_u)
    grad[:-1] = gth
    grad[-1] = total_u
    e = e_m + e_b + e_d
    return e, grad, {"magn": e_m, "bend": e_b, "displ": e_d, "total": e}


# --------------------------------------------------------------------------- solutions


@dataclass(frozen=True)
class ModelSolution:
    """Equilibrium shape of a chain.

    Attributes
    ----------
    x_um, y_um : (n_beads + 1,) ndarray, um
        Nodes along the chain at arclength ``s_um = 0, d, ..., L`` (chain ends and bead
        contacts); bead centres are midway between consecutive nodes. ``y`` from the undeformed
        chain axis.
    s_um : (n_beads + 1,) ndarray, um
    energy_J : float
        ``E_magn + E_bend + E_displ`` with ``E_magn = W int ds cos^2 theta`` (the constant
        ``-W L`` of S7-S8 dropped, so a straight unrotated chain has ``W L``).
    terms : dict
        ``E_magn_J, E_bend_J, E_displ_J``.
    psi_deg : float
        Angle of the end-to-end vector to the undeformed chain axis (x), degrees.
    ansatz : str
    parameters : dict
        The family's parameters (SI units in the names) for an ansatz; for ``"none"`` the centre
        height ``yc_um``.
    start_energies_J : tuple of float
        Final energy of every start and basin hop, sorted (several distinct values = several
        local minima).
    n_at_best : int
        Starts and hops that reached the lowest energy (relative tolerance 1e-7).
    converged : bool
        The best start's optimiser reported success.
    theta_rad : (n_beads,) ndarray or None
        Segment angles of the discrete chain (``ansatz="none"``).
    model : ChainModel
    """

    x_um: np.ndarray
    y_um: np.ndarray
    s_um: np.ndarray
    energy_J: float
    terms: dict
    psi_deg: float
    ansatz: str
    parameters: dict
    start_energies_J: tuple
    n_at_best: int
    converged: bool
    model: ChainModel
    theta_rad: np.ndarray | None = None
    warnings: tuple = field(default=())

    @property
    def max_deflection_um(self) -> float:
        """Largest ``|y|`` of the nodes, um."""
        return float(np.max(np.abs(self.y_um)))

    @property
    def bead_centres_um(self) -> np.ndarray:
        """``(n_beads, 2)`` bead centres (midpoints of consecutive nodes), um."""
        xy = np.column_stack([self.x_um, self.y_um])
        return 0.5 * (xy[1:] + xy[:-1])

    def report(self) -> str:
        m = self.model
        lines = [
            f"chain model solution (ansatz={self.ansatz}, {m.n_beads} beads of {m.bead_diameter_um:g} um)",
            f"  W = {m.W_J_per_m:.4g} J/m, C_b = {m.Cb_J_m:.4g} J m, C_d = {m.Cd_Pa:.4g} Pa "
            f"(b = {m.b:.4g}, c = {m.c:.4g}, W^2/16CbCd = {m.onset_ratio:.4g})",
            f"  energy = {self.energy_J:.6g} J  (magn {self.terms['E_magn_J']:.4g}, bend "
            f"{self.terms['E_bend_J']:.4g}, displ {self.terms['E_displ_J']:.4g})",
            f"  psi = {self.psi_deg:.3f} deg, max |y| = {self.max_deflection_um:.4g} um",
            f"  {self.n_at_best} of {len(self.start_energies_J)} starts/hops reached the lowest "
            "energy" + ("" if self.converged else "; optimiser did NOT report convergence"),
        ]
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def _psi_of(x, y) -> float:
    return math.degrees(math.atan2(y[-1] - y[0], x[-1] - x[0]))


def _make_solution(
    model, ansatz, x_d, y_d, terms_dimless, params, energies, converged, theta, extra_warnings=()
):
    u = model.energy_unit_J
    d = model.bead_diameter_um
    energies = sorted(float(e) for e in energies)
    best = energies[0]
    n_best = sum(1 for e in energies if abs(e - best) <= 1e-7 * max(1.0, abs(best)))
    warns = list(extra_warnings)
    if theta is not None and model.displacement == "paper":
        if np.max(np.abs(theta)) > 0.5 * np.pi - 1e-3:
            warns.append(
                "a segment is (nearly) perpendicular to the chain axis, where the paper's "
                "displacement term diverges; the shape sits on that barrier"
            )
    return ModelSolution(
        x_um=np.asarray(x_d) * d,
        y_um=np.asarray(y_d) * d,
        s_um=np.arange(model.n_beads + 1) * d,
        energy_J=terms_dimless["total"] * u,
        terms={
            "E_magn_J": terms_dimless["magn"] * u,
            "E_bend_J": terms_dimless["bend"] * u,
            "E_displ_J": terms_dimless["displ"] * u,
        },
        psi_deg=_psi_of(x_d, y_d),
        ansatz=ansatz,
        parameters=params,
        start_energies_J=tuple(e * u for e in energies),
        n_at_best=n_best,
        converged=bool(converged),
        model=model,
        theta_rad=None if theta is None else np.asarray(theta),
        warnings=tuple(warns),
    )


def _discrete_starts(n, b, c, n_starts, rng, theta0):
    s = np.arange(n) + 0.5 - 0.5 * n  # segment midpoints from the centre
    starts = [np.asarray(t, dtype=float).copy() for t in (theta0 or [])]
    psi0 = float(straight_chain_psi_rad(n, c))
    q = (c / b) ** 0.25 if b > 0 and c > 0 else 2 * np.pi / max(n, 4)
    q = min(q, 2.5)
    generators = [
        lambda: np.full(n, max(psi0, 0.05)) + 1e-3 * rng.standard_normal(n),
        lambda: 0.3 * np.cos(q * s) + 1e-3 * rng.standard_normal(n),
        lambda: np.arctan(0.3 * (1 - 3 * (2 * s / n) ** 2)),
        lambda: 0.3 * np.sin(q * s) + 1e-3 * rng.standard_normal(n),
    ]
    k = 0
    while len(starts) < n_starts:
        if k < len(generators):
            starts.append(generators[k]())
        else:
            # smooth random start: a few random Fourier modes
            modes = rng.integers(1, max(2, int(n * q / np.pi) + 3), size=3)
            amp = 0.2 * rng.standard_normal(3)
            phase = rng.uniform(0, 2 * np.pi, 3)
            starts.append(
                sum(
                    a * np.cos(np.pi * m * (s / n + 0.5) + p)
                    for a, m, p in zip(amp, modes, phase, strict=True)
                )
            )
        k += 1
    return [np.clip(t, -_THETA_MAX + 1e-3, _THETA_MAX - 1e-3) for t in starts]


def _solve_discrete(model: ChainModel, n_starts, seed, theta0, maxiter, n_hops=0):
    n, b, c = model.n_beads, model.b, model.c
    w = _centre_weights(n)
    rng = np.random.default_rng(seed)
    paper = model.displacement == "paper"
    bounds = ([(-_THETA_MAX, _THETA_MAX)] * n + [(None, None)]) if paper else None

    def fun(z):
        e, g, _ = _chain_energy_grad(z, b, c, model.displacement, w)
        return e, g

    def local(z0):
        return optimize.minimize(
            fun,
            z0,
            jac=True,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxiter": maxiter, "ftol": 1e-15, "gtol": 1e-10, "maxcor": 30},
        )

    results = [
        local(np.concatenate([th0, [0.0]]))
        for th0 in _discrete_starts(n, b, c, n_starts, rng, theta0)
    ]
    best = min(results, key=lambda r: r.fun)
    # basin hopping: smooth random perturbations of the best shape, kept when lower
    s = (np.arange(n) + 0.5) / n
    improved = 0
    for _ in range(n_hops):
        modes = rng.integers(1, max(3, n // 4), size=4)
        amp = 0.3 * rng.standard_normal(4)
        phase = rng.uniform(0, 2 * np.pi, 4)
        pert = sum(a * np.cos(np.pi * m * s + p) for a, m, p in zip(amp, modes, phase, strict=True))
        z0 = best.x.copy()
        z0[:n] = z0[:n] + pert
        if paper:
            z0[:n] = np.clip(z0[:n], -_THETA_MAX + 1e-3, _THETA_MAX - 1e-3)
        res = local(z0)
        results.append(res)
        if res.fun < best.fun - 1e-12 * max(1.0, abs(best.fun)):
            best = res
            improved += 1
    th, yc = best.x[:-1], best.x[-1]
    terms = chain_energy(th, yc, b, c, displacement=model.displacement)
    x, y = chain_positions(th, yc)
    return _make_solution(
        model,
        "none",
        x,
        y,
        terms,
        {"yc_um": yc * model.bead_diameter_um, "n_hops": n_hops, "hops_improved": improved},
        [r.fun for r in results],
        best.success,
        th,
    )


# ansatz families in scaled coordinates: x = h xi, y = h f(xi), h = n/2 (lengths in d)
def _f_cubic(xi, p):
    S, M = p
    return S * xi + M * xi**3, S + 3 * M * xi**2, 6 * M * xi


def _f_odd5(xi, p):
    S, M, P = p
    return (
        S * xi + M * xi**3 + P * xi**5,
        S + 3 * M * xi**2 + 5 * P * xi**4,
        6 * M * xi + 20 * P * xi**3,
    )


def _f_sine(xi, p):
    A, k = p
    return A * np.sin(k * xi), A * k * np.cos(k * xi), -A * k**2 * np.sin(k * xi)


_FAMILIES = {
    "cubic": (_f_cubic, ("S", "M")),
    "odd5": (_f_odd5, ("S", "M", "P")),
    "sine": (_f_sine, ("A", "k")),
}


class _Ansatz:
    """Graph energy of a family member with the length constraint, dimensionless."""

    def __init__(self, family, n, b, c, n_quad=160):
        self.f, self.names = _FAMILIES[family]
        self.family = family
        self.h = 0.5 * n
        self.b, self.c = b, c
        self.t, self.w = np.polynomial.legendre.leggauss(n_quad)

    def half_width(self, p, u):
        """X with h int_{u-X}^{u+X} sqrt(1 + f'^2) dxi = n, i.e. the xi-integral = 2.

        Safeguarded Newton on X in (0, 1]: d/dX of the integral is g(u + X) + g(u - X) with
        g = sqrt(1 + f'^2) (>= 2), and the integral is >= 2 X, so X <= 1.
        """

        def g(xi):
            return np.sqrt(1.0 + self.f(xi, p)[1] ** 2)

        lo, hi, X = 0.0, 1.0, 1.0
        for _ in range(100):
            val = X * float(self.w @ g(u + X * self.t)) - 2.0
            if abs(val) < 1e-13:
                return X
            if val > 0:
                hi = X
            else:
                lo = X
            slope = float(g(u + X) + g(u - X))
            Xn = X - val / slope
            X = Xn if lo < Xn < hi else 0.5 * (lo + hi)
            if hi - lo < 1e-15:
                return X
        return X

    def terms(self, q):
        p, u = q[:-1], q[-1]
        X = self.half_width(p, u)
        xi = u + X * self.t
        f0, f1, f2 = self.f(xi, p)
        h = self.h
        em, eb, ed = _graph_densities(h * f0, f1, f2 / h, 1.0, self.b, self.c)
        wx = h * X * self.w  # dx = h X dt
        out = {"magn": float(wx @ em), "bend": float(wx @ eb), "displ": float(wx @ ed)}
        out["total"] = out["magn"] + out["bend"] + out["displ"]
        return out, X

    def bounds(self):
        b = [(-50.0, 50.0)] * len(self.names) + [(-0.9, 0.9)]
        if self.family == "sine":
            b[1] = (1e-6, 200.0)
        return b

    def objective(self, q):
        if not np.all(np.isfinite(q)):
            return 1e30
        with np.errstate(over="ignore", invalid="ignore"):
            e = self.terms(q)[0]["total"]
        return e if math.isfinite(e) else 1e30

    def nodes(self, q, n):
        p, u = q[:-1], q[-1]
        X = self.half_width(p, u)
        xi = np.linspace(u - X, u + X, 20 * n + 1)
        f0, f1, _ = self.f(xi, p)
        ds = np.sqrt(1.0 + f1**2) * self.h
        s = np.concatenate([[0.0], np.cumsum(0.5 * (ds[1:] + ds[:-1]) * np.diff(xi))])
        s *= n / s[-1]
        sk = np.arange(n + 1, dtype=float)
        return self.h * np.interp(sk, s, xi), self.h * np.interp(sk, s, f0), X

    def physical_params(self, q, d_um):
        """Parameters for x, y in um: y = S x + M x^3 ..., sine y = A sin(k x)."""
        p, u = q[:-1], q[-1]
        H = self.h * d_um  # um
        out = {}
        if self.family in ("cubic", "odd5"):
            out["S"] = float(p[0])
            out["M_per_um2"] = float(p[1] / H**2)
            if self.family == "odd5":
                out["P_per_um4"] = float(p[2] / H**4)
        else:
            out["A_um"] = float(p[0] * H)
            out["k_per_um"] = float(p[1] / H)
        out["x_offset_um"] = float(u * H)
        return out


def _ansatz_starts(family, n, b, c, n_starts, rng):
    S0 = math.tan(min(float(straight_chain_psi_rad(n, c)), 1.2))
    qh = ((c / b) ** 0.25 if b > 0 and c > 0 else 1.0) * 0.5 * n
    if family == "cubic":
        base = [(S0, 0.0), (0.3, -0.3), (0.0, 0.3), (S0, -0.5 * S0), (0.1, 0.0)]
    elif family == "odd5":
        base = [(S0, 0.0, 0.0), (0.3, -0.6, 0.3), (0.0, 0.3, 0.0), (0.1, 0.0, 0.0)]
    else:
        base = [(0.05, min(qh, 60.0)), (0.2, 1.0), (0.1, math.pi / 2), (0.05, math.pi)]
    starts = [np.array([*p, 0.0]) for p in base[:n_starts]]
    while len(starts) < n_starts:
        p = np.array(base[len(starts) % len(base)], dtype=float)
        p = p * (1 + 0.3 * rng.standard_normal(p.size)) + 0.05 * rng.standard_normal(p.size)
        if family == "sine":
            p[1] = abs(p[1]) + 0.1
        starts.append(np.concatenate([p, [0.0]]))
    return starts


def _solve_ansatz(model, family, n_starts, seed):
    n, b, c = model.n_beads, model.b, model.c
    rng = np.random.default_rng(seed)
    a = _Ansatz(family, n, b, c)
    results = []
    bounds = a.bounds()
    for q0 in _ansatz_starts(family, n, b, c, n_starts, rng):
        q0 = np.clip(q0, [lo for lo, _ in bounds], [hi for _, hi in bounds])
        res = optimize.minimize(
            a.objective,
            q0,
            method="L-BFGS-B",
            bounds=bounds,
            options={"maxiter": 2000, "ftol": 1e-14, "gtol": 1e-9, "eps": 1e-8},
        )
        if not res.success:  # polish a stalled gradient run with the simplex
            res = optimize.minimize(
                a.objective,
                res.x,
                method="Nelder-Mead",
                bounds=bounds,
                options={
                    "maxiter": 2000 * q0.size,
                    "xatol": 1e-9,
                    "fatol": 1e-13,
                    "adaptive": True,
                },
            )
        results.append(res)
    best = min(results, key=lambda r: r.fun)
    terms, _ = a.terms(best.x)
    x, y, _ = a.nodes(best.x, n)
    return _make_solution(
        model,
        family,
        x,
        y,
        terms,
        a.physical_params(best.x, model.bead_diameter_um),
        [r.fun for r in results],
        best.success,
        None,
    )


def solve(
    model: ChainModel,
    *,
    ansatz: str = "none",
    n_starts: int = 6,
    seed: int = 0,
    theta0=None,
    n_hops: int = 10,
    maxiter: int = 50_000,
) -> ModelSolution:
    """Minimal-energy shape of the chain.

    Parameters
    ----------
    model : ChainModel
    ansatz : {"none", "cubic", "odd5", "sine"}
        ``"none"``: discretised chain (one segment per bead, free ends); otherwise the family.
    n_starts : int
        Starting shapes (rotated straight chain, odd and even undulations at the linear wavenumber
        ``(C_d/C_b)^(1/4)``, a cubic, then seeded random ones); the lowest minimum is returned.
    seed : int
        Seed of the random starts.
    theta0 : sequence of (n_beads,) arrays, optional
        Extra starting segment angles (rad) for ``ansatz="none"``, tried first.
    n_hops : int
        ``ansatz="none"`` only: after the starts, this many basin-hopping rounds (smooth random
        perturbations of 0.3 rad of the best shape, re-minimised, kept when lower). Strongly
        buckled chains have many metastable shapes; 0 returns the lowest of the starts (use it
        to follow a given branch).
    maxiter : int
        Iteration cap of L-BFGS-B per start.

    Returns
    -------
    ModelSolution

    Examples
    --------
    >>> m = ChainModel.dimensionless(b=2.5, c=0.2, n_beads=40)
    >>> sol = solve(m, n_starts=3)
    >>> sol.energy_J < m.energy_unit_J * m.n_beads   # lower than the unrotated straight chain
    True
    """
    if not isinstance(model, ChainModel):
        raise InputError("not a ChainModel", key="model", expected="chainshape.model.ChainModel")
    if ansatz not in ANSATZ_NAMES:
        raise InputError(
            f"unknown ansatz {ansatz!r}", key="ansatz", expected=", ".join(ANSATZ_NAMES)
        )
    if int(n_starts) < 1:
        raise InputError(f"n_starts = {n_starts!r}", key="n_starts", expected="an integer >= 1")
    if ansatz == "none":
        if theta0 is not None:
            theta0 = [np.asarray(t, dtype=float) for t in theta0]
            if any(t.shape != (model.n_beads,) or not np.all(np.isfinite(t)) for t in theta0):
                raise InputError(
                    "starting angles must be finite arrays of n_beads values", key="theta0"
                )
        if int(n_hops) < 0:
            raise InputError(f"n_hops = {n_hops!r}", key="n_hops", expected="an integer >= 0")
        return _solve_discrete(model, int(n_starts), seed, theta0, maxiter, int(n_hops))
    return _solve_ansatz(model, ansatz, int(n_starts), seed)


# --------------------------------------------------------------------------- command


def W_from_parameters(parameters, field_mT: float, *, bead_diameter_um: float | None = None):
    """``W`` (J/m) and its stderr from a calib ``parameters.json`` at ``field_mT``.

    Uses ``ParameterSet.moment_at_field(field_mT)`` and the ``bead_diameter`` quantity (unless
    ``bead_diameter_um`` is given). ``s_W / W = sqrt((2 s_m / m)^2 + (4 s_d / d)^2)`` (the
    diameter's share in ``s_m`` is counted again: a conservative error).

    Returns
    -------
    dict
        ``W_J_per_m, W_stderr_J_per_m, moment_Am2, moment_stderr_Am2, bead_diameter_um,
        bead_diameter_stderr_um, field_mT``.
    """
    from calib.parameters import ParameterSet, read_parameters

    ps = parameters if isinstance(parameters, ParameterSet) else read_parameters(parameters)
    B = _check_param("field_mT", field_mT, "mT")
    m, sm = ps.moment_at_field(B, bead_diameter_um=bead_diameter_um)
    if bead_diameter_um is None:
        q = ps.get("bead_diameter")
        d, sd = float(q.value), q.stderr
    else:
        d, sd = _check_param("bead_diameter_um", bead_diameter_um, "um"), None
    W = W_from_moment(m, d)
    rel2 = (2 * sm / m) ** 2 if sm else 0.0
    if sd:
        rel2 += (4 * sd / d) ** 2
    return {
        "W_J_per_m": W,
        "W_stderr_J_per_m": W * math.sqrt(rel2) if (sm or sd) else None,
        "moment_Am2": m,
        "moment_stderr_Am2": sm,
        "bead_diameter_um": d,
        "bead_diameter_stderr_um": sd,
        "field_mT": B,
    }


def solve_command(
    out_dir,
    *,
    Cb_J_m: float,
    Cd_Pa: float,
    n_beads: int,
    W_J_per_m: float | None = None,
    parameters=None,
    field_mT: float | None = None,
    bead_diameter_um: float | None = None,
    ansatz: str = "none",
    n_starts: int = 6,
    n_hops: int = 10,
    seed: int = 0,
    displacement: str = "paper",
) -> ModelSolution:
    """``chainshape model solve``: write ``result.json``, ``shape.csv`` and ``record.json``.

    W is given directly or computed from ``parameters`` (calib parameters.json) at ``field_mT``.
    Nothing is written when an input is bad (InputError).
    """
    import warnings as _warnings

    import pandas as pd

    from labframe.errors import PlausibilityWarning
    from labframe.records import atomic_write_csv, atomic_write_json, build_record, staged_output

    from .onset import linear_onset

    inputs = {}
    w_info = None
    if W_J_per_m is None:
        if parameters is None or field_mT is None:
            raise InputError(
                "W is not given",
                key="--W-J-per-m",
                expected="--W-J-per-m, or --parameters with --field-mT",
            )
        w_info = W_from_parameters(parameters, field_mT, bead_diameter_um=bead_diameter_um)
        W_J_per_m = w_info["W_J_per_m"]
        bead_diameter_um = w_info["bead_diameter_um"]
        inputs["parameters"] = parameters
    elif parameters is not None:
        raise InputError("give either --W-J-per-m or --parameters, not both", key="--parameters")
    if bead_diameter_um is None:
        raise InputError(
            "bead diameter not given",
            key="--bead-diameter-um",
            expected="a diameter in um (or a parameters.json with bead_diameter)",
        )
    model = ChainModel(W_J_per_m, Cb_J_m, Cd_Pa, bead_diameter_um, n_beads, displacement)
    warns = plausibility_warnings(model)
    for w in warns:
        _warnings.warn(w, PlausibilityWarning, stacklevel=2)
    sol = solve(model, ansatz=ansatz, n_starts=n_starts, n_hops=n_hops, seed=seed)
    warns += list(sol.warnings)
    onset = {}
    if model.Cb_J_m > 0 and model.Cd_Pa > 0:
        for cons in ("inextensible", "paper"):
            lo = linear_onset(model.W_J_per_m, model.Cb_J_m, model.Cd_Pa, constraint=cons)
            onset[cons] = {
                "ratio_W2_over_Wc2": lo.ratio,
                "W_critical_J_per_m": lo.W_critical_J_per_m,
                "wavelength_critical_um": lo.wavelength_critical_um,
            }
    result = {
        "energy_J": sol.energy_J,
        **sol.terms,
        "psi_deg": sol.psi_deg,
        "max_deflection_um": sol.max_deflection_um,
        "ansatz": ansatz,
        "ansatz_parameters": sol.parameters,
        "start_energies_J": list(sol.start_energies_J),
        "n_at_best": sol.n_at_best,
        "converged": sol.converged,
        **model.to_dict(),
        "W_from_parameters": w_info,
        "linear_onset": onset,
        "energy_convention": "E_magn = W int ds cos^2(theta) (constant -W L dropped); "
        "y from the undeformed chain axis",
        "warnings": warns,
    }
    shape = pd.DataFrame({"s_um": sol.s_um, "x_um": sol.x_um, "y_um": sol.y_um})
    with staged_output(out_dir) as stage:
        atomic_write_json(stage / "result.json", result)
        atomic_write_csv(stage / "shape.csv", shape)
        params = {
            **model.to_dict(),
            "ansatz": ansatz,
            "n_starts": n_starts,
            "seed": seed,
            "field_mT": field_mT,
        }
        rec = build_record(
            "chainshape model solve",
            inputs=inputs,
            parameters=params,
            results={
                k: result[k] for k in ("energy_J", "E_magn_J", "E_bend_J", "E_displ_J", "psi_deg")
            },
            warnings_list=warns,
        )
        atomic_write_json(stage / "record.json", rec)
    return sol
