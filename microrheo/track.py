"""Tracking step: locate and link beads (trackpy's methods), filter, compute and remove drift.

The steps follow the trackpy walkthrough (Crocker & Grier 1996, doi:10.1006/jcis.1996.0217):

1. :func:`locate_features` - trackpy's ``locate`` on every frame, results in frame order. Engine
   ``"auto"`` (default) runs the fused numba path of :mod:`microrheo._locate_fast` (the same
   features, in threads that read their frames themselves) for 2D frames with one diameter, and
   trackpy's own ``locate`` in worker processes for the rest (3D, anisotropic diameters);
   ``processes=2`` uses both cores either way;
2. :func:`link_features` - trackpy's Crocker-Grier linker (``link_iter``), search range in um,
   memory, and trackpy's adaptive search (``adaptive_stop``/``adaptive_step``) for dense
   regions. Link engine ``"auto"`` (default) runs our numba linker (:mod:`microrheo._link_fast`,
   the same trajectory ids) without adaptive search and trackpy's ``link_iter`` with it. In
   :func:`track` linking runs in the calling thread *while* the workers locate later frames;
3. :func:`filter_stubs` (trajectories with fewer than ``min_length`` located points are dropped)
   and :func:`filter_appearance` (features with ``mass > min_mass``, ``size < max_size_px``,
   ``ecc < max_ecc`` are kept - a row filter, as in the walkthrough);
4. :func:`compute_drift` - trackpy's convention: the ensemble mean displacement between
   consecutive frames, summed over frames; subtracted from the positions in um.

:func:`track` runs all of it and returns a :class:`TrackingResult`.
"""

from __future__ import annotations

import collections
import hashlib
import json
import logging
import math
import multiprocessing
import os
import pickle
import shutil
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from labframe import columns as C
from labframe.errors import InputError, PlausibilityWarning, check_range
from labframe.logs import logger_level, warning_lines
from labframe.records import atomic_write_bytes, atomic_write_json
from microrheo.defaults import (
    DEFAULT_MIN_LENGTH_FRAMES,
    choose_minmass,
    default_min_length,
    drift_test,
    sample_frame_indices,
)
from microrheo.io import (
    FRAME_INTERVAL_RANGE_S,
    PIXEL_SIZE_RANGE_UM,
    FrameSequence,
    clean_features,
    is_features_csv,
    open_frames,
    read_features_csv,
)

__all__ = [
    "TrackingResult",
    "compute_drift",
    "filter_appearance",
    "filter_stubs",
    "filter_tracks",
    "link_features",
    "locate_features",
    "track",
]

#: frames per task sent to a locate worker (small enough to keep the linker fed)
_CHUNK_FRAMES = 4
#: below this many frames locating runs in one process (a pool costs more than it saves)
_MIN_FRAMES_FOR_POOL = 8


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class TrackingResult:
    """Trajectories, drift and bookkeeping of one tracking run.

    Attributes
    ----------
    tracks : DataFrame
        One row per feature kept: ``frame, particle, t_s, x_um, y_um[, z_um]`` (drift-corrected,
        um), the same positions in pixels ``x, y[, z]`` (drift-corrected, px; z in slices: what
        trackpy's ``emsd``/``imsd`` read), the positions as located ``x_px, y_px[, z_px]`` (not
        drift-corrected) and the trackpy feature properties (``mass, size, ecc, signal, raw_mass, ep``...). Sorted by
        particle, then frame; RangeIndex.
    drift : DataFrame
        ``frame, t_s, drift_x_um, drift_y_um[, drift_z_um]``: the ensemble drift of every frame
        from the first one, um (trackpy's ``compute_drift`` convention).
    counts : dict
        ``n_features`` (located), ``n_raw_trajectories`` (linked), ``n_after_stub_filter``,
        ``n_after_appearance_filter`` (trajectories with at least one kept feature).
    parameters : dict
        Every parameter used, with units in the names (calibration included).
    warnings : list of str
        Plausibility warnings, in plain words.
    choices : list of str
        Defaults chosen from the data (mass threshold, stub filter, drift correction) and how.
    """

    tracks: pd.DataFrame
    drift: pd.DataFrame
    counts: dict
    parameters: dict
    warnings: list = field(default_factory=list)
    choices: list = field(default_factory=list)

    @property
    def dims(self) -> int:
        """Number of spatial dimensions tracked (2 or 3)."""
        return 3 if C.Z_UM in self.tracks.columns else 2

    def drift_at_last_frame_um(self) -> dict:
        """Drift of the last frame, um, as ``{"x": .., "y": ..[, "z": ..]}``."""
        last = self.drift.iloc[-1]
        axes = ["x", "y"] + (["z"] if self.dims == 3 else [])
        return {a: float(last[f"drift_{a}_um"]) for a in axes}

    def report(self) -> str:
        """Plain-text summary."""
        c = self.counts
        d = self.drift_at_last_frame_um()
        px = self.parameters.get("pixel_size_um")
        drift_txt = ", ".join(f"{k} = {v:.3f} um" for k, v in d.items())
        lines = [
            f"features located:            {c['n_features']}",
            f"raw trajectories:            {c['n_raw_trajectories']}",
            f"after stub filter:           {c['n_after_stub_filter']}",
            f"after appearance filter:     {c['n_after_appearance_filter']}",
            f"drift at last frame:         {drift_txt}"
            + (
                f" ({', '.join(f'{k} = {v / px:.2f} px' for k, v in d.items() if k != 'z')})"
                if px
                else ""
            ),
        ]
        lines += warning_lines(self.warnings)
        return "\n".join(lines)


# --------------------------------------------------------------------------- validation


def _odd_diameter(value, name: str, ndim: int) -> tuple[int, ...]:
    vals = [value] * ndim if np.isscalar(value) else list(value)
    if len(vals) != ndim:
        raise InputError(
            f"{len(vals)} values for {ndim}D frames",
            key=name,
            expected=f"one integer or {ndim} integers (z, y, x)",
        )
    out = []
    for v in vals:
        try:
            iv = int(v)
        except (TypeError, ValueError):
            raise InputError(f"not an integer: {v!r}", key=name) from None
        if iv != v or iv < 3 or iv % 2 == 0:
            raise InputError(
                f"feature diameter {v!r} px is not an odd integer >= 3",
                key=name,
                expected="an odd integer number of pixels, a little larger than the bead image",
            )
        out.append(iv)
    return tuple(out)


def _z_diameter_from_lateral(diameter_px: int, pixel_size_um: float, z_step_um: float) -> int:
    """Odd z extent (slices) covering the same physical size as ``diameter_px`` laterally."""
    dz = diameter_px * pixel_size_um / z_step_um
    n = max(3, int(math.ceil(dz)))
    return n if n % 2 else n + 1


def _locate_kwargs(diameter, minmass, invert, separation, percentile, engine="trackpy") -> dict:
    """trackpy ``locate`` keywords, plus ``engine`` (resolved: "fast" or "trackpy")."""
    diam = diameter[0] if len(set(diameter)) == 1 else tuple(diameter)
    kw: dict[str, Any] = {
        "diameter": diam,
        "minmass": float(minmass),
        "invert": bool(invert),
        "percentile": float(percentile),
        "engine": engine,
    }
    if separation is not None:
        kw["separation"] = separation
    return kw


#: ``engine`` values of :func:`locate_features` and :func:`track`
LOCATE_ENGINES = ("auto", "fast", "trackpy")
#: ``link_engine`` values of :func:`link_features` and :func:`track`
LINK_ENGINES = ("auto", "fast", "trackpy")


def _frames_dtype(frames) -> np.dtype:
    if isinstance(frames, FrameSequence):
        return frames.dtype
    return np.asarray(frames[0]).dtype if len(frames) else np.dtype(np.float64)


