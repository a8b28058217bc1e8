"""Cost of a simulation request, checked before it runs: absurd requests are refused.

The work of a run is ``n_steps x n_sites`` site-steps (``n_sites = nx * ny`` mesh sites; the
bead bodies are few). Two rates turn it into a time:

``TYPICAL_SITE_STEPS_PER_S`` = 1e6
    What the native engine does on one thread here: ``chainshape sim run
    chainshape/sim/examples/lab_units_small.json --steps 3000`` (51 x 31 mesh) reports
    619.5 steps/s = 0.98 M site-steps/s (shared 2-core machine, numba compile included).
    Used for the estimate that is printed.
``FASTEST_SITE_STEPS_PER_S`` = 5e7 per worker (thread or MPI rank)
    Fifty times that: an upper bound no machine reaches with these kernels, so that the
    refusal below never refuses a run that could finish.

A request whose time at the fastest rate exceeds ``MAX_RUN_S`` (30 days; longer runs are
split into resumed pieces) is refused with an InputError naming both estimates; fewer than one
step is refused too (``--steps 0`` runs nothing).
"""

from __future__ import annotations

import math

from labframe.errors import InputError

__all__ = [
    "FASTEST_SITE_STEPS_PER_S",
    "MAX_RUN_S",
    "TYPICAL_SITE_STEPS_PER_S",
    "check_run_cost",
    "parse_steps",
]

TYPICAL_SITE_STEPS_PER_S = 1.0e6
FASTEST_SITE_STEPS_PER_S = 5.0e7
MAX_RUN_S = 30 * 86400.0


def _duration(s: float) -> str:
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.0f} min"
    if s < 3 * 86400:
        return f"{s / 3600:.1f} h"
    if s < 3 * 365 * 86400:
        return f"{s / 86400:.0f} days"
    return f"{s / (365.25 * 86400):.3g} years"


def parse_steps(text: str) -> int:
    """``--steps`` value: an integer, also written as ``1e6``; argparse type."""
    import argparse

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number of steps: {text!r}") from None
    if not math.isfinite(v) or v != int(v):
        raise argparse.ArgumentTypeError(f"not a whole number of steps: {text!r}")
    return int(v)


def check_run_cost(n_steps: int, n_sites: int, *, workers: int = 1, key: str = "--steps") -> dict:
    """Refuse absurd requests (see the module docstring); return the estimates.

    Parameters
    ----------
    n_steps : int
        Steps to run.
    n_sites : int
        Mesh sites (``nx * ny``).
    workers : int
        Threads x MPI ranks the run may use (scales the fastest rate).
    key : str
        The option named in the error.

    Returns
    -------
    dict
        ``site_steps``, ``typical_s`` (at 1 million site-steps per second), ``fastest_s`` (the lower bound),
        ``line`` (one line for the console).
    """
    if n_steps < 1:
        raise InputError(
            f"{n_steps} steps: nothing to run",
            key=key,
            expected=">= 1 step (the total number of steps of the run)",
        )
    work = float(n_steps) * float(n_sites)
    typical = work / TYPICAL_SITE_STEPS_PER_S
    fastest = work / (FASTEST_SITE_STEPS_PER_S * max(1, int(workers)))
    line = (
        f"{n_steps:g} steps x {n_sites} sites = {work:.3g} site-steps: about "
        f"{_duration(typical)} at {TYPICAL_SITE_STEPS_PER_S / 1e6:g} million site-steps per second"
    )
    if fastest > MAX_RUN_S:
        raise InputError(
            f"{line}; even at {FASTEST_SITE_STEPS_PER_S * max(1, int(workers)) / 1e6:g} million "
            f"site-steps per second it would take {_duration(fastest)}",
            key=key,
            expected=f"a run of under {_duration(MAX_RUN_S)} (split a longer one into "
            "--resume pieces)",
        )
    return {"site_steps": work, "typical_s": typical, "fastest_s": fastest, "line": line}
