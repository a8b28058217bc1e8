"""The minimal energy model of a bead chain (SI section 3): energy, equilibrium shapes, onset, fits.

* :mod:`chainshape.model.energy`: the energy functional (graph and arclength forms, the discrete
  chain) and :class:`ChainModel`;
* :mod:`chainshape.model.equilibrium`: equilibrium shapes (:func:`solve`);
* :mod:`chainshape.model.onset`: the undulation onset and the shape equation (S18);
* :mod:`chainshape.model.fit`: fits of measured chains (psi(L), buckled contours).

``W`` comes from :mod:`chainshape.magnetics` (re-exported here).
"""

from __future__ import annotations

from chainshape.magnetics import W_from_moment, W_from_parameters, dipole_pair_energy_J

from .energy import (
    ANSATZ_NAMES,
    DISPLACEMENT_FORMS,
    ChainModel,
    chain_energy,
    chain_positions,
    curve_energy,
    curve_energy_terms,
    functional_derivative,
    graph_energy,
    graph_energy_terms,
    plausibility_warnings,
    straight_chain_energy,
    straight_chain_psi_rad,
)
from .equilibrium import ModelSolution, solve
from .fit import (
    ContourFit,
    PsiFit,
    fit_contours,
    fit_psi_vs_length,
    plot_fit,
    prepare_chain,
    synthetic_buckled_contours,
    synthetic_psi_data,
)
from .onset import (
    CONSTRAINTS,
    CriticalField,
    LinearOnset,
    S18Solution,
    critical_field_mT,
    critical_W,
    figure_s10_cases,
    finite_chain_onset,
    integrate_s18,
    lattice_onset,
    linear_onset,
    straight_chain_hessian,
)

__all__ = [
    "ANSATZ_NAMES",
    "CONSTRAINTS",
    "DISPLACEMENT_FORMS",
    "ChainModel",
    "ContourFit",
    "CriticalField",
    "LinearOnset",
    "ModelSolution",
    "PsiFit",
    "S18Solution",
    "W_from_moment",
    "W_from_parameters",
    "chain_energy",
    "chain_positions",
    "critical_W",
    "critical_field_mT",
    "curve_energy",
    "curve_energy_terms",
    "dipole_pair_energy_J",
    "figure_s10_cases",
    "finite_chain_onset",
    "fit_contours",
    "fit_psi_vs_length",
    "functional_derivative",
    "graph_energy",
    "graph_energy_terms",
    "integrate_s18",
    "lattice_onset",
    "linear_onset",
    "plausibility_warnings",
    "plot_fit",
    "prepare_chain",
    "solve",
    "straight_chain_energy",
    "straight_chain_hessian",
    "straight_chain_psi_rad",
    "synthetic_buckled_contours",
    "synthetic_psi_data",
]
