"""``microrheo track``: locate, link, filter and drift-correct beads; writes ``DIR/tracks.csv``."""

from __future__ import annotations

import argparse
import contextlib
import shutil
import sys
from pathlib import Path

from labframe import logs
from labframe.errors import InputError
from labframe.records import atomic_write_csv, staged_output, write_record
from microrheo.io import is_features_csv, open_frames
from microrheo.track import LINK_ENGINES, LOCATE_ENGINES, stderr_progress, track

DESCRIPTION = """\
Track probe beads with trackpy (locate in parallel, link, filter, remove the ensemble drift).
INPUT is a TIFF / OME-TIFF / ImageJ stack (t, y, x) or (t, z, y, x), a folder of PNG/TIFF
frames (natural sort order), or a CSV of already-located features (columns x, y[, z], frame in
pixels, as trackpy writes them; --diameter-px is then not needed).

Writes DIR/tracks.csv (frame, particle, t_s, x_um, y_um[, z_um] drift-corrected, the same in
pixels x, y[, z] (what trackpy.emsd reads), the positions as located x_px, y_px[, z_px] and the
feature properties), DIR/drift.csv (frame, t_s,
drift_x_um, drift_y_um[, drift_z_um]) and DIR/record.json (parameters, counts, drift at the last
frame). Calibration options may be omitted when the file's metadata holds them (OME
PhysicalSize*/TimeIncrement, ImageJ spacing/finterval/unit, TIFF resolution); options win over
metadata. Bad input exits with code 2 and a one-line reason; nothing partial is left in DIR.
"""


#: folder inside DIR holding located features while a run is in progress (kept after Ctrl-C)
CHECKPOINT_NAME = ".microrheo-track-checkpoint"


def _remove_checkpoint(ckpt, out_dir: Path, created: bool) -> None:
    if ckpt is not None:
        shutil.rmtree(ckpt, ignore_errors=True)
    if created:
        with contextlib.suppress(OSError):
            out_dir.rmdir()


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "track",
        help="locate and link beads into drift-corrected trajectories (tracks.csv)",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("input", metavar="INPUT", help="stack, folder of frames, or features CSV")
    p.add_argument(
        "-o", "--out", dest="out_dir", required=True, metavar="DIR", help="output folder"
    )
    add_track_arguments(p)
    p.set_defaults(func=run)


