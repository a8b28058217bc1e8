"""Checkpoints: the full dynamical state (and the random stream's position) in one .npz file.

The random stream is counter based (a hash of seed, step and degree of freedom), so its state is
(seed, step); with positions, half-step velocities and the bodies' state a resumed run continues
bit for bit as if it had not been interrupted. Files are written atomically (temporary file +
rename), so an interrupted write never corrupts the last good checkpoint.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

import numpy as np

from labframe.errors import InputError
from labframe.records import atomic_write_bytes, json_dumps

__all__ = ["STATE_FIELDS", "config_fingerprint", "load_checkpoint", "save_checkpoint"]

STATE_FIELDS = (
    "positions",
    "velocities",
    "body_positions",
    "body_orientations",
    "body_velocities",
    "body_angular_velocities",
)
FORMAT = "chainshape.sim checkpoint 1"


def config_fingerprint(config_dict: dict) -> str:
    """SHA-256 of the config without the fields that may differ on resume."""
    d = {
        k: v
        for k, v in config_dict.items()
        if k not in ("n_steps", "progress_every_s", "source", "checkpoint_every")
    }
    return hashlib.sha256(json_dumps(d).encode()).hexdigest()


def save_checkpoint(path, system, *, config_dict: dict, extra: dict | None = None) -> Path:
    """Write the state of ``system`` (+ JSON-able ``extra``) atomically to ``path``."""
    buf = io.BytesIO()
    arrays = {name: getattr(system, name) for name in STATE_FIELDS}
    meta = {
        "format": FORMAT,
        "step": int(system.step),
        "seed": int(system.seed),
        "field_angle_rad": float(system.field_angle_rad),
        "field_strength": float(system.extra.get("field_strength", 1.0)),
        "config_fingerprint": config_fingerprint(config_dict),
        "extra": extra or {},
    }
    np.savez(buf, meta=np.frombuffer(json_dumps(meta).encode(), dtype=np.uint8), **arrays)
    return atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path, system, *, config_dict: dict) -> dict:
    """Restore ``system`` in place from ``path``; return the checkpoint's ``extra``.

    Raises InputError when the file is missing, not a checkpoint, or from another config.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(
            "no checkpoint to resume from",
            file=path,
            expected="a checkpoint.npz written by an earlier run in this folder",
        )
    try:
        with np.load(path) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            arrays = {name: z[name] for name in STATE_FIELDS}
    except Exception as exc:  # noqa: BLE001 - any failure to read is a bad file
        raise InputError(f"not a readable checkpoint: {exc}", file=path) from None
    if meta.get("format") != FORMAT:
        raise InputError("not a chainshape.sim checkpoint", file=path)
    if meta["config_fingerprint"] != config_fingerprint(config_dict):
        raise InputError(
            "checkpoint was written by a run with a different config",
            file=path,
            key="config",
            expected="the same config as the interrupted run",
        )
    for name, arr in arrays.items():
        cur = getattr(system, name)
        if cur.shape != arr.shape:
            raise InputError(f"array {name} has shape {arr.shape}, expected {cur.shape}", file=path)
        cur[...] = arr
    system.step = int(meta["step"])
    system.field_angle_rad = float(meta["field_angle_rad"])
    system.extra["field_strength"] = float(meta["field_strength"])
    return meta["extra"]
