"""Run a simulation end to end: :func:`run_simulation` (= ``chainshape sim run``).

Outputs in ``out_dir`` (published together when the run succeeds):

``trajectory.h5``   H5MD frames (:mod:`.h5md`) at step 0, every ``trajectory_every`` and the end
``final_state.h5``  H5MD, the last frame with velocities
``energies.csv``    ``step, time_tau, E_bond, E_angle, E_dipole, E_wca, E_area, E_kinetic, E_total,
                    temperature_kT, field_angle_deg, field_strength`` (energies in E = kT)
``contours.csv``    ``chain, s_um, x_um, y_um, z_um`` (bead centres, z = 0) as ``chainshape contour``
``chains.csv``      one row per chain (see :func:`chain_tables`)
``mesh.png``        the mesh coloured by local strain with the particles (as the paper's Figs. 9-10)
``record.json``     inputs, parameters, unit system and conversion, results, warnings
``checkpoint.npz``  written every ``checkpoint_every`` steps, on Ctrl-C and at the end
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import shutil
import signal
import sys
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from labframe.errors import InputError, PlausibilityWarning
from labframe.records import atomic_write_csv, atomic_write_json, build_record, staged_output

from .checkpoint import load_checkpoint, save_checkpoint
from .config import SimConfig
from .h5md import H5MDWriter
from .integrate import Workspace, advance, check_time_step, energies
from .system import FREE, SimulationError, System, build_system, field_at_step
from .units import unit_system

__all__ = [
    "DRIFT_THRESHOLD",
    "ENERGY_COLUMNS",
    "SimResult",
    "chain_tables",
    "energy_drift",
    "prepare_run",
    "run_simulation",
]

ENERGY_COLUMNS = [
    "step",
    "time_tau",
    "E_bond",
    "E_angle",
    "E_dipole",
    "E_wca",
    "E_area",
    "E_kinetic",
    "E_total",
    "temperature_kT",
    "field_angle_deg",
    "field_strength",
]
CHECKPOINT = "checkpoint.npz"
PARTIAL_TRAJ = "trajectory.partial.h5"


@dataclass(frozen=True)
class SimResult:
    """What :func:`run_simulation` returns.

    Attributes
    ----------
    system : System
        The final state.
    energies : DataFrame
        ``ENERGY_COLUMNS``.
    contours : DataFrame
        ``chain, s_um, x_um, y_um, z_um``.
    chains : DataFrame
        One row per chain (:func:`chain_tables`).
    out_dir : Path
    steps_done : int
        Steps run by this call.
    steps_per_s : float
    warnings : list of str
    """

    system: System
    energies: pd.DataFrame
    contours: pd.DataFrame
    chains: pd.DataFrame
    out_dir: Path
    steps_done: int
    steps_per_s: float
    warnings: list

    def report(self) -> str:
        s = self.system
        lines = [
            f"{s.nx} x {s.ny} mesh, {s.n_bodies} particles in {s.n_chains} chains, step "
            f"{s.step} (t = {s.time:g} tau), {self.steps_per_s:.1f} steps/s"
        ]
        for _, r in self.chains.iterrows():
            lines.append(
                f"  chain {int(r.chain)}: {r.shape_class}, psi = {r.psi_deg:.1f} deg, "
                f"max deflection {r.max_deflection_um:.3f} um, "
                f"{int(r.n_pieces)} piece(s)"
            )
        return "\n".join(lines)


def chain_tables(system: System) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Contours (bead centres in um) and the per-chain table of a system.

    chains.csv columns: ``chain, n_beads, length_um`` (n d), ``end_to_end_um``, ``psi_deg``
    (direction of the end-to-end vector, counter-clockwise from +x, folded into (-90, 90]),
    ``max_deflection_um`` (largest distance of a bead centre from the end-to-end line),
    ``wavelength_um`` (2 x the mean distance between sign changes of the deflection along the
    chain; NaN when it does not change sign inside the chain), ``max_gap_um`` (largest
    surface-to-surface gap between consecutive beads), ``n_pieces`` (pieces separated by gaps >
    0.2 d), ``shape_class`` ("broken" if more than one piece, "buckled" if the deflection exceeds
    d / 2, "straight" otherwise).
    """
    L = system.length_unit_um
    d_um = system.bead_diameter * L
    crow, rows = [], []
    for c in range(system.n_chains):
        idx = np.flatnonzero(system.body_chain == c)
        idx = idx[np.argsort(system.body_bead[idx])]
        xy = system.body_positions[idx] * L
        seg = np.hypot(*np.diff(xy, axis=0).T) if len(xy) > 1 else np.zeros(0)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        for k in range(len(xy)):
            crow.append((c, s[k], xy[k, 0], xy[k, 1], 0.0))
        e2e = xy[-1] - xy[0]
        le = float(np.hypot(*e2e))
        if le > 0:
            t = e2e / le
            dev = (xy - xy[0]) @ np.array([-t[1], t[0]])
            psi = math.degrees(math.atan2(t[1], t[0]))
            psi = (psi + 90.0) % 180.0 - 90.0
            if psi == -90.0:
                psi = 90.0
        else:
            dev = np.zeros(len(xy))
            psi = 0.0
        maxdev = float(np.max(np.abs(dev))) if len(dev) else 0.0
        sgn = np.sign(dev[1:-1])
        sgn = sgn[np.abs(dev[1:-1]) > 0.05 * d_um]
        changes = np.flatnonzero(np.diff(sgn) != 0)
        wavelength = 2.0 * le / (len(changes) + 1) if len(changes) else math.nan
        gaps = seg - d_um
        n_pieces = 1 + int(np.sum(gaps > 0.2 * d_um))
        shape = "broken" if n_pieces > 1 else ("buckled" if maxdev > 0.5 * d_um else "straight")
        rows.append(
            {
                "chain": c,
                "n_beads": len(idx),
                "length_um": len(idx) * d_um,
                "end_to_end_um": le,
                "psi_deg": psi,
                "max_deflection_um": maxdev,
                "wavelength_um": wavelength,
                "max_gap_um": float(gaps.max()) if len(gaps) else 0.0,
                "n_pieces": n_pieces,
                "shape_class": shape,
            }
        )
    contours = pd.DataFrame(crow, columns=["chain", "s_um", "x_um", "y_um", "z_um"])
    chains = pd.DataFrame(
        rows,
        columns=[
            "chain",
            "n_beads",
            "length_um",
            "end_to_end_um",
            "psi_deg",
            "max_deflection_um",
            "wavelength_um",
            "max_gap_um",
            "n_pieces",
            "shape_class",
        ],
    )
    return contours, chains