def _resolve_engine(engine, ndim, dtype, diameter, separation) -> tuple[str, str | None]:
    """("fast" or "trackpy", why "auto" fell back to trackpy or None) for a locate call.

    ``"auto"`` takes the fused numba path (:mod:`microrheo._locate_fast`, the same features as
    trackpy's ``locate``) where it applies: 2D frames of uint8, uint16 or float, one diameter,
    one separation; trackpy everywhere else. ``"fast"`` refuses what the fast path does not
    cover; ``"trackpy"`` always uses trackpy.
    """
    if engine not in LOCATE_ENGINES:
        raise InputError(f"{engine!r}", key="engine", expected=" or ".join(LOCATE_ENGINES))
    if engine == "trackpy":
        return "trackpy", None
    from microrheo._locate_fast import fast_path_refusal

    why = fast_path_refusal(ndim, dtype, diameter, separation)
    if why is None:
        return "fast", None
    if engine == "fast":
        raise InputError(
            f"the fast locate engine does not cover {why}",
            key="engine",
            expected="engine 'auto' or 'trackpy' for these frames",
        )
    return "trackpy", why


def _resolve_link_engine(link_engine, adaptive: bool) -> tuple[str, str | None]:
    """("fast" or "trackpy", why "auto" fell back to trackpy or None) for a link call.

    ``"auto"`` takes our linker (:mod:`microrheo._link_fast`, trackpy's trajectory ids) unless
    the adaptive search is asked for, which only trackpy's linker does; ``"fast"`` refuses the
    adaptive search; ``"trackpy"`` always uses ``trackpy.link_iter``.
    """
    if link_engine not in LINK_ENGINES:
        raise InputError(f"{link_engine!r}", key="link_engine", expected=" or ".join(LINK_ENGINES))
    if link_engine == "trackpy":
        return "trackpy", None
    if not adaptive:
        return "fast", None
    if link_engine == "fast":
        raise InputError(
            "the fast link engine has no adaptive search",
            key="link_engine",
            expected="link engine 'auto' or 'trackpy' with --adaptive-stop-um",
        )
    return "trackpy", "the adaptive search (adaptive_stop_um)"


# --------------------------------------------------------------------------- locating

_WORKER_FRAMES = None
_WORKER_KW: dict = {}


def _quiet_trackpy():
    """trackpy logs every linked frame at INFO: inside our calls only its warnings show.

    Enter it after ``import trackpy`` (its first import sets its logger's level itself).
    """
    return logger_level("trackpy", logging.WARNING)


def _read_frame(frames, i: int) -> np.ndarray:
    if isinstance(frames, FrameSequence):
        return frames.raw(i)
    return np.asarray(frames[i])


_FAST_LOCATORS: dict = {}


def _fast_locator(kw: dict, dtype):
    """The :class:`~microrheo._locate_fast.FastLocator` of these keywords (made once)."""
    from microrheo._locate_fast import FastLocator

    key = (json.dumps(kw, sort_keys=True, default=str), np.dtype(dtype).str)
    loc = _FAST_LOCATORS.get(key)
    if loc is None:
        loc = FastLocator(
            kw["diameter"],
            dtype,
            minmass=kw["minmass"],
            invert=kw["invert"],
            separation=kw.get("separation"),
            percentile=kw["percentile"],
        )
        _FAST_LOCATORS[key] = loc
    return loc


def _locate_one(frames, i: int, kw: dict, read_lock=None) -> pd.DataFrame:
    if read_lock is None:
        image = _read_frame(frames, i)
    else:
        with read_lock:
            image = _read_frame(frames, i)
    kw = dict(kw)
    if kw.pop("engine", "trackpy") == "fast":
        f = _fast_locator(kw, image.dtype)(image)
        f[C.FRAME] = np.int64(i)
        return f
    return _trackpy_locate(image, kw, i)


def _trackpy_locate(image: np.ndarray, kw: dict, i: int) -> pd.DataFrame:
    import trackpy  # ~1 s to import (numba, pims): only when locating or linking
    from trackpy.preprocessing import invert_image

    if kw.pop("invert", False):
        # trackpy's own inversion (max of the dtype minus the image), applied here because
        # locate(invert=True) is deprecated in trackpy
        image = invert_image(image)
    # trackpy's uncertainty estimate divides by the mass of empty features: harmless 1/0;
    # its pandas deprecation notices are not ours to fix and would flood stderr per frame
    with (
        np.errstate(divide="ignore", invalid="ignore"),
        warnings.catch_warnings(),
        _quiet_trackpy(),
    ):
        warnings.simplefilter("ignore", RuntimeWarning)
        for cat in (DeprecationWarning, PendingDeprecationWarning, FutureWarning):
            warnings.filterwarnings("ignore", category=cat, module=r"trackpy(\.|$)")
        # "no maxima survived" / "completely black" for an empty frame: the count check after
        # linking reports it
        warnings.filterwarnings("ignore", category=UserWarning, module=r"trackpy\.(feature|find)")
        f = trackpy.locate(image, **kw)
    f = _fix_misaligned_ep(f, image.ndim)
    f = f.reset_index(drop=True)
    f[C.FRAME] = np.int64(i)
    return f


def _fix_misaligned_ep(f: pd.DataFrame, ndim: int) -> pd.DataFrame:
    """Undo trackpy 0.7's misaligned per-axis ``ep_*`` columns (anisotropic 3D, pandas >= 2).

    trackpy concatenates a fresh-index ``ep_z, ep_y, ep_x`` table to the mass-filtered features,
    whose index has gaps: the positions of the dropped rows come out as extra all-NaN rows. The
    ``ep`` rows are in feature order, so they are re-attached by position.
    """
    pos = [C.Z_PX, C.Y_PX, C.X_PX][-ndim:]
    if not len(f) or not all(c in f.columns for c in pos):
        return f
    lost = f[pos].isna().all(axis=1).to_numpy()
    if not lost.any():
        return f
    ep_cols = [c for c in f.columns if c.startswith("ep_")]
    good = f.loc[~lost].copy()
    ep_rows = f.loc[:, ep_cols].dropna(how="all")
    good = good.sort_index()
    if len(ep_rows) == len(good):
        good[ep_cols] = ep_rows.sort_index().to_numpy()
    else:  # cannot be re-aligned: leave the uncertainty out rather than attach wrong values
        good[ep_cols] = np.nan
    return good


def _worker_init(frames, kw):
    global _WORKER_FRAMES, _WORKER_KW
    _WORKER_FRAMES = frames
    _WORKER_KW = kw
    # a worker is a process of our pool: its logger state ends with it
    logging.getLogger("trackpy").setLevel(logging.WARNING)


def _worker_chunk(bounds: tuple[int, int]) -> list[pd.DataFrame]:
    start, stop = bounds
    return [_locate_one(_WORKER_FRAMES, i, _WORKER_KW) for i in range(start, stop)]


def _mp_context():
    """fork (the workers share the numba code trackpy compiled here) when it is safe.

    Forking a multi-threaded process can deadlock, so with other threads alive (or where fork
    does not exist) the workers are spawned; they then compile trackpy's kernels once each.
    """
    methods = multiprocessing.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        return multiprocessing.get_context("fork")
    return multiprocessing.get_context("spawn")


