"""One call from frames to moduli: track -> MSD -> GSER, writing every output (``microrheo run``).

Outputs in ``out_dir`` (published together, only when everything succeeded):
``tracks.csv``, ``drift.csv``, ``msd.csv``, ``msd_per_particle.csv``, ``moduli.csv``,
``summary.json``, ``trajectories.png``, ``msd.png``, ``moduli.png`` and ``record.json``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from labframe import columns as C
from labframe.errors import InputError
from labframe.jsonschemas import read_validated, validate_written
from labframe.plausibility import check_plausible
from labframe.records import atomic_write_csv, atomic_write_json, staged_output, write_record
from microrheo.gser import METHODS, gser_analysis
from microrheo.io import open_frames
from microrheo.msd import compute_msd
from microrheo.track import track

__all__ = [
    "MSD_OPTION_DEFAULTS",
    "SUMMARY_SCHEMA",
    "TRACK_OPTION_DEFAULTS",
    "read_summary",
    "run_microrheology",
    "write_gser_outputs",
    "write_msd_outputs",
    "write_summary",
]

#: options of :func:`microrheo.track.track` that ``run`` passes through (with their defaults)
TRACK_OPTION_DEFAULTS: dict[str, Any] = {
    "pixel_size_um": None,
    "frame_interval_s": None,
    "channel": None,
    "z_step_um": None,
    "diameter_px": None,
    "minmass": "auto",
    "invert": False,
    "separation_px": None,
    "percentile": 64.0,
    "search_range_um": None,
    "memory": 0,
    "adaptive_stop_um": None,
    "adaptive_step": 0.95,
    "min_length": None,
    "max_size_px": None,
    "max_ecc": None,
    "min_mass": None,
    "drift_correction": "auto",
    "processes": 2,
    "engine": "auto",
    "link_engine": "auto",
    "min_trajectories": 1,
    "verbose": False,
}
#: options of :func:`microrheo.msd.compute_msd` that ``run`` passes through
MSD_OPTION_DEFAULTS: dict[str, Any] = {
    "n_lags": 40,
    "max_lag_s": None,
    "error": "bootstrap",
    "n_bootstrap": 200,
    "seed": 0,
    "localization_error_um": "auto",
    "n_fit_lags": 3,
    "weighting": "qian",
}


def _check_msd_options(msd_kw: dict, band_level: float) -> None:
    """The MSD / GSER option checks of compute_msd and gser, done before the slow tracking."""
    if int(msd_kw["n_lags"]) < 1:
        raise InputError(f"{msd_kw['n_lags']!r}", key="n_lags", expected=">= 1")
    mx = msd_kw["max_lag_s"]
    if mx is not None and not (math.isfinite(float(mx)) and float(mx) > 0):
        raise InputError(f"{mx!r}", key="max_lag_s", expected="> 0 s")
    if msd_kw["error"] not in ("bootstrap", "qian"):
        raise InputError(f"{msd_kw['error']!r}", key="error", expected="'bootstrap' or 'qian'")
    boot = msd_kw["error"] == "bootstrap" or isinstance(msd_kw["localization_error_um"], str)
    if boot and int(msd_kw["n_bootstrap"]) < 2:
        raise InputError(f"{msd_kw['n_bootstrap']!r}", key="n_bootstrap", expected=">= 2")
    loc = msd_kw["localization_error_um"]
    if isinstance(loc, str):
        if loc != "auto":
            raise InputError(
                f"{loc!r}",
                key="localization_error_um",
                expected="'auto', a number in um, or None",
            )
        if int(msd_kw["n_fit_lags"]) < 2:
            raise InputError(f"{msd_kw['n_fit_lags']!r}", key="n_fit_lags", expected=">= 2")
    elif loc is not None and not (math.isfinite(float(loc)) and float(loc) >= 0):
        raise InputError(f"{loc!r}", key="localization_error_um", expected=">= 0 um")
    if not (0.0 < float(band_level) < 1.0):
        raise InputError(f"{band_level!r}", key="band_level", expected="0 < level < 1")


def _summary_results(summary: dict) -> dict:
    keys = (
        "plateau_G_storage_Pa",
        "plateau_G_storage_stderr_Pa",
        "viscosity_Pa_s",
        "viscosity_stderr_Pa_s",
        "viscosity_from_G_loss_Pa_s",
    )
    return {k: summary.get(k) for k in keys}


#: schema id of ``summary.json`` (``microrheo/schemas/gser_summary.schema.json``)
SUMMARY_SCHEMA = "softgel-toolkit/microrheo-gser-summary/1"


def write_summary(path: str | os.PathLike, summary: dict) -> Path:
    """Write a GSER summary as ``summary.json`` with its schema id, validated, atomically.

    A summary that breaks ``microrheo/schemas/gser_summary.schema.json`` is a bug
    (:class:`labframe.jsonschemas.RecordSchemaError`).
    """
    d = {"schema": SUMMARY_SCHEMA, **summary}
    validate_written(d, "microrheo", "gser_summary.schema.json")
    return atomic_write_json(path, d)


def read_summary(path: str | os.PathLike) -> dict:
    """Read and validate a ``summary.json`` (a file or a ``microrheo gser``/``run`` folder).

    Raises
    ------
    InputError
        Missing file, bad JSON, or a key that breaks the schema (named by its path).
    """
    return read_validated(
        path,
        "microrheo",
        "gser_summary.schema.json",
        default_name="summary.json",
        what="a summary.json",
    )


def write_msd_outputs(stage: Path, res, *, title: str | None = None) -> list[str]:
    """Write ``msd.csv``, ``msd_per_particle.csv`` and ``msd.png`` of an MSDResult."""
    from microrheo.plots import plot_msd  # matplotlib (~0.5 s to import) only when plotting

    atomic_write_csv(stage / "msd.csv", res.table)
    atomic_write_csv(stage / "msd_per_particle.csv", res.per_particle)
    plot_msd(
        res.table,
        stage / "msd.png",
        per_particle=res.per_particle,
        noise_floor_um2=res.noise_floor_um2,
        title=title,
    )
    return ["msd.csv", "msd_per_particle.csv", "msd.png"]


def write_gser_outputs(stage: Path, result) -> list[str]:
    """Write ``moduli.csv``, ``summary.json`` and ``moduli.png`` of a GSERResult."""
    from microrheo.plots import plot_moduli  # matplotlib (~0.5 s to import) only when plotting

    atomic_write_csv(stage / "moduli.csv", result.moduli)
    write_summary(stage / "summary.json", result.summary)
    plot_moduli(
        result.moduli,
        stage / "moduli.png",
        summary=result.summary,
        title=f"GSER ({result.summary['method']}, d = {result.summary['dims']})",
    )
    return ["moduli.csv", "summary.json", "moduli.png"]


def run_microrheology(
    input,
    out_dir,
    *,
    bead_radius_um: float,
    temperature_K: float,
    dims: int,
    method: str = "crocker",
    band_level: float = 0.95,
    progress=None,
    **options,
) -> dict:
    """Track beads, compute the MSD and the moduli, and write all outputs and plots.

    Parameters
    ----------
    input : str or Path
        Frames (multi-page TIFF, OME-TIFF, folder of PNG/TIFF frames) or a features CSV, as
        :func:`microrheo.track.track` accepts.
    out_dir : str or Path
        Output folder (created; nothing is written there unless the whole run succeeds).
    bead_radius_um : float
        Probe radius, um.
    temperature_K : float
        Temperature, K.
    dims : {1, 2, 3}
        Axes summed in the MSD (2 for video tracking, 3 for confocal stacks).
    method : {"mason", "crocker", "evans"}
    band_level : float
        Central probability of the bootstrap bands.
    progress : callable(done, total), optional
        Progress of locating.
    **options
        Tracking options (:data:`TRACK_OPTION_DEFAULTS`, ``search_range_um`` required) and MSD
        options (:data:`MSD_OPTION_DEFAULTS`).

    Returns
    -------
    dict
        The GSER summary plus ``counts`` (tracking), ``localization_error_um``,
        ``noise_floor_um2``, ``outputs`` (file names) and ``warnings``.
    """
    from microrheo.plots import plot_trajectories  # matplotlib (~0.5 s) only when plotting

    unknown = set(options) - set(TRACK_OPTION_DEFAULTS) - set(MSD_OPTION_DEFAULTS)
    if unknown:
        raise InputError(f"unknown option(s) {sorted(unknown)}", key=sorted(unknown)[0])
    track_kw = {k: options.get(k, v) for k, v in TRACK_OPTION_DEFAULTS.items()}
    msd_kw = {k: options.get(k, v) for k, v in MSD_OPTION_DEFAULTS.items()}
    if method not in METHODS:
        raise InputError(f"{method!r}", key="method", expected=" or ".join(METHODS))
    # cheap parameter checks before the (slow) tracking
    # the shared rule; the typical-range warning comes once, from the GSER step
    check_plausible("bead_radius", bead_radius_um, key="bead_radius_um", warn=False)
    check_plausible("temperature", temperature_K, key="temperature_K", warn=False)
    if dims not in (1, 2, 3):
        raise InputError(f"{dims!r}", key="dims", expected="1, 2 or 3")
    _check_msd_options(msd_kw, band_level)
    src = Path(input)
    if not src.exists():
        raise InputError(
            "does not exist",
            file=src,
            key="input",
            expected="frames (TIFF, folder of PNG/TIFF) or a features CSV",
        )

    first_frame = None
    source: Any = src
    if src.suffix.lower() != ".csv":
        frames = open_frames(
            src,
            channel=track_kw["channel"],
            pixel_size_um=track_kw["pixel_size_um"],
            frame_interval_s=track_kw["frame_interval_s"],
            z_step_um=track_kw["z_step_um"],
        )
        if len(frames) < 2:
            raise InputError(
                f"{len(frames)} frame(s): an MSD needs a time series",
                file=src,
                key="INPUT",
                expected="at least 2 frames (a video or a TZYX stack)",
            )
        if int(msd_kw["n_lags"]) > len(frames):
            raise InputError(
                f"{msd_kw['n_lags']} lags requested but the video has {len(frames)} frames",
                file=src,
                key="n_lags",
                expected=f"at most {len(frames) - 1} lags (one per frame lag)",
            )
        first_frame = frames[0]
        source = frames
    notes: list[str] = []
    if track_kw["search_range_um"] is None:
        d_px = track_kw["diameter_px"]
        if first_frame is None or d_px is None:
            raise InputError(
                "a search range is required",
                file=src,
                key="search_range_um",
                expected="the largest displacement between frames, um",
            )
        lateral = d_px if isinstance(d_px, (int, float)) else d_px[-1]
        track_kw["search_range_um"] = 0.5 * lateral * source.pixel_size_um
        notes.append(
            "search range defaulted to half the feature diameter: "
            f"{track_kw['search_range_um']:g} um"
        )
    tkw = dict(track_kw)
    if source is not src:
        tkw.pop("channel")
        # the FrameSequence already carries the calibration (explicit values applied above)
        tkw["pixel_size_um"] = None
        tkw["frame_interval_s"] = None
    tr = track(source, progress=progress, **tkw)
    if dims == 3 and C.Z_UM not in tr.tracks.columns:
        raise InputError(
            "dims = 3 needs 3D tracks (z_um)", file=src, key="dims", expected="2 for 2D frames"
        )
    ms = compute_msd(tr.tracks, dims=dims, source=src, **msd_kw)
    gs = gser_analysis(
        ms,
        bead_radius_um=bead_radius_um,
        temperature_K=temperature_K,
        dims=dims,
        method=method,
        n_bootstrap=msd_kw["n_bootstrap"],
        seed=msd_kw["seed"],
        band_level=band_level,
    )
    warn = [
        *notes,
        *(f"track: {w}" for w in tr.warnings),
        *(f"msd: {w}" for w in ms.warnings),
        *(f"gser: {w}" for w in gs.warnings),
    ]
    summary = dict(gs.summary)
    summary.update(
        {
            "localization_error_um": ms.localization_error_um,
            "localization_error_stderr_um": ms.localization_error_stderr_um,
            "noise_floor_um2": ms.noise_floor_um2,
            "n_particles": ms.n_particles,
            "frame_interval_s": ms.frame_interval_s,
            "warnings": warn,
        }
    )
    params = {
        "bead_radius_um": bead_radius_um,
        "temperature_K": temperature_K,
        "dims": dims,
        "method": method,
        "band_level": band_level,
        "track": tr.parameters,
        "msd": ms.parameters,
    }
    with staged_output(out_dir) as stage:
        atomic_write_csv(stage / "tracks.csv", tr.tracks)
        atomic_write_csv(stage / "drift.csv", tr.drift)
        outputs = ["tracks.csv", "drift.csv"]
        outputs += write_msd_outputs(stage, ms, title=f"{ms.n_particles} particles, d = {dims}")
        gs_out = type(gs)(moduli=gs.moduli, summary=summary, warnings=warn)
        outputs += write_gser_outputs(stage, gs_out)
        plot_trajectories(
            tr.tracks,
            first_frame,
            stage / "trajectories.png",
            pixel_size_um=tr.parameters.get("pixel_size_um"),
        )
        outputs.append("trajectories.png")
        results = {
            **_summary_results(summary),
            "counts": tr.counts,
            "localization_error_um": ms.localization_error_um,
            "noise_floor_um2": ms.noise_floor_um2,
            "n_particles": ms.n_particles,
            "outputs": outputs,
            "choices": list(tr.choices),
        }
        write_record(
            stage,
            "microrheo run",
            inputs={"input": src},
            parameters=params,
            results=results,
            warnings_list=warn,
        )
    out = dict(summary)
    out.update({"counts": tr.counts, "outputs": outputs, "out_dir": str(Path(os.fspath(out_dir)))})
    out["choices"] = list(tr.choices)
    return out
