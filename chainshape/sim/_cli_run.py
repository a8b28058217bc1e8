"""What ``sim run`` and ``sim run-lammps`` share: the options, the check of the output folder
(an earlier run there needs ``--resume`` or ``--overwrite``), the run and its exit codes."""

from __future__ import annotations

import sys
from pathlib import Path

from labframe.errors import InputError

from .cost import check_run_cost, parse_steps

EXIT_SIM_FAILED = 3  #: the run had to stop (bond or angle past its limit, NaN)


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
    if info["state"] == "interrupted":
        raise InputError(
            f"holds an unfinished run (the checkpoint {info['last_good_checkpoint']}, step "
            f"{info['checkpoint_step']}): continue it with --resume, discard it with "
            "--overwrite, or choose another -o",
            file=out,
        )
    if info["state"] == "partial":
        raise InputError(
            f"holds a stopped run without a checkpoint (the partial trajectory "
            f"{info['partial_trajectory']}, up to step {info['partial_trajectory_last_step']}): "
            "nothing to --resume from; replace it with --overwrite, or choose another -o",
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

    check_out_dir(args.out, resume=args.resume, overwrite=args.overwrite)
    cfg = load_config(args.config)
    # cost up front: --steps 0 and absurd requests stop here (exit 2), with the estimate
    n_total = cfg.n_steps if args.steps is None else args.steps
    est = {"typical_s": 0.0}
    if args.steps is not None or n_total > 0:  # a config's n_steps = 0 writes the initial state
        est = check_run_cost(
            int(n_total),
            int(cfg.nx) * int(cfg.ny),
            workers=max(1, int(args.mpi_ranks)) * max(1, int(args.omp_threads)),
            key="--steps" if args.steps is not None else "n_steps",
        )
    if n_total > 0 and est["typical_s"] > 60.0:  # a long run says so before it starts
        print(f"chainshape sim: {est['line']}", file=sys.stderr)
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
        hint = "; continue with --resume" if exc.checkpoint else ""
        print(f"chainshape sim: {exc}{hint}", file=sys.stderr)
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
        type=parse_steps,
        default=None,
        help="total number of steps (overrides n_steps in the config; 1e6 is accepted); "
        "the run's cost is estimated first and an absurd request refused",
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
