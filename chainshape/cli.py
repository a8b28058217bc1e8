"""``chainshape`` command line: a thin layer over :mod:`chainshape`'s Python API."""

from __future__ import annotations

from labframe.cli import run_cli

COMMAND_MODULES = [
    "chainshape._cli_contour",  # chainshape contour
    "chainshape._cli_model",  # chainshape model fit|solve
    "chainshape.sim._cli",  # chainshape sim run|shear-modulus|...
    "chainshape.sim._cli_lammps",  # chainshape sim export-lammps
    "chainshape._cli_pipeline",  # chainshape feed|compare|sweep|report|demo
]


def main(argv=None) -> int:
    return run_cli(
        "chainshape",
        "Bead chains in soft gels: contours from confocal stacks, the minimal chain model, "
        "MD simulation of chains in a gel mesh, and their side-by-side comparison.",
        COMMAND_MODULES,
        argv,
    )