def add_track_arguments(parser) -> None:
    """Add the tracking options (calibration, locating, linking, filters) to ``parser``.

    Shared by ``microrheo track`` and ``microrheo run``, so both accept the same options with
    the same defaults; :func:`track_kwargs` turns the parsed options into keyword arguments of
    :func:`microrheo.track.track`.
    """
    cal = parser.add_argument_group("calibration")
    cal.add_argument(
        "--pixel-size-um",
        type=float,
        metavar="F",
        help="lateral pixel size, um per pixel (default: from the metadata)",
    )
    cal.add_argument(
        "--frame-interval-s",
        type=float,
        metavar="F",
        help="time between frames, s (default: from the metadata)",
    )
    cal.add_argument(
        "--z-step-um",
        type=float,
        metavar="F",
        help="z step of 3D stacks, um (default: from the metadata)",
    )
    cal.add_argument(
        "--voxel-um",
        type=float,
        nargs=3,
        metavar=("Z", "Y", "X"),
        help="voxel size z y x, um (alternative to --z-step-um/--pixel-size-um; "
        "y and x must be equal)",
    )
    loc = parser.add_argument_group("locating (trackpy.locate)")
    loc.add_argument(
        "--diameter-px",
        type=int,
        nargs="+",
        metavar="N",
        help="odd feature diameter, px; 3 values z y x for anisotropic 3D "
        "(one value in 3D: z extent from the voxel aspect ratio)",
    )
    loc.add_argument(
        "--channel",
        type=int,
        metavar="N",
        help="colour channel of RGB(A) frames (0 red, 1 green, 2 blue)",
    )
    loc.add_argument("--invert", action="store_true", help="dark beads on a bright background")
    loc.add_argument(
        "--minmass",
        type=_minmass,
        default="auto",
        metavar="auto|F",
        help="minimum integrated brightness while locating (trackpy units). Default 'auto': "
        "from the masses of features located without a threshold in 20 frames, the middle "
        "of the gap between noise maxima and beads in log mass (Otsu split, accepted when "
        "the histogram has a valley <= 0.2 of the smaller mode; otherwise no threshold); "
        "the choice is printed on stderr and kept in record.json",
    )
    loc.add_argument(
        "--separation-px",
        type=float,
        metavar="F",
        help="minimum feature separation, px (default: diameter + 1)",
    )
    loc.add_argument(
        "--percentile",
        type=float,
        default=64.0,
        metavar="F",
        help="trackpy percentile threshold for maxima, %% (default 64)",
    )
    loc.add_argument(
        "--processes",
        type=int,
        default=2,
        metavar="N",
        help="processes (threads for the fast engine) for locating (default 2)",
    )
    loc.add_argument(
        "--engine",
        choices=LOCATE_ENGINES,
        default="auto",
        help="locate engine: 'fast' = fused numba path giving trackpy's features (2D frames, "
        "one diameter), 'trackpy' = trackpy.locate; default 'auto': fast where it applies, "
        "trackpy otherwise (3D, anisotropic diameters)",
    )
    lnk = parser.add_argument_group("linking (Crocker-Grier, trackpy's method)")
    lnk.add_argument(
        "--search-range-um",
        type=float,
        metavar="F",
        help="largest displacement between frames, um (default for images: half "
        "the feature diameter; required for a features CSV)",
    )
    lnk.add_argument(
        "--memory",
        type=int,
        default=0,
        metavar="N",
        help="frames a bead may vanish and keep its trajectory (default 0)",
    )
    lnk.add_argument(
        "--adaptive-stop-um",
        type=float,
        metavar="F",
        help="enable adaptive search for dense regions, down to this range, um",
    )
    lnk.add_argument(
        "--adaptive-step",
        type=float,
        default=0.95,
        metavar="F",
        help="shrink factor of the adaptive search (default 0.95)",
    )
    lnk.add_argument(
        "--link-engine",
        choices=LINK_ENGINES,
        default="auto",
        help="link engine: 'fast' = our numba linker giving trackpy's trajectories (no "
        "adaptive search), 'trackpy' = trackpy.link_iter; default 'auto': fast, trackpy with "
        "--adaptive-stop-um",
    )
    flt = parser.add_argument_group("filters and drift")
    flt.add_argument(
        "--min-length",
        type=int,
        default=None,
        metavar="N",
        help="drop trajectories with fewer located frames (stub filter). Default: 25 frames "
        "(the trackpy walkthrough's value: a 25-frame track gives its lag-1 MSD to ~30 %% and "
        "lags up to ~6 frames, and chance chains of noise maxima do not last that long), at "
        "most a quarter of the frames; a note says when most trajectories are stubs",
    )
    flt.add_argument(
        "--min-mass-filter", type=float, metavar="F", help="keep features with mass > F"
    )
    flt.add_argument(
        "--max-size-px",
        type=float,
        metavar="F",
        help="keep features with size (radius of gyration) < F px",
    )
    flt.add_argument(
        "--max-ecc", type=float, metavar="F", help="keep features with eccentricity < F"
    )
    flt.add_argument(
        "--min-trajectories",
        type=int,
        default=1,
        metavar="N",
        help="fail (exit 2) when fewer trajectories survive (default 1)",
    )
    flt.add_argument(
        "--drift-correction",
        choices=("auto", "on", "off"),
        default="auto",
        help="subtract the ensemble drift: 'auto' (default) only when it is significant "
        "against the random walk of the mean of the particles' own motion (F test, 1 %% "
        "false alarms; with few particles subtracting it removes real motion), 'on' always, "
        "'off' never (it is reported either way)",
    )
    flt.add_argument(
        "--no-drift-correction",
        dest="drift_correction",
        action="store_const",
        const="off",
        help="the same as --drift-correction off",
    )
    parser.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="show trackpy's per-frame linking log (quiet by default)",
    )


def _minmass(text: str):
    """``--minmass``: 'auto' or a number >= 0."""
    if str(text).strip().lower() == "auto":
        return "auto"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected 'auto' or a number") from None
    if not (v >= 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"{text!r}: must be >= 0")
    return v


def track_kwargs(args) -> dict:
    """Keyword arguments of :func:`microrheo.track.track` from options of :func:`add_track_arguments`.

    ``--voxel-um Z Y X`` fills ``pixel_size_um`` and ``z_step_um`` where those were not given
    (InputError when y and x differ); one ``--diameter-px`` value gives an int, three a tuple.
    The keys are those of :data:`microrheo.pipeline.TRACK_OPTION_DEFAULTS` (no ``progress``).
    """
    pixel, z_step = args.pixel_size_um, args.z_step_um
    if args.voxel_um is not None:
        vz, vy, vx = args.voxel_um
        if abs(vy - vx) > 0.01 * max(abs(vx), 1e-12):
            raise InputError(
                "y and x voxel sizes differ", key="--voxel-um", expected="square pixels"
            )
        pixel = pixel if pixel is not None else vx
        z_step = z_step if z_step is not None else vz
    diameter = None
    if args.diameter_px is not None:
        diameter = args.diameter_px[0] if len(args.diameter_px) == 1 else tuple(args.diameter_px)
    return dict(
        pixel_size_um=pixel,
        frame_interval_s=args.frame_interval_s,
        channel=args.channel,
        z_step_um=z_step,
        diameter_px=diameter,
        minmass=args.minmass,
        invert=args.invert,
        separation_px=args.separation_px,
        percentile=args.percentile,
        search_range_um=args.search_range_um,
        memory=args.memory,
        adaptive_stop_um=args.adaptive_stop_um,
        adaptive_step=args.adaptive_step,
        min_length=args.min_length,
        max_size_px=args.max_size_px,
        max_ecc=args.max_ecc,
        min_mass=args.min_mass_filter,
        drift_correction={"on": True, "off": False}.get(args.drift_correction, "auto"),
        processes=args.processes,
        engine=args.engine,
        link_engine=args.link_engine,
        min_trajectories=args.min_trajectories,
        verbose=args.verbose,
    )


