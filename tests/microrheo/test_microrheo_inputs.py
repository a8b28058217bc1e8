"""Issue 11, points 9 (absurd --n-lags), 11 (features CSV: quiet linking, the lab-table reader)
and 12 (tracks.csv columns that trackpy reads right; trackpy's own DataFrames in compute_msd)."""

from __future__ import annotations

import logging
import time
import warnings

import numpy as np
import pandas as pd
import pytest

from labframe import columns as C
from labframe.errors import InputError
from labframe.tables import read_csv_table
from microrheo.cli import main
from microrheo.msd import compute_msd
from microrheo.synthetic import newtonian_trajectories
from microrheo.track import track

PX_UM, DT_S = 0.1, 0.05


def _features(n_particles=20, n_frames=60, drift_px_per_frame=0.0, seed=0):
    tr = newtonian_trajectories(
        n_particles=n_particles, n_frames=n_frames, frame_interval_s=DT_S, bead_radius_um=0.5,
        viscosity_Pa_s=1e-2, temperature_K=295.0, box_um=30.0, seed=seed,
    )  # fmt: skip
    return pd.DataFrame(
        {
            C.FRAME: tr[C.FRAME],
            C.X_PX: tr[C.X_UM] / PX_UM + drift_px_per_frame * tr[C.FRAME],
            C.Y_PX: tr[C.Y_UM] / PX_UM,
            C.MASS: 1000.0 + tr[C.PARTICLE],
        }
    )


def _track_cli(src, out, *extra):
    argv = ["track", str(src), "-o", str(out), "--pixel-size-um", str(PX_UM)]
    argv += ["--frame-interval-s", str(DT_S), "--search-range-um", "0.6", *extra]
    return main(argv)


# --------------------------------------------------------------------------- 9


def test_absurd_n_lags_is_refused_at_once_naming_the_maximum(tmp_path, capsys):
    tracks = newtonian_trajectories(
        n_particles=10, n_frames=100, frame_interval_s=0.01, bead_radius_um=0.5,
        viscosity_Pa_s=1e-3, temperature_K=295.0, seed=0,
    )  # fmt: skip
    with pytest.raises(InputError, match="at most 99 lags"):
        compute_msd(tracks, dims=2, n_lags=10**9)
    path = tmp_path / "tracks.csv"
    tracks.to_csv(path, index=False)
    t0 = time.monotonic()
    rc = main(
        ["msd", str(path), "-o", str(tmp_path / "m"), "--dims", "2", "--n-lags", "1000000000"]
    )
    assert rc == 2
    assert time.monotonic() - t0 < 10  # refused up front (it ran 207 s before)
    err = capsys.readouterr().err
    assert "'n_lags'" in err
    assert "at most 99 lags" in err
    assert not (tmp_path / "m").exists()


# --------------------------------------------------------------------------- 11


def test_semicolon_file_with_a_quoted_comma_in_the_header(tmp_path):
    path = tmp_path / "t.csv"
    path.write_text('"x";"y";"mass, a.u.";frame\n1,5;2,5;300,0;0\n3,5;4,5;310,0;1\n')
    df = read_csv_table(path)
    assert list(df.columns) == ["x", "y", "mass, a.u.", "frame"]
    assert df["x"].tolist() == [1.5, 3.5]
    assert df["mass, a.u."].tolist() == [300.0, 310.0]


def test_features_csv_with_semicolons_and_decimal_commas(tmp_path):
    feats = _features()
    plain = tmp_path / "plain.csv"
    feats.to_csv(plain, index=False)
    euro = tmp_path / "euro.csv"
    feats.to_csv(euro, index=False, sep=";", decimal=",")
    assert _track_cli(plain, tmp_path / "a") == 0
    assert _track_cli(euro, tmp_path / "b") == 0
    a = pd.read_csv(tmp_path / "a" / "tracks.csv")
    b = pd.read_csv(tmp_path / "b" / "tracks.csv")
    pd.testing.assert_frame_equal(a, b)


