"""Run a simulation end to end with the native engine: :func:`run_simulation` (= ``chainshape sim
run``); ``engine="lammps"`` hands over to :func:`chainshape.sim.lammps.run_lammps`.

The outputs, the prologue and the epilogue both engines share are in :mod:`.frame`.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from labframe.errors import InputError

from .checkpoint import save_checkpoint
from .config import SimConfig
from .frame import (
    CHECKPOINT,
    DRIFT_THRESHOLD,
    ENERGY_COLUMNS,
    PARTIAL_TRAJ,
    RunInterrupted,
    SimResult,
    _close_on_error,
    _Interrupt,
    _n_dof,
    chain_tables,
    energy_drift,
    finish_run,
    prepare_run,
    print_progress,
    record_failure,
    start_trajectory,
    stop_for_interrupt,
)
from .integrate import Workspace, advance, energies
from .lammps import run_lammps
from .system import SimulationError, field_at_step

__all__ = [
    "CHECKPOINT",
    "DRIFT_THRESHOLD",
    "ENERGY_COLUMNS",
    "RunInterrupted",
    "SimResult",
    "chain_tables",
    "energy_drift",
    "prepare_run",
    "run_simulation",
]


def run_simulation(
    config: SimConfig,
    out_dir,
    *,
    resume: bool = False,
    engine: str = "native",
    n_steps: int | None = None,
    progress: bool = True,
    kernel_engine: str = "numba",
    make_plots: bool = True,
    mpi_ranks: int = 1,
    omp_threads: int = 1,
    lammps_cmd: str | None = None,
    mpi_cmd: str | None = None,
    author: str | None = None,
    _interrupt_after_steps: int | None = None,
) -> SimResult:
    """Run ``config`` (``n_steps`` overrides ``config.n_steps``) and write the outputs.

    Parameters
    ----------
    config : SimConfig
    out_dir : path
    resume : bool
        Continue from ``out_dir/checkpoint.npz`` (same config); bit-identical to an
        uninterrupted run.
    engine : {"native", "lammps"}
        "lammps" hands over to :func:`chainshape.sim.lammps.run_lammps`.
    kernel_engine : {"numba", "python"}
        Force/integration engine of the native run ("python" is the slow NumPy reference).
    mpi_ranks, omp_threads : int
        MPI ranks and OpenMP threads per rank of a LAMMPS run (forwarded to
        :func:`~chainshape.sim.lammps.run_lammps`). The native engine takes neither (values
        > 1 are an InputError); its numba thread count follows ``NUMBA_NUM_THREADS``.
    lammps_cmd, mpi_cmd : str, optional
        A LAMMPS run's executable and MPI launcher (see
        :func:`~chainshape.sim.lammps.lammps_command`).
    author : str, optional
        The H5MD files' author (default the login name).
    _interrupt_after_steps : int, optional
        Testing aid: behave as if Ctrl-C arrived once this many steps are done.

    Raises
    ------
    InputError
        Bad config, a time step too large for the stiffest term (omega dt >= 2), or a bad resume.
    SimulationError
        The run had to stop (bond/angle past its limit, NaN, exploding energy); the last good
        checkpoint is kept and ``failure.json`` says where and why.
    RunInterrupted
        (a KeyboardInterrupt) after SIGINT or SIGTERM, once a checkpoint of the current state is
        written; its ``signum`` says which.
    """
    if engine == "lammps":
        return run_lammps(
            config,
            out_dir,
            resume=resume,
            n_steps=n_steps,
            mpi_ranks=mpi_ranks,
            omp_threads=omp_threads,
            progress=progress,
            make_plots=make_plots,
            lammps_cmd=lammps_cmd,
            mpi_cmd=mpi_cmd,
            author=author,
            _interrupt_after_steps=_interrupt_after_steps,
        )
    if engine != "native":
        raise InputError(f"engine {engine!r}", key="engine", expected="'native' or 'lammps'")
    for name, value in (("mpi_ranks", mpi_ranks), ("omp_threads", omp_threads)):
        if int(value) != 1:
            raise InputError(
                f"{name} = {value} is for the LAMMPS engine only",
                key=name,
                expected="1 with the native engine (its numba threads follow "
                "NUMBA_NUM_THREADS), or engine 'lammps'",
            )
    for name, value in (("lammps_cmd", lammps_cmd), ("mpi_cmd", mpi_cmd)):
        if value:
            raise InputError(
                f"{name} = {value!r} is for the LAMMPS engine only",
                key=name,
                expected="engine 'lammps'",
            )
    config, system, ts, warn_list = prepare_run(config, n_steps=n_steps, out_dir=out_dir)
    out = Path(out_dir)
    cfg_dict = config.to_dict()
    ckpt_path = out / CHECKPOINT
    traj_path = out / PARTIAL_TRAJ
    writer, energy_rows = start_trajectory(
        out, system, config, cfg_dict, resume=resume, author=author
    )

    ws = Workspace.for_system(system) if kernel_engine == "numba" else None
    total = config.n_steps
    start_step = system.step
    e0_limit = None

    def set_field(step):
        a, st = field_at_step(config, step)
        system.field_angle_rad = a
        system.extra["field_strength"] = st

    def field_fn(step):
        return field_at_step(config, step)

    field_fn.vectorized = True

    def checkpoint():
        save_checkpoint(ckpt_path, system, config_dict=cfg_dict, extra={"energy_rows": energy_rows})

    def fail(exc: SimulationError):
        record_failure(out, exc, writer)

    if config.checkpoint_every and not resume:
        checkpoint()
    t_start = time.perf_counter()
    t_last = t_start
    chunk_cap = 50
    n_dof = _n_dof(system)
    with _Interrupt() as intr, _close_on_error(writer):
        while system.step < total:
            step = system.step
            ee = config.energy_every
            bounds = [total]
            for every in (ee, config.trajectory_every, config.checkpoint_every):
                if every:
                    bounds.append((step // every + 1) * every)
            n = min(min(bounds) - step, chunk_cap)
            if _interrupt_after_steps is not None:
                n = min(n, max(1, _interrupt_after_steps - (step - start_step)))
            set_field(step)
            want_energy = ee and step % ee == 0
            if want_energy:
                epot = energies(system, engine=kernel_engine, workspace=ws)
            t0 = time.perf_counter()
            try:
                ke = advance(system, n, engine=kernel_engine, workspace=ws, field_fn=field_fn)
            except SimulationError as exc:
                fail(exc)
                raise
            dt_wall = time.perf_counter() - t0
            if dt_wall > 0:
                chunk_cap = int(min(max(1, n * 0.5 / dt_wall), 100_000))
            if want_energy:
                e_tot = sum(epot.values()) + ke
                if e0_limit is None:
                    # far above any physical value: thermal, initial and dipolar scales
                    u0_scale = system.dipole_coupling * max(system.n_bodies, 1)
                    e0_limit = 100.0 * (abs(e_tot) + n_dof * max(system.kT, 1.0) + u0_scale) + 1e6
                if not math.isfinite(e_tot) or abs(e_tot) > e0_limit:
                    exc = SimulationError(
                        f"step {step}: total energy {e_tot:.6g} E is not finite or exploded "
                        f"(limit {e0_limit:.3g} E)",
                        step=step,
                        quantity="energy",
                        value=e_tot,
                    )
                    fail(exc)
                    raise exc
                a, st = field_at_step(config, step)
                energy_rows.append(
                    {
                        "step": step,
                        "time_tau": step * system.dt,
                        "E_bond": epot["bond"],
                        "E_angle": epot["angle"],
                        "E_dipole": epot["dipole"],
                        "E_wca": epot["wca"],
                        "E_area": epot.get("area", 0.0),
                        "E_kinetic": ke,
                        "E_total": e_tot,
                        "temperature_kT": 2.0 * ke / n_dof if n_dof else math.nan,
                        "field_angle_deg": math.degrees(a),
                        "field_strength": st,
                    }
                )
            if (
                config.trajectory_every
                and system.step % config.trajectory_every == 0
                and system.step < total
            ):
                writer.append(system)
            if config.checkpoint_every and system.step % config.checkpoint_every == 0:
                checkpoint()
            now = time.perf_counter()
            if progress and now - t_last >= config.progress_every_s:
                t_last = now
                print_progress(system.step, total, start_step, t_start, system.n_sites)
            interrupted = intr.hit or (
                _interrupt_after_steps is not None
                and system.step - start_step >= _interrupt_after_steps
            )
            if interrupted:
                stop_for_interrupt(checkpoint, writer, system.step, ckpt_path, intr.signum)
    wall = time.perf_counter() - t_start
    steps_done = system.step - start_step
    rate = steps_done / wall if wall > 0 and steps_done else math.nan

    # final energies row
    set_field(system.step)
    epot = energies(system, engine=kernel_engine, workspace=ws)
    if not energy_rows or energy_rows[-1]["step"] != system.step:
        energy_rows.append(
            {
                "step": system.step,
                "time_tau": system.time,
                "E_bond": epot["bond"],
                "E_angle": epot["angle"],
                "E_dipole": epot["dipole"],
                "E_wca": epot["wca"],
                "E_area": epot.get("area", 0.0),
                "E_kinetic": math.nan,
                "E_total": math.nan,
                "temperature_kT": math.nan,
                "field_angle_deg": math.degrees(system.field_angle_rad),
                "field_strength": system.extra.get("field_strength", 1.0),
            }
        )
    return finish_run(
        out,
        system=system,
        config=config,
        cfg_dict=cfg_dict,
        writer=writer,
        traj_path=traj_path,
        ckpt_path=ckpt_path,
        energy_rows=energy_rows,
        steps_done=steps_done,
        rate=rate,
        resume=resume,
        make_plots=make_plots,
        time_step_check=ts,
        warn_list=warn_list,
        final_energies=epot,
        parameters={"engine": engine, "kernel_engine": kernel_engine, "resume": resume},
        author=author,
    )
