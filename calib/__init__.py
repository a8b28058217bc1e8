"""calib: once-per-batch calibrations turned into parameters with uncertainties.

Magnetization curves, Stokes-drag (magnetophoresis) moments, the percolation power law of the
gel modulus, field-map homogeneity, bead size, and the ``parameters.json`` record that
``chainshape`` reads.
"""

from labframe.records import toolkit_version

__version__ = toolkit_version()

__all__ = ["__version__"]
