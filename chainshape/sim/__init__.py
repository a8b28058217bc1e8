"""``chainshape.sim``: 2D coarse-grained MD of magnetic bead chains in a gel mesh (SI 4).

Modules: :mod:`.config` (SimConfig, load_config), :mod:`.mesh`, :mod:`.potentials`,
:mod:`.system` (System, build_system, compute_energy_forces), :mod:`._kernels` (numba),
:mod:`.integrate` (Langevin velocity Verlet), :mod:`.units` (unit system, shear modulus),
:mod:`.h5md`, :mod:`.checkpoint`, :mod:`.run` (run_simulation), :mod:`.plots`.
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
