"""Magnetophoresis: moments, spread and density from synthetic track sets with known truth."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from calib.magnetization import LangevinFit, fit_langevin
from calib.magnetophoresis import (
    analyze_magnetophoresis,
    faxen_parallel_factor,
    particle_velocities,
)
from calib.synthetic import magnetophoresis_tracks, vsm_curve
from labframe.constants import MU0_T_M_PER_A
from labframe.errors import InputError
from labframe.records import build_record

# SI values: eta = 0.61 Pa s, B = 32.7 mT, rho = 1700 kg/m^3, d = 1.48 um; the gradient is the
# SI's number with the unit corrected by 1e3 (36.3 T/m), see physics.md section 3.
ETA, B_MT, RHO, D_UM, GRAD = 0.61, 32.7, 1700.0, 1.48, 36.3


@pytest.fixture(scope="module")
def curve() -> LangevinFit:
    df = vsm_curve(Ms_Am2_per_kg=20.0, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=11)
    return fit_langevin(
        df["H_kA_per_m"].to_numpy() * 1e3, df["M_Am2_per_kg"].to_numpy(), temperature_K=295.0
    )


def _true_moment(curve, rho=RHO):
    # the truth uses the exact Langevin parameters of the generator
    from calib.magnetization import langevin
    from labframe.constants import K_B_J_PER_K

    H = B_MT * 1e-3 / MU0_T_M_PER_A
    M = 20.0 * langevin(np.array([2e-19 * MU0_T_M_PER_A * H / (K_B_J_PER_K * 295.0)]))[0]
    return 4 / 3 * math.pi * (D_UM * 0.5e-6) ** 3 * rho * M


def _tracks(curve, seed, **kw):
    args = dict(
        n_particles=60,
        moment_mean_Am2=_true_moment(curve),
        moment_spread_rel=0.2,
        viscosity_Pa_s=ETA,
        gradient_T_per_m=GRAD,
        bead_diameter_um=D_UM,
        frame_interval_s=1.0,
        n_frames=80,
        localization_sd_um=0.03,
        seed=seed,
        return_truth=True,
    )
    args.update(kw)
    return magnetophoresis_tracks(**args)


def _analyze(tr, curve, **kw):
    args = dict(
        viscosity_Pa_s=ETA,
        gradient_T_per_m=GRAD,
        field_mT=B_MT,
        bead_diameter_um=D_UM,
        magnetization=curve,
        gradient_axis="x",
    )
    args.update(kw)
    return analyze_magnetophoresis(tr, **args)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_density_within_5_percent_and_spread_recovered(curve, seed):
    tr, m_true, _ = _tracks(curve, seed)
    r = _analyze(tr, curve)
    # 60 beads with a 20 % spread: the mean moment has ~2.6 % sampling error, so 5 % is ~2 sigma
    assert r.density_kg_per_m3 == pytest.approx(RHO, rel=0.05)
    assert abs(r.density_kg_per_m3 - RHO) < 3 * r.density_stderr_kg_per_m3
    # the spread estimate (Brownian part removed) matches the spread of the true moments drawn
    # for these beads to 0.02 (the Brownian velocity error is ~4 % of v per bead)
    sample_spread = m_true.std(ddof=1) / m_true.mean()
    assert r.moment_spread_rel == pytest.approx(sample_spread, abs=0.02)
    assert r.moment_spread_rel == pytest.approx(0.2, abs=0.05)
    assert r.moment_mean_Am2 == pytest.approx(m_true.mean(), rel=0.02)
    # a log-normal tail bead may be flagged as an outlier; nothing else may be warned
    assert [w for w in r.warnings if "MAD" not in w] == []


def test_per_particle_velocity_is_the_drift_mle():
    tr, _, v = magnetophoresis_tracks(
        n_particles=5,
        moment_mean_Am2=3e-14,
        moment_spread_rel=0.1,
        viscosity_Pa_s=ETA,
        gradient_T_per_m=GRAD,
        bead_diameter_um=D_UM,
        frame_interval_s=0.5,
        n_frames=50,
        seed=0,
        return_truth=True,
    )
    tr = tr.drop(index=[3, 4, 5, 20])  # gaps are allowed
    pp = particle_velocities(tr)
    for pid, g in tr.groupby("particle"):
        g = g.sort_values("t_s")
        naive = (g.x_um.iloc[-1] - g.x_um.iloc[0]) / (g.t_s.iloc[-1] - g.t_s.iloc[0])
        got = pp.loc[pp.particle == pid, "vx_um_per_s"].iloc[0]
        assert got == pytest.approx(naive, rel=1e-12)


def test_background_flow_needs_a_reference(curve):
    flow = (0.02, 0.0)  # 18 % of the magnetic drift, along the gradient
    tr, m_true, _ = _tracks(curve, 4, background_flow_um_per_s=flow)
    biased = _analyze(tr, curve)
    assert biased.density_kg_per_m3 > 1.1 * RHO  # flow counted as magnetic drift
    # non-magnetic tracers in the same flow (moment 0) measure it
    ref = magnetophoresis_tracks(
        n_particles=30,
        moment_mean_Am2=1e-30,
        moment_spread_rel=0.0,
        viscosity_Pa_s=ETA,
        gradient_T_per_m=GRAD,
        bead_diameter_um=D_UM,
        frame_interval_s=1.0,
        n_frames=80,
        background_flow_um_per_s=flow,
        localization_sd_um=0.03,
        seed=40,
    )
    fixed = _analyze(tr, curve, reference_tracks=ref)
    assert fixed.density_kg_per_m3 == pytest.approx(RHO, rel=0.05)
    given = _analyze(tr, curve, background_velocity_um_per_s=flow)
    assert given.density_kg_per_m3 == pytest.approx(RHO, rel=0.05)


def test_perpendicular_flow_is_warned(curve):
    tr, _, _ = _tracks(curve, 5, background_flow_um_per_s=(0.0, 0.03))
    r = _analyze(tr, curve)
    assert any("perpendicular to the gradient" in w for w in r.warnings)


def test_direction_from_mean_drift_is_said(curve):
    tr, _, _ = _tracks(curve, 6, axis="y", direction_sign=-1.0)
    r = _analyze(tr, curve, gradient_axis=None)
    assert r.gradient_direction[1] == pytest.approx(-1.0, abs=0.01)
    assert any("taken from the mean drift" in w for w in r.warnings)
    assert r.density_kg_per_m3 == pytest.approx(RHO, rel=0.06)


def test_si_literal_gradient_is_implausible(curve):
    # SI: 3.63e-5 mT/um = 0.0363 T/m gives ~0.1 nm/s drifts: warn, do not fix
    g = 3.63e-2
    tr, _, v = _tracks(curve, 7, gradient_T_per_m=g, n_frames=40)
    assert np.mean(v) < 1e-3
    r = _analyze(tr, curve, gradient_T_per_m=g)
    text = " ".join(r.warnings)
    assert "outside the usual" in text
    assert "below 1 nm/s" in text
    assert "dominated by Brownian motion" in text


def test_faxen_factor():
    # Happel & Brenner 7-4.28 at R/h = 1/2: 1 / (1 - 9/32 + 1/64 - 45/4096 - 1/512)
    assert faxen_parallel_factor(1.0, 2.0) == pytest.approx(1 / 0.7214355, rel=1e-6)
    assert faxen_parallel_factor(1.0, 1e6) == pytest.approx(1.0, abs=1e-5)
    with pytest.raises(InputError):
        faxen_parallel_factor(1.0, 0.9)


def test_faxen_correction_scales_moment(curve):
    tr, _, _ = _tracks(curve, 8)
    r0 = _analyze(tr, curve)
    r1 = _analyze(tr, curve, height_um=3.0)
    assert r1.moment_mean_Am2 / r0.moment_mean_Am2 == pytest.approx(
        faxen_parallel_factor(D_UM / 2, 3.0), rel=1e-12
    )


def test_bad_inputs(curve):
    tr, _, _ = _tracks(curve, 9, n_particles=3)
    with pytest.raises(InputError, match="viscosity_Pa_s"):
        _analyze(tr, curve, viscosity_Pa_s=-1.0)
    with pytest.raises(InputError, match="gradient_T_per_m"):
        _analyze(tr, curve, gradient_T_per_m=-36.3)  # a magnitude; the direction is the axis
    with pytest.raises(InputError, match="trajectories"):
        _analyze(tr, curve, min_frames=500)
    with pytest.raises(InputError, match="gradient axis"):
        _analyze(tr, curve, gradient_axis="z")


def test_video_through_microrheo_track(tmp_path, curve):
    track_mod = pytest.importorskip("microrheo.track", reason="microrheo.track not available")
    from microrheo.synthetic import render_frames, write_tiff

    assert hasattr(track_mod, "track")
    px = 0.25
    tr, m_true, _ = _tracks(
        curve, 12, n_particles=16, n_frames=40, localization_sd_um=0.0, field_of_view_um=18.0
    )
    # keep beads apart and inside the 32 um field of view: place them on a grid
    starts = np.array([[4 + 6 * (i % 4), 4 + 6 * (i // 4)] for i in range(16)], float)
    for i in range(16):
        sel = tr.particle == i
        tr.loc[sel, "x_um"] += starts[i, 0] - tr.loc[sel, "x_um"].iloc[0]
        tr.loc[sel, "y_um"] += starts[i, 1] - tr.loc[sel, "y_um"].iloc[0]
    frames, _ = render_frames(
        tr, shape_px=(128, 128), pixel_size_um=px, psf_sigma_um=0.3, photons_per_bead=4000.0, seed=3
    )
    video = write_tiff(tmp_path / "beads.tif", frames, pixel_size_um=px, frame_interval_s=1.0)
    r = _analyze(
        video,
        curve,
        video_options={
            "pixel_size_um": px,
            "frame_interval_s": 1.0,
            "search_range_um": 1.0,
            "diameter_px": 7,
            "minmass": 500.0,
            "processes": 1,
        },
    )
    assert r.n_particles == 16
    # 16 beads: sampling error of the mean moment ~5 %; compare with the drawn moments instead
    assert r.moment_mean_Am2 == pytest.approx(m_true.mean(), rel=0.03)
    expected_rho = RHO * m_true.mean() / _true_moment(curve)
    assert r.density_kg_per_m3 == pytest.approx(expected_rho, rel=0.05)


def test_drift_corrected_tracks_are_restored_or_refused(tmp_path, curve):
    tr, _, _ = _tracks(curve, 13)
    drift = tr.groupby("frame")[["x_um", "y_um"]].mean().reset_index()
    drift.columns = ["frame", "drift_x_um", "drift_y_um"]
    corrected = tr.merge(drift, on="frame")
    corrected["x_um"] -= corrected["drift_x_um"]
    corrected["y_um"] -= corrected["drift_y_um"]
    corrected = corrected[["frame", "particle", "t_s", "x_um", "y_um"]]
    # bare corrected tracks: the mean drift vanishes, which is flagged
    r0 = _analyze(corrected, curve)
    assert any("drift-corrected" in w for w in r0.warnings)
    # as written by microrheo track (record.json + drift.csv): the drift is added back
    d = tmp_path / "trk"
    d.mkdir()
    corrected.to_csv(d / "tracks.csv", index=False)
    drift.to_csv(d / "drift.csv", index=False)
    rec = build_record("microrheo track", parameters={"drift_correction": True})
    (d / "record.json").write_text(json.dumps(rec))
    r1 = _analyze(d / "tracks.csv", curve)
    r_ref = _analyze(tr, curve)
    assert r1.density_kg_per_m3 == pytest.approx(r_ref.density_kg_per_m3, rel=1e-9)
    assert any("added back" in w for w in r1.warnings)
    (d / "drift.csv").unlink()
    with pytest.raises(InputError, match="drift-corrected"):
        _analyze(d / "tracks.csv", curve)


# ------------------------------------------------ from the acceptance (QA) round


def _mp_tracks():
    # SI-like magnetophoresis: 1.48 um beads, 0.61 Pa s, 36.3 T/m, m ~ 2.7e-14 A m^2
    return magnetophoresis_tracks(
        n_particles=20,
        moment_mean_Am2=2.7e-14,
        moment_spread_rel=0.2,
        viscosity_Pa_s=0.61,
        gradient_T_per_m=36.3,
        bead_diameter_um=1.48,
        frame_interval_s=1.0,
        n_frames=40,
        localization_sd_um=0.03,
        seed=2,
    )


def test_magnetophoresis_viscosity_in_mPa_s_gives_an_impossible_moment_warning():
    from calib.magnetophoresis import analyze_magnetophoresis

    kw = dict(gradient_T_per_m=36.3, field_mT=32.7, bead_diameter_um=1.48, gradient_axis="x")
    tr = _mp_tracks()
    bad = analyze_magnetophoresis(tr, viscosity_Pa_s=610.0, **kw)  # 610 mPa s typed as Pa s
    # m / V = 1.6e7 A/m, 30x pure magnetite's 4.8e5 A/m: impossible for any bead
    assert any("magnetite" in w for w in bad.warnings)
    good = analyze_magnetophoresis(tr, viscosity_Pa_s=0.61, **kw)
    assert not any("magnetite" in w for w in good.warnings)


def test_magnetophoresis_temperature_in_celsius_is_refused():
    from calib.magnetophoresis import analyze_magnetophoresis

    with pytest.raises(InputError, match="temperature_K"):
        analyze_magnetophoresis(
            _mp_tracks(),
            viscosity_Pa_s=0.61,
            gradient_T_per_m=36.3,
            field_mT=32.7,
            bead_diameter_um=1.48,
            gradient_axis="x",
            temperature_K=25.0,
        )


def test_magnetophoresis_restores_the_drift_of_microrheo_run_tracks(tmp_path):
    """tracks.csv of `microrheo run` are drift-corrected like those of `microrheo track`."""
    from calib.magnetophoresis import read_tracks
    from labframe.records import atomic_write_json, build_record

    tr = _mp_tracks()
    drift = pd.DataFrame({"frame": np.arange(40), "t_s": np.arange(40.0)})
    drift["drift_x_um"] = 0.05 * drift["t_s"]  # the common magnetic drift, um
    drift["drift_y_um"] = 0.0
    corrected = tr.merge(drift[["frame", "drift_x_um"]], on="frame")
    corrected["x_um"] -= corrected.pop("drift_x_um")
    corrected.to_csv(tmp_path / "tracks.csv", index=False)
    drift.to_csv(tmp_path / "drift.csv", index=False)
    rec = build_record("microrheo run", parameters={"track": {"drift_correction": True}})
    atomic_write_json(tmp_path / "record.json", rec)
    notes: list[str] = []
    back = read_tracks(tmp_path / "tracks.csv", notes=notes)
    np.testing.assert_allclose(back["x_um"], tr["x_um"], atol=1e-9)
    assert notes
    (tmp_path / "drift.csv").unlink()
    with pytest.raises(InputError, match="drift.csv is missing"):
        read_tracks(tmp_path / "tracks.csv")


def test_magnetophoresis_with_the_wrong_gradient_axis_warns():
    from calib.magnetophoresis import analyze_magnetophoresis

    kw = dict(viscosity_Pa_s=0.61, gradient_T_per_m=36.3, field_mT=32.7, bead_diameter_um=1.48)
    tr = _mp_tracks()  # drift along +x
    bad = analyze_magnetophoresis(tr, gradient_axis="y", **kw)
    assert any("wrong --gradient-axis" in w for w in bad.warnings)
    good = analyze_magnetophoresis(tr, gradient_axis="x", **kw)
    assert not any("wrong --gradient-axis" in w for w in good.warnings)
