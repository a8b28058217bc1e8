"""``calib`` command line: a thin layer over :mod:`calib`'s Python API."""

from __future__ import annotations

from labframe.cli import run_cli

COMMAND_MODULES = ["calib._cli", "calib._cli_magnets"]


def main(argv=None) -> int:
    return run_cli(
        "calib",
        "Calibrations: magnetization, magnetophoresis moments, percolation, field maps, bead size.",
        COMMAND_MODULES,
        argv,
    )
