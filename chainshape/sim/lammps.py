"""The chain-in-gel model (SI 4) in LAMMPS: export a data file + input deck, evaluate, run.

The same model as :mod:`chainshape.sim` (built by :func:`~chainshape.sim.system.build_system`),
written in LAMMPS ``units lj`` with our simulation units (length L, energy E = kT, mass M):

* **Mesh bonds** ``bond_style table linear N``: the *same* tables as ours
  (:attr:`System.bond_tables`, ``N`` cell-centred nodes ``x_k = r_min + (k + 1/2) h``, so the
  singular end points of (S22) are never stored; LAMMPS's table then spans ``[x_0, x_{N-1}]``,
  exactly the range in which ours is valid). Kind 1, the stiff boundary layer (K = 45 000,
  r_min = -2a, r_max = 4a), is **clipped at r = 0**: a LAMMPS bond table cannot start below
  r = 0, so only its nodes with r >= 0 are written (a bond shorter than that first node stops
  LAMMPS with "Bond length < table inner cutoff"; ours would still evaluate it).
* **Angles** ``angle_style table linear 2N+1``: LAMMPS's angle tables must run from 0 to 180
  degrees, and the force column is ``-dE/dtheta`` **per degree** (LAMMPS converts it to per
  radian; a per-radian column is wrong by 180/pi = 57.3x). Our cell-centred nodes are every other
  node of a table with spacing h/2; the nodes in between store the mid-point (our linear
  interpolation), so LAMMPS interpolates exactly our piecewise-linear potential. The two end
  nodes (0 and 180 degrees, where (S22) diverges) store our first and last node's finite values,
  half a spacing inside. LAMMPS's angle is unsigned (0..pi); ours is signed, and an inverted
  triangle (theta < 0) is "past the limit" for us but a positive angle for LAMMPS.
* **Rigid bodies** ``fix rigid molecule`` (not ``rigid/small``: with its ``langevin`` option it
  reads uninitialised memory, seen as intermittent "Bond atoms missing"), one body per bead made
  of its 7 mesh sites, mass ``body_mass`` and inertia ``body_inertia`` from an ``infile`` (the
  sites' own masses do not count, as in ours), centre of mass = the centre site.
  ``langevin kT kT M/gamma``: LAMMPS applies friction ``M/t_period`` to the centre and
  ``I/t_period`` to the rotation, so the rotational friction equals ours (gamma) only when
  ``body_inertia == body_mass`` numerically (true for the paper's 100 and 100); otherwise the
  export says so in its notes.
* **Dipoles kept along the field**: the SI puts the moment on a non-rotating virtual site at the
  particle centre. LAMMPS's ``fix rigid`` turns the dipoles of its members with the body and
  adds their torque when it finds them at setup. Here the centre site carries the dipole of
  ``pair_style lj/cut/dipole/cut`` (point particle, diameter 0), the data file has mu = 0, the
  bodies are set up by a ``run 0`` and are never set up again (``reinit no``), and only then are
  the moments set (``set type 4 dipole``) along the field. LAMMPS therefore treats the bodies as
  point-particle bodies: their dipoles are not rotated and the dipole torque is not applied, while
  the dipole force acts on the centre site (at the centre of mass: no torque), exactly the SI's
  non-rotating moment. Field schedules are applied by re-setting the moments between run
  segments (every ``field_update_every`` steps).
* **Dipole and WCA** in one pair style between particle centres (type 4): Lennard-Jones part
  epsilon = ``wca_epsilon``, sigma = ``wca_sigma``, cut at 2^(1/6) sigma = d and shifted
  (``pair_modify shift yes``) = WCA (S21); dipole part with moment ``sqrt(U0 d^3)`` along the
  field and a cut-off larger than any particle distance (all pairs, as ours). Mesh sites have no
  pair interaction (``pair_style hybrid`` with ``none``, and ``zero`` with cut-off a among them:
  it computes nothing but gives ``neighbor multi`` bins of ~a for the mesh; without it one
  neighbour build of the 601 x 301 mesh took ~1 min). ``special_bonds lj/coul 1 1 1``: the
  centres of neighbouring beads are 1-4 neighbours through the mesh bonds, and LAMMPS's default
  would switch off their WCA and dipole interaction.
* **Langevin** ``fix langevin kT kT m/gamma`` on the free mesh sites (``damp`` is a time,
  m/gamma), ``fix nve``; fixed boundary sites are not integrated; ``fix enforce2d`` last.
  LAMMPS integrates with its own velocity Verlet and random numbers: trajectories are
  statistically, not step by step, equivalent to ours.

LAMMPS is an optional dependency (``pip install "softgel-toolkit[lammps]"``, which installs the
PyPI ``lammps[mpi]`` wheel and MPICH). That wheel's library needs MPICH's ``libmpi.so.12``,
which is not on the loader path: :func:`load_lammps` preloads it from the ``mpich`` wheel (or
set ``LD_LIBRARY_PATH`` to the environment's ``lib`` folder). For several MPI ranks run the
exported deck with the wheel's ``mpiexec``::

    LD_LIBRARY_PATH=$VIRTUAL_ENV/lib mpiexec -n 2 $(python -c "import lammps, os; \\
        print(os.path.join(os.path.dirname(lammps.__file__), 'lmp'))") -in in.chainshape

or ``chainshape sim run CONFIG -o OUT --engine lammps --mpi-ranks 2`` (or ``sim run-lammps
... --mpi-ranks 2``; both do the same); with one rank (the default) the run is in this process.
OpenMP threads: ``--omp-threads 2`` (``-sf omp -pk omp 2``).
"""

from __future__ import annotations

import contextlib
import ctypes
import importlib.metadata
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from labframe.errors import InputError

from .checkpoint import save_checkpoint
from .config import load_config
from .frame import (
    CHECKPOINT,
    PARTIAL_TRAJ,
    RunInterrupted,
    _Interrupt,
    finish_run,
    prepare_run,
    print_progress,
    record_failure,
    start_trajectory,
    stop_for_interrupt,
)
from .potentials import Table
from .system import (
    FIXED,
    VIRTUAL,
    EnergyForces,
    SimulationError,
    System,
    build_system,
    field_at_step,
)

__all__ = [
    "ATOM_TYPE_CENTRE",
    "ATOM_TYPE_FIXED",
    "ATOM_TYPE_FREE",
    "ATOM_TYPE_VIRTUAL",
    "LammpsEvaluation",
    "LammpsExport",
    "LammpsUnavailableError",
    "angle_table_rows",
    "bond_table_rows",
    "evaluate_lammps",
    "export_lammps",
    "lammps_available",
    "lammps_command",
    "load_lammps",
    "run_lammps",
    "write_lammps_files",
]

INSTALL_HINT = 'pip install "softgel-toolkit[lammps]" (or: pip install "lammps[mpi]")'

#: LAMMPS packages the deck needs, and what for (``-sf omp`` also needs OPENMP)
LAMMPS_PACKAGES = {
    "MOLECULE": "atom_style molecular; bond_style and angle_style table",
    "DIPOLE": "atom_style dipole; pair_style lj/cut/dipole/cut",
    "RIGID": "fix rigid; compute ke/rigid",
}

ATOM_TYPE_FREE = 1  #: free mesh site
ATOM_TYPE_FIXED = 2  #: fixed boundary site
ATOM_TYPE_VIRTUAL = 3  #: the 6 outer sites of a particle
ATOM_TYPE_CENTRE = 4  #: centre site of a particle: carries the dipole and the WCA core

BOND_TABLE_NAMES = ("BULK", "STIFF")
ANGLE_TABLE_NAME = "MESH_ANGLE"


class LammpsUnavailableError(ImportError):
    """The ``lammps`` Python module (or its shared library) cannot be loaded."""


# --------------------------------------------------------------------------- finding LAMMPS


def _mpich_lib_dir() -> Path | None:
    """Folder holding the ``mpich`` wheel's ``libmpi.so.12`` (None without that wheel)."""
    try:
        files = importlib.metadata.files("mpich") or []
    except importlib.metadata.PackageNotFoundError:
        files = []
    for f in files:
        if f.name == "libmpi.so.12":
            return Path(f.locate()).parent
    cand = Path(sys.prefix) / "lib" / "libmpi.so.12"
    return cand.parent if cand.exists() else None


_LOADED: dict = {}


