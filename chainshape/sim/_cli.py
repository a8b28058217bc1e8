"""``chainshape sim run | shear-modulus | check | examples`` (``export-lammps`` is in _cli_lammps)."""

from __future__ import annotations

import dataclasses
import shutil
import sys
from importlib import resources
from pathlib import Path

from labframe.cli import subcommand_group
from labframe.errors import InputError
from labframe.records import staged_output, write_record

EXIT_SIM_FAILED = 3

HELP = "2D MD of magnetic bead chains in a gel mesh (SI 4): run, measure the mesh modulus, check"


def check_out_dir(out, *, resume: bool, overwrite: bool) -> None:
    """Refuse to run into a folder that holds an earlier run, unless told what to do with it.

    An interrupted run's checkpoint is continued with ``--resume`` or discarded with
    ``--overwrite``; a finished run's outputs are extended with ``--resume --steps N`` or
    replaced with ``--overwrite``. InputError (one line, exit 2) otherwise.
    """
    from .frame import existing_run  # the simulator loads numba: only when a command runs

    if resume and overwrite:
        raise InputError(
            "--resume and --overwrite exclude each other", key="--overwrite", expected="one"
        )
    if resume or overwrite:
        return
    info = existing_run(out)
    if info["state"] == "finished":
        raise InputError(
            "holds the outputs of a finished run: extend it with --resume --steps N, replace "
            "it with --overwrite, or choose another -o",
            file=out,
        )
    if info["state"] in ("interrupted", "partial"):
        where = (
            f"the checkpoint {info['last_good_checkpoint']} (step {info['checkpoint_step']})"
            if info["last_good_checkpoint"]
            else f"the partial trajectory {info['partial_trajectory']}"
        )
        raise InputError(
            f"holds an unfinished run ({where}): continue it with --resume, discard it with "
            "--overwrite, or choose another -o",
            file=out,
        )


def failure_message(out, exc) -> str:
    """The one line of a run that had to stop: why, and what is left to continue from."""
    from .frame import existing_run  # the simulator loads numba: only when a command runs

    info = existing_run(out)
    if info["last_good_checkpoint"]:
        left = (
            f"last good checkpoint: {info['last_good_checkpoint']} (step {info['checkpoint_step']})"
        )
    else:
        left = "no checkpoint was written (checkpoint_every = 0 writes none before the end)"
        if info["partial_trajectory"]:
            left += (
                f"; the partial trajectory {info['partial_trajectory']} holds frames up to "
                f"step {info['partial_trajectory_last_step']}"
            )
    return f"simulation stopped: {exc}; {left} (details in {Path(out) / 'failure.json'})"


def execute_run(args, **options) -> int:
    """``sim run`` and ``sim run-lammps``: check OUT, run, turn stops into exit codes.

    Exit 0 done, 2 bad input, 3 the run had to stop (:data:`EXIT_SIM_FAILED`), 128 + signal
    after SIGINT (130) or SIGTERM (143), with the checkpoint written.
    """
    # the simulator loads numba (seconds): imported when the command runs, not for --help
    from .config import load_config
    from .run import RunInterrupted, run_simulation
    from .system import SimulationError

    cfg = load_config(args.config)
    check_out_dir(args.out, resume=args.resume, overwrite=args.overwrite)
    try:
        res = run_simulation(
            cfg,
            args.out,
            resume=args.resume,
            n_steps=args.steps,
            mpi_ranks=args.mpi_ranks,
            omp_threads=args.omp_threads,
            lammps_cmd=args.lammps_cmd,
            mpi_cmd=args.mpi_cmd,
            author=args.author,
            **options,
        )
    except SimulationError as exc:
        print(f"chainshape sim: {failure_message(args.out, exc)}", file=sys.stderr)
        return EXIT_SIM_FAILED
    except RunInterrupted as exc:
        print(f"chainshape sim: {exc}; continue with --resume", file=sys.stderr)
        return 128 + exc.signum
    except InputError as exc:
        # the library names the quantity; here it gets its command-line flag
        if exc.key in ("mpi_ranks", "omp_threads", "lammps_cmd", "mpi_cmd", "resume"):
            flag = "--" + exc.key.replace("_", "-")
            raise InputError(exc.message, file=exc.file, key=flag, expected=exc.expected) from None
        raise
    print(res.report())
    return 0


