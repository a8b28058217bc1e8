"""Strict JSON for records: numpy types become Python types, NaN and inf become null."""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["json_dumps"]


def _json_default(obj: Any):
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return _clean_float(float(obj))
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (_dt.datetime, _dt.date)):
        return obj.isoformat()
    if hasattr(obj, "to_dict"):
        return _clean(obj.to_dict())
    raise TypeError(f"cannot serialise {type(obj).__name__} to JSON")


def _clean_float(x: float):
    return x if math.isfinite(x) else None


def _clean(obj: Any):
    """Replace NaN/inf by None recursively (JSON has no NaN)."""
    if isinstance(obj, float):
        return _clean_float(obj)
    if isinstance(obj, np.floating):
        return _clean_float(float(obj))
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def json_dumps(obj: Any) -> str:
    """Serialise to strict JSON (NaN and inf become null; numpy types become Python types)."""
    return json.dumps(_clean(obj), default=_json_default, indent=2, allow_nan=False) + "\n"