def test_linking_is_quiet_by_default_and_verbose_on_request(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    feats = _features()
    path = tmp_path / "f.csv"
    feats.to_csv(path, index=False)
    # a fresh process: trackpy's log handler writes to the stdout it found at import
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    base = [sys.executable, "-m", "microrheo", "track", str(path), "--pixel-size-um",
            str(PX_UM), "--frame-interval-s", str(DT_S), "--search-range-um", "0.6"]  # fmt: skip
    quiet = subprocess.run([*base, "-o", str(tmp_path / "q")], capture_output=True, text=True,
                           env=env, check=True)  # fmt: skip
    assert "trajectories present" not in quiet.stdout + quiet.stderr
    loud = subprocess.run([*base, "-o", str(tmp_path / "v"), "--verbose"], capture_output=True,
                          text=True, env=env, check=True)  # fmt: skip
    assert loud.stdout.count("trajectories present") == 59  # one line per linked frame


def test_linking_leaves_trackpy_logging_as_it_was():
    levels = {n: logging.getLogger(n).level for n in ("trackpy", "trackpy.linking")}
    track(_features(), pixel_size_um=PX_UM, frame_interval_s=DT_S, search_range_um=0.6)
    track(_features(), pixel_size_um=PX_UM, frame_interval_s=DT_S, search_range_um=0.6,
          verbose=True)  # fmt: skip
    assert {n: logging.getLogger(n).level for n in levels} == levels


# --------------------------------------------------------------------------- 12


def test_trackpy_emsd_of_our_tracks_csv_equals_our_msd(tmp_path):
    tp = pytest.importorskip("trackpy")
    feats = _features(drift_px_per_frame=0.5)  # a real drift, subtracted by auto
    src = tmp_path / "f.csv"
    feats.to_csv(src, index=False)
    assert _track_cli(src, tmp_path / "t") == 0
    tracks = pd.read_csv(tmp_path / "t" / "tracks.csv")
    np.testing.assert_allclose(tracks[C.X_PX] * PX_UM, tracks[C.X_UM], rtol=1e-12)
    assert {C.X_LOCATED_PX, C.Y_LOCATED_PX} <= set(tracks.columns)
    raw = tracks[C.X_LOCATED_PX] - tracks[C.X_PX]
    assert raw.groupby(tracks[C.FRAME]).first().iloc[-1] == pytest.approx(0.5 * 59, abs=2)
    ours = compute_msd(tracks, dims=2, lag_frames=range(1, 16), localization_error_um=None,
                       n_bootstrap=10)  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        em = tp.emsd(tracks, PX_UM, 1 / DT_S, max_lagtime=15)
    # the same estimator (Qian-weighted ensemble mean): equal to rounding
    np.testing.assert_allclose(ours.table[C.MSD_UM2].to_numpy(), em.to_numpy(), rtol=1e-9)


def test_compute_msd_takes_trackpy_dataframes():
    tp = pytest.importorskip("trackpy")
    feats = _features(drift_px_per_frame=0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        linked = tp.link(feats, 6, memory=0)
        drift = tp.compute_drift(linked)
        corrected = tp.subtract_drift(linked.copy(), drift)
    assert C.FRAME in corrected.index.names
    assert C.FRAME in corrected.columns
    with pytest.raises(InputError, match="pixel size is needed"):
        compute_msd(corrected, dims=2, frame_interval_s=DT_S)
    res = compute_msd(corrected, dims=2, frame_interval_s=DT_S, pixel_size_um=PX_UM,
                      lag_frames=range(1, 11), localization_error_um=None, n_bootstrap=10)  # fmt: skip
    plain = corrected.reset_index(drop=True)
    plain[C.X_UM], plain[C.Y_UM] = plain[C.X_PX] * PX_UM, plain[C.Y_PX] * PX_UM
    ref = compute_msd(plain, dims=2, frame_interval_s=DT_S, lag_frames=range(1, 11),
                      localization_error_um=None, n_bootstrap=10)  # fmt: skip
    np.testing.assert_allclose(res.table[C.MSD_UM2], ref.table[C.MSD_UM2], rtol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        em = tp.emsd(corrected, PX_UM, 1 / DT_S, max_lagtime=10)
    np.testing.assert_allclose(res.table[C.MSD_UM2].to_numpy(), em.to_numpy(), rtol=1e-9)


def test_old_tracks_csv_is_still_read(tmp_path):
    # before: x, y as located (not drift-corrected), no x_px; the MSD reads x_um, y_um
    feats = _features()
    res = track(feats, pixel_size_um=PX_UM, frame_interval_s=DT_S, search_range_um=0.6)
    old = res.tracks.drop(columns=[C.X_LOCATED_PX, C.Y_LOCATED_PX])
    a = compute_msd(old, dims=2, localization_error_um=None, n_bootstrap=10)
    b = compute_msd(res.tracks, dims=2, localization_error_um=None, n_bootstrap=10)
    pd.testing.assert_frame_equal(a.table, b.table)
