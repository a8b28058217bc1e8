"""The minimal model's C_d and C_b of a chain in the simulated mesh (issue 10, point 6).

Measured at T = 0 on the configured system (its chain, mesh, layer and knobs; dipoles off) by
prescribing the beads' displacement perpendicular to the chain, relaxing the free mesh sites
(L-BFGS, analytic potentials, :func:`chainshape.sim.moduli.relax_free_sites`) and reading the
elastic energy:

* C_d (displacement, E / L^3): a rigid sideways shift y_b = delta of the whole chain,
  E = C_d L delta^2 (the minimal model's E_displ = C_d int y^2 dx with L = N d). In 2D the
  response of a line to a uniform shift depends (logarithmically) on the distance to the fixed
  boundary: C_d is that of the configured mesh.
* C_b (bending, E L): a sinusoidal displacement y_b = delta sin(q x_b) with the beads turned
  along the tangent (phi_b = delta q cos(q x_b)); the energy stored in the chain itself, the
  stiff-layer bonds and the angles at their sites (the bead-plus-stiff-layer beam), is
  E_chain = C_b q^4 delta^2 L / 2 (E_bend = C_b int y''^2 dx); C_b is the least-squares
  slope of E_chain / (delta^2 L / 2) against q^4 over the wavenumbers given. The total
  energy per mode, E(q) / (delta^2 L / 2), is reported too (C_d(q) + C_b q^4 in the minimal
  model; in a 2D sheet the displacement part grows with q).

The minimal model's interior wavelength is then 2 pi (C_b / C_d)^(1/4).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .moduli import relax_free_sites
from .potentials import fene_energy
from .system import VIRTUAL, area_energy_forces, build_system, update_virtual_sites

__all__ = ["ChainStiffness", "measure_chain_stiffness"]


@dataclass(frozen=True)
class ChainStiffness:
    """Result of :func:`measure_chain_stiffness` (simulation units L, E)."""

    C_d_E_per_L3: float
    C_b_E_L: float
    wavelength_L: float
    chain_length_L: float
    delta_L: float
    wavenumbers_per_L: tuple
    mode_energy_total_E_per_L: tuple
    mode_energy_chain_E_per_L: tuple
    relax_residual: float

    def record(self) -> dict:
        return dataclasses.asdict(self)

    def report(self) -> str:
        return (
            f"C_d = {self.C_d_E_per_L3:.4g} kT/L^3 (rigid shift), C_b = {self.C_b_E_L:.4g} kT L "
            f"(chain bending, {len(self.wavenumbers_per_L)} modes): 2 pi (C_b / C_d)^(1/4) = "
            f"{self.wavelength_L:.4g} L for a chain of {self.chain_length_L:.4g} L"
        )


def _chain_terms(s) -> tuple[np.ndarray, np.ndarray]:
    """Bonds and angles that belong to the chain: stiff-layer bonds (or, in a soft layer,
    bonds with a virtual end) and the angles whose vertex is an end of such a bond."""
    virt = s.site_type == VIRTUAL
    if (s.bond_kind == 1).any():
        bsel = s.bond_kind == 1
    else:
        bsel = virt[s.bonds[:, 0]] | virt[s.bonds[:, 1]]
    sites = np.zeros(s.n_sites, bool)
    sites[s.bonds[bsel].ravel()] = True
    return bsel, sites[s.angles[:, 1]]


def _energies(s, p):
    b = s.bonds
    r = np.hypot(*(p[b[:, 0]] - p[b[:, 1]]).T)
    eb = np.zeros(len(b))
    for kind in (0, 1):
        sel = s.bond_kind == kind
        eb[sel] = fene_energy(r[sel], s.bond_fene(kind))
    u = p[s.angles[:, 0]] - p[s.angles[:, 1]]
    w = p[s.angles[:, 2]] - p[s.angles[:, 1]]
    th = np.arctan2(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0], np.sum(u * w, axis=1))
    ea = fene_energy(th, s.angle_fene())
    et = area_energy_forces(s, p) if s.area_K > 0 else np.zeros(0)
    return eb, ea, et


def measure_chain_stiffness(
    config, *, delta_over_d: float = 0.01, n_modes: tuple = (2, 3, 4)
) -> ChainStiffness:
    """Measure C_d and C_b of the first chain of ``config`` (module docstring).

    Parameters
    ----------
    config : SimConfig
        One straight chain along x (angle 0) is expected.
    delta_over_d : float
        Displacement amplitude in bead diameters (small: linear response).
    n_modes : tuple of int
        Sinusoids with q = n pi / L (n half-wavelengths along the chain).
    """
    cfg = dataclasses.replace(
        config,
        potential_form="analytic",
        dipole_coupling=0.0,
        wca_epsilon_over_U0=None,
        field_schedule=[],
    )
    s = build_system(cfg)
    bsel, asel = _chain_terms(s)
    idx = np.flatnonzero(s.body_chain == 0)
    idx = idx[np.argsort(s.body_bead[idx])]
    x0 = s.body_positions[idx, 0].copy()
    d = s.bead_diameter
    L = len(idx) * d
    delta = delta_over_d * d
    xc = x0 - x0.mean()
    base_bp = s.body_positions.copy()
    resid = 0.0

    def energy(y, phi):
        nonlocal resid
        bp = base_bp.copy()
        bp[idx, 1] += y
        bo = np.zeros(s.n_bodies)
        bo[idx] = phi
        pos = s.positions.copy()
        update_virtual_sites(s, pos, bp, bo)
        p, _, r = relax_free_sites(s, pos)
        resid = max(resid, r)
        eb, ea, et = _energies(s, p)
        tot = eb.sum() + ea.sum() + et.sum()
        return tot, eb[bsel].sum() + ea[asel].sum()

    e_shift, _ = energy(np.full(len(idx), delta), np.zeros(len(idx)))
    c_d = e_shift / (L * delta * delta)
    qs, tot, chain = [], [], []
    for n in n_modes:
        q = n * math.pi / L
        y = delta * np.sin(q * xc + 0.5 * n * math.pi)  # symmetric about the centre
        phi = np.arctan(delta * q * np.cos(q * xc + 0.5 * n * math.pi))
        e_t, e_c = energy(y, phi)
        qs.append(q)
        tot.append(e_t / (0.5 * delta * delta * L))
        chain.append(e_c / (0.5 * delta * delta * L))
    q4 = np.array(qs) ** 4
    c_b = float(np.dot(q4, chain) / np.dot(q4, q4))
    return ChainStiffness(
        C_d_E_per_L3=float(c_d),
        C_b_E_L=c_b,
        wavelength_L=2.0 * math.pi * (c_b / c_d) ** 0.25 if c_b > 0 and c_d > 0 else math.nan,
        chain_length_L=float(L),
        delta_L=float(delta),
        wavenumbers_per_L=tuple(qs),
        mode_energy_total_E_per_L=tuple(tot),
        mode_energy_chain_E_per_L=tuple(chain),
        relax_residual=resid,
    )
