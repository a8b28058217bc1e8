"""chainshape: contours of paramagnetic bead chains in soft gels, the minimal energy model of a
chain, a 2D coarse-grained MD simulator of chains in a gel mesh, and their comparison.
"""

from labframe.records import toolkit_version

__version__ = toolkit_version()
