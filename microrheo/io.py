"""Input layer: lazy frame sequences, single stacks and feature tables, with their calibration.

What is read
------------
* a multi-page TIFF, ImageJ hyperstack or OME-TIFF (2D time series ``(t, y, x)`` or 3D time series
  ``(t, z, y, x)``), read one frame at a time (memory-mapped when the data are contiguous, page by
  page otherwise), so a 2 GB stack never needs 2 GB of memory;
* a folder of PNG or TIFF frames, sorted naturally (``frame_2`` before ``frame_10``), one file per
  time point (a TIFF file holding a z-stack makes a 3D time series);
* a CSV table of features already located by other software (columns ``x, y[, z], frame`` in
  pixels, as trackpy writes them).

Calibration
-----------
Pixel size, z step and frame interval are taken from the metadata when present and explicit
arguments override them:

* OME-TIFF: ``Pixels`` attributes ``PhysicalSizeX/Y/Z`` (+ ``...Unit``), ``TimeIncrement``
  (+ ``TimeIncrementUnit``);
* ImageJ TIFF: X/YResolution (pixels per ``unit``), ``spacing`` (z step, in ``unit``),
  ``finterval`` (s, or in ``tunit``);
* plain TIFF: X/YResolution with ResolutionUnit centimetre or inch. A resolution that gives a pixel
  larger than 20 um is a display resolution (72 dpi = 353 um) and is ignored.

PNG ``dpi`` is never used. Where neither metadata nor argument gives a value that is needed,
:class:`~labframe.errors.InputError` names the field.

Axes
----
``T`` is time and ``Z`` depth. A stack with a single non-spatial axis (ImageJ ``Z`` "slices",
generic ``I``, ``Q``...) and no ``T`` is read by :func:`open_frames` as a 2D *time series*
(ImageJ saves plain time-lapse stacks as "slices"), and by :func:`read_stack` as a z-stack. An
OME-TIFF (or tifffile-shaped file) whose metadata *label* that axis ``Z`` holds one z-stack:
:func:`open_frames` refuses it (a time series needs ``T``). Colour (``S``) or channel (``C``)
axes need ``channel=`` unless all colour channels are equal; a channel that does not exist
(e.g. ``channel=5`` of a grey or RGB image) is refused.

Damaged files
-------------
tifffile only logs a truncated file and reads what it can (e.g. the first page). Here a file
whose chain of pages ends early, whose ImageJ description announces more images than are
present, or whose pixel data reach past the end of the file is refused (InputError with the
number of readable pages).

Plausibility of the pixel size
------------------------------
Accepted: 1 nm .. 100 um per pixel (:data:`PIXEL_SIZE_RANGE_UM`); a value outside that which
would be inside read as nm gets the hint "did you give nm? 351 nm = 0.351 um". A pixel larger than
:data:`SUSPICIOUS_PIXEL_UM` (20 um; optical microscopes image beads with 0.05-2 um pixels) is
accepted with a :class:`~labframe.errors.PlausibilityWarning`.
"""

from __future__ import annotations

import contextlib
import copy
import logging
import math
import os
import re
import struct
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import tifffile
from PIL import Image

from labframe import columns as C
from labframe.errors import InputError, PlausibilityWarning, check_finite_columns, check_range
from labframe.logs import logger_level
from labframe.tables import read_csv_table

__all__ = [
    "FrameSequence",
    "Stack",
    "open_frames",
    "clean_features",
    "read_features_csv",
    "read_stack",
]

TIFF_SUFFIXES = (".tif", ".tiff")
IMAGE_SUFFIXES = (".png", *TIFF_SUFFIXES)

#: physical ranges accepted for calibrations (microscopy: 1 nm .. 100 um pixels; fast cameras up
#: to ~1 MHz, time-lapse down to one frame a day). A length outside the range that would be inside
#: it read as nm gets the hint "did you give nm?"
PIXEL_SIZE_RANGE_UM = (1e-3, 100.0)
FRAME_INTERVAL_RANGE_S = (1e-7, 86400.0)
_MAX_METADATA_PIXEL_UM = 20.0
#: a lateral pixel larger than this (um) is accepted but warned about: optical microscopes image
#: beads with 0.05-2 um pixels (100x .. 4x objectives on usual cameras); 20-100 um pixels
#: occur only for macro imaging, and often mean a value given in nm (or mm) by mistake
SUSPICIOUS_PIXEL_UM = 20.0

_LENGTH_TO_UM = {
    "m": 1e6,
    "meter": 1e6,
    "cm": 1e4,
    "centimeter": 1e4,
    "mm": 1e3,
    "millimeter": 1e3,
    "um": 1.0,
    "µm": 1.0,
    "μm": 1.0,
    "\\u00b5m": 1.0,
    "micron": 1.0,
    "microns": 1.0,
    "micrometer": 1.0,
    "micrometre": 1.0,
    "nm": 1e-3,
    "nanometer": 1e-3,
    "å": 1e-4,
    "angstrom": 1e-4,
    "pm": 1e-6,
}
_TIME_TO_S = {
    "s": 1.0,
    "sec": 1.0,
    "second": 1.0,
    "seconds": 1.0,
    "ms": 1e-3,
    "msec": 1e-3,
    "millisecond": 1e-3,
    "us": 1e-6,
    "µs": 1e-6,
    "μs": 1e-6,
    "microsecond": 1e-6,
    "ns": 1e-9,
    "min": 60.0,
    "minute": 60.0,
    "minutes": 60.0,
    "h": 3600.0,
    "hr": 3600.0,
    "hour": 3600.0,
    "hours": 3600.0,
}


def _natural_key(path: Path):
    """Sort key that orders embedded integers numerically (frame_2 < frame_10)."""
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", path.name)]


# --------------------------------------------------------------------------- metadata


@dataclass
class _Calibration:
    pixel_size_um: float | None = None
    z_step_um: float | None = None
    frame_interval_s: float | None = None
    notes: list[str] = field(default_factory=list)
    origin: dict[str, str] = field(default_factory=dict)


def _converted(value, unit, factors: dict[str, float], default_unit: str) -> float | None:
    """``value`` in ``unit`` (a metadata unit string) scaled by ``factors``; None if unknown."""
    if value is None:
        return None
    unit = default_unit if unit is None else str(unit).strip().lower()
    factor = factors.get(unit)
    return None if factor is None else float(value) * factor