class _Interrupt:
    """SIGINT -> flag (checked between chunks, so the state is always consistent)."""

    def __init__(self):
        self.hit = False
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        self.hit = True

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def _n_dof(system: System) -> int:
    return int(2 * np.sum(system.site_type == FREE) + 3 * system.n_bodies)


def prepare_run(
    config: SimConfig, *, n_steps: int | None = None, out_dir=None
) -> tuple[SimConfig, System, dict, list[str]]:
    """The prologue shared by every engine (native and LAMMPS): validate, build, check dt.

    Parameters
    ----------
    config : SimConfig
    n_steps : int, optional
        Overrides ``config.n_steps``.
    out_dir : path, optional
        Created (with its parents) once the checks have passed, so a refused config leaves
        nothing behind.

    Returns
    -------
    config : SimConfig
        ``config`` with ``n_steps`` applied.
    system : System
        The initial state (:func:`~chainshape.sim.system.build_system`).
    time_step_info : dict
        :func:`~chainshape.sim.integrate.check_time_step` of the system.
    warnings_list : list of str
        The coarse-time-step warning (also issued as a :class:`PlausibilityWarning`) when the
        stiffest oscillation gets fewer than ~12.6 steps per period (omega dt > 0.5).

    Raises
    ------
    InputError
        Bad config, or a time step too large for the stiffest term (omega dt >= 2; field
        ``dt``, file = the config's source).
    """
    if n_steps is not None:
        config = dataclasses.replace(config, n_steps=int(n_steps))
    config.validate()
    warn_list: list[str] = []
    system = build_system(config)
    ts = check_time_step(system)
    if ts["omega_dt"] >= 2.0:
        raise InputError(
            f"time step {config.dt} tau is unstable: the stiffest oscillation ({ts['where']}) "
            f"has period {ts['period_min']:.3g} tau (omega dt = {ts['omega_dt']:.2f} >= 2)",
            file=config.source,
            key="dt",
            expected=f"dt < {0.5 * ts['period_min'] / math.pi:.3g}",
        )
    if ts["omega_dt"] > 0.5:
        msg = (
            f"time step {config.dt} tau resolves the stiffest oscillation ({ts['where']}, "
            f"period {ts['period_min']:.3g} tau) with only {ts['steps_per_period']:.1f} steps "
            "per period; results may be inaccurate"
        )
        warnings.warn(msg, PlausibilityWarning, stacklevel=3)
        warn_list.append(msg)
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True, exist_ok=True)
    return config, system, ts, warn_list