def add_run_options(p) -> None:
    """The options ``sim run`` and ``sim run-lammps`` share."""
    p.add_argument("config", help="JSON config file")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from OUT/checkpoint.npz (native engine: bit-identical to an "
        "uninterrupted run)",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace what an earlier run left in OUT (an interrupted run's checkpoint, a "
        "finished run's outputs); without it (or --resume) such a folder is refused",
    )
    p.add_argument(
        "--steps",
        type=int,
        default=None,
        help="total number of steps (overrides n_steps in the config)",
    )
    p.add_argument(
        "--author",
        default=None,
        help="author named in the H5MD files (default: your login name)",
    )
    p.add_argument(
        "--mpi-ranks",
        type=int,
        default=1,
        help="LAMMPS only: MPI ranks (> 1 runs the deck under the MPI launcher; no "
        "checkpoints, no --resume) (default 1)",
    )
    p.add_argument(
        "--omp-threads",
        type=int,
        default=1,
        help="LAMMPS only: OpenMP threads per rank (-sf omp) (default 1; the native "
        "engine's numba threads follow NUMBA_NUM_THREADS)",
    )
    p.add_argument(
        "--lammps-cmd",
        default=None,
        help="LAMMPS only: the site's LAMMPS executable, e.g. /opt/lammps/bin/lmp_mpi "
        "(default $SOFTGEL_LAMMPS_CMD, else the lammps wheel's lmp); runs the deck in a "
        "subprocess",
    )
    p.add_argument(
        "--mpi-cmd",
        default=None,
        help="LAMMPS only: the MPI launcher, e.g. srun or 'mpirun --bind-to core' (-n RANKS "
        "is appended unless it holds {ranks}) (default $SOFTGEL_MPI_CMD, else mpiexec)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip mesh.png / energies.png")


def _cmd_run(args) -> int:
    return execute_run(
        args, engine=args.engine, kernel_engine=args.kernel, make_plots=not args.no_plots
    )


def _cmd_shear(args) -> int:
    # the simulator loads numba (seconds): imported when the command runs, not for --help
    from .config import SimConfig, load_config
    from .units import measure_shear_modulus

    cfg = load_config(args.config) if args.config else SimConfig()
    res = measure_shear_modulus(
        cfg, nx=args.nx, ny=args.ny, strain=args.strain, thickness_um=args.thickness_um
    )
    print(res.report())
    with staged_output(args.out) as stage:
        write_record(
            stage,
            "chainshape sim shear-modulus",
            inputs={"config": args.config} if args.config else {},
            parameters={
                "nx": args.nx,
                "ny": args.ny,
                "strain": args.strain,
                "thickness_um": res.thickness_um,
                "bond_K": cfg.bond_K,
                "angle_K": cfg.angle_K,
                "lattice_constant": cfg.lattice_constant,
                "length_unit_um": cfg.length_unit_um,
                "temperature_K": cfg.temperature_K,
            },
            results=dataclasses.asdict(res),
        )
    return 0


def _cmd_check(args) -> int:
    # the simulator loads numba (seconds): imported when the command runs, not for --help
    from .config import load_config
    from .integrate import check_time_step
    from .system import build_system
    from .units import unit_system

    cfg = load_config(args.config)
    s = build_system(cfg)
    ts = check_time_step(s)
    print(
        f"{cfg.nx} x {cfg.ny} mesh ({s.n_sites} sites, {len(s.bonds)} bonds, "
        f"{len(s.angles)} angles), {s.n_bodies} particles in {s.n_chains} chains, "
        f"{cfg.boundary_layer} boundary layer"
    )
    print(
        f"dipole coupling U0 = {cfg.dipole_coupling:g} kT; stiffest period "
        f"{ts['period_min']:.4g} tau ({ts['where']}): {ts['steps_per_period']:.1f} steps "
        f"per period at dt = {cfg.dt:g} (omega dt = {ts['omega_dt']:.3f}; unstable >= 2)"
    )
    with staged_output(args.out) as stage:
        write_record(
            stage,
            "chainshape sim check",
            inputs={"config": args.config},
            parameters=cfg.to_dict(),
            results={
                "time_step_check": ts,
                "unit_system": unit_system(cfg),
                "n_sites": s.n_sites,
                "n_bodies": s.n_bodies,
            },
        )
    return 0


def example_configs() -> list[Path]:
    """The bundled example configs (package data)."""
    root = resources.files("chainshape.sim") / "examples"
    return sorted(Path(str(p)) for p in root.iterdir() if str(p).endswith(".json"))


def _cmd_examples(args) -> int:
    with staged_output(args.out) as stage:
        names = []
        for p in example_configs():
            shutil.copy(p, stage / p.name)
            names.append(p.name)
            print(p.name)
        write_record(stage, "chainshape sim examples", results={"files": names})
    return 0


def register(subparsers) -> None:
    group = subcommand_group(subparsers, "sim", help=HELP)

    p = group.add_parser(
        "run",
        help="run a simulation from a JSON config",
        description="Run the MD simulation of a config (JSON; simulation units L = um-scale "
        'length unit, E = kT, or lab units with "units": "lab"). Writes trajectory.h5 '
        "(H5MD), final_state.h5, energies.csv (kT), contours.csv and chains.csv (um), "
        "mesh.png, record.json; checkpoint.npz every checkpoint_every steps and on Ctrl-C or "
        "SIGTERM (exit 130 / 143). Exit code 3 when the run had to stop (bond or angle past "
        "its limit, NaN). A folder holding an earlier run needs --resume or --overwrite.",
    )
    add_run_options(p)
    p.add_argument(
        "--engine",
        choices=["native", "lammps"],
        default="native",
        help="native (numba) or LAMMPS (needs the lammps Python package or --lammps-cmd)",
    )
    p.add_argument(
        "--kernel",
        choices=["numba", "python"],
        default="numba",
        help="native force engine (python: the slow NumPy reference)",
    )
    p.set_defaults(func=_cmd_run)

    p = group.add_parser(
        "shear-modulus",
        help="measure the mesh's 2D shear modulus by a simulated small shear",
        description="Apply a small simple shear to a mesh with fixed, affinely displaced "
        "boundary, relax, and report G_2D (kT / L^2) and G in Pa per THICKNESS_UM of sheet.",
    )
    p.add_argument(
        "config",
        nargs="?",
        default=None,
        help="JSON config (its potentials and lattice constant); default the paper's",
    )
    p.add_argument("-o", "--out", required=True, help="output folder (record.json)")
    p.add_argument("--nx", type=int, default=21, help="mesh sites along x (default 21)")
    p.add_argument("--ny", type=int, default=21, help="mesh sites along y (default 21)")
    p.add_argument("--strain", type=float, default=1e-3, help="shear strain (default 1e-3)")
    p.add_argument(
        "--thickness-um",
        type=float,
        default=None,
        help="sheet thickness in um for the conversion to Pa (default 1 length unit)",
    )
    p.set_defaults(func=_cmd_shear)

    p = group.add_parser(
        "check",
        help="validate a config: system size, units, time step",
        description="Build the system of a config without running it; report "
        "its size, the dipole coupling (kT) and the stiffest oscillation "
        "period (tau) against dt.",
    )
    p.add_argument("config", help="JSON config file")
    p.add_argument("-o", "--out", required=True, help="output folder (record.json)")
    p.set_defaults(func=_cmd_check)

    p = group.add_parser(
        "examples",
        help="copy the bundled example configs",
        description="Copy the example configs (stiff-layer buckling, "
        "soft-layer breakup on small meshes, the paper's 601 x 301) to OUT.",
    )
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.set_defaults(func=_cmd_examples)