def _length_um(value, unit) -> float | None:
    return _converted(value, unit, _LENGTH_TO_UM, "um")


def _time_s(value, unit) -> float | None:
    return _converted(value, unit, _TIME_TO_S, "s")


def _resolution_px_per_unit(page) -> tuple[float | None, float | None, int]:
    tags = page.tags
    out = []
    for name in ("XResolution", "YResolution"):
        tag = tags.get(name)
        if tag is None:
            out.append(None)
            continue
        num, den = tag.value
        out.append(num / den if den else None)
    unit_tag = tags.get("ResolutionUnit")
    unit = int(unit_tag.value) if unit_tag is not None else 2
    return out[0], out[1], unit


def _ome_calibration(xml: str, cal: _Calibration, path: Path) -> None:
    try:
        root = ET.fromstring(xml)
    except ET.ParseError:
        cal.notes.append(f"{path.name}: OME-XML could not be parsed; its calibration was ignored")
        return
    pixels = None
    for elem in root.iter():
        if elem.tag.rsplit("}", 1)[-1] == "Pixels":
            pixels = elem
            break
    if pixels is None:
        return
    a = pixels.attrib
    sx = _length_um(a.get("PhysicalSizeX"), a.get("PhysicalSizeXUnit"))
    sy = _length_um(a.get("PhysicalSizeY"), a.get("PhysicalSizeYUnit"))
    sz = _length_um(a.get("PhysicalSizeZ"), a.get("PhysicalSizeZUnit"))
    dt = _time_s(a.get("TimeIncrement"), a.get("TimeIncrementUnit"))
    _set_lateral(cal, sx, sy, "OME PhysicalSizeX/Y", path)
    if sz is not None:
        cal.z_step_um, cal.origin["z_step_um"] = sz, "OME PhysicalSizeZ"
    if dt is not None:
        cal.frame_interval_s, cal.origin["frame_interval_s"] = dt, "OME TimeIncrement"


def _set_lateral(cal: _Calibration, sx, sy, origin: str, path: Path) -> None:
    if sx is None and sy is None:
        return
    sx = sx if sx is not None else sy
    sy = sy if sy is not None else sx
    if not (sx > 0 and sy > 0):
        return
    if abs(sx - sy) > 0.01 * max(sx, sy):
        raise InputError(
            f"non-square pixels ({sx:g} x {sy:g} um) in the metadata are not supported",
            file=path,
            key="pixel_size_um",
            expected="square pixels (resample the images first)",
        )
    cal.pixel_size_um, cal.origin["pixel_size_um"] = sx, origin


def _tiff_calibration(tif, path: Path) -> _Calibration:
    """Calibration from an open ``tifffile.TiffFile`` (OME first, then ImageJ, then tags)."""
    cal = _Calibration()
    page = tif.pages.first if hasattr(tif.pages, "first") else tif.pages[0]
    if tif.is_ome and tif.ome_metadata:
        _ome_calibration(tif.ome_metadata, cal, path)
    ij = tif.imagej_metadata if tif.is_imagej else None
    xres, yres, resunit = _resolution_px_per_unit(page)
    if ij is not None:
        unit = ij.get("unit")
        if cal.pixel_size_um is None and xres and unit is not None:
            factor = _length_um(1.0, unit)
            if factor is not None:
                _set_lateral(
                    cal,
                    factor / xres,
                    factor / yres if yres else None,
                    "ImageJ resolution + unit",
                    path,
                )
        if cal.z_step_um is None and ij.get("spacing") is not None and unit is not None:
            z = _length_um(ij["spacing"], unit)
            if z is not None:
                cal.z_step_um, cal.origin["z_step_um"] = z, "ImageJ spacing"
        if cal.frame_interval_s is None and ij.get("finterval"):
            dt = _time_s(ij["finterval"], ij.get("tunit"))
            if dt is not None:
                cal.frame_interval_s, cal.origin["frame_interval_s"] = dt, "ImageJ finterval"
    if cal.pixel_size_um is None and xres and resunit in (2, 3):
        per_um = xres / (25400.0 if resunit == 2 else 10000.0)
        size = 1.0 / per_um
        if size <= _MAX_METADATA_PIXEL_UM:
            ysize = (25400.0 if resunit == 2 else 10000.0) / yres if yres else None
            _set_lateral(cal, size, ysize, "TIFF X/YResolution", path)
        else:
            cal.notes.append(
                f"{path.name}: TIFF resolution gives {size:.4g} um per pixel, a display "
                "resolution rather than a microscope calibration; ignored"
            )
    return cal


def _check_calibration_value(name, value, rng, unit, path) -> float:
    """``check_range`` with a hint when a length in um looks like one given in nm."""
    try:
        return check_range(name, value, rng[0], rng[1], unit, file=path)
    except InputError as exc:
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise exc from None
        if unit == "um" and math.isfinite(v) and rng[0] <= v * 1e-3 <= rng[1]:
            raise InputError(
                f"{v:g} um is outside the physical range; did you give nm? "
                f"{v:g} nm = {v * 1e-3:g} um",
                file=path,
                key=name,
                expected=f"{rng[0]:g} <= {name} <= {rng[1]:g} {unit}",
            ) from None
        raise


def _warn_large_pixel(name, value, unit, path, notes) -> None:
    """PlausibilityWarning (and a note) for a lateral pixel above :data:`SUSPICIOUS_PIXEL_UM`."""
    if name != "pixel_size_um" or value <= SUSPICIOUS_PIXEL_UM:
        return
    msg = (
        f"{Path(path).name}: pixel size {value:g} um per pixel is unusually large for optical "
        f"microscopy (> {SUSPICIOUS_PIXEL_UM:g} um; a 10x objective gives ~0.65 um); check the "
        f"unit (did you mean {value * 1e-3:g} um = {value:g} nm?)"
    )
    notes.append(msg)
    warnings.warn(msg, PlausibilityWarning, stacklevel=4)


