"""Input tables and the result/record/parameters triple every calib step writes."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from labframe.errors import check_finite_columns
from labframe.jsonschemas import read_validated, validate_written
from labframe.records import atomic_write_json
from labframe.tables import read_csv_table

__all__ = [
    "RESERVED_RESULT_KEYS",
    "RESULT_SCHEMA",
    "quantity",
    "read_result",
    "read_table",
    "require_columns",
    "write_result",
]

#: schema id of a step's ``result.json`` (``calib/schemas/result.schema.json``)
RESULT_SCHEMA = "softgel-toolkit/calib-result/1"

#: the keys of a step's ``result.json`` that are not quantities
RESERVED_RESULT_KEYS = ("schema", "step", "warnings", "figures", "details")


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


def write_result(path: str | os.PathLike, result: dict[str, Any]) -> Path:
    """Write a step's ``result.json`` with its schema id, validated (a failure is a bug)."""
    d = {"schema": RESULT_SCHEMA, **{k: v for k, v in result.items() if k != "schema"}}
    validate_written(d, "calib", "result.schema.json")
    return atomic_write_json(path, d)


def read_result(path: str | os.PathLike) -> dict[str, Any]:
    """Read and validate a step's ``result.json`` (a file or the step folder).

    Raises
    ------
    InputError
        Missing file, bad JSON, or a key that breaks ``calib/schemas/result.schema.json``
        (named by its dotted path).
    """
    return read_validated(
        path,
        "calib",
        "result.schema.json",
        default_name="result.json",
        what="result.json written by a calib step",
    )
