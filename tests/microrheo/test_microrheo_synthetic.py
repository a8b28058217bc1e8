"""Synthetic data: generators vs their analytic MSDs, the renderer, the TIFF, the full round trip."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import tifffile

from labframe.constants import K_B_J_PER_K
from labframe.errors import InputError
from microrheo.gser import gser_analysis
from microrheo.msd import compute_msd
from microrheo.synthetic import (
    kelvin_voigt_trajectories,
    make_synthetic_video,
    maxwell_trajectories,
    moduli_kelvin_voigt,
    moduli_maxwell,
    msd_kelvin_voigt,
    msd_maxwell,
    msd_newtonian,
    newtonian_trajectories,
    render_frames,
    write_tiff,
)

A_UM, T_K = 0.75, 295.0


def _check_against(tr, analytic, dims=2, max_lag_s=None, z_max=4.0):
    ms = compute_msd(tr, dims=dims, localization_error_um=None, max_lag_s=max_lag_s, seed=3)
    tab = ms.table
    z = (tab.msd_um2 - analytic(tab.lag_s.to_numpy())) / tab.msd_sem_um2
    # the analytic MSD must lie within z_max bootstrap SEMs at (nearly) all lags
    assert np.mean(np.abs(z) < z_max) >= 0.9, z.to_numpy()
    return ms


def test_newtonian_generator_matches_its_msd():
    kw = {"bead_radius_um": A_UM, "viscosity_Pa_s": 2e-3, "temperature_K": T_K}
    tr = newtonian_trajectories(
        n_particles=50, n_frames=300, frame_interval_s=0.01, dims=3, seed=1, box_um=40.0, **kw
    )
    assert list(tr.columns) == ["frame", "particle", "t_s", "x_um", "y_um", "z_um"]
    _check_against(tr, lambda t: msd_newtonian(t, dims=3, **kw), dims=3)


def test_kelvin_voigt_generator_matches_its_msd_and_variance():
    G, eta = 1.0, 0.02
    kw = {"bead_radius_um": A_UM, "G_Pa": G, "viscosity_Pa_s": eta, "temperature_K": T_K}
    tr = kelvin_voigt_trajectories(
        n_particles=50, n_frames=500, frame_interval_s=0.002, seed=2, **kw
    )
    _check_against(tr, lambda t: msd_kelvin_voigt(t, dims=2, **kw))
    # equipartition: per-axis variance kT / k, k = 6 pi G a (um^2); 50 x 2 x ~50 independent
    # samples -> ~2 % scatter, 6 % is 3 sigma
    var = tr.groupby("particle")[["x_um", "y_um"]].var().to_numpy().mean()
    k = 6 * math.pi * G * A_UM * 1e-6
    assert var == pytest.approx(K_B_J_PER_K * T_K / k * 1e12, rel=0.06)


def test_maxwell_generator_matches_its_msd_and_its_msd_matches_its_moduli():
    kw = {
        "bead_radius_um": A_UM,
        "G_Pa": 0.5,
        "viscosity_Pa_s": 0.01,
        "solvent_viscosity_Pa_s": 1e-3,
        "temperature_K": T_K,
    }
    tr = maxwell_trajectories(
        n_particles=50, n_frames=400, frame_interval_s=0.001, seed=4, box_um=30.0, **kw
    )
    _check_against(tr, lambda t: msd_maxwell(t, dims=2, **kw))
    # the decomposition (diffusion + OU) is exact: its analytic MSD converted by Evans' method
    # reproduces G* = i w eta_s + G i w lambda / (1 + i w lambda) to the method's accuracy
    lag = np.geomspace(1e-5, 10, 120)
    tab = pd.DataFrame({"lag_s": lag, "msd_um2": msd_maxwell(lag, dims=2, **kw)})
    res = gser_analysis(tab, bead_radius_um=A_UM, temperature_K=T_K, dims=2, method="evans")
    m = res.moduli
    gp, gpp = moduli_maxwell(
        m.omega_rad_s, G_Pa=0.5, viscosity_Pa_s=0.01, solvent_viscosity_Pa_s=1e-3
    )
    inner = (m.omega_rad_s > 1) & (m.omega_rad_s < 1e4)
    err = np.maximum(abs(m.G_storage_Pa - gp), abs(m.G_loss_Pa - gpp)) / np.hypot(gp, gpp)
    assert err[inner].max() < 0.01


def test_pure_maxwell_limit_has_a_jump():
    kw = {"bead_radius_um": A_UM, "G_Pa": 1.0, "viscosity_Pa_s": 0.1, "temperature_K": T_K}
    m = msd_maxwell(np.array([0.0, 1e-9, 1.0]), dims=2, **kw)
    jump = 2 * 2 * K_B_J_PER_K * T_K / (6 * math.pi * 1.0 * A_UM * 1e-6) * 1e12
    assert m[0] == 0
    assert m[1] == pytest.approx(jump, rel=1e-6)
    tr = maxwell_trajectories(n_particles=3, n_frames=10, frame_interval_s=0.01, seed=0, **kw)
    assert np.all(np.isfinite(tr[["x_um", "y_um"]].to_numpy()))


def test_renderer_places_spots_where_asked():
    tr = pd.DataFrame(
        {
            "frame": [0, 0, 1],
            "particle": [0, 1, 0],
            "x_um": [1.234, 3.0, 1.5],
            "y_um": [2.1, 0.9, 2.2],
        }
    )
    frames, rendered = render_frames(
        tr,
        shape_px=(40, 50),
        pixel_size_um=0.1,
        psf_sigma_um=0.2,
        photons_per_bead=1e5,
        background_photons=0.0,
        camera_offset=0,
        seed=0,
    )
    assert frames.shape == (2, 40, 50)
    assert frames.dtype == np.uint16
    img = frames[1].astype(float)  # one spot at (15, 22) px
    yy, xx = np.indices(img.shape)
    # shot noise moves the centroid by ~ sigma_psf / sqrt(N) = 2 px / 316 = 0.006 px
    assert (img * xx).sum() / img.sum() == pytest.approx(15.0, abs=0.03)
    assert (img * yy).sum() / img.sum() == pytest.approx(22.0, abs=0.03)
    # pixel-integrated Gaussian: all photons land in the frame (Poisson: 1e5 +- 316)
    assert img.sum() == pytest.approx(1e5, rel=0.015)
    assert img.max() < 65535  # no clipping
    assert np.allclose(rendered.x_um, rendered.x_true_um)


def test_static_error_is_added_with_the_requested_spread():
    tr = kelvin_voigt_trajectories(
        n_particles=20,
        n_frames=200,
        frame_interval_s=0.01,
        bead_radius_um=A_UM,
        G_Pa=1.0,
        viscosity_Pa_s=0.01,
        temperature_K=T_K,
        box_um=12.0,
    )
    _, r = render_frames(tr, shape_px=(120, 120), pixel_size_um=0.1, static_error_um=0.015, seed=1)
    d = np.concatenate([r.x_um - r.x_true_um, r.y_um - r.y_true_um])
    # 8000 samples: the sample std is within 3 % of sigma at ~4 sigma
    assert np.std(d) == pytest.approx(0.015, rel=0.03)


def test_tiff_carries_the_calibration(tmp_path):
    frames = np.random.default_rng(0).integers(0, 4000, (5, 16, 20)).astype(np.uint16)
    path = write_tiff(tmp_path / "m.tif", frames, pixel_size_um=0.12, frame_interval_s=0.004)
    with tifffile.TiffFile(path) as tif:
        np.testing.assert_array_equal(tif.asarray(), frames)
        assert tif.imagej_metadata["finterval"] == pytest.approx(0.004)
        assert tif.imagej_metadata["unit"] == "um"
        xres = tif.pages[0].tags["XResolution"].value
        assert xres[0] / xres[1] == pytest.approx(1 / 0.12, rel=1e-6)
    from microrheo.io import open_frames

    seq = open_frames(path)
    assert len(seq) == 5
    assert seq.pixel_size_um == pytest.approx(0.12, rel=1e-6)
    assert seq.frame_interval_s == pytest.approx(0.004)


def test_generator_input_errors():
    with pytest.raises(InputError, match="temperature_K"):
        newtonian_trajectories(
            n_particles=2,
            n_frames=10,
            frame_interval_s=0.01,
            bead_radius_um=A_UM,
            viscosity_Pa_s=1e-3,
            temperature_K=25.0,
        )
    with pytest.raises(InputError, match="n_particles"):
        newtonian_trajectories(
            n_particles=50,
            n_frames=10,
            frame_interval_s=0.01,
            bead_radius_um=A_UM,
            viscosity_Pa_s=1e-3,
            temperature_K=T_K,
            box_um=5.0,
        )
    with pytest.raises(InputError, match="G_Pa"):
        make_synthetic_video(model="kelvin_voigt", n_frames=5)
    with pytest.raises(InputError, match="model"):
        make_synthetic_video(model="bingham", n_frames=5)


# --------------------------------------------------------------------------- round trip

VIDEO = {
    "n_particles": 40,
    "bead_radius_um": A_UM,
    "temperature_K": T_K,
    "shape_px": (160, 160),
    "pixel_size_um": 0.1,
    "psf_sigma_um": 0.2,
    "photons_per_bead": 5000.0,
    "background_photons": 20.0,
}
# minmass 1000 (beads have ~1500-5000) keeps shot-noise maxima out of the linker
TRACK = {
    "diameter_px": 9,
    "minmass": 1000.0,
    "search_range_um": 0.5,
    "min_length": 50,
    "processes": 1,
}


def _round_trip(tmp_path, name, **video):
    from microrheo.track import track

    v = make_synthetic_video(tmp_path / f"{name}.tif", **VIDEO, **video)
    res = track(v.path, **TRACK)  # calibration from the TIFF metadata
    assert res.tracks.particle.nunique() >= 38  # 40 beads, few broken tracks
    return v, res.tracks


def test_round_trip_newtonian_viscosity(tmp_path):
    eta = 0.01
    _, tracks = _round_trip(
        tmp_path,
        "newt",
        model="newtonian",
        viscosity_Pa_s=eta,
        n_frames=300,
        frame_interval_s=0.01,
        static_error_um=0.015,
        seed=5,
    )
    ms = compute_msd(tracks, dims=2)
    assert ms.localization_error_um == pytest.approx(0.015, abs=0.005)
    res = gser_analysis(
        ms, bead_radius_um=A_UM, temperature_K=T_K, dims=2, method="mason", n_bootstrap=100
    )
    # 40 beads x 300 frames: stderr ~3 %; 10 % is the task's tolerance
    assert res.summary["viscosity_Pa_s"] == pytest.approx(eta, rel=0.1)
    assert res.summary["viscosity_from_G_loss_Pa_s"] == pytest.approx(eta, rel=0.1)


def test_round_trip_kelvin_voigt_plateau_needs_static_error_subtraction(tmp_path):
    G, eta, sigma = 1.0, 0.02, 0.015
    _, tracks = _round_trip(
        tmp_path,
        "kv",
        model="kelvin_voigt",
        G_Pa=G,
        viscosity_Pa_s=eta,
        n_frames=400,
        frame_interval_s=0.002,
        static_error_um=sigma,
        seed=3,
    )
    ms = compute_msd(tracks, dims=2)  # static error estimated from the intercept
    # 15 nm added + the tracker's own shot-noise error (a few nm) in quadrature
    assert sigma <= ms.localization_error_um < sigma + 0.004
    # plateau MSD 2 kT / (3 pi a G) = 1.15e-3 um^2 against a noise floor 4 sigma^2 = 9e-4
    out = {}
    for label, m in (
        ("subtracted", ms),
        ("raw", compute_msd(tracks, dims=2, localization_error_um=None)),
    ):
        res = gser_analysis(
            m, bead_radius_um=A_UM, temperature_K=T_K, dims=2, method="mason", n_bootstrap=100
        )
        out[label] = res.summary["plateau_G_storage_Pa"]
    # 40 beads x 400 frames (tau = 10 frames): stderr ~3 %; 10 % is the task's tolerance
    assert out["subtracted"] == pytest.approx(G, rel=0.1)
    # without subtraction the noise floor passes for softness: G' ~ 40 % too low
    assert abs(out["raw"] - G) > 0.25 * G
    assert abs(out["raw"] - G) > 3 * abs(out["subtracted"] - G)
    gp, _ = moduli_kelvin_voigt(1.0, G_Pa=G, viscosity_Pa_s=eta)
    assert gp == G
