"""Magnetophoresis (SI S1-S3): bead moments from steady drift in a known field gradient.

Balance of Stokes drag and magnetic force for a point dipole far from walls::

    6 pi eta R v f_wall = m |grad B|        (f_wall = 1 without the Faxen correction)

Per particle, the steady velocity is the maximum-likelihood drift of Brownian motion with drift,
``v = sum(dx) / sum(dt)`` over consecutive detections (gaps allowed), with standard error
``sqrt(sum((dx - v dt)^2)) / sum(dt)`` (conservative when localisation noise is large). The
common drift of all beads is the signal here, so tracks must come from tracking WITHOUT drift
correction (a video input is tracked with ``drift_correction=False``).

How Brownian motion and background flow are separated:

* Brownian motion averages out in ``v`` (its contribution to each ``v`` is the stderr above);
  the moment spread is corrected for it: ``var(m)_true = var(m)_observed - mean(stderr_m^2)``.
* A background flow (convection, stage drift) moves every bead alike. Along the gradient it
  cannot be told apart from the magnetic drift of one sample, so it must be measured: give
  ``background_velocity_um_per_s`` (from a field-off control) or ``reference_tracks`` (tracks of
  non-magnetic tracers or with the field off); their mean velocity is subtracted. Perpendicular
  to a given gradient axis, the mean velocity is a direct measure of such flow; a significant
  one raises a warning.

The density follows from ``mean(m) = (4/3) pi R^3 rho M(B / mu0)`` with ``M`` the mass
magnetization of the calibrated curve at the magnetophoresis field.

References
----------
Faxen, Ann. Phys. 68, 89 (1922); Happel & Brenner, Low Reynolds number hydrodynamics (1983),
eq. 7-4.28: drag parallel to a wall at centre height h,
``f = 1 / (1 - 9/16 (R/h) + 1/8 (R/h)^3 - 45/256 (R/h)^4 - 1/16 (R/h)^5)``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from calib._io import read_table, require_columns
from calib.magnetization import LangevinFit, MagnetizationAnalysis
from calib.parameters import ParameterSet, read_parameters
from labframe.constants import K_B_J_PER_K, MU0_T_M_PER_A
from labframe.errors import InputError, check_range
from labframe.plausibility import check_plausible
from labframe.records import read_record
from microrheo.track import track

__all__ = [
    "MagnetophoresisResult",
    "analyze_magnetophoresis",
    "faxen_parallel_factor",
    "load_magnetization_curve",
    "particle_velocities",
    "read_tracks",
]

TRACK_COLUMNS = ("frame", "particle", "t_s", "x_um", "y_um")
VIDEO_SUFFIXES = (".tif", ".tiff", ".ome.tif", ".ome.tiff")


def faxen_parallel_factor(radius_um: float, height_um: float) -> float:
    """Drag increase for motion parallel to a plane wall (Faxen), centre height ``height_um``."""
    if not height_um > radius_um:
        raise InputError(
            f"height above the wall {height_um} um is not above the bead radius {radius_um} um",
            key="height_um",
            expected="height_um > radius",
        )
    r = radius_um / height_um
    return 1.0 / (1 - 9 / 16 * r + r**3 / 8 - 45 / 256 * r**4 - r**5 / 16)


def read_tracks(path, *, notes: list[str] | None = None) -> pd.DataFrame:
    """Read a microrheo tracks CSV (``frame, particle, t_s, x_um, y_um``).

    If the folder holds the ``record.json`` of a ``microrheo track`` (or ``microrheo run``) call
    WITH drift correction, the subtracted drift is added back from its ``drift.csv`` (and a note
    is appended to ``notes``); without ``drift.csv`` this is an error, since the drift is the
    signal here.
    """
    df = read_table(path, what="tracks table")
    require_columns(df, TRACK_COLUMNS, file=path)
    folder = Path(path).parent
    rec_p = folder / "record.json"
    if not rec_p.is_file():
        return df
    rec = read_record(rec_p)  # validated: a broken record is an InputError naming the key
    params = rec.get("parameters") or {}
    if rec.get("command") == "microrheo run":  # track + msd + gser: tracking options nested
        params = params.get("track") or {}
    elif rec.get("command") != "microrheo track":
        return df
    if not params.get("drift_correction"):
        return df
    drift_p = folder / "drift.csv"
    if not drift_p.is_file():
        raise InputError(
            "these tracks were drift-corrected (record.json) and drift.csv is missing: the "
            "common drift is the magnetophoresis signal",
            file=path,
            key="drift_correction",
            expected="tracks from 'microrheo track --no-drift-correction'",
        )
    drift = read_table(drift_p, what="drift table")
    require_columns(drift, ["frame", "drift_x_um", "drift_y_um"], file=drift_p)
    m = df[["frame"]].merge(drift[["frame", "drift_x_um", "drift_y_um"]], on="frame", how="left")
    if m["drift_x_um"].isna().any():
        raise InputError(
            "drift.csv does not cover every frame of the tracks",
            file=drift_p,
            key="frame",
            expected="one drift row per tracked frame",
        )
    df = df.copy()
    df["x_um"] = df["x_um"].to_numpy(float) + m["drift_x_um"].to_numpy(float)
    df["y_um"] = df["y_um"].to_numpy(float) + m["drift_y_um"].to_numpy(float)
    if notes is not None:
        notes.append(
            f"the tracks were drift-corrected by {rec.get('command')}; the subtracted drift "
            "(drift.csv) was added back, because the common drift is the signal here"
        )
    return df


def particle_velocities(tracks: pd.DataFrame, *, min_frames: int = 10, file=None) -> pd.DataFrame:
    """Steady drift velocity of each trajectory.

    Parameters
    ----------
    tracks : DataFrame
        ``particle, t_s, x_um, y_um`` (not drift-corrected).
    min_frames : int
        Shorter trajectories are dropped.

    Returns
    -------
    DataFrame
        ``particle, n_frames, duration_s, vx_um_per_s, vy_um_per_s, vx_stderr_um_per_s,
        vy_stderr_um_per_s, D_um2_per_s`` (D from the increment scatter, mean of both axes;
        includes the localisation-noise contribution ``sigma^2 / dt``).
    """
    for c in ("particle", "t_s", "x_um", "y_um"):
        if c not in tracks.columns:
            raise InputError(
                "column missing",
                file=file,
                key=c,
                expected="a tracks table with particle, t_s, x_um, y_um",
            )
    rows = []
    for pid, g in tracks.groupby("particle", sort=True):
        g = g.sort_values("t_s")
        t = g["t_s"].to_numpy(float)
        if t.size < max(min_frames, 3):
            continue
        dt = np.diff(t)
        if np.any(dt <= 0):
            raise InputError(
                f"particle {pid} has repeated or unordered times",
                file=file,
                key="t_s",
                expected="one detection per particle per frame",
            )
        T = float(t[-1] - t[0])
        out = {"particle": pid, "n_frames": int(t.size), "duration_s": T}
        Ds = []
        for ax in ("x", "y"):
            dx = np.diff(g[f"{ax}_um"].to_numpy(float))
            v = float(dx.sum() / T)
            r = dx - v * dt
            out[f"v{ax}_um_per_s"] = v
            out[f"v{ax}_stderr_um_per_s"] = float(math.sqrt(np.sum(r**2)) / T)
            Ds.append(float(np.sum(r**2 / dt) / (2 * (dx.size - 1))))
        out["D_um2_per_s"] = float(np.mean(Ds))
        rows.append(out)
    cols = [
        "particle",
        "n_frames",
        "duration_s",
        "vx_um_per_s",
        "vy_um_per_s",
        "vx_stderr_um_per_s",
        "vy_stderr_um_per_s",
        "D_um2_per_s",
    ]
    return pd.DataFrame(rows, columns=cols)


def load_magnetization_curve(source):
    """A :class:`~calib.magnetization.LangevinFit` from a step folder, a parameters.json, a
    JSON holding a ``magnetization_curve``, or a fit/analysis/ParameterSet object."""
    if isinstance(source, LangevinFit):
        return source
    if isinstance(source, MagnetizationAnalysis):
        return source.fit
    if isinstance(source, ParameterSet):
        return source.magnetization()
    p = Path(source)
    if p.is_dir():
        p = p / "parameters.json"
    if not p.is_file():
        raise InputError(
            "not found",
            file=p,
            key="magnetization",
            expected="a 'calib magnetization' output folder or its parameters.json",
        )
    try:
        d = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"not valid JSON: {exc}", file=p, key="magnetization") from None
    if isinstance(d, dict) and d.get("schema"):
        return read_parameters(p).magnetization()
    if isinstance(d, dict) and "magnetization_curve" in d:
        d = d["magnetization_curve"]
    return LangevinFit.from_dict(d, file=p)


@dataclass(frozen=True)
class MagnetophoresisResult:
    """What ``calib magnetophoresis`` computes (SI units in the names).

    Attributes
    ----------
    per_particle : DataFrame
        Velocities and moments per trajectory (``v_par_um_per_s``, ``v_perp_um_per_s``,
        their stderr, ``moment_Am2``, ``moment_stderr_Am2`` ...).
    moment_mean_Am2, moment_mean_stderr_Am2 : float
    moment_spread_rel, moment_spread_rel_stderr : float
        Relative standard deviation of the moments, Brownian contribution removed.
    moment_spread_observed_rel : float
        The raw relative spread of the per-particle moments.
    density_kg_per_m3, density_stderr_kg_per_m3 : float
        NaN when no magnetization curve was given.
    velocity_mean_um_per_s, velocity_mean_stderr_um_per_s : float
        Mean drift along the gradient (after background subtraction).
    perpendicular_velocity_mean_um_per_s : float
    gradient_direction : (2,) tuple of float
        Unit vector (x, y) of the gradient in the image.
    direction_method : str
    field_mT : float
    magnetization_Am2_per_kg, magnetization_stderr_Am2_per_kg : float
        M at the magnetophoresis field.
    wall_factor : float
    background_velocity_um_per_s : (2,) tuple
    warnings : tuple of str
    parameters : dict
    """

    per_particle: pd.DataFrame
    moment_mean_Am2: float
    moment_mean_stderr_Am2: float
    moment_spread_rel: float
    moment_spread_rel_stderr: float
    moment_spread_observed_rel: float
    density_kg_per_m3: float
    density_stderr_kg_per_m3: float
    velocity_mean_um_per_s: float
    velocity_mean_stderr_um_per_s: float
    perpendicular_velocity_mean_um_per_s: float
    gradient_direction: tuple[float, float]
    direction_method: str
    field_mT: float
    magnetization_Am2_per_kg: float
    magnetization_stderr_Am2_per_kg: float
    wall_factor: float
    background_velocity_um_per_s: tuple[float, float]
    warnings: tuple[str, ...]
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def n_particles(self) -> int:
        return len(self.per_particle)

    def report(self) -> str:
        s = [
            f"magnetophoresis: {self.n_particles} particles, mean drift "
            f"{self.velocity_mean_um_per_s:.4g} +- {self.velocity_mean_stderr_um_per_s:.2g} um/s "
            f"along ({self.gradient_direction[0]:.3f}, {self.gradient_direction[1]:.3f}) "
            f"[{self.direction_method}]",
            f"moment mean {self.moment_mean_Am2:.4g} +- {self.moment_mean_stderr_Am2:.2g} A m^2 "
            f"at {self.field_mT:g} mT; spread {100 * self.moment_spread_rel:.1f} % "
            f"(observed {100 * self.moment_spread_observed_rel:.1f} %)",
        ]
        if math.isfinite(self.density_kg_per_m3):
            s.append(
                f"density {self.density_kg_per_m3:.5g} +- {self.density_stderr_kg_per_m3:.2g}"
                " kg/m^3"
            )
        s += [f"WARNING: {w}" for w in self.warnings]
        return "\n".join(s)


def _track_video(path, video_options: dict[str, Any]) -> pd.DataFrame:
    need = ("pixel_size_um", "frame_interval_s", "search_range_um")
    missing = [k for k in need if video_options.get(k) is None]
    if missing:
        raise InputError(
            f"video input needs {', '.join(missing)}",
            file=path,
            key=missing[0],
            expected="--pixel-size-um, --frame-interval-s, --search-range-um",
        )
    res = track(path, drift_correction=False, **video_options)
    return res.tracks


def analyze_magnetophoresis(
    tracks,
    *,
    viscosity_Pa_s: float,
    gradient_T_per_m: float,
    field_mT: float,
    bead_diameter_um: float,
    magnetization=None,
    gradient_axis: str | None = None,
    viscosity_stderr_Pa_s: float = 0.0,
    gradient_stderr_T_per_m: float = 0.0,
    field_stderr_mT: float = 0.0,
    bead_diameter_stderr_um: float = 0.0,
    height_um: float | None = None,
    background_velocity_um_per_s: tuple[float, float] | None = None,
    reference_tracks=None,
    temperature_K: float = 295.0,
    min_frames: int = 10,
    video_options: dict[str, Any] | None = None,
) -> MagnetophoresisResult:
    """Moments and density from beads pulled through a liquid (SI Eq. S3).

    Parameters
    ----------
    tracks : DataFrame, tracks CSV path, or video path
        Positions ``frame, particle, t_s, x_um, y_um`` NOT drift-corrected. A video (TIFF) is
        tracked with :func:`microrheo.track.track` (``drift_correction=False``) using
        ``video_options`` (``pixel_size_um``, ``frame_interval_s``, ``search_range_um``,
        ``diameter_px`` ...).
    viscosity_Pa_s : float
        Dynamic viscosity of the liquid, Pa s.
    gradient_T_per_m : float
        Magnitude of the field gradient ``|grad |B||``, T/m (1 T/m = 1e-3 mT/um).
    field_mT : float
        Field at the beads, mT (where M is read from the magnetization curve).
    bead_diameter_um : float
        Bead diameter, um.
    magnetization : LangevinFit, folder or JSON, optional
        The calibrated magnetization curve; without it no density is computed.
    gradient_axis : "x", "y" or None
        Image axis along which the gradient points; None takes the direction of the mean drift
        (and says so).
    *_stderr_* : float
        Standard errors of the inputs, propagated into moment and density.
    height_um : float, optional
        Bead centre height above the nearest wall: applies the Faxen parallel-drag factor.
    background_velocity_um_per_s : (vx, vy), optional
        Background flow measured separately (field off), subtracted from every bead.
    reference_tracks : DataFrame or path, optional
        Tracks of non-magnetic tracers / field off; their mean velocity is the background.
    temperature_K : float
        For the expected diffusion coefficient (a consistency check of the viscosity).
    min_frames : int
        Shorter trajectories are ignored.
    """
    file = None
    warns: list[str] = []
    if not isinstance(tracks, pd.DataFrame):
        file = str(tracks)
        p = Path(tracks)
        if p.is_dir() or p.name.lower().endswith(VIDEO_SUFFIXES):
            tracks = _track_video(p, dict(video_options or {}))
        else:
            tracks = read_tracks(p, notes=warns)
    # the shared rule (labframe.plausibility): error outside the physical range, a warning
    # naming the likely unit slip outside the typical one
    eta = check_plausible(
        "viscosity", viscosity_Pa_s, key="viscosity_Pa_s", notes=warns, warn=False
    )
    grad = check_range("gradient_T_per_m", gradient_T_per_m, 1e-12, 1e6, "T/m")  # magnitude
    B = check_plausible("field", field_mT, key="field_mT", notes=warns, warn=False)
    d = check_plausible(
        "bead_diameter", bead_diameter_um, key="bead_diameter_um", notes=warns, warn=False
    )
    check_plausible("temperature", temperature_K, key="temperature_K", notes=warns, warn=False)
    for name, v in (
        ("viscosity_stderr_Pa_s", viscosity_stderr_Pa_s),
        ("gradient_stderr_T_per_m", gradient_stderr_T_per_m),
        ("field_stderr_mT", field_stderr_mT),
        ("bead_diameter_stderr_um", bead_diameter_stderr_um),
    ):
        check_range(name, v, 0.0, math.inf, "(same unit as the value)")
    R_m = d * 0.5e-6
    wall = 1.0 if height_um is None else faxen_parallel_factor(d / 2, float(height_um))

    pp = particle_velocities(tracks, min_frames=min_frames, file=file)
    if len(pp) < 2:
        raise InputError(
            f"only {len(pp)} trajectories with >= {min_frames} frames",
            file=file,
            key="particle",
            expected="at least 2 trajectories",
        )

    # background flow
    bg = np.zeros(2)
    bg_se = np.zeros(2)
    if background_velocity_um_per_s is not None and reference_tracks is not None:
        raise InputError(
            "give either background_velocity_um_per_s or reference_tracks",
            key="background",
            expected="one background estimate",
        )
    if background_velocity_um_per_s is not None:
        bg = np.asarray(background_velocity_um_per_s, dtype=float)
    elif reference_tracks is not None:
        ref = (
            reference_tracks
            if isinstance(reference_tracks, pd.DataFrame)
            else read_tracks(reference_tracks)
        )
        rp = particle_velocities(ref, min_frames=min_frames)
        if len(rp) < 2:
            raise InputError(
                "fewer than 2 usable reference trajectories",
                key="reference",
                expected="tracks of tracers or of beads with the field off",
            )
        bg = np.array([rp["vx_um_per_s"].mean(), rp["vy_um_per_s"].mean()])
        bg_se = np.array(
            [rp["vx_um_per_s"].std(ddof=1), rp["vy_um_per_s"].std(ddof=1)]
        ) / math.sqrt(len(rp))
    vx = pp["vx_um_per_s"].to_numpy() - bg[0]
    vy = pp["vy_um_per_s"].to_numpy() - bg[1]
    sx, sy = pp["vx_stderr_um_per_s"].to_numpy(), pp["vy_stderr_um_per_s"].to_numpy()

    # gradient direction
    if gradient_axis in ("x", "y"):
        u = np.array([1.0, 0.0]) if gradient_axis == "x" else np.array([0.0, 1.0])
        mean_par = float(np.mean(vx if gradient_axis == "x" else vy))
        if mean_par < 0:
            u = -u
        method = (
            f"given axis {gradient_axis}; beads move towards "
            f"{'+' if u.sum() > 0 else '-'}{gradient_axis}"
        )
    elif gradient_axis is None or gradient_axis == "auto":
        mv = np.array([vx.mean(), vy.mean()])
        nrm = float(np.hypot(*mv))
        if nrm == 0:
            raise InputError(
                "zero mean drift: cannot take the gradient direction from it",
                file=file,
                key="gradient_axis",
                expected="--gradient-axis x|y",
            )
        u = mv / nrm
        method = (
            f"taken from the mean drift direction ({math.degrees(math.atan2(u[1], u[0])):.1f}"
            " deg from +x); the perpendicular component is zero by construction, so "
            "background flow is not checked"
        )
        warns.append(
            "gradient direction taken from the mean drift (not given): a background "
            "flow would be counted as magnetic drift"
        )
    else:
        raise InputError(
            f"gradient axis {gradient_axis!r}",
            key="gradient_axis",
            expected="'x', 'y' or None (from the mean drift)",
        )
    uperp = np.array([-u[1], u[0]])
    v_par = vx * u[0] + vy * u[1]
    v_perp = vx * uperp[0] + vy * uperp[1]
    s_par = np.sqrt((sx * u[0]) ** 2 + (sy * u[1]) ** 2)
    n = v_par.size

    # moments (SI units)
    coef = 6 * math.pi * eta * R_m * wall / grad  # A m^2 per (m/s)
    m = coef * v_par * 1e-6
    sm = coef * s_par * 1e-6
    m_mean = float(m.mean())
    m_sem = float(m.std(ddof=1) / math.sqrt(n))
    bg_par_se = float(math.hypot(bg_se[0] * u[0], bg_se[1] * u[1]))
    m_sem_tot = math.hypot(m_sem, coef * bg_par_se * 1e-6)
    rel_sys2 = (
        (viscosity_stderr_Pa_s / eta) ** 2
        + (gradient_stderr_T_per_m / grad) ** 2
        + (bead_diameter_stderr_um / d) ** 2
    )
    m_mean_se = (
        abs(m_mean) * math.sqrt((m_sem_tot / m_mean) ** 2 + rel_sys2) if m_mean else float("nan")
    )
    # pure magnetite saturates at 92 A m^2/kg x 5200 kg/m^3 = 4.8e5 A/m: no bead carries more
    m_per_volume = abs(m_mean) / (4.0 / 3.0 * math.pi * R_m**3)
    if m_per_volume > 4.8e5:
        warns.append(
            f"mean moment {m_mean:.3g} A m^2 is {m_per_volume:.3g} A/m per bead volume, more "
            "than pure magnetite (4.8e5 A/m) can carry: check the units of the viscosity "
            "(Pa s, not mPa s), the gradient (T/m) and the bead diameter (um)"
        )
    var_obs = float(m.var(ddof=1))
    var_noise = float(np.mean(sm**2))
    spread_obs = math.sqrt(var_obs) / abs(m_mean) if m_mean else float("nan")
    if var_obs > var_noise:
        spread = math.sqrt(var_obs - var_noise) / abs(m_mean)
        spread_se = (
            spread
            * math.sqrt(1 / (2 * (n - 1)) + (m_sem / m_mean) ** 2)
            * var_obs
            / (var_obs - var_noise)
        )
    else:
        spread, spread_se = 0.0, spread_obs
        warns.append(
            "the velocity spread is no larger than the Brownian noise of the velocity "
            "estimates: the moment spread is not resolved (reported as 0); track longer"
        )
    v_mean = float(v_par.mean())
    v_mean_se = float(v_par.std(ddof=1) / math.sqrt(n))

    # plausibility
    if grad < 0.1 or grad > 1e4:
        warns.append(
            f"gradient {grad:.3g} T/m is outside the usual 0.1-1e4 T/m of magnetophoresis set-ups"
            " (the SI's literal 3.63e-5 mT/um is 0.0363 T/m and gives sub-nm/s velocities; its "
            "unit is probably off by 1e3): check the unit (1 T/m = 1e-3 mT/um)"
        )
    if abs(v_mean) < 1e-3:
        warns.append(
            f"mean drift {v_mean * 1e3:.3g} nm/s is below 1 nm/s: implausibly slow for "
            "a magnetophoresis calibration (Brownian motion and stage drift dominate)"
        )
    z = np.abs(v_par) / np.where(s_par > 0, s_par, np.inf)
    if abs(v_mean) < 2 * v_mean_se and np.mean(z**2) > 4:
        warns.append(
            "the beads move individually but their mean drift is zero within error: were the "
            "tracks drift-corrected? The common drift is the signal here (use microrheo track "
            "--no-drift-correction)"
        )
    if np.median(z) < 2:
        warns.append(
            f"the drift of a typical particle is only {np.median(z):.2g} standard errors "
            "from zero: per-particle velocities are dominated by Brownian motion"
        )
    if np.any(v_par < 0) and v_mean > 0 and np.mean(v_par < -2 * s_par) > 0.1:
        warns.append(
            f"{int(np.sum(v_par < -2 * s_par))} particles move against the gradient "
            "(more than Brownian motion explains): flow, or non-magnetic objects tracked"
        )
    med = np.median(m)
    mad = 1.4826 * np.median(np.abs(m - med))
    if mad > 0:
        n_out = int(np.sum(np.abs(m - med) > 6 * mad))
        if n_out:
            warns.append(
                f"{n_out} particle(s) have moments more than 6 MAD from the median "
                "(doublets or stuck beads?); they are included"
            )
    if gradient_axis in ("x", "y") and n > 2:
        perp_mean = float(v_perp.mean())
        perp_se = float(v_perp.std(ddof=1) / math.sqrt(n))
        if abs(perp_mean) > 3 * perp_se and abs(perp_mean) > 3 * abs(float(v_par.mean())):
            other = "y" if gradient_axis == "x" else "x"
            warns.append(
                f"the beads drift {abs(perp_mean):.3g} um/s along {other} but only "
                f"{abs(float(v_par.mean())):.3g} um/s along the given gradient axis "
                f"{gradient_axis}: wrong --gradient-axis (image x = columns, y = rows)?"
            )
        if abs(perp_mean) > 3 * perp_se and abs(perp_mean) > 0.05 * abs(v_mean):
            warns.append(
                f"mean velocity perpendicular to the gradient is {perp_mean:.3g} +- "
                f"{perp_se:.2g} um/s: a background flow is present; its component along the "
                "gradient cannot be separated without a reference (background_velocity / "
                "reference tracks)"
            )
    else:
        perp_mean = float(v_perp.mean())
    D_exp = K_B_J_PER_K * temperature_K / (6 * math.pi * eta * R_m * wall) * 1e12
    D_med = float(pp["D_um2_per_s"].median())
    if D_med < 0.5 * D_exp:
        warns.append(
            f"the beads diffuse less (D = {D_med:.3g} um^2/s) than a liquid of "
            f"{eta:g} Pa s allows ({D_exp:.3g} um^2/s): viscosity too low, beads stuck, "
            "or tracks smoothed"
        )

    # density from the magnetization curve
    rho = rho_se = M = sM = float("nan")
    if magnetization is not None:
        curve = load_magnetization_curve(magnetization)
        H = B * 1e-3 / MU0_T_M_PER_A
        Mv, sMv = curve.magnetization_at(H)
        M, sM = float(Mv[0]), float(sMv[0])
        if field_stderr_mT > 0:
            dH = max(H * 1e-4, 1.0)
            dMdH = float((curve(H + dH) - curve(H - dH)) / (2 * dH))
            sM = math.hypot(sM, dMdH * field_stderr_mT * 1e-3 / MU0_T_M_PER_A)
        if M <= 0:
            raise InputError(
                f"magnetization at {B:g} mT is {M:.3g} A m^2/kg",
                key="magnetization",
                expected="a positive magnetization at the field",
            )
        vol = 4.0 / 3.0 * math.pi * R_m**3
        rho = m_mean / (vol * M)
        rel2 = (
            (m_sem_tot / m_mean) ** 2
            + (viscosity_stderr_Pa_s / eta) ** 2
            + (gradient_stderr_T_per_m / grad) ** 2
            + (2 * bead_diameter_stderr_um / d) ** 2
            + (sM / M) ** 2
        )
        rho_se = abs(rho) * math.sqrt(rel2)
        if not (1000.0 <= rho <= 6000.0):
            warns.append(
                f"density {rho:.4g} kg/m^3 is implausible for polymer/iron-oxide beads "
                "(1000-6000 kg/m^3; the SI finds 1700): check the gradient and viscosity units "
                "and the magnetization curve"
            )

    per = pp.copy()
    per["v_par_um_per_s"] = v_par
    per["v_par_stderr_um_per_s"] = s_par
    per["v_perp_um_per_s"] = v_perp
    per["moment_Am2"] = m
    per["moment_stderr_Am2"] = sm
    params = {
        "viscosity_Pa_s": eta,
        "viscosity_stderr_Pa_s": viscosity_stderr_Pa_s,
        "gradient_T_per_m": grad,
        "gradient_stderr_T_per_m": gradient_stderr_T_per_m,
        "field_mT": B,
        "field_stderr_mT": field_stderr_mT,
        "bead_diameter_um": d,
        "bead_diameter_stderr_um": bead_diameter_stderr_um,
        "height_um": height_um,
        "gradient_axis": gradient_axis,
        "temperature_K": temperature_K,
        "min_frames": min_frames,
        "background_velocity_um_per_s": [float(bg[0]), float(bg[1])],
        "background_from": (
            "reference tracks"
            if reference_tracks is not None
            else "given"
            if background_velocity_um_per_s is not None
            else "none"
        ),
        "expected_D_um2_per_s": D_exp,
        "median_D_um2_per_s": D_med,
    }
    return MagnetophoresisResult(
        per_particle=per,
        moment_mean_Am2=m_mean,
        moment_mean_stderr_Am2=m_mean_se,
        moment_spread_rel=spread,
        moment_spread_rel_stderr=spread_se,
        moment_spread_observed_rel=spread_obs,
        density_kg_per_m3=rho,
        density_stderr_kg_per_m3=rho_se,
        velocity_mean_um_per_s=v_mean,
        velocity_mean_stderr_um_per_s=v_mean_se,
        perpendicular_velocity_mean_um_per_s=perp_mean,
        gradient_direction=(float(u[0]), float(u[1])),
        direction_method=method,
        field_mT=B,
        magnetization_Am2_per_kg=M,
        magnetization_stderr_Am2_per_kg=sM,
        wall_factor=wall,
        background_velocity_um_per_s=(float(bg[0]), float(bg[1])),
        warnings=tuple(warns),
        parameters=params,
    )


def plot_magnetophoresis(res: MagnetophoresisResult, *, ax=None):
    """Histogram of the along-gradient velocities (as SI Fig. S2) with the moment scale.

    Parameters
    ----------
    res : MagnetophoresisResult
    ax : matplotlib Axes, optional
        Axes for the velocity histogram (default: a new figure).

    Returns
    -------
    Figure
        The velocity histogram, in ``ax.figure`` when ``ax`` is given; the caller saves it
        (:func:`labframe.figures.save_figure`).
    """
    from labframe.figures import new_axes, pm_label  # matplotlib (~0.5 s) only when plotting

    v = res.per_particle["v_par_um_per_s"].to_numpy()
    fig, ax = new_axes(ax, figsize=(6.4, 4.0))
    ax.hist(v, bins=max(5, int(math.sqrt(v.size)) + 2), color="#4477aa", edgecolor="white")
    ax.axvline(
        res.velocity_mean_um_per_s,
        color="k",
        lw=1,
        label=pm_label(
            "mean", res.velocity_mean_um_per_s, res.velocity_mean_stderr_um_per_s, "um/s"
        ),
    )
    ax.set_xlabel("velocity along the gradient (um/s)")
    ax.set_ylabel("particles")
    ax.set_title(
        f"{v.size} particles; "
        + pm_label("moment", res.moment_mean_Am2, res.moment_mean_stderr_Am2, "A m$^2$")
        + ", "
        + pm_label("spread", 100 * res.moment_spread_rel, 100 * res.moment_spread_rel_stderr, "%"),
        fontsize=9,
    )
    ax.legend(fontsize=8)
    return fig
