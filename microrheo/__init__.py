"""microrheo: particle tracking, mean-square displacements and the generalized Stokes-Einstein
relation (GSER) for passive microrheology of soft gels and fluids.

Also home of the toolkit's shared infrastructure (:mod:`microrheo.common`) used by ``calib`` and
``chainshape``.
"""

from microrheo.common import InputError, PlausibilityWarning, toolkit_version

__version__ = toolkit_version()

__all__ = ["InputError", "PlausibilityWarning", "__version__"]