def finish_run(
    out: Path,
    *,
    system: System,
    config: SimConfig,
    cfg_dict: dict,
    writer: H5MDWriter,
    traj_path: Path,
    ckpt_path: Path,
    energy_rows: list[dict],
    steps_done: int,
    rate: float,
    resume: bool,
    make_plots: bool,
    time_step_check: dict,
    warn_list: list[str],
    final_energies: dict,
    parameters: dict,
    results: dict | None = None,
    stage_extra=None,
) -> SimResult:
    """The end of a run, shared by both engines: last frame and checkpoint, then every output
    (trajectory, final state, energies, contours, chains, plots, record.json) published at once.

    ``stage_extra(stage)`` may add engine-specific files to the staging folder.
    """
    if steps_done > 0 or not resume:
        writer.append(system)
    writer.close()
    save_checkpoint(ckpt_path, system, config_dict=cfg_dict, extra={"energy_rows": energy_rows})
    energies_df = pd.DataFrame(energy_rows, columns=ENERGY_COLUMNS)
    contours, chains = chain_tables(system)
    from .moduli import measure_moduli
    from .regime import chain_integrity

    physics = {
        "mesh_moduli": measure_moduli(config).record(),
        "model_knobs": config.knobs(),
        "energy_drift_last20": energy_drift(energies_df),
        "chain_integrity": chain_integrity(system) if system.n_bodies else None,
    }
    with staged_output(out) as stage:
        os.replace(traj_path, stage / "trajectory.h5")
        with H5MDWriter(stage / "final_state.h5", system, cfg_dict, unit_system(config)) as w:
            w.append(system, velocities=True)
        atomic_write_csv(stage / "energies.csv", energies_df)
        atomic_write_csv(stage / "contours.csv", contours)
        atomic_write_csv(stage / "chains.csv", chains)
        if stage_extra is not None:
            stage_extra(stage)
        if make_plots:
            from .plots import plot_energies, plot_mesh

            plot_mesh(system, stage / "mesh.png")
            plot_energies(energies_df, stage / "energies.png")
        inputs = {"config": config.source} if config.source else {}
        if config.chains_file:
            inputs["chains_file"] = config.chains_file
        rec = build_record(
            "chainshape sim run",
            inputs=inputs,
            parameters={**cfg_dict, **parameters},
            results={
                **(results or {}),
                **physics,
                "unit_system": unit_system(config),
                "conversion": config.conversion,
                "time_step_check": time_step_check,
                "step": system.step,
                "steps_this_call": steps_done,
                "steps_per_s": rate,
                "site_steps_per_s": rate * system.n_sites if steps_done else math.nan,
                "final_energies_E": final_energies,
                "chains": chains.to_dict(orient="records"),
            },
            warnings_list=warn_list,
        )
        atomic_write_json(stage / "record.json", rec)
    return SimResult(
        system=system,
        energies=energies_df,
        contours=contours,
        chains=chains,
        out_dir=out,
        steps_done=steps_done,
        steps_per_s=rate,
        warnings=warn_list,
    )


#: converged: the total energy changes by less than this fraction of its magnitude over the
#: last 20 % of the run (linear fit); thermal noise of N_dof kT is far below it for U0 >> kT
DRIFT_THRESHOLD = 2e-3


def energy_drift(energies_df: pd.DataFrame, *, fraction: float = 0.2) -> dict:
    """Energy drift over the last ``fraction`` of a run (the convergence criterion).

    A straight line fitted to ``E_total`` (E, the rows with a kinetic energy) against
    ``time_tau`` over the last 20 % of the steps; the drift is its slope relative to the mean
    |E_total| (per tau) and times the window (relative change over the window).

    Returns
    -------
    dict
        ``window_steps`` ([first, last]), ``window_tau``, ``n_rows``, ``relative_per_tau``,
        ``relative_over_window``, ``threshold_relative_over_window`` (:data:`DRIFT_THRESHOLD`),
        ``converged`` (None where fewer than 3 rows fall in the window).
    """
    df = energies_df.dropna(subset=["E_total"])
    out = {"threshold_relative_over_window": DRIFT_THRESHOLD, "fraction": fraction}
    if df.empty:
        return {**out, "n_rows": 0, "converged": None}
    s0, s1 = float(df["step"].min()), float(df["step"].max())
    w = df[df["step"] >= s1 - fraction * (s1 - s0)]
    out.update(n_rows=int(len(w)), window_steps=[int(w["step"].min()), int(w["step"].max())])
    if len(w) < 3:
        return {**out, "converged": None}
    t = w["time_tau"].to_numpy(float)
    e = w["E_total"].to_numpy(float)
    slope = float(np.polyfit(t - t.mean(), e, 1)[0])
    scale = float(np.abs(e).mean()) or 1.0
    span = float(t.max() - t.min())
    rel = abs(slope) * span / scale
    out.update(
        window_tau=span,
        slope_E_per_tau=slope,
        relative_per_tau=slope / scale,
        relative_over_window=rel,
        converged=bool(rel < DRIFT_THRESHOLD),
    )
    return out


