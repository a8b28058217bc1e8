"""Toy sweep members for the sweep and report tests.

Importable by the dask workers (pytest puts this folder on sys.path and spawned workers inherit
it). The toy member is a seeded random walk of n steps, checkpointed every step, so the tests can
check seeds, resumption and retries without the simulator's cost.
"""

from __future__ import annotations

import json
import time

import numpy as np

from labframe.records import atomic_write_text


def walk_member(parameters, *, seed, out_dir, resume):
    """A seeded random walk, n = 6 steps of 0.08 s, checkpointed after every step."""
    n = 6
    ckpt = out_dir / "checkpoint.json"
    rng = np.random.default_rng([seed, int(parameters["a"] * 1000), int(parameters["b"] * 1000)])
    steps = rng.normal(size=n)
    start, x = 0, 0.0
    if resume and ckpt.is_file():
        state = json.loads(ckpt.read_text())
        start, x = state["step"], state["x"]
    for i in range(start, n):
        time.sleep(0.08)
        x += float(steps[i]) * parameters["a"]
        atomic_write_text(ckpt, json.dumps({"step": i + 1, "x": x}))  # a kill cannot corrupt it
    cls = "buckled" if abs(x) > parameters["b"] else "straight"
    return {"x_final": x, "resumed_from_step": start, "shape_class": cls}


def flaky_member(parameters, *, seed, out_dir, resume):
    """Fails on its first attempt (a marker file remembers it), succeeds on the second."""
    marker = out_dir / "attempted"
    if not marker.exists():
        marker.write_text("1")
        raise RuntimeError("transient failure (first attempt)")
    return {"value": float(parameters["a"]) * 2, "shape_class": "straight"}


def broken_member(parameters, *, seed, out_dir, resume):
    if parameters["a"] == 2:
        raise ValueError("diverged at a = 2")
    return {"value": float(parameters["a"]), "shape_class": "rotated"}
