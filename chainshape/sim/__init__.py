"""``chainshape.sim``: 2D coarse-grained MD of magnetic bead chains in a gel mesh (SI 4).

Modules, each importing only those before it (no import circles):
:mod:`.mesh`, :mod:`.potentials`, :mod:`.system` (System, build_system, compute_energy_forces),
:mod:`.units` (unit system, lab-unit conversion, shear modulus), :mod:`.config` (SimConfig,
load_config), :mod:`._kernels` (numba), :mod:`.integrate` (Langevin velocity Verlet),
:mod:`.h5md`, :mod:`.checkpoint`, :mod:`.frame` (what both engines share: prologue, signals,
failure record, the one run epilogue), :mod:`.lammps` (the LAMMPS engine and export),
:mod:`.run` (run_simulation), :mod:`.plots` (Figures; matplotlib only when plotting).
Command writers: :mod:`._cli`, :mod:`._cli_run`, :mod:`._cli_lammps`.
"""

from .config import ChainSpec, SimConfig, config_from_dict, load_config
from .system import SimulationError, System, build_system, compute_energy_forces

__all__ = [
    "ChainSpec",
    "SimConfig",
    "SimulationError",
    "System",
    "build_system",
    "compute_energy_forces",
    "config_from_dict",
    "load_config",
]
