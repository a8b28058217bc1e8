"""``microrheo`` command line: a thin layer over :mod:`microrheo`'s Python API."""

from __future__ import annotations

from labframe.cli import run_cli

COMMAND_MODULES = ["microrheo._cli_track", "microrheo._cli_analysis"]


def main(argv=None) -> int:
    return run_cli(
        "microrheo",
        "Passive microrheology: track probe beads, compute MSDs, get G'(w), G''(w) by the GSER.",
        COMMAND_MODULES,
        argv,
    )
