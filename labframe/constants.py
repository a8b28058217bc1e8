"""Physical constants (SI), one place for the whole toolkit."""

#: Boltzmann constant, J/K (exact, SI 2019).
K_B_J_PER_K = 1.380649e-23
#: Vacuum permeability, T m / A (CODATA 2018).
MU0_T_M_PER_A = 1.25663706212e-6

__all__ = ["K_B_J_PER_K", "MU0_T_M_PER_A"]