def _resolve(
    name: str,
    argument: float | None,
    metadata: float | None,
    meta_origin: str | None,
    path: Path,
    notes: list[str],
    rng: tuple[float, float],
    unit: str,
    needed: bool,
) -> float | None:
    if argument is not None:
        value = _check_calibration_value(name, argument, rng, unit, path)
        _warn_large_pixel(name, value, unit, path, notes)
        if metadata is not None and abs(metadata - value) > 0.01 * value:
            notes.append(
                f"{name} = {value:g} {unit} given overrides the metadata value "
                f"{metadata:g} {unit} ({meta_origin})"
            )
        return value
    if metadata is not None:
        try:
            value = check_range(name, metadata, rng[0], rng[1], unit, file=path)
        except InputError as exc:
            raise InputError(
                f"metadata ({meta_origin}) gives {metadata:g} {unit}, outside the physical "
                f"range; give --{name.replace('_', '-')} explicitly",
                file=path,
                key=name,
                expected=f"{rng[0]:g} <= {name} <= {rng[1]:g} {unit}",
            ) from exc
        _warn_large_pixel(name, value, unit, path, notes)
        return value
    if needed:
        raise InputError(
            "missing calibration: the file's metadata does not give it and no value was passed",
            file=path,
            key=name,
            expected=f"--{name.replace('_', '-')} (or the matching metadata)",
        )
    return None


# --------------------------------------------------------------------------- axes planning


@dataclass(frozen=True)
class _AxisPlan:
    """How to cut one frame out of an array with tifffile's ``axes``."""

    axes: str  # series axes, e.g. "TZCYX"
    shape: tuple[int, ...]
    time_axis: int | None
    z_axis: int | None
    channel_axis: int | None
    channel: int | None

    @property
    def n_frames(self) -> int:
        return 1 if self.time_axis is None else self.shape[self.time_axis]

    def selector(self, t: int) -> tuple:
        sel: list = []
        for i, (ax, _n) in enumerate(zip(self.axes, self.shape, strict=True)):
            if i == self.time_axis:
                sel.append(t)
            elif i == self.z_axis or ax in "YX":
                sel.append(slice(None))
            elif i == self.channel_axis:
                sel.append(self.channel)
            else:
                sel.append(0)  # size-1 axis
        return tuple(sel)

    @property
    def frame_shape(self) -> tuple[int, ...]:
        out = []
        if self.z_axis is not None:
            out.append(self.shape[self.z_axis])
        out.append(self.shape[self.axes.index("Y")])
        out.append(self.shape[self.axes.index("X")])
        return tuple(out)


def _plan_axes(axes: str, shape, *, channel, path: Path, lone_axis: str) -> _AxisPlan:
    """Assign time, depth and channel axes.

    ``lone_axis`` says what a single non-spatial, non-channel axis without ``T`` means:
    ``"T"`` (frames of a time series) or ``"Z"`` (a z-stack).
    """
    shape = tuple(int(n) for n in shape)
    if "Y" not in axes or "X" not in axes:
        raise InputError(
            f"image axes {axes!r} have no Y and X", file=path, key="axes", expected="...YX"
        )
    time_axis = z_axis = channel_axis = None
    others = []
    colour = []
    for i, (ax, n) in enumerate(zip(axes, shape, strict=True)):
        if ax in "YX":
            continue
        if ax in "CS":
            if n > 1:
                colour.append(i)
            continue
        if n == 1:
            continue
        if ax == "T":
            time_axis = i
        elif ax == "Z":
            z_axis = i
        else:
            others.append(i)
    if others:
        if len(others) > 1 or (time_axis is not None and z_axis is not None):
            raise InputError(
                f"cannot tell time from depth in axes {axes!r} with shape {shape}",
                file=path,
                key="axes",
                expected="at most a T and a Z axis besides Y, X and a channel axis",
            )
        if time_axis is None and lone_axis == "T":
            time_axis = others[0]
        elif z_axis is None:
            z_axis = others[0]
        else:
            time_axis = others[0]
    if time_axis is None and z_axis is not None and lone_axis == "T":
        time_axis, z_axis = z_axis, None
    if len(colour) > 1:
        raise InputError(
            f"more than one channel axis in {axes!r} with shape {shape}",
            file=path,
            key="channel",
            expected="one channel axis",
        )
    if colour:
        channel_axis = colour[0]
        n = shape[channel_axis]
        if channel is None:
            channel = -1  # decided by the caller (equal channels -> 0, else error)
        elif not (0 <= int(channel) < n):
            raise InputError(
                f"channel {channel} does not exist: the image has {n} channels",
                file=path,
                key="channel",
                expected=f"0 <= channel < {n}",
            )
        channel = int(channel)
    else:
        if channel is not None and int(channel) != 0:
            raise InputError(
                f"channel {channel} does not exist: the image has 1 channel (grey)",
                file=path,
                key="channel",
                expected="no --channel (or channel 0) for a single-channel image",
            )
        channel = None
    return _AxisPlan(axes, shape, time_axis, z_axis, channel_axis, channel)


def _reorder(arr: np.ndarray, plan: _AxisPlan) -> np.ndarray:
    """Array cut with ``plan.selector`` -> (z, y, x) or (y, x) order."""
    kept = []
    for i, ax in enumerate(plan.axes):
        if i == plan.z_axis:
            kept.append("Z")
        elif ax in "YX":
            kept.append(ax)
    want = ["Z", "Y", "X"] if plan.z_axis is not None else ["Y", "X"]
    if kept != want:
        arr = np.transpose(arr, [kept.index(a) for a in want])
    return arr


def _colour_error(path: Path, n: int) -> InputError:
    return InputError(
        f"image with {n} colour channels that differ; choose one",
        file=path,
        key="channel",
        expected=f"--channel 0..{n - 1} (e.g. 1 for the green channel)",
    )


# --------------------------------------------------------------------------- readers


def _quiet_tifffile():
    """tifffile logs (and reads on) where a file is odd: inside our reads only its errors count."""
    return logger_level("tifffile", logging.ERROR)


