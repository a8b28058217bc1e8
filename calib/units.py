"""Units of the calib input columns and their conversion to SI.

Column names carry their unit: ``H_kA_per_m``, ``H_A_per_m``, ``H_Oe``, ``B_mT``, ``B_T``
(field) and ``M_Am2_per_kg``, ``M_emu_per_g`` (mass magnetization; 1 emu/g = 1 A m^2/kg
exactly). Bare names (``H``, ``B``, ``M``) are accepted only when the unit is given explicitly.
A field given as B is converted to H = B / mu0 (the VSM measures in air).
"""

from __future__ import annotations

import math

from labframe.constants import MU0_T_M_PER_A
from labframe.errors import InputError

__all__ = [
    "FIELD_COLUMNS",
    "MAGNETIZATION_COLUMNS",
    "field_to_A_per_m",
    "find_field_column",
    "find_magnetization_column",
    "magnetization_to_Am2_per_kg",
]

#: column name -> (quantity, unit) for the applied field
FIELD_COLUMNS = {
    "H_kA_per_m": ("H", "kA/m"),
    "H_A_per_m": ("H", "A/m"),
    "H_Oe": ("H", "Oe"),
    "B_mT": ("B", "mT"),
    "B_T": ("B", "T"),
}
#: column name -> unit for the mass magnetization
MAGNETIZATION_COLUMNS = {"M_Am2_per_kg": "A m^2/kg", "M_emu_per_g": "emu/g"}

_FIELD_UNITS = {
    # unit -> (factor to A/m for H, or to T for B), kind
    "kA/m": (1e3, "H"),
    "A/m": (1.0, "H"),
    "Oe": (1e3 / (4 * math.pi), "H"),
    "mT": (1e-3, "B"),
    "T": (1.0, "B"),
}
_M_UNITS = {"A m^2/kg": 1.0, "Am2/kg": 1.0, "A m2/kg": 1.0, "emu/g": 1.0}


def _unit_entry(table: dict, unit: str, what: str, file, key):
    """``table[unit]``, or the InputError that lists the known units of ``what``."""
    if unit not in table:
        raise InputError(
            f"unknown {what} unit {unit!r}", file=file, key=key, expected=f"one of {sorted(table)}"
        )
    return table[unit]


def field_to_A_per_m(values, unit: str, *, file=None, key=None):
    """Convert field values in ``unit`` (kA/m, A/m, Oe, mT, T) to H in A/m."""
    factor, kind = _unit_entry(_FIELD_UNITS, unit, "field", file, key)
    if kind == "H":
        return values * factor
    return values * factor / MU0_T_M_PER_A


def magnetization_to_Am2_per_kg(values, unit: str, *, file=None, key=None):
    """Convert mass magnetization in ``unit`` (A m^2/kg or emu/g) to A m^2/kg."""
    return values * _unit_entry(_M_UNITS, unit, "magnetization", file, key)


def find_field_column(columns, *, unit: str | None = None, file=None) -> tuple[str, str]:
    """Pick the field column and its unit from a header.

    Returns ``(column, unit)``. A unit-suffixed name wins; a bare ``H`` or ``B`` needs ``unit``.
    """
    cols = list(columns)
    found = [c for c in cols if c in FIELD_COLUMNS]
    if len(found) > 1:
        raise InputError(
            f"several field columns {found}",
            file=file,
            key="field column",
            expected="exactly one of " + ", ".join(FIELD_COLUMNS),
        )
    if found:
        col = found[0]
        declared = FIELD_COLUMNS[col][1]
        if unit is not None and unit != declared:
            raise InputError(
                f"header says {declared} but the option says {unit}",
                file=file,
                key=col,
                expected="consistent units",
            )
        return col, declared
    bare = [c for c in cols if c in ("H", "B")]
    if bare and unit is not None:
        col = bare[0]
        if unit not in _FIELD_UNITS:
            raise InputError(
                f"unknown field unit {unit!r}",
                file=file,
                key=col,
                expected=f"one of {sorted(_FIELD_UNITS)}",
            )
        if _FIELD_UNITS[unit][1] != col:
            raise InputError(
                f"column {col} cannot be in {unit}",
                file=file,
                key=col,
                expected="H in kA/m, A/m or Oe; B in mT or T",
            )
        return col, unit
    if bare:
        raise InputError(
            "field column has no unit",
            file=file,
            key=bare[0],
            expected="a unit in the header (H_kA_per_m, H_A_per_m, H_Oe, B_mT, "
            "B_T) or the --field-unit option",
        )
    raise InputError(
        f"no field column in {cols}",
        file=file,
        key="field column",
        expected="one of " + ", ".join(FIELD_COLUMNS),
    )


def find_magnetization_column(columns, *, unit: str | None = None, file=None) -> tuple[str, str]:
    """Pick the magnetization column and its unit (``M_Am2_per_kg``, ``M_emu_per_g``, or ``M``)."""
    cols = list(columns)
    found = [c for c in cols if c in MAGNETIZATION_COLUMNS]
    if len(found) > 1:
        raise InputError(
            f"several magnetization columns {found}",
            file=file,
            key="magnetization column",
            expected="exactly one",
        )
    if found:
        col = found[0]
        declared = MAGNETIZATION_COLUMNS[col]
        if unit is not None and _M_UNITS.get(unit) != 1.0:
            raise InputError(
                f"unknown magnetization unit {unit!r}",
                file=file,
                key=col,
                expected=f"one of {sorted(_M_UNITS)}",
            )
        return col, declared
    if "M" in cols:
        if unit is None:
            raise InputError(
                "magnetization column has no unit",
                file=file,
                key="M",
                expected="M_Am2_per_kg or M_emu_per_g in the header, or the "
                "--magnetization-unit option",
            )
        if unit not in _M_UNITS:
            raise InputError(
                f"unknown magnetization unit {unit!r}",
                file=file,
                key="M",
                expected=f"one of {sorted(_M_UNITS)}",
            )
        return "M", unit
    total = [c for c in cols if c.strip().lower() in ("m_emu", "moment_emu", "m_am2")]
    hint = (
        f"; {total[0]!r} looks like a total moment: divide by the sample mass "
        "(M_emu_per_g = M_emu / mass_g)"
        if total
        else ""
    )
    raise InputError(
        f"no magnetization column in {cols}{hint}",
        file=file,
        key="magnetization column",
        expected="M_Am2_per_kg or M_emu_per_g",
    )
