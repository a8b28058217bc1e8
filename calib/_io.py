"""Input tables and the result/record/parameters triple every calib step writes."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd

from labframe.errors import check_finite_columns
from labframe.tables import read_csv_table

__all__ = ["RESERVED_RESULT_KEYS", "quantity", "read_table", "require_columns"]

#: the keys of a step's ``result.json`` that are not quantities
RESERVED_RESULT_KEYS = ("step", "warnings", "figures", "details")


def read_table(path, *, what: str = "table") -> pd.DataFrame:
    """Read a CSV or TSV into a DataFrame (delimiter and decimal comma detected; ``#`` comments).

    See :func:`labframe.tables.read_csv_table`.
    """
    return read_csv_table(path, what=what)


def require_columns(df: pd.DataFrame, columns, *, file=None) -> dict[str, np.ndarray]:
    """Check that ``columns`` exist and are finite numbers; return them as float arrays."""
    check_finite_columns(df, columns, file=file)
    return {c: pd.to_numeric(df[c]).to_numpy(dtype=float) for c in columns}


def quantity(value: float, stderr: float | None, unit: str) -> dict[str, Any]:
    """``{"value", "stderr", "unit"}`` with non-finite stderr as None."""
    v = float(value)
    s = None if stderr is None or not math.isfinite(float(stderr)) else float(stderr)
    return {"value": v, "stderr": s, "unit": unit}
