"""The simulation's unit system, its mapping to lab units, and the simulated shear test.

Declared unit system (written into every output as ``unit_system``):

* length L = ``length_unit_um`` um (default 1 um; the lattice constant a = d / 3 ~ 0.49 L, so the
  WCA cut-off r_c = d = 1.48 L is the experimental bead diameter, as in SI 4.1);
* energy E = k_B T at ``temperature_K`` (default 300 K), so kT = 1;
* mass M: the mesh-site mass (= 1); the paper's masses and friction are numerical choices (SI 4.4)
  that only set how fast the system relaxes, so the time unit tau = L sqrt(M / E) has no lab
  value: only converged (equilibrium) states are compared with experiments.

Mapping to lab units (computed, not assumed):

* the mesh's 2D shear modulus G_2D (E / L^2) is *measured* by :func:`measure_shear_modulus`
  (a small simple shear of a mesh with fixed, affinely displaced boundary, relaxed to mechanical
  equilibrium); per ``thickness`` L of sheet this is G = G_2D / thickness in E / L^3, i.e.
  ``G_Pa = G_2D * k_B T / (thickness_um * L_um^2 * 1e-18 m^3)``;
* the dipole coupling U0 = mu0 m^2 / (4 pi d^3 k_B T) from the bead moment at the field
  (:func:`chainshape.magnetics.dipole_coupling_kT`). The simulator takes the moment as a number
  (``moment_Am2``); turning a calibration and a field into a moment is the feed's job
  (``chainshape feed``), not the simulator's.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass

import numpy as np

from chainshape.magnetics import dipole_coupling_kT
from labframe.constants import K_B_J_PER_K
from labframe.errors import InputError, PlausibilityWarning
from labframe.plausibility import check_plausible

from .system import FREE, build_system, compute_energy_forces, site_energies

__all__ = [
    "ShearModulusResult",
    "affine_shear_modulus",
    "apply_lab_units",
    "measure_shear_modulus",
    "unit_system",
]


def unit_system(config) -> dict:
    """The declared unit system of a config, with the lab value of each unit."""
    kT_J = K_B_J_PER_K * config.temperature_K
    L_m = config.length_unit_um * 1e-6
    return {
        "length_unit": f"L = {config.length_unit_um:g} um",
        "length_unit_um": config.length_unit_um,
        "energy_unit": f"E = k_B T at {config.temperature_K:g} K",
        "energy_unit_J": kT_J,
        "mass_unit": "M = mesh-site mass (no lab value: masses set only the relaxation speed)",
        "time_unit": "tau = L sqrt(M / E) (no lab value; compare converged states only)",
        "stress_unit_Pa_per_L_thickness": kT_J / L_m**3,
        "lattice_constant_um": config.lattice_constant * config.length_unit_um,
        "bead_diameter_um": config.bead_diameter * config.length_unit_um,
    }


def affine_shear_modulus(bond_K: float, angle_K: float, a: float) -> float:
    """Analytic 2D shear modulus (E/L^2) of the unstrained triangular mesh, affine deformation.

    Central springs give sqrt(3)/4 K_bond; the angle terms give 9 / (2 sqrt 3) K_theta / a^2
    (under simple shear gamma a bond at angle phi turns by -gamma sin^2 phi; the six angles at a
    site change by gamma * (3/4)(1, 0, -1, 1, 0, -1)). Affine is exact: every site is a centre of
    inversion symmetry.
    """
    return math.sqrt(3.0) / 4.0 * bond_K + 9.0 / (2.0 * math.sqrt(3.0)) * angle_K / a**2


@dataclass(frozen=True)
class ShearModulusResult:
    """Result of :func:`measure_shear_modulus`.

    Attributes
    ----------
    G2D_E_per_L2 : float
        Measured 2D shear modulus, E / L^2.
    G_Pa : float
        Per ``thickness_um`` of sheet, Pa.
    thickness_um : float
    strain : float
        Applied simple-shear strain amplitude.
    G2D_affine_E_per_L2 : float
        The analytic affine value (:func:`affine_shear_modulus`), for comparison.
    stress_G2D_E_per_L2 : float
        From the shear force on the top boundary row divided by its length and the strain.
    nx, ny : int
        Mesh used.
    relax_residual : float
        Largest force left on a free site after relaxation, E / L.
    """

    G2D_E_per_L2: float
    G_Pa: float
    thickness_um: float
    strain: float
    G2D_affine_E_per_L2: float
    stress_G2D_E_per_L2: float
    nx: int
    ny: int
    relax_residual: float

    def report(self) -> str:
        return (
            f"2D shear modulus {self.G2D_E_per_L2:.6g} E/L^2 from the energy "
            f"({self.stress_G2D_E_per_L2:.6g} from the boundary stress; affine theory "
            f"{self.G2D_affine_E_per_L2:.6g}), strain {self.strain:g} on a {self.nx} x "
            f"{self.ny} mesh; per {self.thickness_um:g} um thickness: G = {self.G_Pa:.4g} Pa"
        )


def _test_system(config, nx: int, ny: int):
    if nx < 9 or ny < 9:
        raise InputError(f"mesh {nx} x {ny} too small", key="nx", expected="nx, ny >= 9")
    cfg = dataclasses.replace(
        config,
        nx=nx,
        ny=ny,
        chains=[],
        chains_file=None,
        potential_form="analytic",
        dipole_coupling=0.0,
        wca_epsilon_over_U0=None,
    )
    return build_system(cfg)


def relax_free_sites(system, pos0: np.ndarray):
    """Relax the free sites of ``system`` from ``pos0`` (fixed and virtual sites stay) to
    mechanical equilibrium of the mesh energy (L-BFGS, analytic potentials).

    Returns
    -------
    positions : (n_sites, 2) ndarray, L
    energy_forces : EnergyForces
        At the relaxed positions.
    residual : float, E/L
        Largest force left on a free site.
    """
    # scipy.optimize takes ~0.5 s to import and only the shear/area tests need it
    from scipy.optimize import minimize

    free = system.site_type == FREE

    def fun(z):
        p = pos0.copy()
        p[free] = z.reshape(-1, 2)
        ef = compute_energy_forces(system, p, form="analytic")
        e = ef.energies["bond"] + ef.energies["angle"] + ef.energies.get("area", 0.0)
        return e, -ef.site_forces[free].ravel()

    res = minimize(
        fun,
        pos0[free].ravel(),
        jac=True,
        method="L-BFGS-B",
        options={"maxiter": 2000, "gtol": 1e-10, "ftol": 1e-15},
    )
    p = pos0.copy()
    p[free] = res.x.reshape(-1, 2)
    ef = compute_energy_forces(system, p, form="analytic")
    return p, ef, float(np.abs(ef.site_forces[free]).max())


def _central(system, nx: int, ny: int) -> np.ndarray:
    j, i = np.divmod(np.arange(system.n_sites), nx)
    return (i >= 2) & (i < nx - 2) & (j >= 2) & (j < ny - 2)


def measure_shear_modulus(
    config, *, nx: int = 21, ny: int = 21, strain: float = 1e-3, thickness_um: float | None = None
) -> ShearModulusResult:
    """Measure the mesh's 2D shear modulus by a simulated small simple shear (T = 0).

    Every site is displaced by x += strain * (y - y_centre); the boundary stays there, the free
    sites are relaxed (L-BFGS on the analytic energy) and the energy density of the central
    region (sites at least 2 rows/columns from the boundary; bond energies shared between their
    two ends, angle energies at the vertex) gives G_2D = 2 Delta e / strain^2, averaged over
    +strain and -strain to cancel the potentials' cubic terms. The shear stress on the top
    boundary row gives an independent value.

    Parameters
    ----------
    config : SimConfig
        Potential parameters and lattice constant (its chains and mesh size are ignored).
    nx, ny : int
        Mesh of the test (>= 9).
    strain : float
        Shear amplitude (small, 1e-4 .. 1e-2).
    thickness_um : float, optional
        Sheet thickness for the conversion to Pa; default one length unit.
    """
    if not 1e-5 <= abs(strain) <= 0.05:
        raise InputError(f"strain {strain}", key="strain", expected="1e-5 <= strain <= 0.05")
    s = _test_system(config, nx, ny)
    ref = s.positions.copy()
    yc = 0.5 * (ref[:, 1].min() + ref[:, 1].max())
    j = np.arange(s.n_sites) // nx
    centre = _central(s, nx, ny)
    a = s.lattice_constant
    area_per_site = math.sqrt(3.0) / 2.0 * a * a
    dens, stress, resid = [], [], 0.0
    top = np.flatnonzero(j == ny - 1)
    for gam in (strain, -strain):
        pos0 = ref.copy()
        pos0[:, 0] += gam * (ref[:, 1] - yc)
        p, ef, r = relax_free_sites(s, pos0)
        resid = max(resid, r)
        dens.append(site_energies(s, p)[centre].sum() / (centre.sum() * area_per_site))
        # force the mesh exerts on the top row = -(force needed to hold it); sigma_xy = F_x / L
        fx_top = -ef.site_forces[top, 0].sum()
        stress.append(fx_top / ((nx - 1) * a) / gam)
    g2d = 2.0 * float(np.mean(dens)) / strain**2
    thick = config.length_unit_um if thickness_um is None else thickness_um
    kT_J = K_B_J_PER_K * config.temperature_K
    L_m = config.length_unit_um * 1e-6
    g_pa = g2d * kT_J / (L_m**2 * thick * 1e-6)
    return ShearModulusResult(
        G2D_E_per_L2=g2d,
        G_Pa=g_pa,
        thickness_um=thick,
        strain=strain,
        G2D_affine_E_per_L2=affine_shear_modulus(config.bond_K, config.angle_K, a),
        stress_G2D_E_per_L2=float(np.mean(stress)),
        nx=nx,
        ny=ny,
        relax_residual=resid,
    )


def apply_lab_units(cfg, lab: dict, *, file=None):
    """Convert a lab-unit config (see :mod:`chainshape.sim.config`) into simulation units.

    ``lab`` holds the lab keys (``bead_diameter_um``, ``moment_Am2``, ``gel_shear_modulus_Pa``,
    ``thickness_um``). A field-schedule point may give ``moment_Am2`` (the bead moment at that
    point) instead of ``strength``: strength = (m / m_ref)^2 with m_ref = the config's
    ``moment_Am2`` (U0 scales with m^2). A point with ``field_mT`` is refused: the moment at a
    field comes from the calibrated magnetization curve, which the feed (``chainshape feed``)
    applies. The conversion (every input, the derived simulation value, and how it was derived)
    is stored in ``cfg.conversion``. Chains are converted by the caller.
    """
    conv: dict = {"input_units": "lab", "lab_inputs": dict(lab)}
    if "bead_diameter_um" not in lab:
        raise InputError(
            "a lab-unit config needs the bead diameter",
            file=file,
            key="bead_diameter_um",
            expected="a diameter in um, e.g. 1.48",
        )
    d_um = check_plausible(
        "bead_diameter", lab["bead_diameter_um"], key="bead_diameter_um", file=file
    )
    cfg.length_unit_um = 1.0
    n_d = cfg.sites_per_diameter
    cfg.lattice_constant = d_um / n_d
    conv["lattice_constant"] = f"a = d / {n_d} = {cfg.lattice_constant:.6g} um = L"
    T = cfg.temperature_K
    moment = None
    if "moment_Am2" in lab:
        moment = _moment(lab["moment_Am2"], file=file, key="moment_Am2")
        cfg.dipole_coupling = dipole_coupling_kT(moment, d_um, T)
        conv["moment_source"] = "moment_Am2 given"
        conv["moment_Am2"] = moment
        conv["dipole_coupling"] = (
            f"U0 = mu0 m^2 / (4 pi d^3 k_B T) = {cfg.dipole_coupling:.6g} kT "
            f"(m = {moment:.4g} A m^2, d = {d_um:g} um, T = {T:g} K; "
            "chainshape.magnetics.dipole_coupling_kT)"
        )
    sched = cfg.field_schedule
    if any(isinstance(p, dict) and "field_mT" in p for p in sched):
        raise InputError(
            "a field schedule point gives field_mT: the simulator takes bead moments, not fields",
            file=file,
            key="field_schedule",
            expected="moment_Am2 (or strength) per point; 'chainshape feed' turns fields into "
            "moments with the calibrated magnetization curve",
        )
    if any(isinstance(p, dict) and "moment_Am2" in p for p in sched):
        if moment is None:
            raise InputError(
                "moment_Am2 in the field schedule needs the reference moment",
                file=file,
                key="moment_Am2",
                expected="the config's moment_Am2 (strength = (m / m_ref)^2)",
            )
        new_sched = []
        for i, p in enumerate(sched):
            q = dict(p)
            if "moment_Am2" in q:
                if "strength" in q:
                    raise InputError(
                        f"entry {i} gives both moment_Am2 and strength",
                        file=file,
                        key="field_schedule",
                        expected="one of them",
                    )
                m_i = q.pop("moment_Am2")
                m_i = 0.0 if m_i == 0 else _moment(m_i, file=file, key="field_schedule")
                q["strength"] = (m_i / moment) ** 2  # U0 scales with m^2
            new_sched.append(q)
        cfg.field_schedule = new_sched
        conv["field_schedule"] = (
            f"strength = (m / m_ref)^2, m_ref = moment_Am2 = {moment:.6g} A m^2: {new_sched}"
        )
    if "thickness_um" in lab and "thickness_over_diameter" in lab:
        raise InputError(
            "give thickness_um or thickness_over_diameter, not both",
            file=file,
            key="thickness_over_diameter",
        )
    if "thickness_over_diameter" in lab:
        thick = float(lab["thickness_over_diameter"]) * d_um
        if not thick > 0:
            raise InputError(
                f"{lab['thickness_over_diameter']}",
                file=file,
                key="thickness_over_diameter",
                expected="> 0 (sheet thickness h in bead diameters)",
            )
    else:
        thick = float(lab.get("thickness_um", 1.0))
    conv["sheet_thickness_um"] = thick
    if "gel_shear_modulus_Pa" in lab:
        target = float(lab["gel_shear_modulus_Pa"])
        if not target > 0:
            raise InputError(
                f"{target} Pa", file=file, key="gel_shear_modulus_Pa", expected="> 0 Pa"
            )
        if not 0.01 <= target <= 1e4:
            warnings.warn(
                f"gel shear modulus {target} Pa is outside 0.01 .. 1e4 Pa, unusual for these gels",
                PlausibilityWarning,
                stacklevel=2,
            )
        base = measure_shear_modulus(cfg, thickness_um=thick)
        scale = target / base.G_Pa
        cfg.bond_K *= scale
        cfg.angle_K *= scale
        cfg.stiff_K *= scale
        cfg.area_K *= scale
        conv["shear_modulus"] = {
            "target_Pa": target,
            "thickness_um": thick,
            "measured_before_scaling_Pa": base.G_Pa,
            "measured_before_scaling_G2D_E_per_L2": base.G2D_E_per_L2,
            "stiffness_scale": scale,
            "mapping": "G_2D = G' h (h = the sheet thickness)",
            "how": "bond_K, angle_K, stiff_K and area_K multiplied by target / measured (the "
            "moduli are linear in them at small strain, so the Poisson ratio is kept); measured "
            "by a simulated simple shear",
        }
    cfg.conversion = conv
    return cfg


def _moment(value, *, file, key) -> float:
    try:
        m = float(value)
    except (TypeError, ValueError):
        raise InputError(f"not a number: {value!r}", file=file, key=key) from None
    if not 0 < m < 1e-9:
        raise InputError(
            f"{value} A m^2", file=file, key=key, expected="0 < m < 1e-9 A m^2 for micro-beads"
        )
    return m