def print_progress(step, total, start_step, t_start, n_sites, *, engine=""):
    """One progress line on stderr: step, percentage, steps/s, site-steps/s and ETA."""
    now = time.perf_counter()
    done = step - start_step
    rate = done / (now - t_start) if now > t_start else math.nan
    eta = (total - step) / rate if rate and rate > 0 else math.inf
    label = f"chainshape sim{f' ({engine})' if engine else ''}"
    print(
        f"{label}: step {step}/{total} ({100.0 * step / max(total, 1):.1f} %), "
        f"{rate:.1f} steps/s, {rate * n_sites / 1e6:.2f} M site-steps/s, ETA {eta:.0f} s",
        file=sys.stderr,
        flush=True,
    )


def stop_for_interrupt(checkpoint, writer, step, ckpt_path):
    """Ctrl-C during a run: write the checkpoint, close the trajectory, say how to resume."""
    checkpoint()
    writer.close()
    print(
        f"chainshape sim: interrupted at step {step}; checkpoint written to {ckpt_path}; "
        "continue with --resume",
        file=sys.stderr,
        flush=True,
    )
    raise KeyboardInterrupt


@contextlib.contextmanager
def _close_on_error(writer):
    """Close the trajectory file on any error, so that a retry in the same process can reopen it."""
    try:
        yield
    except BaseException:
        writer.close()
        raise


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
    _interrupt_after_steps : int, optional
        Testing aid: behave as if Ctrl-C arrived once this many steps are done.

    Raises
    ------
    InputError
        Bad config, a time step too large for the stiffest term (omega dt >= 2), or a bad resume.
    SimulationError
        The run had to stop (bond/angle past its limit, NaN, exploding energy); the last good
        checkpoint is kept and ``failure.json`` says where and why.
    KeyboardInterrupt
        After Ctrl-C, once a checkpoint of the current state is written.
    """
    if engine == "lammps":
        from .lammps import run_lammps

        return run_lammps(
            config,
            out_dir,
            resume=resume,
            n_steps=n_steps,
            mpi_ranks=mpi_ranks,
            omp_threads=omp_threads,
            progress=progress,
            make_plots=make_plots,
            _interrupt_after_steps=_interrupt_after_steps,
        )
    if engine != "native":
        raise InputError(f"engine {engine!r}", key="engine", expected="'native' or 'lammps'")
    for option, value in (("--mpi-ranks", mpi_ranks), ("--omp-threads", omp_threads)):
        if int(value) != 1:
            raise InputError(
                f"{option} {value} is for --engine lammps only",
                key=option,
                expected=f"{option} 1 with --engine native (its numba threads follow "
                "NUMBA_NUM_THREADS), or --engine lammps",
            )
    config, system, ts, warn_list = prepare_run(config, n_steps=n_steps, out_dir=out_dir)
    out = Path(out_dir)
    cfg_dict = config.to_dict()
    ckpt_path = out / CHECKPOINT
    traj_path = out / PARTIAL_TRAJ
    energy_rows: list[dict] = []
    if resume:
        extra = load_checkpoint(ckpt_path, system, config_dict=cfg_dict)
        energy_rows = list(extra.get("energy_rows", []))
        final_traj = out / "trajectory.h5"
        if not traj_path.exists() and final_traj.exists():
            # extending a finished run (--resume --steps N): continue its trajectory
            shutil.copyfile(final_traj, traj_path)
        if not traj_path.exists():
            raise InputError(
                "the partial trajectory of the interrupted run is missing",
                file=traj_path,
                expected="the file written by the first run",
            )
        writer = H5MDWriter(
            traj_path, system, cfg_dict, unit_system(config), truncate_after_step=system.step
        )
        energy_rows = [r for r in energy_rows if r["step"] < system.step]
    else:
        if ckpt_path.exists():
            ckpt_path.unlink()
        writer = H5MDWriter(traj_path, system, cfg_dict, unit_system(config))
        writer.append(system)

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
        writer.close()
        atomic_write_json(
            out / "failure.json",
            {
                "error": str(exc),
                "step": exc.step,
                "site": exc.site,
                "quantity": exc.quantity,
                "value": exc.value,
                "last_good_checkpoint": str(ckpt_path) if ckpt_path.exists() else None,
            },
        )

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
                stop_for_interrupt(checkpoint, writer, system.step, ckpt_path)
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
    )
