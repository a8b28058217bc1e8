"""One plausibility rule for the numbers that enter every command.

Each quantity has a *physical* range and a narrower *typical* range, with units:

* outside the physical range (or not a finite number): :class:`~labframe.errors.InputError`
  -- the command stops with exit 2, nothing is written;
* inside it but outside the typical range: a :class:`~labframe.errors.PlausibilityWarning`
  that names the likely unit slip (and the value the other unit would give); the command
  goes on and records the warning.

================  ========  ==================  ===============  ==============================
quantity          unit      physical            typical          likely slip
================  ========  ==================  ===============  ==============================
bead_diameter     um        0.01 - 200          0.1 - 20         nm given as um; mm given as um
bead_radius       um        0.005 - 100         0.05 - 10        (the same, for a radius)
viscosity         Pa s      1e-5 - 1e4          2e-4 - 10        mPa s given as Pa s
temperature       K         200 - 400           273 - 330        deg C given as K
field             mT        0 - 5000            0.1 - 1000       T given as mT; G given as mT
================  ========  ==================  ===============  ==============================

The physical bound of 200 um for a bead diameter: above it the beads are no colloid (they
sediment through a 1 Pa gel in seconds and are not imaged as chains); 1480 "um" is a
1.48 um bead given in nm, and stops every command the same way.
"""

from __future__ import annotations

import contextlib
import math
import os
import warnings
from dataclasses import dataclass

from labframe.errors import InputError, PlausibilityWarning, check_range

__all__ = ["RANGES", "QuantityRange", "check_plausible"]


@dataclass(frozen=True)
class QuantityRange:
    """Ranges of one quantity: ``physical`` (error outside), ``typical`` (warning outside).

    ``slips_low`` / ``slips_high``: ``(other unit, factor to this unit)`` tried when the value
    is below / above the typical range; the warning names the first whose converted value
    is typical (``factor`` may be a callable for offsets such as deg C -> K).
    """

    name: str
    unit: str
    physical: tuple[float, float]
    typical: tuple[float, float]
    slips_low: tuple = ()
    slips_high: tuple = ()
    what: str = ""


def _c_to_k(v: float) -> float:
    return v + 273.15


RANGES: dict[str, QuantityRange] = {
    r.name: r
    for r in (
        QuantityRange(
            "bead_diameter",
            "um",
            (0.01, 200.0),
            (0.1, 20.0),
            slips_low=(("mm", 1e3),),
            slips_high=(("nm", 1e-3),),
            what="micro-bead diameter",
        ),
        QuantityRange(
            "bead_radius",
            "um",
            (0.005, 100.0),
            (0.05, 10.0),
            slips_low=(("mm", 1e3),),
            slips_high=(("nm", 1e-3),),
            what="micro-bead radius",
        ),
        QuantityRange(
            "viscosity",
            "Pa s",
            (1e-5, 1e4),
            (2e-4, 10.0),
            slips_high=(("mPa s", 1e-3),),
            what="liquid viscosity",
        ),
        QuantityRange(
            "temperature",
            "K",
            (200.0, 400.0),
            (273.0, 330.0),
            what="sample temperature",
        ),
        QuantityRange(
            "field",
            "mT",
            (0.0, 5000.0),
            (0.1, 1000.0),
            slips_low=(("T", 1e3),),
            slips_high=(("G", 0.1),),
            what="applied field",
        ),
    )
}
# a temperature below 200 K is usually in deg C: named in the error itself
_ERROR_SLIPS = {"temperature": (("deg C", _c_to_k),), "bead_diameter": (("nm", 1e-3),)}


def _slip_text(r: QuantityRange, v: float, slips) -> str:
    for unit, f in slips:
        w = f(v) if callable(f) else v * f
        if r.typical[0] <= w <= r.typical[1]:
            return f": did you give {unit}? {v:g} {unit} = {w:.4g} {r.unit}"
    return f": check the unit ({r.unit})"


def check_plausible(
    quantity: str,
    value,
    *,
    key: str | None = None,
    file: str | os.PathLike | None = None,
    notes: list | None = None,
    warn: bool = True,
) -> float:
    """Apply the rule of the module docstring to one number; return it as a float.

    Parameters
    ----------
    quantity : str
        A key of :data:`RANGES` (``bead_diameter``, ``bead_radius``, ``viscosity``,
        ``temperature``, ``field``); the value is in that entry's unit.
    value : float
        The number as given.
    key, file : optional
        The parameter / option name and the file for the error message (default
        ``<quantity>_<unit>``).
    notes : list, optional
        The warning text is appended here too (for the command's record).
    warn : bool
        Issue the :class:`PlausibilityWarning` (default); False only appends to ``notes``.

    Raises
    ------
    InputError
        Not a finite number, or outside the physical range.
    """
    r = RANGES[quantity]
    key = key or f"{quantity}_{r.unit.replace(' ', '_')}"
    lo, hi = r.physical
    try:
        v = check_range(key, value, lo, hi, r.unit, file=file)
    except InputError as exc:
        v = float("nan")
        with contextlib.suppress(TypeError, ValueError):
            v = float(value)
        hint = ""
        for unit, f in _ERROR_SLIPS.get(quantity, ()) if math.isfinite(v) else ():
            w = f(v) if callable(f) else v * f
            if r.typical[0] <= w <= r.typical[1]:
                hint = f" (did you give {unit}? {v:g} {unit} = {w:.4g} {r.unit})"
        if exc.message.startswith("not a number"):
            raise
        raise InputError(
            f"{r.what or quantity} {value!r} {r.unit} is outside the physical range{hint}",
            file=file,
            key=key,
            expected=exc.expected,
        ) from None
    tlo, thi = r.typical
    if not tlo <= v <= thi:
        slips = r.slips_low if v < tlo else r.slips_high
        msg = (
            f"{key} = {v:g} {r.unit} is outside the typical {r.what or quantity} range "
            f"{tlo:g}-{thi:g} {r.unit}" + _slip_text(r, v, slips)
        )
        if notes is not None:
            notes.append(msg)
        if warn:
            warnings.warn(msg, PlausibilityWarning, stacklevel=2)
    return v
