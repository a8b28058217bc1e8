"""The fused locate path: trackpy's ``locate`` for the common case, in one numba pass per frame.

:class:`FastLocator` prepares the masks and kernels once for a set of locate parameters and a
frame dtype; calling it on a frame gives the DataFrame trackpy's ``locate`` gives (same
features, same columns). :func:`fast_path_refusal` says why a call is outside what the fast
path covers (the caller then uses trackpy). The kernels are in :mod:`microrheo._locate_kernels`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from labframe.kernel_cache import announce_compilation
from microrheo import _locate_kernels as K

#: frame dtypes the fast path reads (trackpy's arithmetic for them is reproduced exactly)
SUPPORTED_DTYPES = (np.uint8, np.uint16, np.float32, np.float64)
#: trackpy's defaults that the fast path reproduces
NOISE_SIZE_PX = 1
GAUSSIAN_TRUNCATE = 4.0
MAX_ITERATIONS = 10


def fast_path_refusal(ndim: int, dtype, diameter, separation=None) -> str | None:
    """Why the fast path does not apply (None when it does).

    Parameters
    ----------
    ndim : int
        Spatial dimensions of the frames.
    dtype : numpy dtype
        Frame dtype.
    diameter : int or tuple of int
        Feature diameter, px.
    separation : float or tuple, optional
        Minimum separation, px (None: trackpy's diameter + 1).
    """
    if ndim != 2:
        return f"{ndim}D frames (the fast path is 2D only)"
    if np.dtype(dtype).type not in SUPPORTED_DTYPES:
        return f"{np.dtype(dtype)} frames (the fast path reads uint8, uint16, float32, float64)"
    diam = [diameter] if np.isscalar(diameter) else list(diameter)
    if len(set(int(d) for d in diam)) != 1:
        return f"anisotropic diameter {tuple(diam)}"
    if separation is not None:
        sep = [separation] if np.isscalar(separation) else list(separation)
        if len(set(float(s) for s in sep)) != 1:
            return f"anisotropic separation {tuple(sep)}"
        if not float(sep[0]) >= 1.0:
            return f"separation {sep[0]} px below 1"
    return None


def _gaussian_weights(sigma, truncate=GAUSSIAN_TRUNCATE) -> np.ndarray:
    """Normalised 1D Gaussian sampled at integer offsets out to ``int(truncate sigma + 0.5)``."""
    half = int(truncate * sigma + 0.5)
    offsets = np.arange(-half, half + 1)
    w = np.exp(offsets**2 / (-2 * sigma**2))
    return w / np.sum(w)


def _mask_tables(radius: int):
    """Row-major offsets, r^2, cos(2 theta), sin(2 theta) of the circular mask's pixels."""
    d = np.arange(-radius, radius + 1)
    dy, dx = np.meshgrid(d, d, indexing="ij")
    inside = (dy / radius) ** 2 + (dx / radius) ** 2 <= 1
    my, mx = np.nonzero(inside)
    iy, ix = np.indices(inside.shape, dtype=float)
    theta = np.arctan2(iy - radius, ix - radius)
    r2 = (dy**2 + dx**2).astype(np.int64)
    return (
        my.astype(np.int64),
        mx.astype(np.int64),
        r2[inside],
        np.cos(2 * theta)[inside],
        np.sin(2 * theta)[inside],
        float(np.sqrt(np.sum(dy[inside] ** 2))),
    )


class FastLocator:
    """trackpy's ``locate(frame, diameter, minmass, separation, percentile)`` for 2D frames.

    Parameters
    ----------
    diameter : int
        Odd feature diameter, px.
    dtype : numpy dtype
        Frame dtype (uint8, uint16, float32 or float64).
    minmass : float
        Features with ``mass <= minmass`` are dropped (trackpy's mass units).
    invert : bool
        Dark features: ``dtype max - frame`` (1 - frame for floats), as trackpy inverts.
    separation : float, optional
        Minimum separation, px (default ``diameter + 1``).
    percentile : float
        Local maxima must exceed this percentile of the non-zero band-passed pixels, 0-100.
    """

    def __init__(
        self, diameter, dtype, *, minmass=0.0, invert=False, separation=None, percentile=64.0
    ):
        dtype = np.dtype(dtype)
        why = fast_path_refusal(2, dtype, diameter, separation)
        if why is not None:
            raise ValueError(f"the fast locate path does not cover {why}")
        announce_compilation(K, "feature-location")
        diameter = int(diameter if np.isscalar(diameter) else diameter[0])
        if separation is not None and not np.isscalar(separation):
            separation = separation[0]
        self.diameter = diameter
        self.dtype = dtype
        self.radius = diameter // 2
        self.separation = float(diameter + 1 if separation is None else separation)
        is_float = not np.issubdtype(dtype, np.integer)
        self.raw_max = 1.0 if is_float else float(np.iinfo(dtype).max)
        self.int_max = 255 if is_float else int(np.iinfo(dtype).max)
        if dtype == np.float32:
            self.cast = K.CAST_FLOAT32
        elif dtype == np.float64:
            self.cast = K.CAST_NONE
        else:
            self.cast = K.CAST_TRUNCATE
        self.threshold = 1 / 255.0 if is_float else 1.0
        self.invert = bool(invert)
        self.minmass = float(minmass)
        self.q = float(np.true_divide(percentile, 100))
        # trackpy's box: the largest square inside the separation circle; scipy's window of an
        # even width reaches one pixel further forward than back
        box = int(2 * self.separation / np.sqrt(2))
        self.box_lo, self.box_hi = (box - 1) // 2, box // 2
        smoothing = diameter
        self.margin = float(max(self.radius, self.separation // 2 - 1, smoothing // 2))
        self.smoothing = smoothing
        self.weights = _gaussian_weights(NOISE_SIZE_PX)
        my, mx, r2, cm, sm, moment = _mask_tables(self.radius)
        self.mask = (my, mx, r2, cm, sm)
        self.ep_factor = NOISE_SIZE_PX * moment

    def locate_array(self, frame: np.ndarray) -> np.ndarray:
        """Features of one frame as an ``(n, 8)`` array (columns ``FEATURE_COLUMNS``)."""
        frame = np.ascontiguousarray(frame)
        if frame.dtype != self.dtype or frame.ndim != 2:
            raise ValueError(f"expected a 2D {self.dtype} frame, got {frame.ndim}D {frame.dtype}")
        my, mx, r2, cm, sm = self.mask
        return K.locate_frame(
            frame,
            self.invert,
            self.dtype.type(self.raw_max),
            self.weights,
            self.smoothing,
            self.cast,
            self.threshold,
            self.int_max,
            self.box_lo,
            self.box_hi,
            self.q,
            self.margin,
            self.radius,
            MAX_ITERATIONS,
            my,
            mx,
            r2,
            cm,
            sm,
            self.separation,
            self.minmass,
            self.ep_factor,
        )

    def __call__(self, frame: np.ndarray) -> pd.DataFrame:
        """Features of one frame: trackpy's columns ``y, x, mass, size, ecc, signal, raw_mass, ep``."""
        return pd.DataFrame(self.locate_array(frame), columns=list(K.FEATURE_COLUMNS))
