"""Issue 11, point 3: unit slips caught where the number enters, with the likely slip named."""

from __future__ import annotations

import warnings

import pytest

from calib.magnetization import analyze_magnetization, read_magnetization
from calib.synthetic import vsm_curve
from labframe.errors import InputError, PlausibilityWarning
from microrheo.cli import main
from microrheo.msd import compute_msd
from microrheo.synthetic import make_synthetic_video, newtonian_trajectories
from microrheo.track import track


@pytest.fixture(scope="module")
def small_video(tmp_path_factory):
    return make_synthetic_video(
        tmp_path_factory.mktemp("v") / "v.tif",
        model="newtonian",
        viscosity_Pa_s=0.01,
        n_particles=10,
        n_frames=30,
        frame_interval_s=0.01,
        shape_px=(96, 96),
        pixel_size_um=0.1,
        seed=1,
    )


def _track(video, **kw):
    return track(video.path, diameter_px=9, search_range_um=0.5, processes=1, **kw)


def test_clean_calibration_gives_no_unit_warning(small_video):
    with warnings.catch_warnings():
        warnings.simplefilter("error", PlausibilityWarning)
        warnings.filterwarnings("ignore", message="only")  # 10 beads: "only 10 trajectories"
        res = _track(small_video)
    assert not any("did you give" in w for w in res.warnings)


def test_pixel_size_in_nm_given_as_um(small_video):
    # 100 nm pixels typed as --pixel-size-um 100: a 9 px feature would be 900 um wide
    with pytest.warns(PlausibilityWarning) as rec:
        track(small_video.path, pixel_size_um=100, diameter_px=9, search_range_um=450, processes=1)
    text = " ".join(str(w.message) for w in rec)
    assert "900 um is not a micro-bead image" in text
    assert "did you give nm? 100 nm = 0.1 um" in text


def test_frame_interval_in_ms_given_as_s(small_video):
    # 24 fps = 41.7 ms typed as --frame-interval-s 41.7
    with pytest.warns(PlausibilityWarning, match=r"frame interval 41.7 s .*did you give ms\?"):
        res = _track(small_video, frame_interval_s=41.7)
    assert any("41.7 ms = 0.0417 s" in w for w in res.warnings)


def test_frame_interval_slip_is_named_by_msd_too():
    tr = newtonian_trajectories(
        n_particles=12, n_frames=50, frame_interval_s=41.7, bead_radius_um=0.5,
        viscosity_Pa_s=1e-3, temperature_K=295.0, seed=0,
    )  # fmt: skip
    with pytest.warns(PlausibilityWarning, match="did you give ms"):
        res = compute_msd(tr, dims=2, localization_error_um=None, n_bootstrap=10)
    assert any("41.7 ms = 0.0417 s" in w for w in res.warnings)


def test_frame_interval_slip_through_the_cli(small_video, tmp_path, capsys):
    out = tmp_path / "t"
    argv = ["track", str(small_video.path), "-o", str(out), "--diameter-px", "9"]
    argv += ["--frame-interval-s", "41.7", "--processes", "1", "--min-length", "5"]
    with pytest.warns(PlausibilityWarning, match="did you give ms"):
        assert main(argv) == 0
    assert "did you give ms?" in capsys.readouterr().out


def test_vsm_in_A_per_m_under_a_kA_per_m_header_is_refused(tmp_path):
    df = vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1)
    df["H_kA_per_m"] *= 1e3  # the instrument wrote A/m, the header says kA/m
    path = tmp_path / "vsm.csv"
    df.to_csv(path, index=False)
    with pytest.raises(InputError, match=r"1131 T .*A/m written under a kA/m header"):
        read_magnetization(path)


def test_weak_field_vsm_unit_slip_is_named_by_the_core_moment(tmp_path):
    # a sweep to 20 kA/m written in A/m: 25 T, not impossible at once, but the Langevin core
    # moment comes out 1000x too small (2e-22 A m^2, no iron-oxide core is that small)
    good = vsm_curve(
        Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1,
        H_max_kA_per_m=20.0,
    )  # fmt: skip
    path = tmp_path / "good.csv"
    good.to_csv(path, index=False)
    ok = analyze_magnetization(path)
    assert not any("core moment" in w for w in ok.warnings)
    bad = good.copy()
    bad["H_kA_per_m"] *= 1e3
    path = tmp_path / "bad.csv"
    bad.to_csv(path, index=False)
    an = analyze_magnetization(path)
    assert an.fit.core_moment_Am2 == pytest.approx(2e-22, rel=0.05)
    msg = " ".join(an.warnings)
    assert "core moment 2e-22 A m^2 is below the range" in msg
    assert "A/m under a kA/m header" in msg
    assert "25.1 T is above what VSMs reach" in msg