class _LogList(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.messages: list[str] = []

    def emit(self, record):
        self.messages.append(record.getMessage())


@contextlib.contextmanager
def _tifffile_log():
    """Collect tifffile's log messages (it logs, and reads on, where a file is damaged)."""
    logger = logging.getLogger("tifffile")
    handler = _LogList()
    old = logger.propagate
    logger.addHandler(handler)
    logger.propagate = False
    try:
        with _quiet_tifffile():
            yield handler.messages
    finally:
        logger.removeHandler(handler)
        logger.propagate = old


def _open_tiff(path: Path, **flags):
    """Open a TIFF; its pages and series are parsed here, tifffile's messages kept in ``log``."""
    try:
        with _tifffile_log() as log:
            tif = tifffile.TiffFile(path, **flags)
            if not flags and _is_split_series(tif):
                # a stack written page by page as one-page series of one shape: read the pages
                # as one generic series instead
                tif.close()
                tif = tifffile.TiffFile(path, is_shaped=False)
            len(tif.pages)  # parse the chain of pages and the series while collecting messages
            _ = tif.series
        tif.microrheo_log = list(log)
        return tif
    except FileNotFoundError:
        raise InputError("file not found", file=path, key="input") from None
    except Exception as exc:  # tifffile raises TiffFileError, ValueError, struct.error...
        raise InputError(
            f"not a readable TIFF ({type(exc).__name__}: {exc})",
            file=path,
            key="input",
            expected="a TIFF / OME-TIFF file",
        ) from None


def _is_split_series(tif) -> bool:
    try:
        series = tif.series
    except Exception:
        return False
    if len(series) < 2 or not tif.is_shaped:
        return False
    first = series[0]
    return all(
        s.shape == first.shape and s.dtype == first.dtype and len(s.pages) == 1 for s in series
    )


def _next_ifd_offset(tif, page) -> int | None:
    """Offset of the IFD that follows ``page`` in the file (0 at the end of the chain)."""
    t = tif.tiff
    fh = tif.filehandle
    try:
        fh.seek(page.offset)
        (n_tags,) = struct.unpack(t.tagnoformat, fh.read(t.tagnosize))
        fh.seek(page.offset + t.tagnosize + n_tags * t.tagsize)
        (nxt,) = struct.unpack(t.offsetformat, fh.read(t.offsetsize))
    except Exception:  # the IFD itself is cut off
        return None
    return int(nxt)


def _page_end(page) -> int:
    offsets, counts = page.dataoffsets, page.databytecounts
    return max((o + c for o, c in zip(offsets, counts, strict=True)), default=0)


def _truncated_error(tif, path: Path, size: int, detail: str, n_expected=None) -> InputError:
    n_ok = 0
    try:
        for page in tif.pages:
            if page is None or _page_end(page) > size:
                break
            n_ok += 1
    except Exception:  # a damaged page header ends the readable part
        pass
    of = f" of {n_expected}" if n_expected else ""
    return InputError(
        f"truncated or corrupt TIFF, the file is incomplete ({detail}); "
        f"only {n_ok}{of} readable page(s)",
        file=path,
        key="image data",
        expected="a complete file (was the copy or the acquisition interrupted?)",
    )


#: tifffile log messages that mean the file ends early or its structure is damaged
_DAMAGE_MESSAGE = re.compile(r"invalid (value|page) offset|corrupt|truncat", re.IGNORECASE)


def _check_tiff_complete(tif, series, path: Path) -> None:
    """Raise InputError if the file is truncated (tifffile only logs and reads what it can).

    Checks that tifffile reported no tag or page beyond the end of the file, that the chain of
    image file directories ends properly (the last page points to no next page), that an ImageJ stack has the number of images its description announces, and
    that every page's pixel data (offsets + byte counts) lie inside the file.
    """
    size = os.path.getsize(path)
    try:
        pages = tif.pages
        n_pages = len(pages)
        last = pages[-1] if n_pages else None
    except Exception as exc:  # tifffile raises TiffFileError on a cut page header
        raise _truncated_error(tif, path, size, f"{exc}; file size {size} bytes") from None
    damaged = [m for m in getattr(tif, "microrheo_log", []) if _DAMAGE_MESSAGE.search(m)]
    if damaged:  # e.g. the OME-XML at the end of the file is cut off: tifffile drops the tag
        raise _truncated_error(tif, path, size, f"tifffile: {damaged[0]}; file size {size} bytes")
    if n_pages:
        nxt = _next_ifd_offset(tif, last) if last is not None else None
        if nxt is None or nxt != 0:
            where = "" if nxt is None else f" at byte {nxt}"
            raise _truncated_error(
                tif, path, size, f"the next page's header{where} is missing; file size {size} bytes"
            )
    ij = tif.imagej_metadata if tif.is_imagej else None
    if ij and ij.get("images"):
        n_images = int(ij["images"])
        n_planes = int(
            np.prod([n for ax, n in zip(series.axes, series.shape, strict=True) if ax not in "YXS"])
        )
        if n_planes < n_images:
            raise _truncated_error(
                tif, path, size, f"ImageJ announces {n_images} images", n_expected=n_images
            )
    if series.dataoffset is not None:
        end = series.dataoffset + series.nbytes
        if end > size:
            raise _truncated_error(
                tif, path, size, f"image data need {end} bytes, the file has {size}"
            )
        return
    n_expected = int(np.prod(series.shape[: len(series.shape) - len(series.keyframe.shape)]))
    if len(series.pages) < n_expected:
        raise _truncated_error(
            tif, path, size, f"{len(series.pages)} of {n_expected} pages present", n_expected
        )
    for k, page in enumerate(series.pages):
        if page is None or _page_end(page) > size:
            raise _truncated_error(
                tif, path, size, f"page {k} extends past the end of the file ({size} bytes)"
            )


class _TiffReader:
    """Lazy access to the frames of one TIFF series (memory map or page by page)."""

    def __init__(self, path: Path, plan: _AxisPlan, page_ndim: int, contiguous: bool):
        self.path = path
        self.plan = plan
        self.page_ndim = page_ndim
        self.contiguous = contiguous
        self._pid = None
        self._tif = None
        self._mm = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state.update(_pid=None, _tif=None, _mm=None)
        return state

    def _ensure_open(self):
        if self._pid == os.getpid() and (self._mm is not None or self._tif is not None):
            return
        # (re)open after a fork: a shared file descriptor would share its offset
        self._pid = os.getpid()
        self._mm = None
        self._tif = None
        if self.contiguous:
            try:
                with _quiet_tifffile():
                    self._mm = tifffile.memmap(self.path, series=0, mode="r")
                return
            except Exception:
                self._mm = None
        self._tif = _open_tiff(self.path)

    def read(self, t: int) -> np.ndarray:
        self._ensure_open()
        sel = self.plan.selector(t)
        try:
            if self._mm is not None:
                arr = np.array(self._mm[sel])
            else:
                with _quiet_tifffile():
                    arr = self._read_pages(sel)
        except InputError:
            raise
        except Exception as exc:
            raise InputError(
                f"frame {t} could not be read ({type(exc).__name__}: {exc})",
                file=self.path,
                key="image data",
            ) from None
        return _reorder(arr, self.plan)

    def _read_pages(self, sel: tuple) -> np.ndarray:
        shape = self.plan.shape
        n_outer = len(shape) - self.page_ndim
        outer_shape = shape[:n_outer]
        outer_sel = sel[:n_outer]
        inner_sel = sel[n_outer:]
        grids = [
            np.arange(n)[s] if isinstance(s, slice) else np.array([s])
            for s, n in zip(outer_sel, outer_shape, strict=True)
        ]
        mesh = np.meshgrid(*grids, indexing="ij") if grids else []
        keys = (
            np.ravel_multi_index([m.ravel() for m in mesh], outer_shape).tolist() if grids else [0]
        )
        data = self._tif.asarray(key=keys if len(keys) > 1 else keys[0], series=0)
        if len(keys) == 1:
            data = data[np.newaxis]
        kept_outer = [len(g) for g, s in zip(grids, outer_sel, strict=True) if isinstance(s, slice)]
        data = data.reshape(*kept_outer, *data.shape[1:])
        return data[(Ellipsis, *inner_sel)] if inner_sel else data

    def close(self):
        if self._tif is not None and self._pid == os.getpid():
            self._tif.close()
        self._tif = None
        self._mm = None
        self._pid = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # interpreter shutdown: nothing left to close
            pass


def _image_header(path: Path) -> tuple[tuple[int, ...], str, np.dtype | None]:
    """(shape, axes, dtype) of one image file without reading its pixels."""
    if path.suffix.lower() in TIFF_SUFFIXES:
        tif = _open_tiff(path)
        try:
            s = tif.series[0]
            return tuple(s.shape), s.axes, np.dtype(s.dtype)
        finally:
            tif.close()
    try:
        with Image.open(path) as im:
            w, h = im.size
            bands = len(im.getbands())
    except FileNotFoundError:
        raise InputError("file not found", file=path, key="input") from None
    except Exception as exc:
        raise InputError(
            f"not a readable image ({type(exc).__name__}: {exc})", file=path, key="input"
        ) from None
    return ((h, w) if bands == 1 else (h, w, bands)), ("YX" if bands == 1 else "YXS"), None


def _read_tiff(path: Path, *, calibration: bool = True):
    """(pixel data of series 0, its axes, calibration or None) of a whole TIFF.

    Refuses truncated files.
    """
    tif = _open_tiff(path)
    try:
        series = tif.series[0]
        _check_tiff_complete(tif, series, path)
        cal = _tiff_calibration(tif, path) if calibration else None
        with _quiet_tifffile():
            data = series.asarray()
        return data, series.axes, cal
    except InputError:
        raise
    except Exception as exc:
        raise InputError(
            f"image data could not be read ({type(exc).__name__}: {exc})",
            file=path,
            key="image data",
        ) from None
    finally:
        tif.close()


def _read_image_file(path: Path) -> tuple[np.ndarray, str]:
    if path.suffix.lower() in TIFF_SUFFIXES:
        data, axes, _ = _read_tiff(path, calibration=False)
        return data, axes
    try:
        with Image.open(path) as im:
            arr = np.asarray(im)
    except FileNotFoundError:
        raise InputError("file not found", file=path, key="input") from None
    except Exception as exc:
        raise InputError(
            f"image data could not be read ({type(exc).__name__}: {exc})",
            file=path,
            key="image data",
        ) from None
    return arr, ("YX" if arr.ndim == 2 else "YXS")


class _FolderReader:
    def __init__(self, files: list[Path], plan: _AxisPlan):
        self.files = files
        self.plan = plan

    def read(self, t: int) -> np.ndarray:
        arr, axes = _read_image_file(self.files[t])
        if tuple(arr.shape) != self.plan.shape:
            raise InputError(
                f"frame shape {arr.shape} differs from the first frame's {self.plan.shape}",
                file=self.files[t],
                key="frame shape",
                expected="all frames of one shape",
            )
        return _reorder(np.asarray(arr[self.plan.selector(0)]), self.plan)

    def close(self):
        pass


# --------------------------------------------------------------------------- FrameSequence


class FrameSequence:
    """Lazy, calibrated sequence of frames (use :func:`open_frames` to make one).

    ``len(seq)`` is the number of time points; ``seq[i]`` reads frame ``i`` from disk and returns a
    float64 array of shape ``(y, x)`` (2D) or ``(z, y, x)`` (3D). :meth:`raw` returns the same
    frame in the file's own dtype (what the tracker feeds to trackpy, whose ``invert`` and mass
    scaling depend on the integer range).

    Attributes
    ----------
    source : Path
        The file or folder.
    pixel_size_um : float
        Lateral pixel size, um.
    voxel_size_um : (3,) tuple of float or None
        ``(z, y, x)`` voxel size in um for 3D frames; None for 2D.
    frame_interval_s : float
        Time between frames, s.
    ndim_spatial : int
        2 or 3.
    frame_shape : tuple of int
        ``(y, x)`` or ``(z, y, x)``, pixels.
    channel : int or None
        Colour channel used (None for grey images).
    dtype : numpy.dtype
        dtype of :meth:`raw` frames.
    notes : list of str
        What was decided about the metadata (overrides, ignored display resolutions...).
    calibration_origin : dict
        Where each calibration value came from ("argument" or the metadata field).
    """

    def __init__(
        self,
        *,
        source,
        reader,
        n_frames,
        frame_shape,
        dtype,
        pixel_size_um,
        z_step_um,
        frame_interval_s,
        channel,
        notes,
        calibration_origin,
    ):
        self.source = Path(source)
        self._reader = reader
        self._n = int(n_frames)
        self.frame_shape = tuple(int(n) for n in frame_shape)
        self.dtype = np.dtype(dtype)
        self.pixel_size_um = float(pixel_size_um)
        self.frame_interval_s = float(frame_interval_s)
        self.ndim_spatial = len(self.frame_shape)
        self.voxel_size_um = (
            (float(z_step_um), self.pixel_size_um, self.pixel_size_um)
            if self.ndim_spatial == 3
            else None
        )
        self.channel = channel
        self.notes = list(notes)
        self.calibration_origin = dict(calibration_origin)
        self._frames = range(self._n)

    def __len__(self) -> int:
        return len(self._frames)

    def _index(self, i) -> int:
        if not isinstance(i, (int, np.integer)):
            raise TypeError(f"frame index must be an integer, not {type(i).__name__}")
        n = len(self._frames)
        i = int(i)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"frame {i} out of range (the sequence has {n} frames)")
        return self._frames[i]

    def raw(self, i: int) -> np.ndarray:
        """Frame ``i`` in the file's dtype, shape :attr:`frame_shape`."""
        return np.ascontiguousarray(self._reader.read(self._index(i)))

    def __getitem__(self, i):
        """Frame ``i`` as float64; a slice gives a lazy sub-sequence (renumbered from 0)."""
        if isinstance(i, slice):
            sub = copy.copy(self)
            sub._frames = self._frames[i]
            return sub
        return self.raw(i).astype(np.float64)

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self[i]

    def close(self) -> None:
        self._reader.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __repr__(self) -> str:
        vox = (
            f"voxel_size_um={self.voxel_size_um}"
            if self.voxel_size_um
            else f"pixel_size_um={self.pixel_size_um:g}"
        )
        return (
            f"FrameSequence({str(self.source)!r}, {len(self)} frames of {self.frame_shape}, "
            f"{vox}, frame_interval_s={self.frame_interval_s:g})"
        )