def load_lammps():
    """Import the ``lammps`` module and make sure its library loads; return the module.

    Preloads MPICH's ``libmpi.so.12`` (global symbols) so that the PyPI wheel's
    ``liblammps.so`` finds it without ``LD_LIBRARY_PATH``.

    Raises
    ------
    LammpsUnavailableError
        With the reason and :data:`INSTALL_HINT`.
    """
    if "module" in _LOADED:
        return _LOADED["module"]
    if "error" in _LOADED:
        raise LammpsUnavailableError(_LOADED["error"])
    try:
        import lammps
    except ImportError as exc:
        _LOADED["error"] = f"the lammps Python module is not installed ({exc}); {INSTALL_HINT}"
        raise LammpsUnavailableError(_LOADED["error"]) from None
    lib = _mpich_lib_dir()
    if lib is not None:
        with contextlib.suppress(OSError):
            ctypes.CDLL(str(lib / "libmpi.so.12"), mode=ctypes.RTLD_GLOBAL)
    try:
        lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        missing = [p for p in LAMMPS_PACKAGES if not lmp.has_package(p)]
        version = lmp.version()
        lmp.close()
    except Exception as exc:  # noqa: BLE001 - any loader failure means "unavailable"
        _LOADED["error"] = (
            f"the lammps module is installed but its library does not load ({exc}); "
            f"set LD_LIBRARY_PATH to the folder holding libmpi.so.12 or {INSTALL_HINT}"
        )
        raise LammpsUnavailableError(_LOADED["error"]) from None
    if missing:
        _LOADED["error"] = f"this LAMMPS build lacks the package(s) {', '.join(missing)}"
        raise LammpsUnavailableError(_LOADED["error"])
    _LOADED["module"] = lammps
    _LOADED["version"] = int(version)
    return lammps


def lammps_available() -> bool:
    """True when :func:`load_lammps` succeeds."""
    try:
        load_lammps()
    except LammpsUnavailableError:
        return False
    return True


def _log_version(work: Path) -> str | None:
    """The version line of ``log.lammps`` (e.g. "LAMMPS (22 Jul 2025 - Update 4)"), if any."""
    log = work / "log.lammps"
    if log.is_file():
        for line in log.read_text(errors="replace").splitlines()[:5]:
            if line.startswith("LAMMPS ("):
                return line.strip()
    return None


def lammps_version() -> int:
    """LAMMPS version as YYYYMMDD (e.g. 20250722)."""
    load_lammps()
    return _LOADED["version"]


LAMMPS_CMD_ENV = "SOFTGEL_LAMMPS_CMD"  #: environment variable: the site's LAMMPS executable
MPI_CMD_ENV = "SOFTGEL_MPI_CMD"  #: environment variable: the site's MPI launcher


def lammps_command(
    *, mpi_ranks: int = 1, lammps_cmd: str | None = None, mpi_cmd: str | None = None
) -> tuple[list[str], dict]:
    """Command prefix and environment to run a LAMMPS executable on the exported deck.

    Parameters
    ----------
    mpi_ranks : int
        > 1 (or an ``mpi_cmd``) puts the MPI launcher in front.
    lammps_cmd : str, optional
        The LAMMPS executable with any fixed arguments, e.g. ``/opt/lammps/bin/lmp_mpi`` (split
        like a shell command line). Default ``$SOFTGEL_LAMMPS_CMD``, else the ``lmp`` of the
        installed ``lammps`` wheel, else ``lmp`` on ``PATH``.
    mpi_cmd : str, optional
        The MPI launcher, e.g. ``srun`` or ``mpirun --bind-to core``; ``-n RANKS`` is appended,
        unless the string contains ``{ranks}`` (``"srun --ntasks={ranks}"``), which is filled in.
        Default ``$SOFTGEL_MPI_CMD``, else the wheel's ``mpiexec``, else ``mpiexec`` on ``PATH``.

    Returns
    -------
    argv : list of str
    env : dict
        ``os.environ``, plus the mpich wheel's library folder on ``LD_LIBRARY_PATH`` when the
        wheel's own executable is used.
    """
    lammps_cmd = lammps_cmd or os.environ.get(LAMMPS_CMD_ENV) or None
    mpi_cmd = mpi_cmd or os.environ.get(MPI_CMD_ENV) or None
    env = dict(os.environ)
    if lammps_cmd:
        argv = shlex.split(lammps_cmd)
        if not argv or shutil.which(argv[0]) is None:
            raise InputError(
                f"LAMMPS executable {lammps_cmd!r} not found",
                key="lammps_cmd",
                expected=f"an executable path or name on PATH (or ${LAMMPS_CMD_ENV})",
            )
    else:
        lammps = load_lammps()
        exe = Path(lammps.__file__).parent / "lmp"
        if not exe.exists():
            found = shutil.which("lmp")
            if found is None:
                raise LammpsUnavailableError(
                    "no lmp executable next to the lammps module or on PATH"
                )
            exe = Path(found)
        lib = _mpich_lib_dir()
        if lib is not None:
            env["LD_LIBRARY_PATH"] = os.pathsep.join(
                p for p in (str(lib), env.get("LD_LIBRARY_PATH", "")) if p
            )
        argv = [str(exe)]
    if mpi_ranks > 1 or mpi_cmd:
        if mpi_cmd:
            launcher = shlex.split(mpi_cmd.replace("{ranks}", str(int(mpi_ranks))))
            if not launcher or shutil.which(launcher[0]) is None:
                raise InputError(
                    f"MPI launcher {mpi_cmd!r} not found",
                    key="mpi_cmd",
                    expected=f"an executable path or name on PATH (or ${MPI_CMD_ENV})",
                )
            if "{ranks}" not in mpi_cmd:
                launcher += ["-n", str(int(mpi_ranks))]
        else:
            mpiexec = None
            for cand in (
                Path(sys.prefix) / "bin" / "mpiexec",
                Path(sys.executable).parent / "mpiexec",
            ):
                if cand.exists():
                    mpiexec = str(cand)
                    break
            mpiexec = mpiexec or shutil.which("mpiexec")
            if mpiexec is None:
                raise LammpsUnavailableError(
                    "no mpiexec found (the mpich wheel installs one); " + INSTALL_HINT
                )
            launcher = [mpiexec, "-n", str(int(mpi_ranks))]
        argv = [*launcher, *argv]
    return argv, env


# --------------------------------------------------------------------------- tables


def bond_table_rows(table: Table, *, r_floor: float = 0.0) -> tuple[np.ndarray, ...]:
    """Rows of a LAMMPS bond table: ``(r, E, F)`` at our nodes with ``r >= r_floor``.

    Parameters
    ----------
    table : Table
        One of :attr:`System.bond_tables` (cell-centred nodes).
    r_floor : float, L
        LAMMPS cannot tabulate below r = 0, so nodes below it are dropped (the stiff layer's
        r_min = -2a).

    Returns
    -------
    r : (m,) ndarray, L
    energy : (m,) ndarray, E
    force : (m,) ndarray, E/L
        ``-dE/dr``.
    """
    r = table.nodes()
    keep = r >= r_floor
    if keep.sum() < 2:
        raise InputError("bond table has fewer than 2 nodes at r >= 0", key="bond_params")
    return r[keep], table.energy[keep], table.force[keep]


def angle_table_rows(table: Table) -> tuple[np.ndarray, ...]:
    """Rows of a LAMMPS angle table: ``(theta_deg, E, F_per_degree)`` from 0 to 180 degrees.

    Our nodes ``theta_k = theta_min + (k + 1/2) h`` must cover [0, pi] (theta_min = 0,
    theta_max = pi): they become the odd nodes of a table with spacing h/2; the even nodes hold
    the mid-points of ours (so the linear interpolation is the same) and the end points, where
    (S22) diverges, our first and last node's values (half a spacing inside).

    Returns
    -------
    theta_deg : (2 n + 1,) ndarray, degrees
    energy : (2 n + 1,) ndarray, E
    force : (2 n + 1,) ndarray, E/degree
        ``-dE/dtheta`` per degree, as LAMMPS reads it.
    """
    n = table.n_points
    lo, hi = table.x_first - 0.5 * table.h, table.x_last + 0.5 * table.h
    if abs(lo) > 1e-9 or abs(hi - math.pi) > 1e-9:
        raise InputError(
            f"angle table spans {lo:.6g}..{hi:.6g} rad; LAMMPS needs 0..pi",
            key="angle_min/angle_max",
            expected="angle_min = 0 and angle_max = pi for a LAMMPS export",
        )
    e = np.empty(2 * n + 1)
    f = np.empty(2 * n + 1)
    e[1::2], f[1::2] = table.energy, table.force
    e[2:-1:2] = 0.5 * (table.energy[:-1] + table.energy[1:])
    f[2:-1:2] = 0.5 * (table.force[:-1] + table.force[1:])
    e[0], f[0] = table.energy[0], table.force[0]
    e[-1], f[-1] = table.energy[-1], table.force[-1]
    theta_deg = np.linspace(0.0, 180.0, 2 * n + 1)
    return theta_deg, e, f * (math.pi / 180.0)


