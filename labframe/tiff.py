"""OME-TIFF with its calibration, for Fiji/Bio-Formats, napari and OMERO.

:func:`write_ome_tiff` writes an image, a time series or a stack as OME-TIFF (tifffile writes the
OME-XML): the pixel size goes into ``Pixels/@PhysicalSizeX`` and ``@PhysicalSizeY``, the z step
into ``@PhysicalSizeZ`` (all with unit ``µm``), the frame interval into ``@TimeIncrement`` (unit
``s``). :func:`microrheo.io.open_frames` and :func:`microrheo.io.read_stack` read them back.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from labframe.errors import InputError, check_range

__all__ = ["OME_AXES", "write_ome_tiff"]

#: axis letters an OME-TIFF may have, in the order OME stores them (T, C, Z, Y, X; S: RGB samples)
OME_AXES = "TCZYXS"


def write_ome_tiff(
    path: str | os.PathLike,
    array,
    *,
    axes: str,
    pixel_size_um: float,
    z_step_um: float | None = None,
    frame_interval_s: float | None = None,
    compression: str | None = None,
) -> Path:
    """Write ``array`` as an OME-TIFF with physical sizes and time increment.

    Parameters
    ----------
    path : str or Path
        The file to write (by convention ending in ``.ome.tif``). Written through a temporary
        file and a rename: never left half-written.
    array : ndarray
        The image data, e.g. ``(t, y, x)``, ``(z, y, x)`` or ``(t, z, y, x)``.
    axes : str
        One letter per dimension of ``array`` from ``T, C, Z, Y, X`` (and ``S`` for RGB samples),
        e.g. ``"TYX"``, ``"ZYX"``, ``"TZYX"``; must contain ``Y`` and ``X``.
    pixel_size_um : float
        Lateral pixel size (square pixels), um.
    z_step_um : float, optional
        Distance between z planes, um; required when ``axes`` has ``Z``.
    frame_interval_s : float, optional
        Time between frames, s; required when ``axes`` has ``T``.
    compression : str, optional
        A tifffile compression (``"zlib"``); None writes uncompressed data (memory-mappable).

    Returns
    -------
    Path

    Raises
    ------
    InputError
        Axes that do not match the array, or a missing or unphysical calibration.

    Examples
    --------
    >>> import tempfile, tifffile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     p = write_ome_tiff(Path(tmp) / "s.ome.tif", np.zeros((2, 3, 8, 8), np.uint16),
    ...                        axes="TZYX", pixel_size_um=0.1, z_step_um=0.5, frame_interval_s=2)
    ...     with tifffile.TiffFile(p) as tif:
    ...         'PhysicalSizeZ="0.5"' in tif.ome_metadata
    True
    """
    import tifffile

    arr = np.asarray(array)
    ax = str(axes).upper()
    if len(ax) != arr.ndim or set(ax) - set(OME_AXES) or len(set(ax)) != len(ax):
        raise InputError(
            f"axes {axes!r} for an array of shape {arr.shape}",
            key="axes",
            expected=f"{arr.ndim} distinct letters of {OME_AXES!r}",
        )
    if "Y" not in ax or "X" not in ax:
        raise InputError(f"axes {axes!r} have no Y and X", key="axes", expected="e.g. 'TYX'")
    meta: dict = {
        "axes": ax,
        "PhysicalSizeX": check_range("pixel_size_um", pixel_size_um, 1e-4, 1e3, "um"),
        "PhysicalSizeXUnit": "µm",
    }
    meta["PhysicalSizeY"], meta["PhysicalSizeYUnit"] = meta["PhysicalSizeX"], "µm"
    if "Z" in ax:
        if z_step_um is None:
            raise InputError("a stack with a Z axis needs its z step", key="z_step_um")
        meta["PhysicalSizeZ"] = check_range("z_step_um", z_step_um, 1e-4, 1e4, "um")
        meta["PhysicalSizeZUnit"] = "µm"
    if "T" in ax:
        if frame_interval_s is None:
            raise InputError("a time series needs its frame interval", key="frame_interval_s")
        meta["TimeIncrement"] = check_range("frame_interval_s", frame_interval_s, 1e-9, 1e7, "s")
        meta["TimeIncrementUnit"] = "s"
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        tifffile.imwrite(
            tmp,
            arr,
            ome=True,
            photometric="rgb" if "S" in ax else "minisblack",
            compression=compression,
            metadata=meta,
        )
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path