def _with_channel(plan: _AxisPlan, c: int | None) -> _AxisPlan:
    return _AxisPlan(plan.axes, plan.shape, plan.time_axis, plan.z_axis, plan.channel_axis, c)


def _decide_channel(plan: _AxisPlan, read_first, path: Path) -> _AxisPlan:
    """Resolve ``channel=-1`` (not given): equal colour planes -> 0, else InputError.

    ``read_first(plan_c)`` returns the first frame cut with the plan ``plan_c``.
    """
    if plan.channel != -1:
        return plan
    n = plan.shape[plan.channel_axis]
    n_colour = 3 if n == 4 else n  # RGBA: alpha is not image
    ref = read_first(_with_channel(plan, 0))
    for c in range(1, n_colour):
        if not np.array_equal(ref, read_first(_with_channel(plan, c))):
            raise _colour_error(path, n)
    return _with_channel(plan, 0)


def open_frames(
    path,
    *,
    channel: int | None = None,
    pixel_size_um: float | None = None,
    frame_interval_s: float | None = None,
    z_step_um: float | None = None,
) -> FrameSequence:
    """Open a stack or a folder of frames as a lazy, calibrated :class:`FrameSequence`.

    Parameters
    ----------
    path : str or Path
        A multi-page TIFF / OME-TIFF / ImageJ hyperstack (``(t, y, x)`` or ``(t, z, y, x)``), or
        a folder of PNG/TIFF frames (one time point per file, natural sort order).
    channel : int, optional
        Colour/channel index for RGB(A) or multi-channel images (e.g. 1 = green). Needed unless
        the colour channels are all equal.
    pixel_size_um : float, optional
        Lateral pixel size, um. Overrides the metadata.
    frame_interval_s : float, optional
        Time between frames, s. Overrides the metadata.
    z_step_um : float, optional
        z step of 3D frames, um. Overrides the metadata; needed for 3D data only.

    Returns
    -------
    FrameSequence

    Raises
    ------
    InputError
        Missing or unreadable file, truncated TIFF, frames of mixed shape, channel needed or
        out of range, missing or unphysical calibration.

    Examples
    --------
    A synthetic movie written as an ImageJ TIFF with its calibration, opened lazily:

    >>> import tempfile
    >>> from microrheo.synthetic import make_synthetic_video
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     video = make_synthetic_video(Path(tmp) / "beads.tif", model="newtonian",
    ...                                  viscosity_Pa_s=0.05, n_particles=6, n_frames=30,
    ...                                  frame_interval_s=0.01, shape_px=(64, 64), seed=1)
    ...     with open_frames(video.path) as seq:
    ...         print(len(seq), seq.frame_shape, seq[0].dtype, seq.frame_interval_s)
    30 (64, 64) float64 0.01
    """
    path = Path(path)
    if not path.exists():
        raise InputError("file or folder not found", file=path, key="input")
    if path.is_dir():
        return _open_folder(path, channel, pixel_size_um, frame_interval_s, z_step_um)
    if path.suffix.lower() not in TIFF_SUFFIXES:
        raise InputError(
            f"unsupported file type {path.suffix!r}",
            file=path,
            key="input",
            expected="a .tif/.tiff stack, a folder of PNG/TIFF frames or a features .csv",
        )
    tif = _open_tiff(path)
    try:
        try:
            series = tif.series[0]
        except Exception as exc:
            raise InputError(f"not a readable TIFF ({exc})", file=path, key="input") from None
        _check_tiff_complete(tif, series, path)
        cal = _tiff_calibration(tif, path)
        cal.notes.extend(f"{path.name}: tifffile: {m}" for m in tif.microrheo_log)
        _refuse_single_z_stack(tif, series, path)
        plan = _plan_axes(series.axes, series.shape, channel=channel, path=path, lone_axis="T")
        page_ndim = len(series.keyframe.shape)
        contiguous = series.dataoffset is not None
        dtype = np.dtype(series.dtype)
    finally:
        tif.close()
    if plan.channel == -1:

        def read_first(p):
            r = _TiffReader(path, p, page_ndim, contiguous)
            try:
                return r.read(0)
            finally:
                r.close()

        plan = _decide_channel(plan, read_first, path)
    reader = _TiffReader(path, plan, page_ndim, contiguous)
    return _finish(
        path,
        reader,
        plan,
        dtype,
        cal,
        pixel_size_um,
        frame_interval_s,
        z_step_um,
        channel=plan.channel,
    )


