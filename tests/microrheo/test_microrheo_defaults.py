"""Issue 11, points 1 and 2: tracking defaults chosen from the data.

1. The mass threshold from the bimodal mass distribution, the stub filter, the plateau with
   nothing but the calibration and the feature diameter.
2. Drift subtraction only when the drift is significant against the random walk of the
   ensemble mean (few particles: subtracting it removes 1/N of the real motion).
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pandas as pd
import pytest

from labframe import columns as C
from microrheo.cli import main
from microrheo.defaults import (
    DEFAULT_MIN_LENGTH_FRAMES,
    choose_minmass,
    default_min_length,
    drift_test,
)
from microrheo.gser import gser_analysis
from microrheo.msd import compute_msd
from microrheo.synthetic import make_synthetic_video, newtonian_trajectories
from microrheo.track import track

A_UM, T_K = 0.74, 295.0  # 1.48 um beads


# --------------------------------------------------------------------------- 1. minmass


def test_choose_minmass_puts_the_threshold_in_the_gap_of_a_bimodal_distribution():
    rng = np.random.default_rng(0)
    noise = 10 ** rng.normal(np.log10(400), 0.2, 4000)  # shot-noise maxima
    beads = 10 ** rng.normal(np.log10(80_000), 0.05, 800)  # 40 beads x 20 frames
    ch = choose_minmass(np.concatenate([noise, beads]), n_frames_sampled=20)
    assert ch.bimodal
    # above every noise maximum but the top 1 %, below all but the dimmest 1 % of the beads
    assert np.percentile(noise, 99) < ch.minmass < np.percentile(beads, 1)
    assert np.mean(beads > ch.minmass) > 0.99
    assert np.mean(noise > ch.minmass) < 0.01
    assert "bimodal" in ch.method
    assert f"{ch.minmass:.4g}" in ch.method


def test_choose_minmass_applies_no_threshold_to_a_unimodal_distribution():
    rng = np.random.default_rng(1)
    beads_only = 10 ** rng.normal(np.log10(200), 0.25, 5000)
    ch = choose_minmass(beads_only, n_frames_sampled=20)
    assert not ch.bimodal
    assert ch.minmass == 0.0
    assert "not bimodal" in ch.method
    assert "--minmass" in ch.method


def test_default_stub_filter():
    assert DEFAULT_MIN_LENGTH_FRAMES == 25
    assert default_min_length(300) == 25
    assert default_min_length(40) == 10  # a quarter of a short video
    assert default_min_length(3) == 2


@pytest.fixture(scope="module")
def kv_video(tmp_path_factory):
    # 40 beads of 1.48 um in a Kelvin-Voigt solid, 0.1 um pixels, Poisson noise, no added error
    return make_synthetic_video(
        tmp_path_factory.mktemp("kv") / "kv40.tif",
        model="kelvin_voigt",
        G_Pa=1.0,
        viscosity_Pa_s=0.02,
        n_particles=40,
        n_frames=300,
        frame_interval_s=0.002,
        bead_radius_um=A_UM,
        temperature_K=T_K,
        shape_px=(160, 160),
        pixel_size_um=0.1,
        seed=3,
    )


def test_run_with_only_the_diameter_finds_the_beads_and_the_plateau(kv_video, tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["run", str(kv_video.path), "-o", str(out), "--diameter-px", "9", "--processes", "1"]
    argv += ["--dims", "2", "--bead-radius-um", str(A_UM), "--temperature-K", str(T_K)]
    argv += ["--method", "mason", "--n-bootstrap", "50"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "minmass" in err
    assert "(auto)" in err
    assert "bimodal" in err
    rec = json.loads((out / "record.json").read_text())
    auto = rec["parameters"]["track"]["minmass_auto"]
    assert auto["bimodal"] is True
    # bead masses ~1600, noise maxima ~50 on this video: the threshold lies between
    assert auto["noise_median_mass"] < auto["minmass"] < auto["bead_median_mass"]
    assert rec["parameters"]["track"]["min_length_frames"] == 25
    counts = rec["results"]["counts"]
    # 40 beads in every frame, one trajectory each (the old defaults: 120 per frame, >10 000)
    assert counts["n_features"] == pytest.approx(40 * 300, rel=0.01)
    assert 38 <= counts["n_after_appearance_filter"] <= 42
    summary = json.loads((out / "summary.json").read_text())
    # 40 beads x 300 frames: plateau stderr ~3.5 %; 10 % (~3 stderr) as in test_synthetic
    assert summary["plateau_G_storage_Pa"] == pytest.approx(1.0, rel=0.1)


def test_most_trajectories_stubs_is_said(kv_video):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "trajectories may be cut" on the noise links
        res = track(kv_video.path, diameter_px=9, minmass=0, search_range_um=0.45, processes=1)
    assert res.parameters["min_length_origin"] == "default"
    assert any("stubs shorter than 25 frames" in w for w in res.warnings)
    assert any("stub filter 25 frames" in c for c in res.choices)


# --------------------------------------------------------------------------- 2. drift


def _brownian(n_particles, seed, drift_um_per_s=0.0, n_frames=1000):
    tr = newtonian_trajectories(
        n_particles=n_particles,
        n_frames=n_frames,
        frame_interval_s=0.01,
        bead_radius_um=0.2,  # 400 nm beads in water at 100 fps
        viscosity_Pa_s=1e-3,
        temperature_K=T_K,
        box_um=40.0,
        seed=seed,
    )
    tr[C.X_UM] += drift_um_per_s * tr[C.T_S]
    return tr


def test_drift_test_false_alarm_rate_on_pure_brownian_motion():
    # 1 % false-alarm level: over 200 drift-free ensembles of 14 beads the count of false
    # alarms is Binomial(200, <= 0.01); P(> 8) < 1e-4
    alarms = sum(
        bool(drift_test(_brownian(14, s, n_frames=300), [C.X_UM, C.Y_UM], [1, 1]).significant)
        for s in range(200)
    )
    assert alarms <= 8


def test_drift_test_detects_a_linear_drift():
    res = drift_test(_brownian(14, 0, drift_um_per_s=2.0, n_frames=300), [C.X_UM, C.Y_UM], [1, 1])
    assert res.significant
    assert res.ratio > 10


def _track_features(tr, **kw):
    px = 0.1
    feats = pd.DataFrame({C.FRAME: tr[C.FRAME], C.X_PX: tr[C.X_UM] / px, C.Y_PX: tr[C.Y_UM] / px})
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="only 8 trajectories")  # few beads: the point
        return track(feats, pixel_size_um=px, frame_interval_s=0.01, search_range_um=1.0, **kw)


def _viscosity(tracks):
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="only 8 particles")
        ms = compute_msd(tracks, dims=2, localization_error_um=None, n_bootstrap=100)
    g = gser_analysis(
        ms, bead_radius_um=0.2, temperature_K=T_K, dims=2, method="mason", n_bootstrap=100
    )
    return g.summary["viscosity_Pa_s"], g.summary["viscosity_stderr_Pa_s"]


def test_auto_skips_drift_subtraction_with_few_brownian_particles():
    tr = _brownian(8, seed=4)
    res = _track_features(tr)
    assert res.parameters["drift_correction_mode"] == "auto"
    assert res.parameters["drift_correction"] is False
    assert res.parameters["drift_test"]["significant"] is False
    assert any("not subtracted" in c for c in res.choices)
    eta, se = _viscosity(res.tracks)
    # right within its sampling error (bootstrap over the 8 beads)
    assert abs(eta - 1e-3) < 3 * se
    # subtracting the mean of 8 walks removes 1/8 of the motion: eta ~ 8/7 too high
    eta_on, _ = _viscosity(_track_features(tr, drift_correction="on").tracks)
    assert eta_on > 1.07e-3
    assert eta_on / eta == pytest.approx(8 / 7, rel=0.03)


def test_auto_subtracts_a_real_drift():
    tr = _brownian(8, seed=4, drift_um_per_s=2.0)
    res = _track_features(tr)
    assert res.parameters["drift_correction"] is True
    assert res.parameters["drift_test"]["p_value"] < 0.01
    assert any("drift correction auto: subtracted" in c for c in res.choices)
    drift_x = res.drift_at_last_frame_um()["x"]
    # 2 um/s over 999 frames of 10 ms, plus the random walk of the mean of 8 beads:
    # per-axis sd sqrt(2 D t / 8) with D = kT / (6 pi eta a) = 1.08 um^2/s -> 1.6 um; 4 sd
    sd = math.sqrt(2 * 1.08 * 9.99 / 8)
    assert drift_x == pytest.approx(2.0 * 9.99, abs=4 * sd)
    eta, se = _viscosity(res.tracks)
    assert eta == pytest.approx(8 / 7 * 1e-3, abs=3 * se)  # the known 1/N cost of subtracting


def _parser():
    import argparse

    from microrheo import _cli_analysis, _cli_track

    parser = argparse.ArgumentParser(prog="microrheo")
    sub = parser.add_subparsers(dest="command")
    _cli_track.register(sub)
    _cli_analysis.register(sub)
    return parser


def test_drift_correction_options():
    from microrheo._cli_track import track_kwargs

    parser = _parser()
    kw = track_kwargs(parser.parse_args(["track", "in.tif", "-o", "o"]))
    assert kw["drift_correction"] == "auto"
    kw = track_kwargs(parser.parse_args(["track", "in.tif", "-o", "o", "--no-drift-correction"]))
    assert kw["drift_correction"] is False
    args = ["track", "in.tif", "-o", "o", "--drift-correction", "on"]
    assert track_kwargs(parser.parse_args(args))["drift_correction"] is True