def require_diameter(src: Path, diameter) -> None:
    """InputError unless a feature diameter is given for image input (not for a features CSV)."""
    if diameter is None and not is_features_csv(src):
        raise InputError(
            "the feature diameter is needed to locate beads in images",
            file=src,
            key="--diameter-px",
            expected="an odd integer number of pixels, a little larger than the bead image",
        )


def locate_progress(prog: str):
    """The ``progress(done, total)`` callback of locating for command ``prog``; None under
    ``--quiet`` (:func:`labframe.logs.progress_enabled`)."""
    return stderr_progress(f"{prog}: locating") if logs.progress_enabled() else None


def run(args) -> int:
    src = Path(args.input)
    if not src.exists():
        raise InputError("file or folder not found", file=src, key="INPUT")
    kwargs = track_kwargs(args)
    channel = kwargs.pop("channel")
    search = kwargs.pop("search_range_um")
    diameter = kwargs["diameter_px"]
    features = is_features_csv(src)
    notes = []
    require_diameter(src, diameter)
    if search is None and features:
        raise InputError(
            "the search range is needed to link features",
            file=src,
            key="--search-range-um",
            expected="a distance in um",
        )
    kwargs["progress"] = locate_progress("microrheo track")
    source = src
    if not features:
        source = open_frames(
            src,
            channel=channel,
            pixel_size_um=kwargs["pixel_size_um"],
            frame_interval_s=kwargs["frame_interval_s"],
            z_step_um=kwargs["z_step_um"],
        )
        if search is None:
            lateral = diameter if isinstance(diameter, int) else diameter[-1]
            search = 0.5 * lateral * source.pixel_size_um
            notes.append(f"search range defaulted to half the feature diameter: {search:g} um")
    out_dir = Path(args.out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(
            "exists and is not a directory", file=out_dir, key="-o", expected="an output folder"
        )
    created = not out_dir.exists()
    ckpt = None if features else out_dir / CHECKPOINT_NAME
    try:
        result = track(source, search_range_um=search, checkpoint_dir=ckpt, **kwargs)
    except KeyboardInterrupt:
        if ckpt is not None and ckpt.exists():
            print(
                f"microrheo track: located frames kept in {ckpt}; run the same command "
                "again to resume",
                file=sys.stderr,
            )
        raise
    except BaseException:
        _remove_checkpoint(ckpt, out_dir, created)
        raise
    for c in result.choices:
        print(f"microrheo track: {c}", file=sys.stderr)
    resumed = result.parameters.get("frames_resumed_from_checkpoint")
    if resumed:
        notes.append(f"resumed: {resumed} frames' features were read from the checkpoint")

    with staged_output(out_dir) as stage:
        atomic_write_csv(stage / "tracks.csv", result.tracks)
        atomic_write_csv(stage / "drift.csv", result.drift)
        px = result.parameters["pixel_size_um"]
        last = result.drift_at_last_frame_um()
        results = dict(result.counts)
        results["drift_last_frame_um"] = last
        results["drift_last_frame_px"] = {
            k: v / (px if k != "z" else result.parameters["z_step_um"]) for k, v in last.items()
        }
        results["n_frames_tracked"] = int(result.drift["frame"].max() + 1)
        results["choices"] = list(result.choices)
        results["outputs"] = ["tracks.csv", "drift.csv"]
        params = dict(result.parameters)
        params["input_kind"] = "features table" if features else "frames"
        write_record(
            stage,
            "microrheo track",
            inputs={"input": src},
            parameters=params,
            results=results,
            warnings_list=notes + list(result.warnings),
        )
    _remove_checkpoint(ckpt, out_dir, False)
    print(result.report())
    print(f"wrote {out_dir / 'tracks.csv'}, drift.csv, record.json")
    return 0
