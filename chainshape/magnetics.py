"""Dipole energy scales of a chain of equal, field-aligned beads: one formula, one place.

Both the minimal chain model (``chainshape.model``) and the simulator (``chainshape.sim``) use
these; the feed (``chainshape.pipeline.feed``) turns a calibrated moment into them.

* the dipole coupling at contact ``U0 = mu0 m^2 / (4 pi d^3)`` (J; in units of k_B T for the
  simulator); two aligned beads in contact head to tail have energy ``-2 U0``;
* the magnetic line energy density of the chain model (S11), ``W = 3 mu0 m^2 / (4 pi d^4)
  = 3 U0 / d`` (J/m) with nearest neighbours only (the SI's choice), or ``zeta(3) W`` with the
  whole lattice sum of a straight chain (``sum_k 1/k^3 = zeta(3) = 1.2020569``).
"""

from __future__ import annotations

import math

from labframe.constants import K_B_J_PER_K, MU0_T_M_PER_A
from labframe.errors import InputError

__all__ = [
    "DIPOLE_SUMS",
    "ZETA3",
    "W_from_moment",
    "dipole_coupling_J",
    "dipole_coupling_kT",
]

#: Apery's constant zeta(3) = sum_{k>=1} k^-3: the lattice sum of a straight dipole chain.
ZETA3 = 1.2020569031595942

#: How W counts the dipole pairs: ``"nearest"`` (the SI's S11) or ``"all"`` (times zeta(3)).
DIPOLE_SUMS = ("nearest", "all")


def _positive(name: str, value: float, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(
            f"not a number: {value!r}", key=name, expected=f"a number in {unit}"
        ) from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{value!r} {unit}", key=name, expected=f"a finite number > 0 {unit}")
    return v


def dipole_coupling_J(moment_Am2: float, bead_diameter_um: float) -> float:
    """Dipole coupling at contact ``U0 = mu0 m^2 / (4 pi d^3)``, J.

    Parameters
    ----------
    moment_Am2 : float, A m^2
        Moment of one bead at the applied field.
    bead_diameter_um : float, um
        Bead diameter ``d`` (centre-to-centre spacing of beads in contact).

    Examples
    --------
    >>> round(dipole_coupling_J(2e-14, 1.48) / 1e-17, 4)
    1.2339
    """
    m = _positive("moment_Am2", moment_Am2, "A m^2")
    d = _positive("bead_diameter_um", bead_diameter_um, "um") * 1e-6
    return MU0_T_M_PER_A * m**2 / (4.0 * math.pi * d**3)


def dipole_coupling_kT(moment_Am2: float, bead_diameter_um: float, temperature_K: float) -> float:
    """Dipole coupling at contact in units of k_B T, ``mu0 m^2 / (4 pi d^3 k_B T)`` (dimensionless).

    Examples
    --------
    >>> round(dipole_coupling_kT(2e-14, 1.48, 300.0))
    2979
    """
    T = _positive("temperature_K", temperature_K, "K")
    return dipole_coupling_J(moment_Am2, bead_diameter_um) / (K_B_J_PER_K * T)


def W_from_moment(
    moment_Am2: float, bead_diameter_um: float, *, dipole_sum: str = "nearest"
) -> float:
    """Magnetic line energy density ``W = 3 mu0 m^2 / (4 pi d^4)`` (S11), J/m.

    Parameters
    ----------
    moment_Am2 : float, A m^2
        Magnetic moment of one bead at the applied field.
    bead_diameter_um : float, um
        Bead diameter ``d``.
    dipole_sum : {"nearest", "all"}
        ``"nearest"``: nearest neighbours only, as the SI (S11); ``"all"``: the lattice sum of a
        straight chain, ``zeta(3) = 1.202`` times larger.

    Returns
    -------
    float, J/m
        ``W``; ``W d`` is the nearest-neighbour dipole energy scale ``epsilon_m`` (S8).

    Examples
    --------
    >>> round(W_from_moment(1.45e-14, 1.48) * 1e12, 2)  # J/m -> pJ/m
    13.15
    """
    if dipole_sum not in DIPOLE_SUMS:
        raise InputError(f"{dipole_sum!r}", key="dipole_sum", expected=" or ".join(DIPOLE_SUMS))
    d_um = _positive("bead_diameter_um", bead_diameter_um, "um")
    W = 3.0 * dipole_coupling_J(moment_Am2, d_um) / (d_um * 1e-6)
    return W * ZETA3 if dipole_sum == "all" else W