class _Checkpoint:
    """Located features saved chunk by chunk, so an interrupted run resumes where it stopped.

    The folder holds ``key.json`` (what was located, with which parameters) and one pickle per
    chunk of frames; a different key clears it.
    """

    def __init__(self, folder, key: dict):
        self.folder = Path(folder)
        self.key = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()
        key_file = self.folder / "key.json"
        self.resumed = 0
        if self.folder.exists():
            try:
                same = json.loads(key_file.read_text()).get("key") == self.key
            except (OSError, ValueError):
                same = False
            if not same:
                shutil.rmtree(self.folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        if not key_file.exists():
            atomic_write_json(key_file, {"key": self.key, "what": key})

    def _path(self, bounds) -> Path:
        return self.folder / f"frames_{bounds[0]:09d}_{bounds[1]:09d}.pkl"

    def get(self, bounds) -> list[pd.DataFrame] | None:
        path = self._path(bounds)
        if not path.exists():
            return None
        try:
            parts = pd.read_pickle(path)
        except Exception:  # a damaged chunk is located again
            return None
        self.resumed += bounds[1] - bounds[0]
        return parts

    def put(self, bounds, parts: list[pd.DataFrame]) -> None:
        atomic_write_bytes(self._path(bounds), pickle.dumps(parts, protocol=4))


def _checkpoint_key(frames, kw: dict) -> dict:
    import trackpy  # ~1 s to import (numba, pims): only when locating or linking

    key: dict[str, Any] = {"locate": kw, "trackpy": trackpy.__version__, "n": len(frames)}
    if isinstance(frames, FrameSequence):
        src = frames.source
        files = getattr(frames._reader, "files", None) or [src]
        key.update(
            source=str(src.resolve()),
            files=[(f.name, f.stat().st_size, f.stat().st_mtime_ns) for f in files],
            frames=[frames._frames.start, frames._frames.stop, frames._frames.step],
            channel=frames.channel,
            shape=frames.frame_shape,
        )
    else:
        key["data"] = [hash(np.asarray(frames[i]).tobytes()) for i in range(len(frames))]
    return key


def _read_lock(frames):
    """A lock around frame reads where the reader shares one open file (TIFF), else None."""
    reader = getattr(frames, "_reader", None)
    if reader is None or hasattr(reader, "files"):  # arrays, or one image file per frame
        return None
    return threading.Lock()


class _ThreadChunks:
    """``fn(chunk)`` for every chunk in a pool of threads, results in chunk order.

    At most ``window`` chunks are in flight, so located frames do not pile up while the
    linker (in the calling thread) is slower than the locators.
    """

    def __init__(self, fn, chunks, threads: int, window: int | None = None):
        from concurrent.futures import ThreadPoolExecutor

        self._pool = ThreadPoolExecutor(threads, thread_name_prefix="microrheo-locate")
        self._fn = fn
        self._todo = iter(chunks)
        self._window = window or 2 * threads + 2
        self._pending: collections.deque = collections.deque()

    def __iter__(self):
        while True:
            while len(self._pending) < self._window:
                c = next(self._todo, None)
                if c is None:
                    break
                self._pending.append(self._pool.submit(self._fn, c))
            if not self._pending:
                return
            yield self._pending.popleft().result()

    def terminate(self) -> None:
        for fut in self._pending:
            fut.cancel()
        self._pool.shutdown(wait=False, cancel_futures=True)

    def join(self) -> None:
        self._pool.shutdown(wait=True)


def _iter_located(
    frames,
    kw: dict,
    *,
    processes: int,
    progress: Callable[[int, int], None] | None,
    checkpoint: _Checkpoint | None = None,
) -> Iterator[pd.DataFrame]:
    """Yield the located features of every frame, in frame order (frame 0 first)."""
    n = len(frames)
    done = 0

    def tick():
        if progress is not None:
            progress(done, n)

    if n == 0:
        return
    chunks = [(0, 1)] + [(s, min(s + _CHUNK_FRAMES, n)) for s in range(1, n, _CHUNK_FRAMES)]
    cached = {c: checkpoint.get(c) for c in chunks} if checkpoint is not None else {}
    todo = [c for c in chunks if cached.get(c) is None]

    def finish(c, parts):
        if checkpoint is not None and cached.get(c) is None:
            checkpoint.put(c, parts)
        return parts

    fast = kw.get("engine") == "fast"
    read_lock = _read_lock(frames) if fast else None

    def serial(c):
        return [_locate_one(frames, i, kw, read_lock) for i in range(*c)]

    # the first chunk to locate runs in this process: it checks the parameters cheaply and
    # compiles (or loads) the numba code before the workers start
    first = todo[0] if todo else None
    pool_chunks = todo[1:]
    use_pool = processes > 1 and sum(b - a for a, b in pool_chunks) >= _MIN_FRAMES_FOR_POOL
    pool = None
    try:
        results = None
        for c in chunks:
            if cached.get(c) is not None:
                parts = cached[c]
            elif c == first:
                parts = finish(c, serial(c))
                if use_pool and fast:  # the fused kernels release the GIL: threads
                    pool = _ThreadChunks(serial, pool_chunks, processes)
                    results = iter(pool)
                elif use_pool:
                    ctx = _mp_context()
                    pool = ctx.Pool(processes, initializer=_worker_init, initargs=(frames, kw))
                    results = pool.imap(_worker_chunk, pool_chunks, chunksize=1)
            elif results is not None:
                parts = finish(c, next(results))
            else:
                parts = finish(c, serial(c))
            for f in parts:
                yield f
                done += 1
            tick()
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()


def locate_features(
    frames,
    *,
    diameter_px,
    minmass: float = 0.0,
    invert: bool = False,
    separation_px=None,
    percentile: float = 64.0,
    processes: int = 2,
    progress: Callable[[int, int], None] | None = None,
    engine: str = "auto",
) -> pd.DataFrame:
    """Locate features in every frame as trackpy's ``locate`` does, in parallel.

    Parameters
    ----------
    frames : FrameSequence or sequence of ndarray
        Frames ``(y, x)`` or ``(z, y, x)``; a :class:`~microrheo.io.FrameSequence` is read lazily
        (its native dtype is passed to trackpy, whose ``invert`` and mass scale depend on it).
    diameter_px : int or tuple of int
        Odd feature diameter, px (``(z, y, x)`` for 3D, z in slices).
    minmass : float
        Minimum integrated brightness (trackpy units), applied by trackpy while locating.
    invert : bool
        Dark features on a bright background.
    separation_px : float or tuple, optional
        Minimum separation of features, px (trackpy default: diameter + 1).
    percentile : float
        trackpy's percentile threshold for local maxima, 0-100.
    processes : int
        Worker processes for locating (frames are read inside the workers).
    progress : callable(done, total), optional
        Called in this process as frames are located.
    engine : {"auto", "fast", "trackpy"}
        ``"fast"``: the fused numba path (:mod:`microrheo._locate_fast`; 2D frames of uint8,
        uint16 or float, one diameter and separation), in ``processes`` threads; it gives
        trackpy's features (tests/microrheo/test_locate_fast.py checks it on bulk_water and
        synthetic videos). ``"trackpy"``: ``trackpy.locate`` in ``processes`` worker
        processes. ``"auto"`` (default): the fast path where it applies, trackpy elsewhere
        (3D, anisotropic diameters, other dtypes).

    Returns
    -------
    DataFrame
        trackpy's columns (``y, x[, z], mass, size, ecc, signal, raw_mass, ep``) plus ``frame``;
        RangeIndex, frame order.
    """
    ndim = len(np.shape(_read_frame(frames, 0))) if len(frames) else 2
    diameter = _odd_diameter(diameter_px, "diameter_px", ndim)
    resolved, _ = _resolve_engine(engine, ndim, _frames_dtype(frames), diameter, separation_px)
    kw = _locate_kwargs(diameter, minmass, invert, separation_px, percentile, resolved)
    parts = list(_iter_located(frames, kw, processes=processes, progress=progress))
    return _concat(parts)


def _concat(parts: list[pd.DataFrame]) -> pd.DataFrame:
    parts = [p for p in parts if len(p)]
    if not parts:
        return pd.DataFrame(columns=[C.Y_PX, C.X_PX, C.FRAME])
    return pd.concat(parts, ignore_index=True)


# --------------------------------------------------------------------------- linking


def _pos_columns(df: pd.DataFrame) -> list[str]:
    return [C.Z_PX, C.Y_PX, C.X_PX] if C.Z_PX in df.columns else [C.Y_PX, C.X_PX]


def _search_px(search_range_um, pixel_size_um, z_step_um, ndim):
    lateral = search_range_um / pixel_size_um
    if ndim == 3:
        return (search_range_um / z_step_um, lateral, lateral)
    return lateral


def _linking_log(verbose: bool):
    """trackpy's per-frame linking log ("Frame N: M trajectories present.") on or off.

    Sets the level of the ``trackpy.linking`` logger only (INFO when ``verbose``, else WARNING)
    for the block and restores it afterwards: trackpy's own logging configuration is left as it
    was.
    """
    return logger_level("trackpy.linking", logging.INFO if verbose else logging.WARNING)


class _StreamLinker:
    """Feed a linker one frame at a time (so linking overlaps locating).

    ``engine`` "fast" is our linker (:class:`~microrheo._link_fast.FastLinker`), "trackpy"
    trackpy's ``link_iter`` (resolved by :func:`_resolve_link_engine`).
    """

    def __init__(
        self,
        *,
        search_range,
        memory,
        adaptive_stop,
        adaptive_step,
        pos_columns,
        verbose=False,
        engine="trackpy",
    ):
        self.kw = {"memory": int(memory)}
        if adaptive_stop is not None:
            self.kw.update(adaptive_stop=adaptive_stop, adaptive_step=adaptive_step)
        self.search_range = search_range
        self.pos_columns = pos_columns
        self.verbose = bool(verbose)
        self.engine = engine

    def run(self, frame_dfs: Iterator[pd.DataFrame]) -> pd.DataFrame:
        """Link per-frame tables (frame order); their concatenation with ``particle`` added."""
        kept: list[pd.DataFrame] = []

        def positions():
            for f in frame_dfs:
                kept.append(f)
                yield (int(f[C.FRAME].to_numpy()[0]) if len(f) else None), self._positions(f)

        ids = self.link_positions(positions())
        out = _concat(kept)
        if len(out):
            out[C.PARTICLE] = ids
        else:
            out[C.PARTICLE] = pd.Series(dtype=np.int64)
        return out

    def _positions(self, f: pd.DataFrame) -> np.ndarray:
        """``(n, ndim)`` float64 positions (column by column: cheaper than a sub-table)."""
        if not len(f):
            return np.empty((0, len(self.pos_columns)))
        return np.column_stack([f[c].to_numpy(dtype=np.float64) for c in self.pos_columns])

    def link_positions(self, frames) -> np.ndarray:
        """Trajectory ids (int64, concatenated) of positions given frame by frame.

        ``frames`` yields ``(frame number or None for an empty frame, (n, ndim) positions)`` in
        frame order; frame numbers skipped are linked as empty frames (they count for memory).
        """
        ndim = len(self.pos_columns)

        def coords():
            expected = 0
            for t, pos in frames:
                t = expected if t is None else t
                while expected < t:  # frames with no feature at all
                    yield expected, np.empty((0, ndim))
                    expected += 1
                expected = t + 1
                yield t, pos

        with _linking_log(self.verbose):
            link = self._link_fast if self.engine == "fast" else self._link_trackpy
            return link(coords())

    @staticmethod
    def _oversize(detail) -> InputError:
        return InputError(
            f"linking failed: too many candidate links in a dense region ({detail})",
            key="search_range_um",
            expected="a smaller search range, or --adaptive-stop-um for adaptive search",
        )

    def _link_trackpy(self, coords) -> np.ndarray:
        import trackpy  # ~1 s to import (numba, pims): only when locating or linking
        from trackpy.linking import SubnetOversizeException

        ids: list = []
        try:
            with _quiet_trackpy():
                for _t, frame_ids in trackpy.link_iter(coords, self.search_range, **self.kw):
                    ids.extend(frame_ids)
        except SubnetOversizeException as exc:
            raise self._oversize(exc) from None
        return np.asarray(ids, dtype=np.int64)

    def _link_fast(self, coords) -> np.ndarray:
        from microrheo._link_fast import FastLinker, SubnetOversize

        linker = FastLinker(self.search_range, len(self.pos_columns), self.kw["memory"])
        log = logging.getLogger("trackpy.linking")
        levels = {n: logging.getLogger(n).level for n in ("trackpy", "trackpy.linking")}
        if self.verbose:
            # trackpy's per-frame lines, through trackpy's own log handler (its first import
            # sets its logger's level: both levels are restored below)
            import trackpy  # noqa: F401

            log.setLevel(logging.INFO)
        ids: list[np.ndarray] = []
        try:
            for k, (t, pos) in enumerate(coords):
                ids.append(linker.link(pos))
                if k and self.verbose:  # trackpy's line for every frame after the first
                    log.info("Frame %d: %d trajectories present.", t, len(pos))
        except SubnetOversize as exc:
            raise self._oversize(exc) from None
        finally:
            for name, level in levels.items():
                logging.getLogger(name).setLevel(level)
        return np.concatenate(ids) if ids else np.empty(0, np.int64)


def link_features(
    features: pd.DataFrame,
    *,
    search_range_um: float,
    pixel_size_um: float,
    z_step_um: float | None = None,
    memory: int = 0,
    adaptive_stop_um: float | None = None,
    adaptive_step: float = 0.95,
    verbose: bool = False,
    link_engine: str = "auto",
) -> pd.DataFrame:
    """Link located features into trajectories (trackpy's Crocker-Grier linker).

    Parameters
    ----------
    features : DataFrame
        ``x, y[, z], frame`` in pixels (z in slices). Not modified.
    search_range_um : float
        Largest displacement between frames, um (converted to px per axis).
    pixel_size_um : float
        Lateral pixel size, um.
    z_step_um : float, optional
        z step, um (needed when ``z`` is present).
    memory : int
        Frames a feature may vanish and still keep its trajectory.
    adaptive_stop_um : float, optional
        Enables trackpy's adaptive search: oversize subnetworks are retried with the search
        range reduced by ``adaptive_step`` down to this value, um.
    adaptive_step : float
        Factor by which the search range shrinks at each adaptive retry.
    verbose : bool
        Let trackpy log every linked frame (off by default; the logging level is restored).
    link_engine : {"auto", "fast", "trackpy"}
        ``"fast"``: our numba linker (:mod:`microrheo._link_fast`), which gives trackpy's
        trajectory ids (tests/microrheo/test_link_fast.py checks it); no adaptive search.
        ``"trackpy"``: ``trackpy.link_iter``. ``"auto"`` (default): fast, unless
        ``adaptive_stop_um`` is given.

    Returns
    -------
    DataFrame
        ``features`` sorted by frame (stable) with an int64 ``particle`` column; RangeIndex.
    """
    pos = _pos_columns(features)
    ndim = len(pos)
    if ndim == 3 and z_step_um is None:
        raise InputError("3D features need the z step", key="z_step_um")
    f = features.sort_values(C.FRAME, kind="stable").reset_index(drop=True)
    linker = _make_linker(
        search_range_um,
        pixel_size_um,
        z_step_um,
        memory,
        adaptive_stop_um,
        adaptive_step,
        pos,
        verbose=verbose,
        link_engine=link_engine,
    )
    if len(f) == 0:
        out = f.copy()
        out[C.PARTICLE] = pd.Series(dtype=np.int64)
        return out
    frames = f[C.FRAME].to_numpy()
    bounds = np.flatnonzero(np.diff(frames)) + 1
    starts = np.concatenate([[0], bounds])
    stops = np.concatenate([bounds, [len(f)]])
    xyz = linker._positions(f)
    f[C.PARTICLE] = linker.link_positions(
        (int(frames[a]), xyz[a:b]) for a, b in zip(starts, stops, strict=True)
    )
    return f


def _make_linker(
    search_range_um,
    pixel_size_um,
    z_step_um,
    memory,
    adaptive_stop_um,
    adaptive_step,
    pos,
    verbose=False,
    link_engine="auto",
):
    engine, _ = _resolve_link_engine(link_engine, adaptive_stop_um is not None)
    ndim = len(pos)
    search = _search_px(search_range_um, pixel_size_um, z_step_um, ndim)
    stop = None
    if adaptive_stop_um is not None:
        # in px per axis; for an anisotropic search trackpy rescales it by the search range
        stop = _search_px(adaptive_stop_um, pixel_size_um, z_step_um, ndim)
        if ndim == 3:
            stop = stop[-1] if len(set(search)) == 1 else np.asarray(stop)
    if ndim == 3 and len(set(search)) == 1:
        search = search[-1]  # isotropic voxels: trackpy's plain (unscaled) search
    return _StreamLinker(
        search_range=search,
        memory=memory,
        adaptive_stop=stop,
        adaptive_step=adaptive_step,
        pos_columns=pos,
        verbose=verbose,
        engine=engine,
    )


# --------------------------------------------------------------------------- filters


def filter_stubs(tracks: pd.DataFrame, *, min_length: int) -> pd.DataFrame:
    """Drop trajectories with fewer than ``min_length`` located points (trackpy's filter_stubs).

    Parameters
    ----------
    tracks : DataFrame
        With ``particle``. Not modified.
    min_length : int
        Minimum number of rows (located frames) a trajectory keeps.

    Returns
    -------
    DataFrame (RangeIndex)
    """
    counts = tracks.groupby(C.PARTICLE)[C.PARTICLE].transform("size")
    return tracks.loc[counts.to_numpy() >= int(min_length)].reset_index(drop=True)


def _size_values(tracks: pd.DataFrame) -> pd.Series | None:
    if C.SIZE in tracks.columns:
        return tracks[C.SIZE]
    lateral = [c for c in ("size_y", "size_x") if c in tracks.columns]
    return tracks[lateral].max(axis=1) if lateral else None


def filter_appearance(
    tracks: pd.DataFrame,
    *,
    min_mass: float | None = None,
    max_size_px: float | None = None,
    max_ecc: float | None = None,
) -> pd.DataFrame:
    """Keep features with ``mass > min_mass``, ``size < max_size_px`` and ``ecc < max_ecc``.

    A row filter, as in the trackpy walkthrough; a None bound is not applied. For 3D features
    without ``size`` the larger lateral size (``size_y``, ``size_x``) is used; ``ecc`` is not
    computed by trackpy in 3D and ``max_ecc`` then raises.

    Returns
    -------
    DataFrame (RangeIndex)
    """
    keep = np.ones(len(tracks), dtype=bool)
    if min_mass is not None:
        if C.MASS not in tracks.columns:
            raise InputError("the features have no 'mass' column", key="min_mass")
        keep &= tracks[C.MASS].to_numpy() > min_mass
    if max_size_px is not None:
        size = _size_values(tracks)
        if size is None:
            raise InputError("the features have no 'size' column", key="max_size_px")
        keep &= size.to_numpy() < max_size_px
    if max_ecc is not None:
        if C.ECC not in tracks.columns or (len(tracks) and tracks[C.ECC].isna().all()):
            raise InputError(
                "the features have no 'ecc' column (trackpy gives none in 3D)", key="max_ecc"
            )
        keep &= tracks[C.ECC].to_numpy() < max_ecc
    return tracks.loc[keep].reset_index(drop=True)


def filter_tracks(
    tracks: pd.DataFrame,
    *,
    min_length: int = 1,
    min_mass: float | None = None,
    max_size_px: float | None = None,
    max_ecc: float | None = None,
) -> pd.DataFrame:
    """:func:`filter_stubs` then :func:`filter_appearance` (the walkthrough's order)."""
    stubbed = filter_stubs(tracks, min_length=min_length)
    return filter_appearance(stubbed, min_mass=min_mass, max_size_px=max_size_px, max_ecc=max_ecc)


# --------------------------------------------------------------------------- drift


def _drift_px(tracks: pd.DataFrame, pos: list[str], frames: np.ndarray) -> np.ndarray:
    """Cumulative ensemble drift, px, at each of ``frames`` (sorted, unique).

    trackpy's convention: for each pair of consecutive frames present in ``tracks``, the mean
    displacement of the particles found in both; summed from the first frame present. Frames
    absent from ``tracks`` keep the drift of the frame before; frames before the first one, 0.
    """
    if len(tracks) == 0:
        return np.zeros((len(frames), len(pos)))
    present = np.unique(tracks[C.FRAME].to_numpy())
    rank = np.searchsorted(present, tracks[C.FRAME].to_numpy())
    order = np.lexsort((rank, tracks[C.PARTICLE].to_numpy()))
    part = tracks[C.PARTICLE].to_numpy()[order]
    r = rank[order]
    xyz = tracks[pos].to_numpy(dtype=np.float64)[order]
    pair = (part[1:] == part[:-1]) & (r[1:] == r[:-1] + 1)
    disp = (xyz[1:] - xyz[:-1])[pair]
    at = r[1:][pair]
    sums = np.zeros((len(present), len(pos)))
    n = np.zeros(len(present))
    np.add.at(sums, at, disp)
    np.add.at(n, at, 1.0)
    step = np.divide(sums, n[:, None], out=np.zeros_like(sums), where=n[:, None] > 0)
    cum = np.cumsum(step, axis=0)
    idx = np.searchsorted(present, frames, side="right") - 1
    out = np.zeros((len(frames), len(pos)))
    ok = idx >= 0
    out[ok] = cum[idx[ok]]
    return out


def compute_drift(
    tracks: pd.DataFrame,
    *,
    pixel_size_um: float,
    frame_interval_s: float,
    z_step_um: float | None = None,
    n_frames: int | None = None,
) -> pd.DataFrame:
    """Ensemble drift per frame (trackpy's ``compute_drift`` convention, no smoothing).

    Parameters
    ----------
    tracks : DataFrame
        ``frame, particle, x, y[, z]`` in pixels. Not modified.
    pixel_size_um, frame_interval_s : float
        Calibration (um per px, s per frame).
    z_step_um : float, optional
        z step, um (for 3D tracks).
    n_frames : int, optional
        Report frames ``0 .. n_frames-1`` (default: up to the last frame in ``tracks``).

    Returns
    -------
    DataFrame
        ``frame, t_s, drift_x_um, drift_y_um[, drift_z_um]``; the drift of frame 0 (and of
        every frame before the first tracked one) is 0.
    """
    pos = _pos_columns(tracks)
    last = int(tracks[C.FRAME].max()) if len(tracks) else 0
    n = last + 1 if n_frames is None else max(int(n_frames), last + 1)
    frames = np.arange(n)
    d = _drift_px(tracks, pos, frames)
    out = pd.DataFrame({C.FRAME: frames, C.T_S: frames * float(frame_interval_s)})
    scale = {C.X_PX: pixel_size_um, C.Y_PX: pixel_size_um, C.Z_PX: z_step_um}
    for axis in ("x", "y", "z"):
        if axis in pos:
            out[f"drift_{axis}_um"] = d[:, pos.index(axis)] * scale[axis]
    return out


# --------------------------------------------------------------------------- track


def _physical_tracks(tracks, drift, *, pixel_size_um, z_step_um, frame_interval_s, subtract):
    pos = _pos_columns(tracks)
    frame = tracks[C.FRAME].to_numpy()
    out = pd.DataFrame(
        {
            C.FRAME: frame.astype(np.int64),
            C.PARTICLE: tracks[C.PARTICLE].to_numpy().astype(np.int64),
            C.T_S: frame * float(frame_interval_s),
        }
    )
    scale = {C.X_PX: pixel_size_um, C.Y_PX: pixel_size_um, C.Z_PX: z_step_um}
    names = {C.X_PX: C.X_UM, C.Y_PX: C.Y_UM, C.Z_PX: C.Z_UM}
    for axis in (C.X_PX, C.Y_PX, C.Z_PX):
        if axis not in pos:
            continue
        um = tracks[axis].to_numpy(dtype=np.float64) * scale[axis]
        if subtract:
            um = um - drift[f"drift_{axis}_um"].to_numpy()[frame]
        out[names[axis]] = um
    # trackpy-facing x, y[, z]: the drift-corrected positions in px (x_um / pixel size), so
    # trackpy.emsd(tracks, mpp, fps) gives our MSD; the positions as located in x_px, y_px[, z_px]
    raw = {C.X_PX: C.X_LOCATED_PX, C.Y_PX: C.Y_LOCATED_PX, C.Z_PX: C.Z_LOCATED_PX}
    for axis in (C.X_PX, C.Y_PX, C.Z_PX):
        if axis in pos:
            out[axis] = out[names[axis]].to_numpy() / scale[axis]
    for axis in (C.X_PX, C.Y_PX, C.Z_PX):
        if axis in pos:
            out[raw[axis]] = tracks[axis].to_numpy(dtype=np.float64)
    for col in tracks.columns:
        if col not in out.columns:
            out[col] = tracks[col].to_numpy()
    out = out.sort_values([C.PARTICLE, C.FRAME], kind="stable").reset_index(drop=True)
    return out


def _plausibility(tracks, drift, search_px, pos, frame_shape, n_traj, pixel_size_um) -> list[str]:
    msgs = []
    if n_traj < 10:
        msgs.append(
            f"only {n_traj} trajectories survived the filters: ensemble averages will be noisy"
        )
    if len(tracks) > 1:
        order = np.lexsort((tracks[C.FRAME].to_numpy(), tracks[C.PARTICLE].to_numpy()))
        p = tracks[C.PARTICLE].to_numpy()[order]
        fr = tracks[C.FRAME].to_numpy()[order]
        lat = [c for c in pos if c != C.Z_PX]
        xy = tracks[lat].to_numpy(dtype=np.float64)[order]
        ok = (p[1:] == p[:-1]) & (fr[1:] == fr[:-1] + 1)
        if ok.sum() >= 20:
            steps = np.linalg.norm(np.diff(xy, axis=0)[ok], axis=1)
            lateral_search = search_px[-1] if isinstance(search_px, tuple) else search_px
            p95 = float(np.percentile(steps, 95))
            if p95 > 0.8 * lateral_search:
                msgs.append(
                    f"95% of frame-to-frame steps are below {p95:.2f} px, close to the search "
                    f"range ({lateral_search:.2f} px): trajectories may be cut; try a larger "
                    "search range"
                )
    if frame_shape is not None and len(drift):
        side_um = min(frame_shape[-2:]) * pixel_size_um
        lateral = [c for c in drift.columns if c in ("drift_x_um", "drift_y_um")]
        max_um = float(np.abs(drift[lateral].to_numpy()).max())
        if max_um > 0.25 * side_um:
            msgs.append(
                f"the ensemble drift reaches {max_um:.3g} um, more than a quarter of the field "
                f"of view ({side_um:.3g} um): flow or stage drift dominates; check the sample"
            )
    return msgs


def track(
    source,
    *,
    pixel_size_um: float | None = None,
    frame_interval_s: float | None = None,
    diameter_px=None,
    minmass: float | str = "auto",
    invert: bool = False,
    separation_px=None,
    percentile: float = 64.0,
    search_range_um: float,
    memory: int = 0,
    adaptive_stop_um: float | None = None,
    adaptive_step: float = 0.95,
    min_length: int | None = None,
    max_size_px: float | None = None,
    max_ecc: float | None = None,
    min_mass: float | None = None,
    drift_correction: bool | str = "auto",
    processes: int = 2,
    progress: Callable[[int, int], None] | None = None,
    channel: int | None = None,
    z_step_um: float | None = None,
    min_trajectories: int = 1,
    checkpoint_dir=None,
    verbose: bool = False,
    engine: str = "auto",
    link_engine: str = "auto",
) -> TrackingResult:
    """Locate, link, filter and drift-correct probe beads.

    Parameters
    ----------
    source : FrameSequence, str, Path or DataFrame
        Frames (a :class:`~microrheo.io.FrameSequence`, or a path that
        :func:`~microrheo.io.open_frames` opens), a features CSV path, or a DataFrame of
        already-located features (``x, y[, z], frame`` in pixels).
    pixel_size_um : float, optional
        Lateral pixel size, um; default: the frames' calibration (required for features).
    frame_interval_s : float, optional
        Time between frames, s; default: the frames' calibration (required for features).
    diameter_px : int or (3,) tuple of int
        Odd feature diameter, px (frames only). For 3D frames a single value is extended to z
        with the voxel aspect ratio (rounded up to an odd number of slices).
    minmass : float or "auto"
        trackpy's ``minmass`` (applied while locating). ``"auto"`` (default): chosen from the
        mass distribution of features located without a threshold in up to 20 frames
        (:func:`microrheo.defaults.choose_minmass`: the middle of the gap of a bimodal
        log-mass distribution; 0 when it is not bimodal); the choice and how it was made are in
        ``parameters["minmass_auto"]`` and ``choices``.
    invert : bool
        Dark beads on a bright background.
    separation_px : float or tuple, optional
        Minimum feature separation, px (trackpy default: diameter + 1).
    percentile : float
        trackpy's percentile threshold (0-100).
    search_range_um : float
        Largest displacement between frames, um.
    memory : int
        Frames a bead may vanish and keep its trajectory.
    adaptive_stop_um : float, optional
        Smallest search range of trackpy's adaptive search, um (None: not adaptive).
    adaptive_step : float
        Shrink factor of the adaptive search.
    min_length : int, optional
        Trajectories with fewer located points are dropped (stub filter). Default
        (:func:`microrheo.defaults.default_min_length`): 25 frames, at most a quarter of the
        frames, at least 2. A note is added when most trajectories are stubs.
    max_size_px, max_ecc, min_mass : float, optional
        Appearance filter: keep features with size < max_size_px (radius of gyration, px),
        ecc < max_ecc, mass > min_mass.
    drift_correction : {"auto", "on", "off"} or bool
        Subtract the ensemble drift (it is computed and reported either way). ``"auto"``
        (default): only when it is significant against the random walk of the ensemble mean
        (:func:`microrheo.defaults.drift_test`, 1 % false-alarm level); True is "on", False
        "off". ``parameters["drift_correction"]`` says whether it was subtracted.
    processes : int
        Processes for locating (2 uses both cores; linking overlaps with it).
    progress : callable(done, total), optional
        Progress callback (frames located).
    channel : int, optional
        Channel for colour frames, when ``source`` is a path.
    z_step_um : float, optional
        z step, um (3D frames or features with ``z``), when not in the metadata.
    min_trajectories : int
        Fewer trajectories after filtering raise :class:`~labframe.errors.InputError`.
    checkpoint_dir : str or Path, optional
        Save located features there chunk by chunk; a rerun with the same frames and locate
        parameters resumes from them (the caller removes the folder when done).
    verbose : bool
        Let trackpy log every linked frame (quiet by default).
    engine : {"auto", "fast", "trackpy"}
        Locate engine (see :func:`locate_features`): ``"auto"`` (default) uses the fused numba
        path, which gives trackpy's features, where it applies and trackpy elsewhere;
        ``parameters["locate_engine"]`` says which ran.
    link_engine : {"auto", "fast", "trackpy"}
        Link engine (see :func:`link_features`): ``"auto"`` (default) uses our numba linker,
        which gives trackpy's trajectory ids, except with the adaptive search (trackpy's
        linker); ``parameters["link_engine"]`` says which ran.

    Returns
    -------
    TrackingResult

    Raises
    ------
    InputError
        Bad or missing input or calibration, no particles found, too few trajectories.

    Examples
    --------
    Six beads in water rendered into a TIFF (calibration in its metadata), tracked:

    >>> import tempfile, warnings
    >>> from microrheo.synthetic import make_synthetic_video
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     video = make_synthetic_video(Path(tmp) / "beads.tif", model="newtonian",
    ...                                  viscosity_Pa_s=0.05, n_particles=6, n_frames=30,
    ...                                  frame_interval_s=0.01, shape_px=(64, 64), seed=1)
    ...     with warnings.catch_warnings():
    ...         warnings.simplefilter("ignore")  # "only 6 trajectories": noisy ensemble averages
    ...         res = track(video.path, diameter_px=9, minmass=1000, search_range_um=0.5,
    ...                     min_length=20, processes=1)
    >>> res.counts["n_after_appearance_filter"]
    6

    On the bulk_water sample movie (``../shared/data``), ``track("bulk_water", channel=1,
    pixel_size_um=0.3509, frame_interval_s=1 / 24, diameter_px=11, minmass=20, invert=True,
    search_range_um=5 * 0.3509, memory=3, min_length=25, min_mass=50, max_size_px=2.6,
    max_ecc=0.3)`` keeps 1059 trajectories (tests/microrheo/test_bulk_water.py checks it).
    """
    origin: dict[str, str] = {}
    file = None
    frames: FrameSequence | Sequence | None = None
    features: pd.DataFrame | None = None
    notes: list[str] = []
    if isinstance(source, pd.DataFrame):
        features = clean_features(source)
    elif isinstance(source, FrameSequence):
        frames = source
    elif isinstance(source, (str, os.PathLike)):
        file = Path(source)
        if is_features_csv(file):
            features = read_features_csv(file)
        else:
            frames = open_frames(
                file,
                channel=channel,
                pixel_size_um=pixel_size_um,
                frame_interval_s=frame_interval_s,
                z_step_um=z_step_um,
            )
    else:
        raise InputError(
            f"cannot track a {type(source).__name__}",
            key="source",
            expected="a FrameSequence, a path or a DataFrame of features",
        )

    if frames is not None:
        file = frames.source
        notes += frames.notes
        origin.update(frames.calibration_origin)
        if pixel_size_um is None:
            pixel_size_um = frames.pixel_size_um
        else:
            origin["pixel_size_um"] = "argument"
        if frame_interval_s is None:
            frame_interval_s = frames.frame_interval_s
        else:
            origin["frame_interval_s"] = "argument"
        if frames.ndim_spatial == 3:
            if z_step_um is None:
                z_step_um = frames.voxel_size_um[0]
            else:
                origin["z_step_um"] = "argument"
        ndim = frames.ndim_spatial
    else:
        if C.X_PX not in features.columns or C.Y_PX not in features.columns:
            raise InputError("features need columns x, y, frame", file=file, key="x")
        ndim = 3 if C.Z_PX in features.columns else 2
        for name, val in (("pixel_size_um", pixel_size_um), ("frame_interval_s", frame_interval_s)):
            if val is None:
                raise InputError(
                    "missing calibration: a features table carries none",
                    file=file,
                    key=name,
                    expected=f"--{name.replace('_', '-')}",
                )
            origin[name] = "argument"
        if ndim == 3:
            if z_step_um is None:
                raise InputError(
                    "missing calibration: 3D features need the z step",
                    file=file,
                    key="z_step_um",
                    expected="--z-step-um",
                )
            origin["z_step_um"] = "argument"

    pixel_size_um = check_range(
        "pixel_size_um", pixel_size_um, *PIXEL_SIZE_RANGE_UM, "um", file=file
    )
    frame_interval_s = check_range(
        "frame_interval_s", frame_interval_s, *FRAME_INTERVAL_RANGE_S, "s", file=file
    )
    if ndim == 3:
        z_step_um = check_range("z_step_um", z_step_um, *PIXEL_SIZE_RANGE_UM, "um", file=file)
    else:
        z_step_um = None
    search_range_um = check_range("search_range_um", search_range_um, 1e-6, 1e4, "um")
    if adaptive_stop_um is not None:
        adaptive_stop_um = check_range(
            "adaptive_stop_um", adaptive_stop_um, 1e-6, search_range_um, "um"
        )
        adaptive_step = check_range("adaptive_step", adaptive_step, 0.01, 0.999, "(factor)")
    memory = int(check_range("memory", memory, 0, 10_000, "frames"))
    min_length_given = min_length is not None
    if min_length_given:
        min_length = int(check_range("min_length", min_length, 1, 1e9, "frames"))
    drift_mode = _drift_mode(drift_correction)
    minmass_auto = isinstance(minmass, str)
    if minmass_auto and minmass != "auto":
        raise InputError(f"{minmass!r}", key="minmass", expected="'auto' or a number")
    if not minmass_auto:
        minmass = check_range("minmass", minmass, 0.0, 1e300, "(trackpy mass units)")
    choices: list[str] = []
    processes = int(check_range("processes", processes, 1, 512, "processes"))
    percentile = check_range("percentile", percentile, 0, 100, "%")
    if engine not in LOCATE_ENGINES:
        raise InputError(f"{engine!r}", key="engine", expected=" or ".join(LOCATE_ENGINES))
    link_resolved, link_fallback = _resolve_link_engine(link_engine, adaptive_stop_um is not None)
    if link_fallback is not None:
        choices.append(f"link engine trackpy (auto): the fast linker has no {link_fallback}")

    if ndim == 3:
        pos = [C.Z_PX, C.Y_PX, C.X_PX]
    else:
        pos = [C.Y_PX, C.X_PX]
    linker = _make_linker(
        search_range_um,
        pixel_size_um,
        z_step_um,
        memory,
        adaptive_stop_um,
        adaptive_step,
        pos,
        verbose=verbose,
        link_engine=link_engine,
    )
    params: dict[str, Any] = {
        "pixel_size_um": pixel_size_um,
        "frame_interval_s": frame_interval_s,
        "z_step_um": z_step_um,
        "calibration_origin": origin,
        "search_range_um": search_range_um,
        "search_range_px": linker.search_range,
        "memory_frames": memory,
        "adaptive_stop_um": adaptive_stop_um,
        "adaptive_step": adaptive_step if adaptive_stop_um is not None else None,
        "link_engine": link_resolved,
        "min_length_frames": min_length,
        "min_mass": min_mass,
        "max_size_px": max_size_px,
        "max_ecc": max_ecc,
        "drift_correction": drift_mode == "on",
        "drift_correction_mode": drift_mode,
        "drift_convention": "trackpy compute_drift: ensemble mean displacement per frame, "
        "cumulated; computed on the filtered tracks",
    }
    n_frames = None
    frame_shape = None
    if frames is not None:
        if diameter_px is None:
            raise InputError(
                "the feature diameter is needed to locate beads in images",
                file=file,
                key="diameter_px",
                expected="--diameter-px, an odd integer a little larger than the bead image",
            )
        if ndim == 3 and np.isscalar(diameter_px):
            d = _odd_diameter(diameter_px, "diameter_px", 1)[0]
            diameter = (_z_diameter_from_lateral(d, pixel_size_um, z_step_um), d, d)
        else:
            diameter = _odd_diameter(diameter_px, "diameter_px", ndim)
        if separation_px is not None and not np.isscalar(separation_px):
            separation_px = tuple(float(s) for s in separation_px)
        n_frames = len(frames)
        frame_shape = frames.frame_shape
        if n_frames == 0:
            raise InputError("no frames", file=file, key="input")
        notes += _unit_slips(diameter[-1], pixel_size_um, frame_interval_s)
        resolved, fallback = _resolve_engine(
            engine, ndim, _frames_dtype(frames), diameter, separation_px
        )
        params["locate_engine"] = resolved
        if fallback is not None:
            choices.append(f"locate engine trackpy (auto): the fast path does not cover {fallback}")
        if minmass_auto:
            auto = _auto_minmass(frames, diameter, invert, separation_px, percentile, resolved)
            minmass = auto.minmass
            params["minmass_auto"] = auto.to_dict()
            choices.append(f"minmass {minmass:.4g} (auto): {auto.method}")
        kw = _locate_kwargs(diameter, minmass, invert, separation_px, percentile, resolved)
        params.update(
            channel=getattr(frames, "channel", channel),
            diameter_px=diameter[0] if len(set(diameter)) == 1 else list(diameter),
            minmass=float(minmass),
            invert=bool(invert),
            separation_px=separation_px,
            percentile=percentile,
            processes=processes,
            n_frames=n_frames,
            frame_shape_px=list(frame_shape),
        )
        ckpt = None
        if checkpoint_dir is not None:
            ckpt = _Checkpoint(checkpoint_dir, _checkpoint_key(frames, kw))
        stream = _iter_located(frames, kw, processes=processes, progress=progress, checkpoint=ckpt)
        linked = linker.run(stream)
        if ckpt is not None:
            params["frames_resumed_from_checkpoint"] = ckpt.resumed
    else:
        params.update(input_kind="features table")
        linked = link_features(
            features,
            search_range_um=search_range_um,
            pixel_size_um=pixel_size_um,
            z_step_um=z_step_um,
            memory=memory,
            adaptive_stop_um=adaptive_stop_um,
            adaptive_step=adaptive_step,
            verbose=verbose,
            link_engine=link_engine,
        )
    if not min_length_given:
        f_all = linked[C.FRAME].to_numpy() if len(linked) else np.zeros(1)
        span = n_frames if n_frames is not None else int(f_all.max() - f_all.min() + 1)
        min_length = default_min_length(span)
        params["min_length_frames"] = min_length
        choices.append(
            f"stub filter {min_length} frames (default: {DEFAULT_MIN_LENGTH_FRAMES}, at most a "
            "quarter of the frames)"
        )
    params["min_length_origin"] = "argument" if min_length_given else "default"
    n_features = len(linked)
    if n_features == 0:
        raise InputError(
            "no particles found in any frame",
            file=file,
            key="minmass" if frames is not None else "x",
            expected="a lower --minmass, the right --diameter-px / --invert, or another channel",
        )
    n_raw = int(linked[C.PARTICLE].nunique())
    stubbed = filter_stubs(linked, min_length=min_length)
    n_stub = int(stubbed[C.PARTICLE].nunique())
    kept = filter_appearance(stubbed, min_mass=min_mass, max_size_px=max_size_px, max_ecc=max_ecc)
    n_app = int(kept[C.PARTICLE].nunique())
    counts = {
        "n_features": int(n_features),
        "n_raw_trajectories": n_raw,
        "n_after_stub_filter": n_stub,
        "n_after_appearance_filter": n_app,
    }
    if n_app < max(1, int(min_trajectories)):
        raise InputError(
            f"too few trajectories after filtering: {n_app} "
            f"(features {n_features}, raw trajectories {n_raw}, after stub filter {n_stub})",
            file=file,
            key="trajectories",
            expected=f"at least {max(1, int(min_trajectories))}; relax --min-length or the "
            "appearance filter, or check the locate parameters",
        )
    drift = compute_drift(
        kept,
        pixel_size_um=pixel_size_um,
        frame_interval_s=frame_interval_s,
        z_step_um=z_step_um,
        n_frames=n_frames,
    )
    subtract = drift_mode == "on"
    if drift_mode == "auto":
        scales = [z_step_um if c == C.Z_PX else pixel_size_um for c in pos]
        test = drift_test(kept, pos, scales)
        subtract = bool(test.significant)
        params["drift_test"] = test.to_dict()
        params["drift_correction"] = subtract
        verdict = "subtracted" if subtract else "not subtracted"
        choices.append(f"drift correction auto: {verdict}: {test.reason}")
    if not min_length_given and n_raw >= 10 and n_stub < 0.5 * n_raw:
        notes.append(
            f"{n_raw - n_stub} of {n_raw} trajectories ({100 * (n_raw - n_stub) / n_raw:.0f} %) "
            f"are stubs shorter than {min_length} frames: noise maxima are being linked (raise "
            "--minmass), or beads are lost between frames (leaving the focus, or a search range "
            "too small: --memory, --search-range-um)"
        )
    out = _physical_tracks(
        kept,
        drift,
        pixel_size_um=pixel_size_um,
        z_step_um=z_step_um,
        frame_interval_s=frame_interval_s,
        subtract=subtract,
    )
    msgs = notes + _plausibility(
        kept, drift, linker.search_range, pos, frame_shape, n_app, pixel_size_um
    )
    for m in msgs[len(notes) :]:
        warnings.warn(m, PlausibilityWarning, stacklevel=2)
    return TrackingResult(
        tracks=out, drift=drift, counts=counts, parameters=params, warnings=msgs, choices=choices
    )


def _drift_mode(value) -> str:
    """``"auto"``, ``"on"`` or ``"off"`` from a ``drift_correction`` argument (bool or str)."""
    if value is True or value == "on":
        return "on"
    if value is False or value == "off":
        return "off"
    if value == "auto":
        return "auto"
    raise InputError(f"{value!r}", key="drift_correction", expected="'auto', 'on' or 'off'")


def _auto_minmass(frames, diameter, invert, separation_px, percentile, engine="trackpy"):
    """:func:`~microrheo.defaults.choose_minmass` on up to 20 frames located without threshold."""
    kw0 = _locate_kwargs(diameter, 0.0, invert, separation_px, percentile, engine)
    idx = sample_frame_indices(len(frames))
    masses = [_locate_one(frames, int(i), kw0)[C.MASS].to_numpy() for i in idx]
    return choose_minmass(np.concatenate(masses) if masses else [], n_frames_sampled=len(idx))


#: a feature diameter (diameter_px x pixel size) outside this range, um, is not a micro-bead
#: image (0.1-20 um beads blurred by a diffraction-limited PSF): the pixel size unit slipped
BEAD_IMAGE_RANGE_UM = (0.1, 50.0)
#: video microrheology records at >= 0.5 frames per second; a longer interval is usually a
#: frame interval in ms given as s (41.7 ms at 24 fps -> 41.7 s)
SLOW_FRAME_INTERVAL_S = 2.0


def _unit_slips(diameter_px, pixel_size_um, frame_interval_s) -> list[str]:
    """PlausibilityWarnings naming the likely unit slip of the pixel size or frame interval."""
    msgs = []
    size = float(diameter_px) * pixel_size_um
    lo, hi = BEAD_IMAGE_RANGE_UM
    if size > hi:
        msgs.append(
            f"feature diameter {diameter_px} px x {pixel_size_um:g} um/px = {size:.4g} um is not "
            f"a micro-bead image ({lo:g}-{hi:g} um): pixel size {pixel_size_um:g} um: did you "
            f"give nm? {pixel_size_um:g} nm = {pixel_size_um * 1e-3:g} um"
        )
    elif size < lo:
        msgs.append(
            f"feature diameter {diameter_px} px x {pixel_size_um:g} um/px = {size:.3g} um is "
            f"smaller than any bead image ({lo:g}-{hi:g} um): pixel size {pixel_size_um:g} um: "
            f"did you give mm? {pixel_size_um:g} mm = {pixel_size_um * 1e3:g} um"
        )
    if frame_interval_s > SLOW_FRAME_INTERVAL_S:
        msgs.append(
            f"frame interval {frame_interval_s:g} s (< 0.5 frames per second) is unusual for video "
            f"microrheology: did you give ms? {frame_interval_s:g} ms = "
            f"{frame_interval_s * 1e-3:g} s"
        )
    for m in msgs:
        warnings.warn(m, PlausibilityWarning, stacklevel=3)
    return msgs


def stderr_progress(label: str = "locating", *, min_interval_s: float = 2.0):
    """A ``progress(done, total)`` callback printing ``label: done/total frames`` on stderr."""
    state = {"last": 0.0}

    def cb(done: int, total: int) -> None:
        now = time.monotonic()
        if done == total or now - state["last"] >= min_interval_s:
            state["last"] = now
            pct = 100.0 * done / max(total, 1)
            print(f"{label}: {done}/{total} frames ({pct:.0f}%)", file=sys.stderr, flush=True)

    return cb
