"""The mesh's 2D elastic moduli: shear modulus G, area (bulk) modulus K and Poisson ratio nu.

Both moduli are *measured* on the configured bulk mesh (its potentials, lattice constant and
knobs; chains ignored) by a small homogeneous deformation of a mesh with fixed, affinely
displaced boundary, relaxed to mechanical equilibrium (T = 0, analytic potentials):

* shear: x += gamma (y - y_c) (:func:`chainshape.sim.units.measure_shear_modulus`),
  energy density e = G gamma^2 / 2;
* area: r -> r_c + (1 + eps)(r - r_c), relative area change 2 eps, e = K (2 eps)^2 / 2 =
  2 K eps^2;

averaged over +/- strain (the potentials' cubic terms cancel). The 2D Poisson ratio is
nu = (K - G) / (K + G) (from -1, auxetic, to +1, incompressible).

Affine (analytic) values of the triangular bond + angle mesh (every site is a centre of
inversion symmetry, so the affine deformation is the equilibrium one and these are exact for
small strain), with bond curvature k = ``bond_K`` (E/L^2), angle curvature k_theta =
``angle_K`` (E/rad^2), lattice constant a and area term K_A = ``area_K``:

* G = sqrt(3)/4 k + 9 / (2 sqrt 3) k_theta / a^2 (``units.affine_shear_modulus``); the area
  term adds nothing (a simple shear keeps every triangle's area to first order);
* K = sqrt(3)/2 k + K_A. Under r -> (1 + eps) r each of the 3 bonds per site stretches by
  a eps (energy 3 k a^2 eps^2 / 2 per site, area sqrt(3) a^2 / 2 per site: e = sqrt(3) k eps^2),
  no angle changes (no contribution of the angle term), and each triangle's area changes by
  2 eps A0 (energy (K_A / 2)(2 eps)^2 A0 per triangle: e = 2 K_A eps^2).

The SI does not say whether its K = 45 is per L^2 of the length unit or per a^2: with
L = 1 um the SI mesh has G = 1086.99 kT/um^2 (K per um^2), or 279.29 kT / a^2 if K and the
angle K are read as kT / a^2 and kT / rad^2; :func:`measure_moduli` states both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labframe.errors import InputError

from .system import site_energies
from .units import (
    _central,
    _test_system,
    affine_shear_modulus,
    measure_shear_modulus,
    relax_free_sites,
)

__all__ = [
    "MeshModuli",
    "affine_area_modulus",
    "measure_area_modulus",
    "measure_moduli",
    "poisson_ratio_2d",
    "relax_free_sites",
]


def affine_area_modulus(bond_K: float, area_K: float = 0.0) -> float:
    """Analytic 2D area (bulk) modulus (E/L^2) of the triangular mesh: sqrt(3)/2 k + K_A."""
    return math.sqrt(3.0) / 2.0 * bond_K + area_K


def poisson_ratio_2d(area_modulus: float, shear_modulus: float) -> float:
    """2D Poisson ratio nu = (K - G) / (K + G)."""
    return (area_modulus - shear_modulus) / (area_modulus + shear_modulus)


def measure_area_modulus(
    config, *, nx: int = 21, ny: int = 21, strain: float = 1e-3
) -> tuple[float, float]:
    """Measure the 2D area modulus (E/L^2) by a small isotropic dilation (module docstring).

    Returns
    -------
    K2D : float, E / L^2
    residual : float, E / L
        Largest force left on a free site after relaxation.
    """
    if not 1e-5 <= abs(strain) <= 0.05:
        raise InputError(f"strain {strain}", key="strain", expected="1e-5 <= strain <= 0.05")
    s = _test_system(config, nx, ny)
    ref = s.positions.copy()
    c = 0.5 * (ref.min(axis=0) + ref.max(axis=0))
    centre = _central(s, nx, ny)
    area_per_site = math.sqrt(3.0) / 2.0 * s.lattice_constant**2
    dens, resid = [], 0.0
    for eps in (strain, -strain):
        p, _, r = relax_free_sites(s, c + (1.0 + eps) * (ref - c))
        resid = max(resid, r)
        dens.append(site_energies(s, p)[centre].sum() / (centre.sum() * area_per_site))
    return float(np.mean(dens)) / (2.0 * strain**2), resid


@dataclass(frozen=True)
class MeshModuli:
    """Result of :func:`measure_moduli` (E = kT, L = ``length_unit_um`` um).

    Attributes
    ----------
    shear_modulus_2D, area_modulus_2D : float, E / L^2
        Measured.
    poisson_ratio_2D : float
    shear_modulus_2D_affine, area_modulus_2D_affine, poisson_ratio_2D_affine : float
        Analytic (module docstring).
    length_unit_um : float
    lattice_constant : float, L
    shear_modulus_2D_kT_per_a2_if_K_per_a2 : float
        The other reading of the SI's K (bond K in kT / a^2): sqrt(3)/4 K + 9/(2 sqrt 3) K_theta.
    strain : float
    nx, ny : int
    relax_residual : float, E / L
    """

    shear_modulus_2D: float
    area_modulus_2D: float
    poisson_ratio_2D: float
    shear_modulus_2D_affine: float
    area_modulus_2D_affine: float
    poisson_ratio_2D_affine: float
    length_unit_um: float
    lattice_constant: float
    shear_modulus_2D_kT_per_a2_if_K_per_a2: float
    strain: float
    nx: int
    ny: int
    relax_residual: float

    def record(self) -> dict:
        """The outputs' form: ``{name: {"value", "unit"}}`` plus the test's parameters."""
        unit = "kT/L^2" if self.length_unit_um == 1.0 else f"kT/L^2 (L = {self.length_unit_um} um)"
        L2 = self.length_unit_um**2

        def q(v, u=unit):
            return {"value": float(v), "unit": u}

        return {
            "shear_modulus_2D_kT_per_L2": q(self.shear_modulus_2D),
            "area_modulus_2D_kT_per_L2": q(self.area_modulus_2D),
            "poisson_ratio_2D": q(self.poisson_ratio_2D, "1"),
            "shear_modulus_2D_kT_per_L2_affine": q(self.shear_modulus_2D_affine),
            "area_modulus_2D_kT_per_L2_affine": q(self.area_modulus_2D_affine),
            "poisson_ratio_2D_affine": q(self.poisson_ratio_2D_affine, "1"),
            "shear_modulus_2D_kT_per_um2": q(self.shear_modulus_2D / L2, "kT/um^2"),
            "area_modulus_2D_kT_per_um2": q(self.area_modulus_2D / L2, "kT/um^2"),
            "shear_modulus_2D_kT_per_a2_if_K_per_a2": q(
                self.shear_modulus_2D_kT_per_a2_if_K_per_a2, "kT/a^2"
            ),
            "length_unit_um": self.length_unit_um,
            "lattice_constant_L": self.lattice_constant,
            "how": (
                "small simple shear and isotropic dilation (+/- strain) of a "
                f"{self.nx} x {self.ny} bulk mesh with fixed, affinely displaced boundary, "
                "relaxed (L-BFGS, analytic potentials); energy density of the central sites; "
                "nu = (K - G) / (K + G)"
            ),
            "strain": self.strain,
            "relax_residual_E_per_L": self.relax_residual,
        }

    def report(self) -> str:
        return (
            f"2D shear modulus G = {self.shear_modulus_2D:.6g} kT/L^2 (affine "
            f"{self.shear_modulus_2D_affine:.6g}), area modulus K = {self.area_modulus_2D:.6g} "
            f"kT/L^2 (affine {self.area_modulus_2D_affine:.6g}; K/G = "
            f"{self.area_modulus_2D / self.shear_modulus_2D:.4g}), Poisson ratio nu = "
            f"{self.poisson_ratio_2D:.4f} (affine {self.poisson_ratio_2D_affine:.4f}); "
            f"L = {self.length_unit_um:g} um, a = {self.lattice_constant:.4g} L; with the SI's K "
            f"read per a^2: G = {self.shear_modulus_2D_kT_per_a2_if_K_per_a2:.5g} kT/a^2"
        )


def measure_moduli(config, *, nx: int = 21, ny: int = 21, strain: float = 1e-3) -> MeshModuli:
    """Measure G, K and nu of the configured bulk mesh and give the affine values beside them."""
    sh = measure_shear_modulus(config, nx=nx, ny=ny, strain=strain)
    k2d, resid = measure_area_modulus(config, nx=nx, ny=ny, strain=strain)
    a = config.lattice_constant
    g_aff = affine_shear_modulus(config.bond_K, config.angle_K, a)
    k_aff = affine_area_modulus(config.bond_K, config.area_K)
    return MeshModuli(
        shear_modulus_2D=sh.G2D_E_per_L2,
        area_modulus_2D=k2d,
        poisson_ratio_2D=poisson_ratio_2d(k2d, sh.G2D_E_per_L2),
        shear_modulus_2D_affine=g_aff,
        area_modulus_2D_affine=k_aff,
        poisson_ratio_2D_affine=poisson_ratio_2d(k_aff, g_aff),
        length_unit_um=float(config.length_unit_um),
        lattice_constant=float(a),
        shear_modulus_2D_kT_per_a2_if_K_per_a2=affine_shear_modulus(
            config.bond_K, config.angle_K, 1.0
        ),
        strain=strain,
        nx=nx,
        ny=ny,
        relax_residual=max(sh.relax_residual, resid),
    )