def _refuse_single_z_stack(tif, series, path: Path) -> None:
    """InputError for a file whose metadata label its only non-spatial axis as depth (Z).

    OME-TIFF and tifffile's shaped files say ``Z`` explicitly: such a file is one z-stack, not a
    time series. ImageJ's ``slices`` (also ``Z`` in tifffile) stay time, because ImageJ saves a
    plain time-lapse as slices.
    """
    if tif.is_imagej or not (tif.is_ome or tif.is_shaped):
        return
    sizes = dict(zip(series.axes, series.shape, strict=True))
    if sizes.get("Z", 1) > 1 and sizes.get("T", 1) == 1:
        others = [a for a, n in sizes.items() if a not in "ZYXCS" and n > 1]
        if others:
            return
        axes = "".join(a for a in series.axes if a in "ZYX")
        raise InputError(
            f"the file holds one z-stack (axes {axes}) of {sizes['Z']} planes, not a time series; "
            "tracking needs a time series (a T axis: a 2D video or a TZYX stack)",
            file=path,
            key="axes",
            expected="T as the time axis (for chain shapes of one stack use chainshape contour)",
        )


def _finish(path, reader, plan, dtype, cal, pixel_size_um, frame_interval_s, z_step_um, *, channel):
    notes = list(cal.notes)
    origin = {}
    px = _resolve(
        "pixel_size_um",
        pixel_size_um,
        cal.pixel_size_um,
        cal.origin.get("pixel_size_um"),
        path,
        notes,
        PIXEL_SIZE_RANGE_UM,
        "um",
        True,
    )
    origin["pixel_size_um"] = (
        "argument" if pixel_size_um is not None else cal.origin.get("pixel_size_um")
    )
    dt = _resolve(
        "frame_interval_s",
        frame_interval_s,
        cal.frame_interval_s,
        cal.origin.get("frame_interval_s"),
        path,
        notes,
        FRAME_INTERVAL_RANGE_S,
        "s",
        True,
    )
    origin["frame_interval_s"] = (
        "argument" if frame_interval_s is not None else cal.origin.get("frame_interval_s")
    )
    three_d = plan.z_axis is not None
    dz = _resolve(
        "z_step_um",
        z_step_um,
        cal.z_step_um,
        cal.origin.get("z_step_um"),
        path,
        notes,
        PIXEL_SIZE_RANGE_UM,
        "um",
        three_d,
    )
    if three_d:
        origin["z_step_um"] = "argument" if z_step_um is not None else cal.origin.get("z_step_um")
    return FrameSequence(
        source=path,
        reader=reader,
        n_frames=plan.n_frames,
        frame_shape=plan.frame_shape,
        dtype=dtype,
        pixel_size_um=px,
        z_step_um=dz,
        frame_interval_s=dt,
        channel=channel,
        notes=notes,
        calibration_origin=origin,
    )


