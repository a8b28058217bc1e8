"""``chainshape sim export-lammps`` and ``chainshape sim run-lammps``: the model in LAMMPS."""

from __future__ import annotations

import argparse
from pathlib import Path

from labframe.cli import subcommand_group
from labframe.errors import InputError
from labframe.records import staged_output, write_record

from ._cli_run import add_run_options, execute_run

SIM_HELP = "MD simulation of magnetic chains in a gel mesh (SI 4)"


def _sim_group(subparsers):
    """The ``sim`` sub-command group (shared with :mod:`chainshape.sim._cli`)."""
    parser = subparsers.choices.get("sim")
    if parser is not None and not hasattr(parser, "_toolkit_group"):
        # created as a plain parser with its own sub-commands: add ours to that action
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                parser._toolkit_group = action
                break
    return subcommand_group(subparsers, "sim", help=SIM_HELP)


def register(subparsers):
    group = _sim_group(subparsers)

    p = group.add_parser(
        "export-lammps",
        help="write the model of CONFIG as a LAMMPS data file, tables and input deck",
        description=(
            "Write the simulation of CONFIG (a chainshape sim JSON config) as LAMMPS input: "
            "system.data (atom_style hybrid molecular dipole sphere; lengths in L, the config's "
            "length unit), bodies.txt (rigid bodies: mass M, inertia M L^2), bonds.table "
            "(S22, r in L, E in kT, -dE/dr in kT/L; the stiff layer clipped at r >= 0), "
            "angles.table (0..180 deg, -dE/dtheta in kT per DEGREE), in.chainshape (the deck) "
            "and record.json. Run it with: lmp -in in.chainshape, or mpiexec -n 2 lmp -in "
            "in.chainshape (see README.txt in the output)."
        ),
    )
    p.add_argument("config", type=Path, help="simulation config (JSON)")
    p.add_argument("-o", "--out", type=Path, required=True, help="output folder")
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="steps the deck runs (default: the config's n_steps)",
    )
    p.add_argument(
        "--field-update-every",
        type=int,
        default=100,
        help="steps between dipole updates under a field schedule (default 100)",
    )
    p.set_defaults(func=_export)

    r = group.add_parser(
        "run-lammps",
        help="run CONFIG in LAMMPS (serial, MPI ranks or OpenMP threads); outputs as sim run",
        description=(
            "Run CONFIG with LAMMPS instead of the built-in engine (the same as 'sim run "
            "--engine lammps'). Needs the optional lammps module (pip install "
            "'softgel-toolkit[lammps]') or a LAMMPS executable (--lammps-cmd, "
            "$SOFTGEL_LAMMPS_CMD) with the MOLECULE, DIPOLE and RIGID packages. Outputs as "
            "'chainshape sim run' (energies in kT, lengths in um in contours.csv) plus lammps/ "
            "(deck, log)."
        ),
    )
    add_run_options(r)
    r.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    r.set_defaults(func=_run)


def _export(args) -> int:
    # the simulator is imported when a command runs: it loads numba (slow), --help must not
    from .config import load_config
    from .lammps import export_lammps

    if args.steps is not None and args.steps < 0:
        raise InputError(f"--steps {args.steps}", key="--steps", expected="an integer >= 0")
    if args.field_update_every < 1:
        raise InputError(
            f"--field-update-every {args.field_update_every}",
            key="--field-update-every",
            expected="an integer >= 1",
        )
    cfg = load_config(args.config)
    with staged_output(args.out) as stage:
        exp = export_lammps(
            cfg, stage, n_steps=args.steps, field_update_every=args.field_update_every
        )
        files = sorted(p.name for p in stage.iterdir())
        write_record(
            stage,
            "chainshape sim export-lammps",
            inputs={"config": args.config},
            parameters={"config": cfg.to_dict(), **exp.parameters},
            results={
                "files": [*files, "record.json"],
                "run_command": f"lmp -in {exp.input_file.name}",
                "lammps_packages": list(exp.packages),
            },
            warnings_list=list(exp.notes),
        )
    print(
        f"wrote LAMMPS input to {args.out} ({exp.parameters['n_sites']} atoms, "
        f"{exp.parameters['n_bodies']} rigid bodies); run: lmp -in {exp.input_file.name}"
    )
    for note in exp.notes:
        print(f"note: {note}")
    return 0


def _run(args) -> int:
    return execute_run(
        args, engine="lammps", progress=not args.no_progress, make_plots=not args.no_plots
    )
