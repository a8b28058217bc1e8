"""Synthetic microrheology data with a known answer: trajectories, analytic MSDs and moduli, videos.

Models (overdamped beads of radius ``a`` at temperature ``T``, Stokes friction ``6 pi eta a``):

``newtonian``
    Free diffusion, ``D = kT / (6 pi eta a)``; ``G* = i w eta``.
``kelvin_voigt``
    A bead in a harmonic trap of stiffness ``k = 6 pi G a`` with friction ``6 pi eta a``: an
    Ornstein-Uhlenbeck process per axis with relaxation time ``tau = eta / G`` and variance
    ``kT / k``, sampled with its exact discretisation; ``G* = G + i w eta``.
``maxwell``
    A spring ``k = 6 pi G a`` and a dashpot ``6 pi eta a`` in series, in parallel with a
    solvent friction ``6 pi eta_s a`` (``eta_s = 0`` gives the pure Maxwell fluid). With
    ``g_s = 6 pi eta_s a`` and ``g_d = 6 pi eta a`` the bead position is exactly the sum of a free
    diffusion (coefficient ``kT / (g_s + g_d)``) and an independent OU part (relaxation time
    ``g_s g_d / (k (g_s + g_d))``, variance ``(g_d / (g_s + g_d))^2 kT / k``);
    ``G* = i w eta_s + G i w lambda / (1 + i w lambda)``, ``lambda = eta / G``.

Videos: beads rendered as pixel-integrated Gaussian spots (PSF), on a background, with Poisson
photon (shot) noise and an extra static localisation error (a random offset of each rendered
position, per frame and axis); written as an ImageJ multi-page TIFF with the pixel size
(resolution, ``unit = um``) and frame interval (``finterval``) in its metadata.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import tifffile
from scipy.special import erf
from scipy.special import gamma as gamma_fn

from labframe import columns as C
from labframe.constants import K_B_J_PER_K
from labframe.errors import InputError, check_range
from labframe.tiff import write_ome_tiff

__all__ = [
    "SyntheticVideo",
    "kelvin_voigt_trajectories",
    "make_synthetic_video",
    "maxwell_trajectories",
    "moduli_kelvin_voigt",
    "moduli_maxwell",
    "moduli_newtonian",
    "moduli_power_law",
    "msd_kelvin_voigt",
    "msd_maxwell",
    "msd_newtonian",
    "msd_power_law",
    "newtonian_trajectories",
    "render_frames",
    "write_tiff",
]


def _kT(temperature_K):
    return K_B_J_PER_K * check_range("temperature_K", temperature_K, 200.0, 400.0, "K")


def _friction(eta_Pa_s, radius_um):
    """Stokes friction 6 pi eta a, kg/s."""
    return 6 * math.pi * eta_Pa_s * radius_um * 1e-6


def _check_common(bead_radius_um, temperature_K, dims):
    a = check_range("bead_radius_um", bead_radius_um, 0.005, 100.0, "um")
    kT = _kT(temperature_K)
    if dims not in (1, 2, 3):
        raise InputError(f"{dims!r}", key="dims", expected="1, 2 or 3")
    return a, kT


# --------------------------------------------------------------------------- analytic MSDs


def msd_newtonian(lag_s, *, dims, bead_radius_um, viscosity_Pa_s, temperature_K):
    """``<dr^2>_d = 2 d D tau`` with ``D = kT / (6 pi eta a)``; um^2 for lags in s."""
    a, kT = _check_common(bead_radius_um, temperature_K, dims)
    D_um2_s = kT / _friction(viscosity_Pa_s, a) * 1e12
    return 2 * dims * D_um2_s * np.asarray(lag_s, dtype=float)


def msd_kelvin_voigt(lag_s, *, dims, bead_radius_um, G_Pa, viscosity_Pa_s, temperature_K):
    """``<dr^2>_d = 2 d (kT / k) (1 - exp(-tau G / eta))``, ``k = 6 pi G a``; um^2."""
    a, kT = _check_common(bead_radius_um, temperature_K, dims)
    k = 6 * math.pi * G_Pa * a * 1e-6
    tau_r = viscosity_Pa_s / G_Pa
    return 2 * dims * kT / k * 1e12 * -np.expm1(-np.asarray(lag_s, dtype=float) / tau_r)


def _maxwell_parts(a, kT, G_Pa, viscosity_Pa_s, solvent_viscosity_Pa_s):
    k = 6 * math.pi * G_Pa * a * 1e-6
    gs, gd = _friction(solvent_viscosity_Pa_s, a), _friction(viscosity_Pa_s, a)
    D_c = kT / (gs + gd)  # m^2/s
    tau_u = gs * gd / (k * (gs + gd))
    frac = gd / (gs + gd)
    return D_c, tau_u, frac, kT / k


def msd_maxwell(
    lag_s,
    *,
    dims,
    bead_radius_um,
    G_Pa,
    viscosity_Pa_s,
    temperature_K,
    solvent_viscosity_Pa_s=0.0,
):
    """MSD of the Maxwell(+solvent) model; um^2.

    ``<dr^2>_d = 2 d [kT tau / (g_s + g_d) + (g_d / (g_s + g_d))^2 (kT / k) (1 - exp(-tau/tau_u))]``
    """
    a, kT = _check_common(bead_radius_um, temperature_K, dims)
    D_c, tau_u, frac, var = _maxwell_parts(a, kT, G_Pa, viscosity_Pa_s, solvent_viscosity_Pa_s)
    t = np.asarray(lag_s, dtype=float)
    relax = np.ones_like(t) if tau_u == 0 else -np.expm1(-t / tau_u)
    relax = np.where(t > 0, relax, 0.0)
    return 2 * dims * (D_c * t + frac**2 * var * relax) * 1e12


def msd_power_law(lag_s, *, A_um2_per_s_alpha, alpha):
    """``<dr^2> = A tau^alpha``; um^2."""
    return A_um2_per_s_alpha * np.asarray(lag_s, dtype=float) ** alpha


# --------------------------------------------------------------------------- analytic moduli


def moduli_newtonian(omega_rad_s, *, viscosity_Pa_s):
    """``(G', G'') = (0, eta w)``, Pa."""
    w = np.asarray(omega_rad_s, dtype=float)
    return np.zeros_like(w), viscosity_Pa_s * w


def moduli_kelvin_voigt(omega_rad_s, *, G_Pa, viscosity_Pa_s):
    """``(G', G'') = (G, eta w)``, Pa."""
    w = np.asarray(omega_rad_s, dtype=float)
    return np.full_like(w, float(G_Pa)), viscosity_Pa_s * w


def moduli_maxwell(omega_rad_s, *, G_Pa, viscosity_Pa_s, solvent_viscosity_Pa_s=0.0):
    """Maxwell element (G, eta) in parallel with a solvent eta_s; ``(G', G'')``, Pa."""
    w = np.asarray(omega_rad_s, dtype=float)
    wl = w * viscosity_Pa_s / G_Pa
    return G_Pa * wl**2 / (1 + wl**2), G_Pa * wl / (1 + wl**2) + solvent_viscosity_Pa_s * w


def moduli_power_law(omega_rad_s, *, A_um2_per_s_alpha, alpha, dims, bead_radius_um, temperature_K):
    """Exact GSER moduli of ``<dr^2>_d = A tau^alpha``: ``G* = d kT (i w)^alpha / (3 pi a A
    Gamma(1 + alpha))``; Pa."""
    a, kT = _check_common(bead_radius_um, temperature_K, dims)
    w = np.asarray(omega_rad_s, dtype=float)
    mag = dims * kT / (3 * math.pi * a * 1e-6 * A_um2_per_s_alpha * 1e-12 * gamma_fn(1 + alpha))
    mag = mag * w**alpha
    return mag * math.cos(math.pi * alpha / 2), mag * math.sin(math.pi * alpha / 2)


# --------------------------------------------------------------------------- trajectories


def _initial_positions(n, box_um, dims, min_separation_um, rng):
    box = np.broadcast_to(np.asarray(box_um, dtype=float), (dims,))
    pts = np.empty((n, dims))
    k = 0
    sep2 = min_separation_um**2
    for _ in range(20):  # random sequential adsorption, candidates drawn in blocks
        for p in rng.uniform(0, 1, (max(100, 4 * n), dims)) * box:
            if k == 0 or np.min(np.sum((pts[:k] - p) ** 2, axis=1)) >= sep2:
                pts[k] = p
                k += 1
                if k == n:
                    return pts
    raise InputError(
        f"cannot place {n} beads {min_separation_um} um apart in a {box.tolist()} um box",
        key="n_particles",
        expected="fewer particles or a bigger box",
    )


def _check_traj_args(n_particles, n_frames, frame_interval_s):
    if int(n_particles) < 1:
        raise InputError(f"{n_particles!r}", key="n_particles", expected=">= 1")
    if int(n_frames) < 2:
        raise InputError(f"{n_frames!r}", key="n_frames", expected=">= 2")
    if not (frame_interval_s > 0):
        raise InputError(f"{frame_interval_s!r}", key="frame_interval_s", expected="> 0 s")


def _to_frame(pos, frame_interval_s):
    """(n_frames, n_particles, d) um -> tracks DataFrame."""
    n_f, n_p, d = pos.shape
    frame = np.repeat(np.arange(n_f), n_p)
    df = pd.DataFrame(
        {C.FRAME: frame, C.PARTICLE: np.tile(np.arange(n_p), n_f), C.T_S: frame * frame_interval_s}
    )
    for k, col in enumerate((C.X_UM, C.Y_UM, C.Z_UM)[:d]):
        df[col] = pos[:, :, k].ravel()
    return df.sort_values([C.PARTICLE, C.FRAME]).reset_index(drop=True)


def _ou(rng, n_frames, shape, tau_s, var_um2, dt):
    """Stationary OU samples (n_frames, *shape), exact discretisation."""
    out = np.empty((n_frames, *shape))
    if tau_s == 0:
        return rng.normal(0, math.sqrt(var_um2), size=out.shape)
    rho = math.exp(-dt / tau_s)
    step_sd = math.sqrt(var_um2 * (1 - rho * rho))
    out[0] = rng.normal(0, math.sqrt(var_um2), size=shape)
    noise = rng.normal(0, step_sd, size=(n_frames - 1, *shape))
    for i in range(1, n_frames):
        out[i] = rho * out[i - 1] + noise[i - 1]
    return out


def newtonian_trajectories(
    *,
    n_particles,
    n_frames,
    frame_interval_s,
    bead_radius_um,
    viscosity_Pa_s,
    temperature_K,
    dims=2,
    box_um=20.0,
    min_separation_um=None,
    seed=0,
):
    """Free diffusion in a Newtonian fluid.

    Parameters
    ----------
    n_particles, n_frames : int
    frame_interval_s : float, s
    bead_radius_um : float, um
    viscosity_Pa_s : float, Pa s
    temperature_K : float, K
    dims : {1, 2, 3}
    box_um : float or sequence, um
        Start positions uniform in ``[0, box_um)`` per axis, at least ``min_separation_um``
        (default: 2.5 bead radii) apart.
    seed : int

    Returns
    -------
    DataFrame ``frame, particle, t_s, x_um[, y_um[, z_um]]`` (true positions, um).
    """
    _check_traj_args(n_particles, n_frames, frame_interval_s)
    a, kT = _check_common(bead_radius_um, temperature_K, dims)
    rng = np.random.default_rng(seed)
    sep = 2.5 * a if min_separation_um is None else min_separation_um
    x0 = _initial_positions(int(n_particles), box_um, dims, sep, rng)
    D = kT / _friction(viscosity_Pa_s, a) * 1e12
    steps = rng.normal(0, math.sqrt(2 * D * frame_interval_s), (n_frames - 1, n_particles, dims))
    pos = x0[None] + np.concatenate([np.zeros((1, n_particles, dims)), np.cumsum(steps, 0)])
    return _to_frame(pos, frame_interval_s)


def kelvin_voigt_trajectories(
    *,
    n_particles,
    n_frames,
    frame_interval_s,
    bead_radius_um,
    G_Pa,
    viscosity_Pa_s,
    temperature_K,
    dims=2,
    box_um=20.0,
    min_separation_um=None,
    seed=0,
):
    """Beads in a Kelvin-Voigt solid (OU process per axis, exact discretisation).

    Parameters as :func:`newtonian_trajectories`, plus ``G_Pa`` (elastic modulus, Pa); the
    relaxation time is ``viscosity_Pa_s / G_Pa``.
    """
    _check_traj_args(n_particles, n_frames, frame_interval_s)
    a, kT = _check_common(bead_radius_um, temperature_K, dims)
    if not (G_Pa > 0 and viscosity_Pa_s > 0):
        raise InputError("G_Pa and viscosity_Pa_s must be > 0", key="G_Pa")
    rng = np.random.default_rng(seed)
    sep = 2.5 * a if min_separation_um is None else min_separation_um
    x0 = _initial_positions(int(n_particles), box_um, dims, sep, rng)
    k = 6 * math.pi * G_Pa * a * 1e-6
    u = _ou(
        rng, n_frames, (n_particles, dims), viscosity_Pa_s / G_Pa, kT / k * 1e12, frame_interval_s
    )
    return _to_frame(x0[None] + u, frame_interval_s)


def maxwell_trajectories(
    *,
    n_particles,
    n_frames,
    frame_interval_s,
    bead_radius_um,
    G_Pa,
    viscosity_Pa_s,
    temperature_K,
    solvent_viscosity_Pa_s=0.0,
    dims=2,
    box_um=20.0,
    min_separation_um=None,
    seed=0,
):
    """Beads in a Maxwell fluid (G, viscosity in series) plus a solvent viscosity in parallel.

    Sampled exactly as a free diffusion plus an independent OU process (module docstring).
    """
    _check_traj_args(n_particles, n_frames, frame_interval_s)
    a, kT = _check_common(bead_radius_um, temperature_K, dims)
    if not (G_Pa > 0 and viscosity_Pa_s > 0 and solvent_viscosity_Pa_s >= 0):
        raise InputError(
            "need G_Pa > 0, viscosity_Pa_s > 0, solvent_viscosity_Pa_s >= 0", key="G_Pa"
        )
    rng = np.random.default_rng(seed)
    sep = 2.5 * a if min_separation_um is None else min_separation_um
    x0 = _initial_positions(int(n_particles), box_um, dims, sep, rng)
    D_c, tau_u, frac, var = _maxwell_parts(a, kT, G_Pa, viscosity_Pa_s, solvent_viscosity_Pa_s)
    steps = rng.normal(
        0, math.sqrt(2 * D_c * 1e12 * frame_interval_s), (n_frames - 1, n_particles, dims)
    )
    c = np.concatenate([np.zeros((1, n_particles, dims)), np.cumsum(steps, 0)])
    u = _ou(rng, n_frames, (n_particles, dims), tau_u, var * 1e12, frame_interval_s)
    return _to_frame(x0[None] + c + frac * u, frame_interval_s)


# --------------------------------------------------------------------------- video


def render_frames(
    tracks,
    *,
    shape_px,
    pixel_size_um,
    psf_sigma_um=0.25,
    photons_per_bead=5000.0,
    background_photons=20.0,
    static_error_um=0.0,
    camera_offset=100,
    seed=0,
):
    """Render 2D tracks as a movie with a Gaussian PSF, shot noise and static error.

    Parameters
    ----------
    tracks : DataFrame
        ``frame, particle, x_um, y_um`` (um; pixel ``(i, j)`` has its centre at
        ``(x, y) = (j, i) * pixel_size_um``, trackpy's convention).
    shape_px : (ny, nx) tuple of int
    pixel_size_um : float, um
    psf_sigma_um : float, um
        Standard deviation of the Gaussian spot.
    photons_per_bead : float
        Expected photons per bead and frame (integrated over the spot).
    background_photons : float
        Expected background photons per pixel and frame.
    static_error_um : float, um
        Standard deviation of a random offset added to each rendered position (per axis).
    camera_offset : int
        Constant added to the counts (a camera's bias level).
    seed : int

    Returns
    -------
    frames : (n_frames, ny, nx) ndarray of uint16
    rendered : DataFrame
        The tracks with ``x_um, y_um`` replaced by the rendered positions (true + static error)
        and the true ones in ``x_true_um, y_true_um``.
    """
    ny, nx = (int(v) for v in shape_px)
    px = check_range("pixel_size_um", pixel_size_um, 1e-3, 100.0, "um")
    if static_error_um < 0 or psf_sigma_um <= 0 or photons_per_bead < 0 or background_photons < 0:
        raise InputError(
            "static_error_um, photons and background must be >= 0, psf > 0", key="static_error_um"
        )
    rng = np.random.default_rng(seed)
    r = tracks.sort_values([C.FRAME, C.PARTICLE]).reset_index(drop=True).copy()
    r["x_true_um"], r["y_true_um"] = r[C.X_UM].to_numpy(), r[C.Y_UM].to_numpy()
    if static_error_um > 0:
        r[C.X_UM] = r[C.X_UM] + rng.normal(0, static_error_um, len(r))
        r[C.Y_UM] = r[C.Y_UM] + rng.normal(0, static_error_um, len(r))
    n_frames = int(r[C.FRAME].max()) + 1
    s = psf_sigma_um / px
    jx, iy = np.arange(nx), np.arange(ny)
    frames = np.empty((n_frames, ny, nx), dtype=np.uint16)
    groups = dict(tuple(r.groupby(C.FRAME)))
    inv = 1.0 / (math.sqrt(2) * s)
    for f in range(n_frames):
        lam = np.full((ny, nx), float(background_photons))
        g = groups.get(f)
        if g is not None and len(g):
            x = g[C.X_UM].to_numpy() / px
            y = g[C.Y_UM].to_numpy() / px
            pxp = 0.5 * (
                erf((jx[None, :] + 0.5 - x[:, None]) * inv)
                - erf((jx[None, :] - 0.5 - x[:, None]) * inv)
            )
            pyp = 0.5 * (
                erf((iy[None, :] + 0.5 - y[:, None]) * inv)
                - erf((iy[None, :] - 0.5 - y[:, None]) * inv)
            )
            # einsum (no BLAS): tiny products, and BLAS threads thrash on a busy machine
            lam += photons_per_bead * np.einsum("pi,pj->ij", pyp, pxp)
        counts = rng.poisson(lam) + int(camera_offset)
        frames[f] = np.clip(counts, 0, 65535)
    return frames, r.sort_values([C.PARTICLE, C.FRAME]).reset_index(drop=True)


def write_tiff(path, frames, *, pixel_size_um, frame_interval_s, ome=None, z_step_um=None):
    """Write a ``(t, y, x)`` movie or ``(t, z, y, x)`` stack series with its calibration.

    Parameters
    ----------
    path : str or Path
    frames : (t, y, x) or (t, z, y, x) ndarray
    pixel_size_um : float, um
    frame_interval_s : float, s
    ome : bool, optional
        True: OME-TIFF (:func:`labframe.tiff.write_ome_tiff`: ``PhysicalSizeX/Y[/Z]`` in um,
        ``TimeIncrement`` in s, read by Fiji/Bio-Formats, napari, OMERO). False: ImageJ
        hyperstack (pixel size in the resolution tags, pixels per um with ``unit = um``; z step
        in ``spacing``; frame interval in ``finterval``). None (default): OME-TIFF when the name
        ends in ``.ome.tif`` / ``.ome.tiff``, ImageJ otherwise.
    z_step_um : float, um
        Required for a ``(t, z, y, x)`` array.
    """
    px = check_range("pixel_size_um", pixel_size_um, 1e-3, 100.0, "um")
    if not (frame_interval_s > 0):
        raise InputError(f"{frame_interval_s!r}", key="frame_interval_s", expected="> 0 s")
    arr = np.asarray(frames)
    if arr.ndim not in (3, 4):
        raise InputError(f"shape {arr.shape}", key="frames", expected="(t, y, x) or (t, z, y, x)")
    axes = "TYX" if arr.ndim == 3 else "TZYX"
    path = Path(path)
    if ome is None:
        ome = path.name.lower().endswith((".ome.tif", ".ome.tiff"))
    if ome:
        return write_ome_tiff(
            path,
            arr,
            axes=axes,
            pixel_size_um=px,
            z_step_um=z_step_um,
            frame_interval_s=frame_interval_s,
        )
    meta = {"axes": axes, "unit": "um", "finterval": float(frame_interval_s)}
    if arr.ndim == 4:
        if z_step_um is None:
            raise InputError("a (t, z, y, x) series needs its z step", key="z_step_um")
        meta["spacing"] = check_range("z_step_um", z_step_um, 1e-4, 1e4, "um")
    path.parent.mkdir(parents=True, exist_ok=True)
    tifffile.imwrite(path, arr, imagej=True, resolution=(1.0 / px, 1.0 / px), metadata=meta)
    return path


@dataclass(frozen=True)
class SyntheticVideo:
    """A rendered movie with its ground truth.

    Attributes
    ----------
    frames : (n_frames, ny, nx) uint16 ndarray
    tracks : DataFrame
        True and rendered positions (see :func:`render_frames`).
    parameters : dict
        Everything needed to compute the expected answer (model, moduli, radius, ...).
    path : Path or None
        The TIFF written, if any.
    """

    frames: np.ndarray
    tracks: pd.DataFrame
    parameters: dict = field(default_factory=dict)
    path: Path | None = None


def make_synthetic_video(
    path=None,
    *,
    model,
    n_particles=30,
    n_frames=300,
    frame_interval_s=0.01,
    bead_radius_um=0.75,
    temperature_K=295.0,
    viscosity_Pa_s=1e-3,
    G_Pa=None,
    solvent_viscosity_Pa_s=0.0,
    shape_px=(96, 96),
    pixel_size_um=0.1,
    psf_sigma_um=0.2,
    photons_per_bead=5000.0,
    background_photons=20.0,
    static_error_um=0.0,
    margin_um=1.0,
    seed=0,
    ome=None,
) -> SyntheticVideo:
    """Trajectories of one model rendered into a movie (and written as TIFF if ``path``).

    Parameters
    ----------
    path : str or Path, optional
        TIFF to write (see :func:`write_tiff`).
    ome : bool, optional
        Write OME-TIFF instead of an ImageJ TIFF (None: OME when ``path`` ends in ``.ome.tif``).
    model : {"newtonian", "kelvin_voigt", "maxwell"}
    G_Pa : float
        Elastic modulus for ``kelvin_voigt`` and ``maxwell``, Pa.
    margin_um : float
        Start positions keep this distance from the image border, um.
    Other parameters as in the trajectory generators and :func:`render_frames`.
    """
    ny, nx = shape_px
    box = np.array([nx * pixel_size_um - 2 * margin_um, ny * pixel_size_um - 2 * margin_um])
    if np.any(box <= 0):
        raise InputError("image too small for the margin", key="shape_px")
    common = {
        "n_particles": n_particles,
        "n_frames": n_frames,
        "frame_interval_s": frame_interval_s,
        "bead_radius_um": bead_radius_um,
        "temperature_K": temperature_K,
        "viscosity_Pa_s": viscosity_Pa_s,
        "dims": 2,
        "box_um": box,
        "seed": seed,
    }
    if model == "newtonian":
        tr = newtonian_trajectories(**common)
    elif model == "kelvin_voigt":
        if G_Pa is None:
            raise InputError("kelvin_voigt needs G_Pa", key="G_Pa")
        tr = kelvin_voigt_trajectories(G_Pa=G_Pa, **common)
    elif model == "maxwell":
        if G_Pa is None:
            raise InputError("maxwell needs G_Pa", key="G_Pa")
        tr = maxwell_trajectories(
            G_Pa=G_Pa, solvent_viscosity_Pa_s=solvent_viscosity_Pa_s, **common
        )
    else:
        raise InputError(
            f"{model!r}", key="model", expected="'newtonian', 'kelvin_voigt' or 'maxwell'"
        )
    tr[C.X_UM] += margin_um
    tr[C.Y_UM] += margin_um
    frames, rendered = render_frames(
        tr,
        shape_px=shape_px,
        pixel_size_um=pixel_size_um,
        psf_sigma_um=psf_sigma_um,
        photons_per_bead=photons_per_bead,
        background_photons=background_photons,
        static_error_um=static_error_um,
        seed=seed + 1,
    )
    params = {
        "model": model,
        "n_particles": n_particles,
        "n_frames": n_frames,
        "frame_interval_s": frame_interval_s,
        "bead_radius_um": bead_radius_um,
        "temperature_K": temperature_K,
        "viscosity_Pa_s": viscosity_Pa_s,
        "G_Pa": G_Pa,
        "solvent_viscosity_Pa_s": solvent_viscosity_Pa_s,
        "shape_px": list(shape_px),
        "pixel_size_um": pixel_size_um,
        "psf_sigma_um": psf_sigma_um,
        "photons_per_bead": photons_per_bead,
        "background_photons": background_photons,
        "static_error_um": static_error_um,
        "seed": seed,
    }
    out = None
    if path is not None:
        out = write_tiff(
            path, frames, pixel_size_um=pixel_size_um, frame_interval_s=frame_interval_s, ome=ome
        )
    return SyntheticVideo(frames=frames, tracks=rendered, parameters=params, path=out)