def _list_frames(folder: Path) -> list[Path]:
    files = sorted(
        (
            p
            for p in folder.iterdir()
            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
        ),
        key=_natural_key,
    )
    if not files:
        raise InputError(
            "folder holds no PNG or TIFF frames",
            file=folder,
            key="input",
            expected="files ending in .png, .tif or .tiff",
        )
    return files


def _open_folder(folder, channel, pixel_size_um, frame_interval_s, z_step_um):
    files = _list_frames(folder)
    shape0, axes0, dtype0 = _image_header(files[0])
    for f in files[1:]:
        shape, _, _ = _image_header(f)
        if shape != shape0:
            raise InputError(
                f"frame shape {shape} differs from {files[0].name}'s {shape0}",
                file=f,
                key="frame shape",
                expected="all frames of one shape",
            )
    cal = _Calibration()
    if files[0].suffix.lower() in TIFF_SUFFIXES:
        tif = _open_tiff(files[0])
        try:
            cal = _tiff_calibration(tif, files[0])
        finally:
            tif.close()
    first, axes0 = _read_image_file(files[0])
    if tuple(first.shape) != shape0:  # pragma: no cover - header and data disagree
        raise InputError("header and data shapes differ", file=files[0], key="frame shape")
    # a frame file holds one time point: its own leading axis is depth
    plan = _plan_axes(axes0, shape0, channel=channel, path=files[0], lone_axis="Z")
    if plan.time_axis is not None:
        raise InputError(
            f"a frame file holds a time series (axes {axes0!r})",
            file=files[0],
            key="axes",
            expected="one time point per file",
        )
    plan = _decide_channel(plan, lambda p: np.asarray(first[p.selector(0)]), files[0])
    plan = _AxisPlan(plan.axes, plan.shape, None, plan.z_axis, plan.channel_axis, plan.channel)
    reader = _FolderReader(files, plan)
    dtype = np.asarray(first).dtype if dtype0 is None else dtype0
    seq = _finish(
        folder,
        reader,
        plan,
        dtype,
        cal,
        pixel_size_um,
        frame_interval_s,
        z_step_um,
        channel=plan.channel,
    )
    seq._n = len(files)
    seq._frames = range(len(files))
    return seq


# --------------------------------------------------------------------------- read_stack


@dataclass(frozen=True)
class Stack:
    """One image or stack, for chain-shape analysis.

    Attributes
    ----------
    data : ndarray
        Pixel data in the file's dtype, axes as :attr:`axes`.
    axes : str
        ``"YX"``, ``"ZYX"`` or ``"TZYX"``.
    voxel_um : (3,) tuple
        ``(z, y, x)`` voxel size, um; z is None for ``"YX"`` (and for a ``"TZYX"`` stack with a
        single z plane whose step is not known).
    frame_interval_s : float or None
        Time between frames for ``"TZYX"``, s, when known.
    source : Path
    """

    data: np.ndarray
    axes: str
    voxel_um: tuple
    frame_interval_s: float | None
    source: Path


