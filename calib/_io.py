"""Input tables and the result/record/parameters triple every calib step writes."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from microrheo.common import InputError, check_finite_columns

__all__ = ["quantity", "read_table", "require_columns"]


def read_table(path, *, what: str = "table") -> pd.DataFrame:
    """Read a CSV or TSV (delimiter detected; ``#`` starts a comment line) into a DataFrame."""
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", file=p, expected=f"a {what} (CSV or TSV)")
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read: {exc}", file=p, expected="a text CSV/TSV") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError("no data", file=p, expected=f"a {what} with a header row")
    sep = (
        "\t"
        if "\t" in lines[0]
        else ("," if "," in lines[0] else (";" if ";" in lines[0] else r"\s+"))
    )
    import io

    try:
        df = pd.read_csv(io.StringIO("\n".join(lines)), sep=sep, engine="python")
    except (pd.errors.ParserError, ValueError) as exc:
        raise InputError(f"cannot parse: {exc}", file=p, expected="a CSV/TSV table") from None
    df.columns = [str(c).strip() for c in df.columns]
    if len(df) == 0:
        raise InputError("no data rows", file=p, expected=f"a {what} with data rows")
    return df


def require_columns(df: pd.DataFrame, columns, *, file=None) -> dict[str, np.ndarray]:
    """Check that ``columns`` exist and are finite numbers; return them as float arrays."""
    check_finite_columns(df, columns, file=file)
    return {c: pd.to_numeric(df[c]).to_numpy(dtype=float) for c in columns}


def quantity(value: float, stderr: float | None, unit: str) -> dict[str, Any]:
    """``{"value", "stderr", "unit"}`` with non-finite stderr as None."""
    v = float(value)
    s = None if stderr is None or not math.isfinite(float(stderr)) else float(stderr)
    return {"value": v, "stderr": s, "unit": unit}