def _common_length(n_nodes: list[int]) -> tuple[int, list[int] | None]:
    """The one LAMMPS table length N for tables of ``n_nodes`` nodes, and the refinements.

    LAMMPS re-samples every bond table file onto N equally spaced nodes. If one N makes every
    table's nodes a subset of its own (N - 1 a multiple of each n - 1; true for the default
    100 000 nodes: N = 199 999), the refinements are returned and the export is exact. Otherwise
    (None) every table is sampled on 2 max(n) + 1 nodes of its own range, which agrees with
    our interpolation to the linear-interpolation error of that finer grid (~1e-9 relative).
    """
    span = 1
    for n in n_nodes:
        span = math.lcm(span, n - 1)
    if span + 1 <= _MAX_TABLE_POINTS:
        return span + 1, [span // (n - 1) for n in n_nodes]
    return 2 * max(n_nodes) + 1, None


_MAX_TABLE_POINTS = 2_000_001
_MAX_SEED = 899_999_999  # LAMMPS's Marsaglia generator takes seeds 1 .. 9e8


def _refine(x, e, f, m: int):
    """Insert m - 1 equally spaced nodes into every interval, on the linear interpolant."""
    if m == 1:
        return x, e, f
    t = np.arange((len(x) - 1) * m + 1, dtype=np.float64) / m
    k = np.arange(len(x), dtype=np.float64)
    h = (x[-1] - x[0]) / (len(x) - 1)
    return x[0] + h * t, np.interp(t, k, e), np.interp(t, k, f)


def _resample(x, e, f, n: int):
    """Our linear interpolation sampled at n equally spaced nodes of [x[0], x[-1]]."""
    t = np.linspace(0.0, len(x) - 1.0, n)
    k = np.arange(len(x), dtype=np.float64)
    h = (x[-1] - x[0]) / (len(x) - 1)
    return x[0] + h * t, np.interp(t, k, e), np.interp(t, k, f)


def bond_table_length(system: System) -> int:
    """The one table length N that LAMMPS's ``bond_style table linear N`` gets."""
    return _common_length([len(bond_table_rows(t)[0]) for t in system.bond_tables])[0]


def bond_tables_exact(system: System) -> bool:
    """True when the LAMMPS bond tables hold our nodes exactly (see :func:`_common_length`)."""
    return _common_length([len(bond_table_rows(t)[0]) for t in system.bond_tables])[1] is not None


def _write_table_section(fh, name: str, x, e, f, *, eq: float, note: str):
    fh.write(f"\n# {note}\n{name}\nN {len(x)} EQ {eq:.17g}\n\n")
    # repr() is the shortest string that reads back to the same float64
    fh.write(
        "\n".join(
            f"{i} {xi!r} {ei!r} {fi!r}"
            for i, xi, ei, fi in zip(
                range(1, len(x) + 1), x.tolist(), e.tolist(), f.tolist(), strict=True
            )
        )
    )
    fh.write("\n")


def write_bond_table(path: Path, system: System) -> dict:
    """Write both bond kinds' tables (sections BULK, STIFF); return the table lengths."""
    lengths = {}
    with open(path, "w") as fh:
        fh.write("# chainshape.sim mesh bonds (S22): r (L), E (E), -dE/dr (E/L)\n")
        rows = [bond_table_rows(t) for t in system.bond_tables]
        n_common, refine = _common_length([len(r[0]) for r in rows])
        for kind, name in enumerate(BOND_TABLE_NAMES):
            # LAMMPS re-samples every file onto N equally spaced nodes: refining each table
            # (on its linear interpolant) to the common N keeps our nodes and our interpolation
            if refine is None:
                r, e, f = _resample(*rows[kind], n_common)
            else:
                r, e, f = _refine(*rows[kind], refine[kind])
            p = system.bond_params[kind]
            clipped = " (clipped at r >= 0)" if p[2] < 0 else ""
            note = f"K={p[0]:.17g} r0={p[1]:.17g} r_min={p[2]:.17g} r_max={p[3]:.17g}{clipped}"
            _write_table_section(fh, name, r, e, f, eq=p[1], note=note)
            lengths[name] = len(r)
    return lengths


def write_angle_table(path: Path, system: System) -> int:
    """Write the mesh angle table (section MESH_ANGLE); return its length."""
    th, e, f = angle_table_rows(system.angle_table)
    p = system.angle_params
    with open(path, "w") as fh:
        fh.write(
            "# chainshape.sim mesh angles (S22 form): theta (deg), E (E), -dE/dtheta (E/deg)\n"
        )
        note = f"K={p[0]:.17g} theta0={p[1]:.17g} rad, limits {p[2]:.17g}..{p[3]:.17g} rad"
        _write_table_section(fh, ANGLE_TABLE_NAME, th, e, f, eq=math.degrees(p[1]), note=note)
    return len(th)


# --------------------------------------------------------------------------- data file


def atom_types(system: System) -> np.ndarray:
    """LAMMPS atom type of every site (1 free, 2 fixed, 3 outer body site, 4 particle centre)."""
    t = np.full(system.n_sites, ATOM_TYPE_FREE, dtype=np.int64)
    t[system.site_type == FIXED] = ATOM_TYPE_FIXED
    t[system.site_type == VIRTUAL] = ATOM_TYPE_VIRTUAL
    if system.n_bodies:
        t[system.body_sites[:, 0]] = ATOM_TYPE_CENTRE
    return t


def dipole_vector(system: System, *, field_angle_rad=None, strength=None) -> np.ndarray:
    """LAMMPS dipole moment (3,) of every particle: ``sqrt(U0 d^3)`` along the field."""
    u0 = system.dipole_coupling * (
        system.extra.get("field_strength", 1.0) if strength is None else strength
    )
    fa = system.field_angle_rad if field_angle_rad is None else field_angle_rad
    mu = math.sqrt(max(u0, 0.0) * system.bead_diameter**3)
    return np.array([mu * math.cos(fa), mu * math.sin(fa), 0.0])


def write_data_file(path: Path, system: System, *, title: str = "chainshape.sim export"):
    """LAMMPS data file (``atom_style hybrid molecular dipole sphere``) of ``system``.

    Columns of the Atoms section: id type x y z molecule q mux muy muz diameter density; site s
    is atom s + 1, body b is molecule b + 1 (0: not in a body). Dipoles are written as zero (see
    the module docstring); diameter 0 makes ``density`` the mass.
    """
    n = system.n_sites
    pos = system.positions
    types = atom_types(system)
    mol = np.where(system.site_body >= 0, system.site_body + 1, 0)
    span = max(np.ptp(pos[:, 0]), np.ptp(pos[:, 1]), 1.0)
    lo = pos.min(axis=0) - 0.25 * span
    hi = pos.max(axis=0) + 0.25 * span
    with open(path, "w") as fh:
        fh.write(f"LAMMPS data file: {title}\n\n")
        fh.write(f"{n} atoms\n4 atom types\n")
        fh.write(f"{len(system.bonds)} bonds\n2 bond types\n")
        fh.write(f"{len(system.angles)} angles\n1 angle types\n\n")
        fh.write(f"{lo[0]:.17g} {hi[0]:.17g} xlo xhi\n{lo[1]:.17g} {hi[1]:.17g} ylo yhi\n")
        fh.write("-0.5 0.5 zlo zhi\n\nMasses\n\n")
        for t in range(1, 5):
            fh.write(f"{t} {system.site_mass:.17g}\n")
        fh.write("\nAtoms # hybrid\n\n")
        cols = np.zeros((n, 12))
        cols[:, 0] = np.arange(1, n + 1)
        cols[:, 1] = types
        cols[:, 2:4] = pos
        cols[:, 5] = mol
        cols[:, 11] = system.site_mass
        np.savetxt(
            fh,
            cols,
            fmt=["%d", "%d", "%.17g", "%.17g", "%g", "%d", "%g", "%g", "%g", "%g", "%g", "%.17g"],
        )
        v = np.where(system.site_type[:, None] == 0, system.velocities, 0.0)
        if np.any(v):
            # hybrid molecular dipole sphere: id vx vy vz wx wy wz
            fh.write("\nVelocities\n\n")
            vel = np.zeros((n, 7))
            vel[:, 0] = np.arange(1, n + 1)
            vel[:, 1:3] = v
            np.savetxt(fh, vel, fmt=["%d"] + ["%.17g"] * 6)
        fh.write("\nBonds\n\n")
        b = np.column_stack(
            [
                np.arange(1, len(system.bonds) + 1),
                system.bond_kind.astype(np.int64) + 1,
                system.bonds + 1,
            ]
        )
        np.savetxt(fh, b, fmt="%d")
        fh.write("\nAngles\n\n")
        a = np.column_stack(
            [
                np.arange(1, len(system.angles) + 1),
                np.ones(len(system.angles), np.int64),
                system.angles + 1,
            ]
        )
        np.savetxt(fh, a, fmt="%d")


def write_body_file(path: Path, system: System):
    """``fix rigid ... infile``: mass, centre of mass (= centre site) and inertia of each body."""
    nb = system.n_bodies
    with open(path, "w") as fh:
        fh.write(
            "# id masstotal xcm ycm zcm ixx iyy izz ixy ixz iyz vxcm vycm vzcm lx ly lz "
            "ixcm iycm izcm\n"
        )
        fh.write(f"{nb}\n")
        m, inertia = system.body_mass, system.body_inertia
        for b in range(nb):
            x, y = system.positions[system.body_sites[b, 0]]
            vx, vy = system.body_velocities[b]
            lz = inertia * system.body_angular_velocities[b]
            # a flat disc: Izz = I, Ixx = Iyy = I / 2 (only Izz acts in 2D)
            fh.write(
                f"{b + 1} {m:.17g} {x:.17g} {y:.17g} 0 {inertia / 2:.17g} {inertia / 2:.17g} "
                f"{inertia:.17g} 0 0 0 {vx:.17g} {vy:.17g} 0 0 0 {lz:.17g} 0 0 0\n"
            )


# --------------------------------------------------------------------------- input deck


def _dipole_cutoff(system: System) -> float:
    """A dipole cut-off longer than any distance two particles can reach (all pairs, as ours)."""
    pos = system.positions
    diag = float(np.hypot(np.ptp(pos[:, 0]), np.ptp(pos[:, 1])))
    return 2.0 * diag + 2.0 * system.bead_diameter


def _field_segments(config, n_steps: int, every: int, start_step: int = 0):
    """(first_step, n, angle_rad, strength) segments approximating the field schedule."""
    if not config.field_schedule:
        a, s = field_at_step(config, start_step)
        return [(start_step, n_steps, a, s)]
    segs = []
    step = start_step
    end = start_step + n_steps
    while step < end:
        n = min(every, end - step)
        a, s = field_at_step(config, step)
        segs.append((step, n, a, s))
        step += n
    return segs


def deck_parts(
    system: System,
    *,
    n_steps: int = 0,
    segments=None,
    energy_every: int = 100,
    seed: int | None = None,
    dump_every: int = 0,
    files: dict | None = None,
    thermostat: bool = True,
) -> tuple[list[str], list[tuple[list[str], int]], list[str]]:
    """The LAMMPS input script for ``system``, in parts: setup, run segments, final commands.

    Returns ``(setup_lines, [(segment_lines, n_steps), ...], final_lines)``; a segment's lines
    set the dipoles for its field, then it runs ``n_steps``.

    Parameters
    ----------
    system : System
    n_steps : int
        Steps to run (0: set up and evaluate only).
    segments : list of (first_step, n, field_angle_rad, strength), optional
        Run segments with their field (default: one segment with the system's field).
    energy_every : int
        Steps between lines of ``energies.lammps.txt``.
    seed : int, optional
        Thermostat seed (LAMMPS needs 1 <= seed <= 9e8; default derived from ``system.seed``).
    dump_every : int
        Steps between frames of ``trajectory.lammpstrj`` (0: none).
    files : dict
        Names of the data, body and table files.
    thermostat : bool
        False leaves out both Langevin thermostats (their setup adds random forces: an
        evaluation of the conservative forces must not have them).
    """
    files = files or {}
    data = files.get("data", "system.data")
    bodies = files.get("bodies", "bodies.txt")
    btab = files.get("bond_table", "bonds.table")
    atab = files.get("angle_table", "angles.table")
    nbond = bond_table_length(system)
    nangle = 2 * system.angle_table.n_points + 1
    if seed is None:
        seed = 1 + (int(system.seed) * 2654435761) % _MAX_SEED
    seed_mesh, seed_body = seed, 1 + (seed * 7 + 12345) % _MAX_SEED
    nb = system.n_bodies
    rc_wca = 2.0 ** (1.0 / 6.0) * system.wca_sigma
    rc_dip = _dipole_cutoff(system)
    thermo_on = thermostat and system.gamma > 0
    damp_site = system.site_mass / system.gamma if thermo_on else None
    damp_body = system.body_mass / system.gamma if thermo_on else None
    a = system.lattice_constant
    # ghost atoms for the bonded terms: an angle spans two bonds (~2.5 a at most in practice);
    # LAMMPS stops with "Bond/Angle atoms missing" if a term ever reaches further
    comm_cut = 6.0 * a
    if segments is None:
        segments = [
            (system.step, n_steps, system.field_angle_rad, system.extra.get("field_strength", 1.0))
        ]
    L = []
    w = L.append
    w("# chainshape.sim model (SI 4) exported for LAMMPS; units: L, E = kT, M (see header of")
    w("# chainshape/sim/lammps.py for every modelling choice and LAMMPS quirk)")
    w("# needs the LAMMPS packages " + "; ".join(f"{k} ({v})" for k, v in LAMMPS_PACKAGES.items()))
    w("# and OPENMP for -sf omp")
    w("units lj")
    w("dimension 2")
    w("boundary s s p")
    w("atom_style hybrid molecular dipole sphere")
    w("atom_modify map array")
    w(f"read_data {data}")
    w(f"group centres type {ATOM_TYPE_CENTRE}")
    # LAMMPS warns "N of M force values in table are inconsistent with -dE/dr": its check wants
    # each node's force between the secant slopes of E to its neighbours. Our model interpolates
    # E and F linearly and independently (as LAMMPS does), and the refined nodes that make the
    # table exact lie on E's secant with F interpolated, so they are flagged; expected, harmless
    w("# expected warnings: 'force values in table are inconsistent with -dE/dr' (the table's")
    w("# refined nodes interpolate E and F independently and linearly, as the model does) and")
    w("# 'per-type and per-atom masses' (only the per-atom masses of the data file are used)")
    w(f"bond_style table linear {nbond}")
    for k, name in enumerate(BOND_TABLE_NAMES):
        w(f"bond_coeff {k + 1} {btab} {name}")
    w(f"angle_style table linear {nangle}")
    w(f"angle_coeff 1 {atab} {ANGLE_TABLE_NAME}")
    w("special_bonds lj/coul 1.0 1.0 1.0")
    # the mesh sites get a do-nothing pair style with a cut-off of a: without one, "neighbor
    # multi" bins them at half its skin, and each neighbour build of the 601 x 301 mesh took
    # ~1 min; with it the builds take ~0.1 s
    w(f"pair_style hybrid lj/cut/dipole/cut {rc_wca:.17g} {rc_dip:.17g} zero {a:.17g}")
    w("pair_coeff * * none")
    w(f"pair_coeff 1*{ATOM_TYPE_CENTRE - 1} 1*{ATOM_TYPE_CENTRE - 1} zero")
    w(
        f"pair_coeff {ATOM_TYPE_CENTRE} {ATOM_TYPE_CENTRE} lj/cut/dipole/cut "
        f"{system.wca_epsilon:.17g} {system.wca_sigma:.17g} {rc_wca:.17g} {rc_dip:.17g}"
    )
    w("pair_modify shift yes")
    # per-collection bins: mesh sites in bins of ~a, the few particle centres in large ones;
    # skin 2a: mesh sites vibrate ~0.1a about their places, so rebuilds are rare
    w(f"neighbor {2.0 * a:.17g} multi")
    w(
        f"neigh_modify delay 0 every 1 check yes collection/type 2 1*{ATOM_TYPE_CENTRE - 1} "
        f"{ATOM_TYPE_CENTRE}"
    )
    w(f"comm_modify mode multi cutoff/multi * {comm_cut:.17g}")
    w(f"group free type {ATOM_TYPE_FREE}")
    w(f"group fixedsites type {ATOM_TYPE_FIXED}")
    w(f"group bodysites type {ATOM_TYPE_CENTRE} {ATOM_TYPE_VIRTUAL}")
    w(f"timestep {system.dt:.17g}")
    w(f"reset_timestep {int(segments[0][0]) if segments else int(system.step)}")
    w("fix mesh free nve")
    if damp_site is not None:
        w(
            f"fix meshbath free langevin {system.kT:.17g} {system.kT:.17g} {damp_site:.17g} "
            f"{seed_mesh}"
        )
    if nb:
        lang = (
            f" langevin {system.kT:.17g} {system.kT:.17g} {damp_body:.17g} {seed_body}"
            if damp_body is not None
            else ""
        )
        w(f"fix bodies bodysites rigid molecule infile {bodies} reinit no{lang}")
    w("fix flat all enforce2d")
    # kinetic energy: free sites with their masses, bodies with theirs (thermo's ke would count
    # the body sites' own masses instead)
    w("compute ke_free free ke")
    if nb:
        w("compute ke_bodies bodysites ke/rigid bodies")
        w("variable e_kin equal c_ke_free+c_ke_bodies")
    else:
        w("variable e_kin equal c_ke_free")
    w("variable e_bond equal ebond")
    w("variable e_angle equal eangle")
    w("variable e_wca equal evdwl")
    w("variable e_dipole equal ecoul")
    w("variable t equal step")
    w("thermo_style custom step pe ebond eangle ecoul evdwl v_e_kin")
    w("thermo_modify norm no flush yes")  # units lj would divide energies by the atom count
    w(f"thermo {max(1, int(energy_every))}")
    # the first setup happens with mu = 0: the bodies are then point-particle bodies, whose
    # dipoles fix rigid never turns and whose dipole torque it never applies (module docstring)
    w("run 0 post no")
    setup = list(L)
    outputs = [
        f"fix energies all print {max(1, int(energy_every))} "
        '"${t} ${e_bond} ${e_angle} ${e_dipole} ${e_wca} ${e_kin}" '
        'file energies.lammps.txt screen no title "step E_bond E_angle E_dipole E_wca '
        'E_kinetic"'
    ]
    if dump_every > 0:
        outputs += [
            f"dump traj all custom {int(dump_every)} trajectory.lammpstrj id x y vx vy",
            "dump_modify traj sort id",
        ]
    runs = []
    for k, (_step0, n, ang, strength) in enumerate(segments):
        seg = []
        if nb:
            mu = dipole_vector(system, field_angle_rad=ang, strength=strength)
            seg.append(f"set type {ATOM_TYPE_CENTRE} dipole {mu[0]:.17g} {mu[1]:.17g} 0.0")
        if k == 0 and n_steps > 0:
            seg += outputs  # after the dipoles are set: fix print also writes the first step
        runs.append((seg, int(n)))
    final = []
    if n_steps > 0:
        final.append("write_dump all custom final.lammpstrj id x y vx vy modify sort id")
    return setup, runs, final


def _piecewise(x: str, steps, values, *, linear: bool) -> str:
    """A LAMMPS equal-style expression of ``x`` equal to ``np.interp(x, steps, values)``
    (``linear``) or to the last value whose step is <= x (a step schedule)."""
    pts = [(float(t), float(v)) for t, v in zip(steps, values, strict=True)]
    expr = f"{pts[-1][1]!r}"
    for (t0, v0), (t1, v1) in reversed(list(zip(pts[:-1], pts[1:], strict=True))):
        if t1 <= t0:
            continue  # two points at one step: the later one holds from there on
        piece = f"{v0!r}+({v1 - v0!r})*({x}-{t0!r})/{t1 - t0!r}" if linear else f"{v0!r}"
        expr = f"ternary({x}<{t1!r},{piece},{expr})"
    return f"ternary({x}<={pts[0][0]!r},{pts[0][1]!r},{expr})"


def field_loop_lines(system: System, config, *, start_step: int, n_steps: int, every: int):
    """Deck lines that run ``n_steps`` in segments of ``every`` steps in a LAMMPS loop, setting
    the dipoles at each segment's first step from the field schedule (written as equal-style
    variables of the step, :func:`_piecewise`), as :func:`_field_segments` unrolled would."""
    sched = config.field_schedule
    steps = [p["step"] for p in sched]
    linear = config.field_interpolation == "linear"
    ang = [p.get("angle_deg", config.field_angle_deg) for p in sched]
    stren = [p.get("strength", 1.0) for p in sched]
    end = start_step + n_steps
    n_seg = -(-n_steps // every)
    u0d3 = system.dipole_coupling * system.bead_diameter**3
    return [
        f"# field schedule: {n_seg} segments of {every} steps; the dipoles (sqrt(U0 d^3) along",
        "# the field) are set from the schedule at each segment's first step",
        f"variable fseg loop {n_seg}",
        "label field_segment",
        f"variable fstep equal {start_step}+(${{fseg}}-1)*{every}",
        f"variable fn equal ternary({end}-v_fstep<{every},{end}-v_fstep,{every})",
        f"variable fang equal {_piecewise('v_fstep', steps, ang, linear=linear)}",
        f"variable fstr equal {_piecewise('v_fstep', steps, stren, linear=linear)}",
        f"variable mux equal sqrt({u0d3!r}*v_fstr)*cos(v_fang*PI/180.0)",
        f"variable muy equal sqrt({u0d3!r}*v_fstr)*sin(v_fang*PI/180.0)",
        f"set type {ATOM_TYPE_CENTRE} dipole ${{mux}} ${{muy}} 0.0",
        'print "field segment from step ${fstep}: angle ${fang} deg, strength ${fstr}"',
        "run ${fn}",
        "next fseg",
        "jump SELF field_segment",
    ]


def input_deck(
    system: System, *, config=None, field_update_every: int = 100, n_steps: int = 0, **kwargs
) -> str:
    """The LAMMPS input script for ``system`` (arguments as :func:`deck_parts`).

    With a ``config`` that has a field schedule (and particles), the run is a LAMMPS loop over
    segments of ``field_update_every`` steps (:func:`field_loop_lines`), not one ``run`` line per
    segment.
    """
    kwargs.pop("segments", None)
    loop = bool(config is not None and config.field_schedule and system.n_bodies and n_steps > 0)
    segments = None
    if config is not None and not loop:
        segments = _field_segments(config, n_steps, max(1, int(field_update_every)), system.step)
    setup, runs, final = deck_parts(system, n_steps=n_steps, segments=segments, **kwargs)
    lines = list(setup)
    if loop:
        outputs = [ln for ln in runs[0][0] if not ln.startswith("set type")]
        lines += outputs + field_loop_lines(
            system,
            config,
            start_step=int(system.step),
            n_steps=int(n_steps),
            every=max(1, int(field_update_every)),
        )
    else:
        for seg, n in runs:
            lines += seg + [f"run {n}"]
    lines += final
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- export


@dataclass(frozen=True)
class LammpsExport:
    """Files of a LAMMPS export (all in ``directory``)."""

    directory: Path
    input_file: Path
    data_file: Path
    body_file: Path
    bond_table: Path
    angle_table: Path
    notes: tuple = ()
    parameters: dict = field(default_factory=dict)
    packages: tuple = tuple(LAMMPS_PACKAGES)  #: LAMMPS packages the deck needs


def _export_notes(system: System) -> list[str]:
    notes = []
    if system.bond_params[1][2] < 0:
        notes.append(
            f"stiff-layer bond table clipped at r >= 0 (r_min = {system.bond_params[1][2]:g} L "
            "cannot be tabulated in LAMMPS)"
        )
    if system.n_bodies and not math.isclose(system.body_mass, system.body_inertia):
        notes.append(
            "fix rigid langevin uses one period M/gamma: the rotational friction is "
            f"gamma * I / M = {system.gamma * system.body_inertia / system.body_mass:g} E tau, "
            f"not gamma = {system.gamma:g}"
        )
    if not bond_tables_exact(system):
        notes.append(
            f"table_points = {system.bond_tables[0].n_points}: the bulk and clipped stiff bond "
            "tables have no common LAMMPS length, so both are re-sampled on a 2x finer grid "
            "(agrees with ours to ~1e-9 relative; use 10^k points for an exact export)"
        )
    if system.potential_form == "analytic":
        notes.append("potential_form 'analytic': LAMMPS uses the tables (linear interpolation)")
    return notes


def write_lammps_files(
    system: System,
    directory: Path,
    *,
    config=None,
    n_steps: int = 0,
    energy_every: int = 100,
    field_update_every: int = 100,
    dump_every: int = 0,
    input_name: str = "in.chainshape",
    thermostat: bool = True,
    seed: int | None = None,
) -> LammpsExport:
    """Write data file, body file, tables and input deck of ``system`` into ``directory``.

    Raises
    ------
    InputError
        A model knob LAMMPS cannot express: the per-triangle area term (``area_K > 0``; no
        standard LAMMPS style is a three-body area potential). The other knobs are expressed:
        larger rigid bodies (``sites_per_diameter``), stiff-layer shells (bond types) and the
        WCA eps relative to U0 (its value).
    """
    if system.area_K > 0.0:
        raise InputError(
            f"area_K = {system.area_K:g}: the per-triangle area term has no LAMMPS equivalent",
            key="area_K",
            expected="area_K = 0 for --engine lammps / export-lammps (or the native engine)",
        )
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    files = {
        "data": "system.data",
        "bodies": "bodies.txt",
        "bond_table": "bonds.table",
        "angle_table": "angles.table",
    }
    write_data_file(directory / files["data"], system)
    write_body_file(directory / files["bodies"], system)
    lengths = write_bond_table(directory / files["bond_table"], system)
    n_angle = write_angle_table(directory / files["angle_table"], system)
    deck = input_deck(
        system,
        config=config,
        field_update_every=field_update_every,
        n_steps=n_steps,
        seed=seed,
        energy_every=energy_every,
        dump_every=dump_every,
        files=files,
        thermostat=thermostat,
    )
    (directory / input_name).write_text(deck)
    params = {
        "n_sites": system.n_sites,
        "n_bonds": int(len(system.bonds)),
        "n_angles": int(len(system.angles)),
        "n_bodies": system.n_bodies,
        "n_steps": int(n_steps),
        "bond_table_points": lengths,
        "angle_table_points": n_angle,
        "dipole_moment_lj": float(np.hypot(*dipole_vector(system)[:2])),
        "dipole_cutoff_L": _dipole_cutoff(system),
        "field_update_every_steps": int(field_update_every),
    }
    return LammpsExport(
        directory=directory,
        input_file=directory / input_name,
        data_file=directory / files["data"],
        body_file=directory / files["bodies"],
        bond_table=directory / files["bond_table"],
        angle_table=directory / files["angle_table"],
        notes=tuple(_export_notes(system)),
        parameters=params,
    )


def export_lammps(
    config, out_dir, *, n_steps: int | None = None, field_update_every: int = 100
) -> LammpsExport:
    """The LAMMPS data file, tables, deck and README of a config, written into ``out_dir``.

    ``chainshape sim export-lammps`` calls it inside its staging folder and adds record.json.

    Parameters
    ----------
    config : SimConfig or path
    out_dir : path
        Receives ``in.chainshape``, ``system.data``, ``bodies.txt``, ``bonds.table``,
        ``angles.table`` and ``README.txt``.
    n_steps : int, optional
        Steps the deck runs (default ``config.n_steps``).
    field_update_every : int
        Steps between re-settings of the dipoles when the config has a field schedule.
    """
    if not hasattr(config, "nx"):
        config = load_config(config)
    system = build_system(config)
    n = int(config.n_steps if n_steps is None else n_steps)
    exp = write_lammps_files(
        system,
        Path(out_dir),
        config=config,
        n_steps=n,
        energy_every=config.energy_every,
        field_update_every=field_update_every,
        dump_every=config.trajectory_every,
    )
    (Path(out_dir) / "README.txt").write_text(_readme(exp))
    return exp


def _readme(exp: LammpsExport) -> str:
    lines = [
        "chainshape.sim model exported for LAMMPS (see chainshape/sim/lammps.py for the model).",
        "",
        "Serial:       lmp -in in.chainshape",
        "2 MPI ranks:  mpiexec -n 2 lmp -in in.chainshape",
        "2 threads:    lmp -sf omp -pk omp 2 -in in.chainshape",
        "With the PyPI wheel (pip install 'lammps[mpi]') set LD_LIBRARY_PATH=$VIRTUAL_ENV/lib and",
        "use $VIRTUAL_ENV/bin/mpiexec with the lmp executable inside the lammps package folder.",
        "",
        "Outputs: energies.lammps.txt (step bond_E angle_E dipole_E wca_E kinetic_E, in kT),",
        "final.lammpstrj (id type x y vx vy; type 4 = particle centres), log.lammps.",
        "",
        "LAMMPS packages needed: "
        + "; ".join(f"{k} ({v})" for k, v in LAMMPS_PACKAGES.items())
        + "; OPENMP for -sf omp.",
        "Expected LAMMPS warnings: 'N of M force values in table are inconsistent with -dE/dr'",
        "(the refined table nodes interpolate E and F independently and linearly, exactly as the",
        "model does; LAMMPS's secant test flags them) and 'per-type and per-atom masses'.",
    ]
    if exp.notes:
        lines += ["", "Notes:"] + [f"- {n}" for n in exp.notes]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- evaluation


@dataclass
class LammpsEvaluation:
    """Energies and forces of one configuration as LAMMPS computes them.

    Attributes
    ----------
    energies : dict of str -> float, E
        ``bond``, ``angle``, ``dipole``, ``wca`` (LAMMPS's ebond, eangle, ecoul, evdwl).
    atom_forces : (n_sites, 2) ndarray, E/L
        Per-site forces before the rigid-body reduction: mesh forces on every site, plus the
        dipole and WCA forces on the particle centres.
    body_forces : (n_bodies, 2) ndarray, E/L
        ``fix rigid``'s total force on each body.
    body_torques : (n_bodies,) ndarray, E
        ``fix rigid``'s torque about each body's centre of mass (= centre site).
    version : int
        LAMMPS version (YYYYMMDD).
    dipoles : (n_bodies, 2) ndarray
        The particle centres' dipole moments (LAMMPS units, sqrt(U0 d^3)).
    final : System or None
        After ``n_steps > 0``: a copy of the system in LAMMPS's final state.
    """

    energies: dict
    atom_forces: np.ndarray
    body_forces: np.ndarray
    body_torques: np.ndarray
    version: int
    dipoles: np.ndarray
    final: System | None = None


def evaluate_lammps(
    system: System, *, n_steps: int = 0, omp_threads: int = 1, keep_dir=None
) -> LammpsEvaluation:
    """Energies and forces of ``system``'s configuration computed by LAMMPS (in process).

    Parameters
    ----------
    system : System
        Its ``positions`` (virtual sites included, as given) define the configuration; the
        bodies' centres of mass are their centre sites.
    n_steps : int
        0: evaluate the given configuration (no thermostat). > 0: run that many Langevin steps
        first and report the final state (``final``) and its forces.
    omp_threads : int
        OpenMP threads (``-sf omp``) for the evaluation.
    keep_dir : path, optional
        Write the LAMMPS files there (default: a temporary folder, removed afterwards).
    """
    lammps = load_lammps()
    tmp = None
    if keep_dir is None:
        tmp = tempfile.mkdtemp(prefix="chainshape-lammps-")
        work = Path(tmp)
    else:
        work = Path(keep_dir)
    try:
        exp = write_lammps_files(system, work, n_steps=n_steps, thermostat=n_steps > 0)
        args = ["-log", "none", "-screen", "none", "-nocite"]
        if omp_threads > 1:
            args += ["-sf", "omp", "-pk", "omp", str(int(omp_threads))]
        lmp = lammps.lammps(cmdargs=args)
        try:
            cwd = os.getcwd()
            os.chdir(work)
            try:
                lmp.file(exp.input_file.name)
            finally:
                os.chdir(cwd)
            energies = {
                "bond": float(lmp.get_thermo("ebond")),
                "angle": float(lmp.get_thermo("eangle")),
                "dipole": float(lmp.get_thermo("ecoul")),
                "wca": float(lmp.get_thermo("evdwl")),
            }
            nlocal = lmp.extract_global("nlocal")
            ids = np.array(lmp.numpy.extract_atom("id")[:nlocal], dtype=np.int64)
            f = np.array(lmp.numpy.extract_atom("f")[:nlocal, :2], dtype=np.float64)
            forces = np.zeros((system.n_sites, 2))
            forces[ids - 1] = f
            nb = system.n_bodies
            bf = np.zeros((nb, 2))
            bt = np.zeros(nb)
            if nb:
                glob, arr = lammps.LMP_STYLE_GLOBAL, lammps.LMP_TYPE_ARRAY
                for b in range(nb):
                    bf[b, 0] = lmp.extract_fix("bodies", glob, arr, b, 6)
                    bf[b, 1] = lmp.extract_fix("bodies", glob, arr, b, 7)
                    bt[b] = lmp.extract_fix("bodies", glob, arr, b, 11)
            version = int(lmp.version())
            mu = np.array(lmp.numpy.extract_atom("mu")[:nlocal, :2], dtype=np.float64)
            dip = np.zeros((system.n_sites, 2))
            dip[ids - 1] = mu
            dipoles = dip[system.body_sites[:, 0]] if nb else np.zeros((0, 2))
            final = None
            if n_steps > 0:
                final = state_from_lammps(
                    system.copy(),
                    ids,
                    lmp.numpy.extract_atom("x")[:nlocal],
                    lmp.numpy.extract_atom("v")[:nlocal],
                    step=int(lmp.get_thermo("step")),
                )
        finally:
            lmp.close()
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    return LammpsEvaluation(
        energies=energies,
        atom_forces=forces,
        body_forces=bf,
        body_torques=bt,
        version=version,
        dipoles=dipoles,
        final=final,
    )


def reference_atom_forces(system: System, ef: EnergyForces) -> np.ndarray:
    """Our per-site forces in LAMMPS's form: mesh forces, plus the pair forces on the centres.

    ``ef`` is :func:`~chainshape.sim.system.compute_energy_forces` of ``system``; the pair
    (dipole + WCA) force of body b is its total force minus its sites' mesh forces.
    """
    out = ef.site_forces.copy()
    if system.n_bodies:
        pair = ef.body_forces - ef.site_forces[system.body_sites].sum(axis=1)
        out[system.body_sites[:, 0]] += pair
    return out


# --------------------------------------------------------------------------- runs


def state_from_lammps(system: System, ids, x, v, *, step: int) -> System:
    """Set ``system``'s dynamical state in place from LAMMPS per-atom arrays; return it.

    Parameters
    ----------
    ids : (n,) int, x : (n, >=2), v : (n, >=2)
        Atom ids (site + 1), positions (L) and velocities (L/tau) as LAMMPS holds them.
    step : int

    Notes
    -----
    LAMMPS's velocities are full-step velocities (ours are half-step ones); the bodies' velocity
    is the centre site's, the angular velocity is recovered from the ring sites' relative
    velocities, the orientation from their positions (continued from the previous value).
    """
    ids = np.asarray(ids, dtype=np.int64)
    pos = np.array(system.positions)
    vel = np.zeros_like(pos)
    pos[ids - 1] = np.asarray(x)[:, :2]
    vel[ids - 1] = np.asarray(v)[:, :2]
    system.positions[:] = pos
    system.velocities[:] = np.where((system.site_type == 0)[:, None], vel, 0.0)
    if system.n_bodies:
        c = system.body_sites[:, 0]
        ring = system.body_sites[:, 1:]
        system.body_positions[:] = pos[c]
        system.body_velocities[:] = vel[c]
        r = pos[ring] - pos[c][:, None, :]
        off = system.body_offsets[:, 1:]
        cross = off[..., 0] * r[..., 1] - off[..., 1] * r[..., 0]
        dot = np.sum(off * r, axis=-1)
        phi = np.angle(np.sum(np.exp(1j * np.arctan2(cross, dot)), axis=1))
        prev = system.body_orientations
        system.body_orientations[:] = prev + (phi - prev + np.pi) % (2 * np.pi) - np.pi
        dv = vel[ring] - vel[c][:, None, :]
        w = (r[..., 0] * dv[..., 1] - r[..., 1] * dv[..., 0]) / np.sum(r * r, axis=-1)
        system.body_angular_velocities[:] = w.mean(axis=1)
    system.step = int(step)
    return system


def read_lammps_dump(path):
    """Frames of a LAMMPS text dump with columns ``id x y vx vy``: yields (step, (n, 5) array)."""
    with open(path) as fh:
        while True:
            line = fh.readline()
            if not line:
                return
            if not line.startswith("ITEM: TIMESTEP"):
                continue
            step = int(fh.readline())
            fh.readline()
            n = int(fh.readline())
            for _ in range(4):
                fh.readline()
            hdr = fh.readline().split()[2:]
            rows = np.loadtxt([fh.readline() for _ in range(n)], ndmin=2)
            cols = [hdr.index(k) for k in ("id", "x", "y", "vx", "vy")]
            yield step, rows[:, cols]


def read_lammps_energies(path, system: System, config) -> list[dict]:
    """Rows of ``energies.lammps.txt`` in :data:`chainshape.sim.frame.ENERGY_COLUMNS` form."""
    rows = []
    if not Path(path).exists():
        return rows
    data = np.loadtxt(path, skiprows=1, ndmin=2)
    n_dof = int(2 * np.sum(system.site_type == 0) + 3 * system.n_bodies)
    seen = set()
    for step, eb, ea, ed, ew, ek in data:
        step = int(round(step))
        if step in seen:
            continue
        seen.add(step)
        a, st = field_at_step(config, step)
        rows.append(
            {
                "step": step,
                "time_tau": step * system.dt,
                "E_bond": eb,
                "E_angle": ea,
                "E_dipole": ed,
                "E_wca": ew,
                "E_area": 0.0,
                "E_kinetic": ek,
                "E_total": eb + ea + ed + ew + ek,
                "temperature_kT": 2.0 * ek / n_dof if n_dof else math.nan,
                "field_angle_deg": math.degrees(a),
                "field_strength": st,
            }
        )
    return rows


def run_lammps(
    config,
    out_dir,
    *,
    resume: bool = False,
    n_steps: int | None = None,
    mpi_ranks: int = 1,
    omp_threads: int = 1,
    progress: bool = True,
    make_plots: bool = True,
    field_update_every: int = 100,
    lammps_cmd: str | None = None,
    mpi_cmd: str | None = None,
    author: str | None = None,
    _interrupt_after_steps: int | None = None,
):
    """``chainshape sim run --engine lammps``: run ``config`` in LAMMPS, write our outputs.

    The outputs are those of :func:`chainshape.sim.run.run_simulation` (``trajectory.h5``,
    ``final_state.h5``, ``energies.csv``, ``contours.csv``, ``chains.csv``, plots,
    ``record.json``, ``checkpoint.npz``) plus ``lammps/`` (the input deck, ``log.lammps``,
    ``energies.lammps.txt``).

    Parameters
    ----------
    config : SimConfig
    out_dir : path
    resume : bool
        Continue from ``out_dir/checkpoint.npz`` (serial runs only). The LAMMPS thermostat's
        random stream restarts with a new seed: the continuation is statistically, not bit for
        bit, the uninterrupted run.
    n_steps : int, optional
        Overrides ``config.n_steps``.
    mpi_ranks : int
        > 1 runs the deck with ``mpiexec -n mpi_ranks lmp`` in a subprocess (no checkpoints,
        no resume); 1 runs in this process through the ``lammps`` module, in chunks (progress,
        checkpoints every ``checkpoint_every`` steps, Ctrl-C writes a checkpoint).
    omp_threads : int
        OpenMP threads per rank (``-sf omp -pk omp N``).
    field_update_every : int
        Steps between re-settings of the dipoles under a field schedule (LAMMPS keeps the field
        constant within a segment; ours changes it every step).
    lammps_cmd, mpi_cmd : str, optional
        The site's LAMMPS executable and MPI launcher (default ``$SOFTGEL_LAMMPS_CMD`` and
        ``$SOFTGEL_MPI_CMD``; see :func:`lammps_command`). Either one runs the deck in a
        subprocess, as ``mpi_ranks > 1`` does (no checkpoints, no resume).
    author : str, optional
        The H5MD files' author (default the login name).

    Raises
    ------
    InputError
        LAMMPS not installed (with the install command), a bad config or time step (checked by
        :func:`chainshape.sim.run.prepare_run`, as for the native engine), or a bad resume.
    SimulationError
        LAMMPS stopped (its message, e.g. "Bond length > table outer cutoff"); its log stays
        in ``out_dir/lammps.partial``.
    """
    lammps_cmd = lammps_cmd or os.environ.get(LAMMPS_CMD_ENV) or None
    mpi_cmd = mpi_cmd or os.environ.get(MPI_CMD_ENV) or None
    mpi_ranks, omp_threads = int(mpi_ranks), int(omp_threads)
    # a site binary or launcher, or several ranks: the deck runs in a subprocess
    external = mpi_ranks > 1 or bool(lammps_cmd) or bool(mpi_cmd)
    lammps = None
    if not lammps_cmd:
        try:
            lammps = load_lammps()
        except LammpsUnavailableError as exc:
            raise InputError(
                f"the LAMMPS engine: {exc}",
                key="engine",
                expected="an installed lammps module, a LAMMPS executable (lammps_cmd or "
                f"${LAMMPS_CMD_ENV}), or the native engine",
            ) from None
    if mpi_ranks < 1 or omp_threads < 1:
        raise InputError(
            f"mpi_ranks={mpi_ranks}, omp_threads={omp_threads}",
            key="mpi_ranks",
            expected="integers >= 1",
        )
    if resume and external:
        raise InputError(
            "resume is supported for LAMMPS runs in this process only (one rank, the lammps "
            "module)",
            key="resume",
            expected="mpi_ranks 1 and no lammps_cmd / mpi_cmd with resume",
        )
    config, system, ts, warn_list = prepare_run(config, n_steps=n_steps, out_dir=out_dir)
    out = Path(out_dir)
    cfg_dict = config.to_dict()
    ckpt_path = out / CHECKPOINT
    traj_path = out / PARTIAL_TRAJ
    writer, energy_rows = start_trajectory(
        out, system, config, cfg_dict, resume=resume, author=author
    )
    a0, s0 = field_at_step(config, system.step)
    system.field_angle_rad, system.extra["field_strength"] = a0, s0
    total = config.n_steps
    start_step = system.step
    remaining = max(0, total - start_step)
    work = out / "lammps.partial"
    if work.exists():
        shutil.rmtree(work)
    seed = 1 + (int(config.seed) * 2654435761 + 97 * start_step) % _MAX_SEED
    dump_every = config.trajectory_every if external else 0
    exp = write_lammps_files(
        system,
        work,
        config=config,
        n_steps=remaining,
        energy_every=config.energy_every or 100,
        field_update_every=field_update_every,
        dump_every=dump_every,
        seed=seed,
    )
    warn_list += list(exp.notes)
    if config.field_schedule:
        warn_list.append(
            f"field schedule applied in steps of {field_update_every} steps "
            "(LAMMPS re-sets the dipoles between run segments)"
        )
    setup, runs, final = deck_parts(
        system,
        n_steps=remaining,
        segments=_field_segments(config, remaining, max(1, field_update_every), start_step),
        energy_every=config.energy_every or 100,
        seed=seed,
        dump_every=dump_every,
    )
    omp_args = ["-sf", "omp", "-pk", "omp", str(omp_threads)] if omp_threads > 1 else []
    t_start = time.perf_counter()
    launch: list[str] = []

    def checkpoint():
        rows = energy_rows + read_lammps_energies(work / "energies.lammps.txt", system, config)
        save_checkpoint(ckpt_path, system, config_dict=cfg_dict, extra={"energy_rows": rows})

    if external:
        if config.checkpoint_every:
            warn_list.append(
                "no checkpoints in a LAMMPS subprocess run (MPI ranks or a site executable); "
                "run in this process (one rank, the lammps module) to checkpoint"
            )
        argv, env = lammps_command(mpi_ranks=mpi_ranks, lammps_cmd=lammps_cmd, mpi_cmd=mpi_cmd)
        launch = list(argv)
        argv += ["-in", exp.input_file.name, "-log", "log.lammps", "-nocite", *omp_args]
        env["OMP_NUM_THREADS"] = str(omp_threads)
        tail: list[str] = []
        step = start_step
        with (
            subprocess.Popen(
                argv, cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
            ) as proc,
            _Interrupt() as intr,
        ):
            try:
                for line in proc.stdout:
                    tail = (tail + [line.rstrip()])[-20:]
                    if re.match(r"^\s*\d+\s+[-\d.eE+]", line):
                        step = int(line.split()[0])
                        if progress:
                            print_progress(
                                step, total, start_step, t_start, system.n_sites, engine="lammps"
                            )
                    if intr.hit:  # SIGINT / SIGTERM: stop LAMMPS too (it writes no checkpoint)
                        raise RunInterrupted(intr.signum, step=step)
                rc = proc.wait()
            except KeyboardInterrupt:
                proc.terminate()
                proc.wait()
                writer.close()
                raise
        if rc != 0:
            err = next((t for t in reversed(tail) if "ERROR" in t), tail[-1] if tail else "")
            exc = SimulationError(
                f"LAMMPS ({' '.join(launch)}) failed: {err} (log: {work / 'log.lammps'})",
                step=start_step,
                quantity="lammps",
            )
            record_failure(out, exc, writer)
            raise exc
        frames = list(read_lammps_dump(work / "trajectory.lammpstrj")) if dump_every else []
        for step, arr in frames:
            if step >= total or step <= start_step:
                continue
            state_from_lammps(system, arr[:, 0], arr[:, 1:3], arr[:, 3:5], step=step)
            a, st = field_at_step(config, step)
            system.field_angle_rad, system.extra["field_strength"] = a, st
            writer.append(system)
        step, arr = next(iter(read_lammps_dump(work / "final.lammpstrj")))
        state_from_lammps(system, arr[:, 0], arr[:, 1:3], arr[:, 3:5], step=step)
    else:
        cwd = os.getcwd()
        lmp = None
        try:
            os.chdir(work)
            lmp = lammps.lammps(
                cmdargs=[
                    "-log",
                    str(work.resolve() / "log.lammps"),
                    "-screen",
                    "none",
                    "-nocite",
                    *omp_args,
                ]
            )
            lmp.commands_list(setup)

            def sync():
                nlocal = lmp.extract_global("nlocal")
                state_from_lammps(
                    system,
                    lmp.numpy.extract_atom("id")[:nlocal],
                    lmp.numpy.extract_atom("x")[:nlocal],
                    lmp.numpy.extract_atom("v")[:nlocal],
                    step=int(lmp.get_thermo("step")),
                )

            chunk_cap = 50
            with _Interrupt() as intr:
                for seg, n in runs:
                    lmp.commands_list(seg)
                    left = n
                    pre = "yes"  # the first chunk of a segment sets up (new fixes, dipoles)
                    while left > 0:
                        step = system.step
                        bounds = [step + left]
                        for every in (config.trajectory_every, config.checkpoint_every):
                            if every:
                                bounds.append((step // every + 1) * every)
                        k = min(min(bounds) - step, chunk_cap)
                        if _interrupt_after_steps is not None:
                            k = min(k, max(1, start_step + _interrupt_after_steps - step))
                        t0 = time.perf_counter()
                        try:
                            lmp.command(f"run {k} pre {pre} post no")
                        except Exception as exc:  # LAMMPS errors arrive as plain Exception
                            err = SimulationError(
                                f"LAMMPS stopped between steps {step} and {step + k}: {exc} "
                                f"(log: {work / 'log.lammps'})",
                                step=step,
                                quantity="lammps",
                            )
                            record_failure(out, err, writer)
                            raise err from None
                        wall = time.perf_counter() - t0
                        pre = "no"
                        chunk_cap = int(min(max(1, k * 2.0 / max(wall, 1e-9)), 100_000))
                        left -= k
                        sync()
                        a, st = field_at_step(config, system.step)
                        system.field_angle_rad, system.extra["field_strength"] = a, st
                        if (
                            config.trajectory_every
                            and system.step % config.trajectory_every == 0
                            and system.step < total
                        ):
                            writer.append(system)
                        if config.checkpoint_every and system.step % config.checkpoint_every == 0:
                            checkpoint()
                        if progress:
                            print_progress(
                                system.step,
                                total,
                                start_step,
                                t_start,
                                system.n_sites,
                                engine="lammps",
                            )
                        hit = intr.hit or (
                            _interrupt_after_steps is not None
                            and system.step - start_step >= _interrupt_after_steps
                        )
                        if hit:
                            stop_for_interrupt(
                                checkpoint, writer, system.step, ckpt_path, intr.signum
                            )
            if not runs or remaining == 0:
                sync()
        finally:
            os.chdir(cwd)
            if lmp is not None:
                lmp.close()
    wall = time.perf_counter() - t_start
    steps_done = system.step - start_step
    rate = steps_done / wall if wall > 0 and steps_done else math.nan
    energy_rows += read_lammps_energies(work / "energies.lammps.txt", system, config)
    a, st = field_at_step(config, system.step)
    system.field_angle_rad, system.extra["field_strength"] = a, st
    final_e = energy_rows[-1] if energy_rows else {}

    def copy_lammps_files(stage):
        (stage / "lammps").mkdir()
        for name in (exp.input_file.name, "log.lammps", "energies.lammps.txt"):
            if (work / name).exists():
                shutil.copy2(work / name, stage / "lammps" / name)

    result = finish_run(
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
        final_energies={k: final_e.get(f"E_{k}") for k in ("bond", "angle", "dipole", "wca")},
        parameters={
            "engine": "lammps",
            "resume": resume,
            "mpi_ranks": mpi_ranks,
            "lammps_command": launch if external else "lammps Python module, in process",
            "omp_threads": omp_threads,
            "field_update_every": field_update_every,
            **exp.parameters,
        },
        results={
            "lammps_version": lammps_version() if lammps is not None else _log_version(work),
            "lammps_packages": list(LAMMPS_PACKAGES),
        },
        stage_extra=copy_lammps_files,
        author=author,
    )
    shutil.rmtree(work, ignore_errors=True)
    return result