def read_stack(path, *, channel: int | None = None, voxel_um=None) -> Stack:
    """Read one image or stack (TIFF, OME-TIFF, PNG) with its voxel size.

    Parameters
    ----------
    path : str or Path
        The image file.
    channel : int, optional
        Channel for colour / multi-channel images (needed unless the colour channels are equal).
    voxel_um : float or tuple of float, optional
        Voxel size in um: a float (lateral pixel size), ``(y, x)`` or ``(z, y, x)``; a None
        element keeps the metadata value. Arguments win over metadata.

    Returns
    -------
    Stack

    Raises
    ------
    InputError
        Unreadable or truncated file, missing channel choice, missing or unphysical voxel size.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", file=path, key="input")
    arg_z = arg_y = arg_x = None
    if voxel_um is not None:
        if np.isscalar(voxel_um):
            arg_y = arg_x = float(voxel_um)
        else:
            vals = list(voxel_um)
            if len(vals) == 2:
                arg_y, arg_x = vals
            elif len(vals) == 3:
                arg_z, arg_y, arg_x = vals
            else:
                raise InputError(
                    f"voxel_um has {len(vals)} values",
                    file=path,
                    key="voxel_um",
                    expected="a float, (y, x) or (z, y, x) in um",
                )
    if (
        arg_y is not None
        and arg_x is not None
        and abs(float(arg_y) - float(arg_x)) > 0.01 * float(arg_x)
    ):
        raise InputError(
            "non-square pixels are not supported",
            file=path,
            key="voxel_um",
            expected="equal y and x sizes",
        )
    lateral_arg = arg_x if arg_x is not None else arg_y
    cal = _Calibration()
    if path.suffix.lower() in TIFF_SUFFIXES:
        data, axes, cal = _read_tiff(path)
    elif path.suffix.lower() == ".png":
        data, axes = _read_image_file(path)
    else:
        raise InputError(
            f"unsupported file type {path.suffix!r}",
            file=path,
            key="input",
            expected="a .tif/.tiff/.png image",
        )
    plan = _plan_axes(axes, data.shape, channel=channel, path=path, lone_axis="Z")
    plan = _decide_channel(plan, lambda p: np.asarray(data[p.selector(0)]), path)
    frames = []
    for t in range(plan.n_frames):
        frames.append(_reorder(np.asarray(data[plan.selector(t)]), plan))
    if plan.time_axis is not None:
        out = np.stack(frames)
        if out.ndim == 3:
            out = out[:, np.newaxis]
        out_axes = "TZYX"
    else:
        out = frames[0]
        out_axes = "ZYX" if out.ndim == 3 else "YX"
    notes: list[str] = []
    px = _resolve(
        "pixel_size_um",
        lateral_arg,
        cal.pixel_size_um,
        cal.origin.get("pixel_size_um"),
        path,
        notes,
        PIXEL_SIZE_RANGE_UM,
        "um",
        True,
    )
    nz = out.shape[-3] if out.ndim >= 3 else 1
    dz = _resolve(
        "z_step_um",
        arg_z,
        cal.z_step_um,
        cal.origin.get("z_step_um"),
        path,
        notes,
        PIXEL_SIZE_RANGE_UM,
        "um",
        out_axes != "YX" and nz > 1,
    )
    dt = None
    if out_axes == "TZYX" and cal.frame_interval_s is not None:
        dt = check_range(
            "frame_interval_s", cal.frame_interval_s, *FRAME_INTERVAL_RANGE_S, "s", file=path
        )
    return Stack(
        data=np.ascontiguousarray(out),
        axes=out_axes,
        voxel_um=(None if out_axes == "YX" else dz, px, px),
        frame_interval_s=dt,
        source=path,
    )


# --------------------------------------------------------------------------- features CSV


def read_features_csv(path) -> pd.DataFrame:
    """Read a table of already-located features.

    Parameters
    ----------
    path : str or Path
        CSV with columns ``x, y[, z], frame`` (pixels; frame numbers 0-based integers), as
        trackpy writes them, read by :func:`labframe.tables.read_csv_table` (comma, ``;`` or
        tab delimited, decimal commas); further numeric columns (``mass, size, ecc, signal``...) are kept.
        An unnamed index column and a ``particle`` column (it is re-linked) are dropped.

    Returns
    -------
    DataFrame
        RangeIndex; ``frame`` int64, positions float64.

    Raises
    ------
    InputError
        Missing file or column, non-numeric or NaN value, non-integer or negative frame.
    """

    path = Path(path)
    # the lab-table reader: ``;``/tab delimiters, decimal commas, BOM, ``#`` comments
    df = read_csv_table(path, what="features table", key="input")
    return clean_features(df, file=path)


def clean_features(df: pd.DataFrame, *, file=None) -> pd.DataFrame:
    """Validate a table of located features (see :func:`read_features_csv`); returns a copy.

    Raises
    ------
    InputError
        Missing column, non-numeric or NaN value, non-integer or negative frame, no rows.
    """
    path = file
    df = df.reset_index(drop=True)
    df = df.loc[:, [c for c in df.columns if not str(c).startswith("Unnamed:")]]
    df = df.drop(columns=[c for c in (C.PARTICLE,) if c in df.columns])
    pos = [C.X_PX, C.Y_PX] + ([C.Z_PX] if C.Z_PX in df.columns else [])
    check_finite_columns(df, [*pos, C.FRAME], file=path)
    if len(df) == 0:
        raise InputError("no rows", file=path, key=C.FRAME, expected="at least one feature")
    out = pd.DataFrame(index=pd.RangeIndex(len(df)))
    frame = pd.to_numeric(df[C.FRAME]).to_numpy(dtype=float)
    bad = (frame != np.round(frame)) | (frame < 0)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"frame number {df[C.FRAME].iloc[row]!r} in data row {row + 1} is not a "
            "non-negative integer",
            file=path,
            key=C.FRAME,
            expected="frame numbers 0, 1, 2, ...",
        )
    out[C.FRAME] = frame.astype(np.int64)
    for col in pos:
        out[col] = pd.to_numeric(df[col]).to_numpy(dtype=np.float64)
    for col in df.columns:
        if col in out.columns:
            continue
        values = pd.to_numeric(df[col], errors="coerce")
        if values.notna().all():
            out[col] = values.to_numpy()
    return out


def is_features_csv(path) -> bool:
    """True for a path that names a CSV file (the already-located-features input)."""
    p = Path(path)
    return p.suffix.lower() == ".csv"


def frame_memory_bytes(seq: FrameSequence) -> int:
    """Bytes one raw frame of ``seq`` takes in memory."""
    return int(math.prod(seq.frame_shape) * seq.dtype.itemsize)
