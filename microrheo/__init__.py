"""microrheo: particle tracking, mean-square displacements and the generalized Stokes-Einstein
relation (GSER) for passive microrheology of soft gels and fluids.
"""

from labframe.errors import InputError, PlausibilityWarning
from labframe.records import toolkit_version

__version__ = toolkit_version()

__all__ = ["InputError", "PlausibilityWarning", "__version__"]
