"""Tracking: locate accuracy, linking, drift, filters, 3D, features CSV, and the track CLI."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tifffile
import trackpy as tp
from scipy.spatial import cKDTree

from labframe import columns as C
from labframe.errors import InputError, PlausibilityWarning
from microrheo.cli import main as microrheo_main
from microrheo.io import open_frames
from microrheo.track import (
    compute_drift,
    filter_appearance,
    filter_stubs,
    link_features,
    locate_features,
    track,
)

tp.quiet()


# --------------------------------------------------------------------------- helpers


def render(positions, shape, *, sigma=2.0, amplitude=2000.0, background=50.0, rng=None):
    """Gaussian spots at ``positions`` ((n, 2) y, x or (n, 3) z, y, x px) with Poisson noise.

    ``sigma`` may be a tuple per axis. Returns uint16.
    """
    positions = np.atleast_2d(np.asarray(positions, dtype=float))
    ndim = positions.shape[1]
    sig = np.broadcast_to(np.asarray(sigma, dtype=float), (ndim,))
    grids = np.meshgrid(*[np.arange(n, dtype=float) for n in shape], indexing="ij")
    img = np.full(shape, float(background))
    for p in positions:
        r2 = sum(((g - c) / s) ** 2 for g, c, s in zip(grids, p, sig, strict=True))
        img += amplitude * np.exp(-0.5 * r2)
    if rng is not None:
        img = rng.poisson(img).astype(float)
    return np.clip(np.round(img), 0, 65535).astype(np.uint16)


def grid_positions(n_side, spacing, offset, rng, jitter=0.5):
    g = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side), indexing="ij"), -1)
    g = g.reshape(-1, 2) * spacing + offset
    return g + rng.uniform(-jitter, jitter, g.shape)


def random_walk_video(rng, *, n_frames, n_side=5, spacing=24, step_px=0.4, drift_px=(0.0, 0.0)):
    """Beads on a grid doing independent random walks plus a common drift (y, x) px/frame."""
    start = grid_positions(n_side, spacing, 20, rng)
    steps = rng.normal(0, step_px, (n_frames, len(start), 2))
    steps[0] = 0
    truth = (
        start + np.cumsum(steps, axis=0) + np.arange(n_frames)[:, None, None] * np.asarray(drift_px)
    )
    side = int(spacing * n_side + 40 + abs(drift_px[1]) * n_frames)
    shape = (side, side)
    frames = [render(truth[t], shape, rng=rng) for t in range(n_frames)]
    return frames, truth


def cli(argv):
    """Run ``microrheo`` in-process; returns the exit code."""
    return microrheo_main(argv)


# --------------------------------------------------------------------------- locating


def test_locate_error_below_0p1_px():
    rng = np.random.default_rng(1)
    pos = grid_positions(5, 24, 20, rng)
    img = render(pos, (140, 140), rng=rng)
    f = locate_features([img], diameter_px=11, minmass=2000, processes=1)
    assert len(f) == len(pos)
    dist, _ = cKDTree(f[[C.Y_PX, C.X_PX]].to_numpy()).query(pos)
    # SNR ~ 2000/sqrt(50): trackpy's centroid error is a few 0.01 px (measured max 0.033)
    assert dist.max() < 0.1
    assert (f[C.FRAME] == 0).all()


def test_parallel_locate_equals_serial():
    rng = np.random.default_rng(2)
    frames, _ = random_walk_video(rng, n_frames=12, n_side=3)
    serial = locate_features(frames, diameter_px=11, minmass=2000, processes=1)
    parallel = locate_features(frames, diameter_px=11, minmass=2000, processes=2)
    pd.testing.assert_frame_equal(serial, parallel)
    assert sorted(parallel[C.FRAME].unique()) == list(range(12))


def test_invert_finds_dark_beads():
    rng = np.random.default_rng(3)
    pos = grid_positions(3, 24, 20, rng)
    bright = render(pos, (90, 90), amplitude=100, background=20, rng=rng).astype(np.uint8)
    dark = np.iinfo(np.uint8).max - bright
    f = locate_features([dark], diameter_px=11, minmass=200, invert=True, processes=1)
    dist, _ = cKDTree(f[[C.Y_PX, C.X_PX]].to_numpy()).query(pos)
    assert len(f) == len(pos)
    assert dist.max() < 0.15


def test_even_diameter_rejected():
    with pytest.raises(InputError, match="diameter_px"):
        locate_features([np.zeros((20, 20), np.uint8)], diameter_px=10, processes=1)


# --------------------------------------------------------------------------- linking


def test_linking_recovers_known_trajectories():
    rng = np.random.default_rng(4)
    n_frames = 10
    frames, truth = random_walk_video(rng, n_frames=n_frames, step_px=0.5)
    res = track(
        frames_to_seq(frames),
        diameter_px=11,
        minmass=2000,
        search_range_um=3 * 0.1,  # 3 px: 6 sigma of the 0.5 px steps, half the bead spacing 24
        processes=1,
        drift_correction=False,
    )
    t = res.tracks
    assert res.counts["n_raw_trajectories"] == truth.shape[1]
    for pid, g in t.groupby(C.PARTICLE):
        g = g.sort_values(C.FRAME)
        assert len(g) == n_frames
        # every point of one trajectory is the same true bead
        d = np.linalg.norm(
            truth[g[C.FRAME].to_numpy()] - g[[C.Y_PX, C.X_PX]].to_numpy()[:, None], axis=2
        )
        bead = np.argmin(d, axis=1)
        assert (bead == bead[0]).all(), pid
        assert d[np.arange(n_frames), bead].max() < 0.1


def frames_to_seq(frames, pixel_size_um=0.1, frame_interval_s=0.05):
    """Write frames to a tifffile TIFF in a temp dir and open it lazily."""
    import tempfile

    d = Path(tempfile.mkdtemp(prefix="trk-test-"))
    path = d / "video.tif"
    tifffile.imwrite(path, np.stack(frames), photometric="minisblack")
    return open_frames(path, pixel_size_um=pixel_size_um, frame_interval_s=frame_interval_s)


def test_blank_frames_in_the_stream():
    rng = np.random.default_rng(19)
    frames, _ = random_walk_video(rng, n_frames=12, n_side=4)
    for k in (0, 5):  # no bead at all in frames 0 and 5
        frames[k] = np.full_like(frames[k], 50)
    res = track(
        frames_to_seq(frames),
        diameter_px=11,
        minmass=2000,
        search_range_um=0.3,
        memory=1,
        processes=2,
    )
    # 16 beads x 10 frames; memory 1 bridges frame 5, frame 0 has no drift step
    assert res.counts["n_features"] == 160
    assert res.counts["n_raw_trajectories"] == 16
    assert res.drift["drift_x_um"].iloc[1] == 0.0
    assert len(res.drift) == 12


def test_link_memory_bridges_a_gap():
    # one bead moving 1 px/frame in x, missing in frame 2
    rows = [dict(frame=f, x=10.0 + f, y=20.0) for f in range(6) if f != 2]
    feats = pd.DataFrame(rows)
    no_mem = link_features(feats, search_range_um=0.5, pixel_size_um=0.2, memory=0)
    mem = link_features(feats, search_range_um=0.5, pixel_size_um=0.2, memory=1)
    # search 2.5 px; the gap spans 2 px: with memory the bead keeps its label
    assert no_mem[C.PARTICLE].nunique() == 2
    assert mem[C.PARTICLE].nunique() == 1
    assert C.PARTICLE not in feats.columns  # input not mutated


def test_link_matches_trackpy_link():
    rng = np.random.default_rng(5)
    n, t_max = 200, 15
    xy = rng.uniform(0, 300, (n, 2)) + np.cumsum(rng.normal(0, 1.0, (t_max, n, 2)), axis=0)
    feats = pd.DataFrame(
        {
            C.FRAME: np.repeat(np.arange(t_max), n),
            C.Y_PX: xy[..., 0].ravel(),
            C.X_PX: xy[..., 1].ravel(),
        }
    )
    ours = link_features(feats, search_range_um=1.2, pixel_size_um=0.3, memory=2)
    ref = tp.link(feats, 4.0, memory=2)
    ref = ref.sort_values(C.FRAME, kind="stable").reset_index(drop=True)
    np.testing.assert_array_equal(ours[C.PARTICLE].to_numpy(), ref[C.PARTICLE].to_numpy())


def test_adaptive_search_handles_dense_cluster():
    rng = np.random.default_rng(6)
    # 60 features within ~4 px of each other; a 6 px search range makes one huge subnetwork
    base = rng.uniform(0, 12, (60, 2))
    rows = []
    for f in range(3):
        p = base + rng.normal(0, 0.05, base.shape)
        rows += [dict(frame=f, y=a, x=b) for a, b in p]
    feats = pd.DataFrame(rows)
    with pytest.raises(InputError, match="search_range_um"):
        link_features(feats, search_range_um=6.0, pixel_size_um=1.0)
    out = link_features(feats, search_range_um=6.0, pixel_size_um=1.0, adaptive_stop_um=0.2)
    # with the adaptive search every feature is linked to its (well separated) successor
    assert out[C.PARTICLE].nunique() == 60


def test_adaptive_search_3d_anisotropic():
    rng = np.random.default_rng(17)
    base = rng.uniform(0, 12, (60, 3)) * np.array([0.5, 1.0, 1.0])  # z in slices of 2 px
    rows = []
    for f in range(3):
        p = base + rng.normal(0, 0.03, base.shape)
        rows += [dict(frame=f, z=a, y=b, x=c) for a, b, c in p]
    feats = pd.DataFrame(rows)
    kw = dict(search_range_um=6.0, pixel_size_um=1.0, z_step_um=2.0)
    with pytest.raises(InputError, match="search_range_um"):
        link_features(feats, **kw)
    out = link_features(feats, **kw, adaptive_stop_um=0.2)
    assert out[C.PARTICLE].nunique() == 60


# --------------------------------------------------------------------------- filters and drift


def test_filters_match_trackpy_and_walkthrough_definition():
    rng = np.random.default_rng(7)
    n = 500
    df = pd.DataFrame(
        {
            C.FRAME: rng.integers(0, 50, n),
            C.PARTICLE: rng.integers(0, 40, n),
            C.X_PX: rng.uniform(0, 100, n),
            C.Y_PX: rng.uniform(0, 100, n),
            C.MASS: rng.uniform(0, 100, n),
            C.SIZE: rng.uniform(1, 4, n),
            C.ECC: rng.uniform(0, 1, n),
        }
    )
    ours = filter_stubs(df, min_length=14)
    ref = tp.filter_stubs(df, 14)
    assert sorted(ours[C.PARTICLE].unique()) == sorted(ref[C.PARTICLE].unique())
    assert len(ours) == len(ref)
    kept = filter_appearance(df, min_mass=50, max_size_px=2.6, max_ecc=0.3)
    naive = df[(df[C.MASS] > 50) & (df[C.SIZE] < 2.6) & (df[C.ECC] < 0.3)]
    assert len(kept) == len(naive)
    assert kept.index.equals(pd.RangeIndex(len(naive)))


def _tracks_with_drift(rng, n=400, n_frames=30, drift=(0.3, -0.2), gap_fraction=0.1):
    start = rng.uniform(0, 500, (n, 2))
    steps = rng.normal(0, 0.5, (n_frames, n, 2))
    steps[0] = 0
    true_drift = np.arange(n_frames)[:, None] * np.asarray(drift)  # (x, y) px
    xy = start + np.cumsum(steps, axis=0) + true_drift[:, None, :]
    df = pd.DataFrame(
        {
            C.FRAME: np.repeat(np.arange(n_frames), n),
            C.PARTICLE: np.tile(np.arange(n), n_frames),
            C.X_PX: xy[..., 0].ravel(),
            C.Y_PX: xy[..., 1].ravel(),
        }
    )
    drop = rng.uniform(size=len(df)) < gap_fraction
    return df.loc[~drop].reset_index(drop=True), true_drift


def test_compute_drift_equals_trackpy_and_recovers_imposed_drift():
    rng = np.random.default_rng(8)
    df, true_drift = _tracks_with_drift(rng)
    d = compute_drift(df, pixel_size_um=0.5, frame_interval_s=0.1)
    ref = tp.compute_drift(df)  # naive reference: trackpy's pivot-table implementation
    np.testing.assert_allclose(d["drift_x_um"].to_numpy()[1:] / 0.5, ref["x"].to_numpy(), atol=1e-9)
    np.testing.assert_allclose(d["drift_y_um"].to_numpy()[1:] / 0.5, ref["y"].to_numpy(), atol=1e-9)
    assert d["drift_x_um"].iloc[0] == 0.0
    # the random part of the ensemble mean: 0.5 px / sqrt(~360) per step, sqrt(29) steps ->
    # sd 0.14 px at the last frame; 4 sd tolerance
    np.testing.assert_allclose(d["drift_x_um"].to_numpy() / 0.5, true_drift[:, 0], atol=0.56)
    np.testing.assert_allclose(d["drift_y_um"].to_numpy() / 0.5, true_drift[:, 1], atol=0.56)
    np.testing.assert_allclose(d[C.T_S], np.arange(30) * 0.1)


def test_track_removes_imposed_drift_from_video():
    rng = np.random.default_rng(9)
    n_frames = 12
    drift = (0.0, 0.8)  # (y, x) px per frame
    frames, truth = random_walk_video(rng, n_frames=n_frames, step_px=0.2, drift_px=drift)
    seq = frames_to_seq(frames, pixel_size_um=0.25, frame_interval_s=0.1)
    res = track(seq, diameter_px=11, minmass=2000, search_range_um=0.5, processes=2)
    # 25 beads, steps 0.2 px: ensemble-mean noise 0.04 px per step, 0.14 px over 11 steps
    last = res.drift_at_last_frame_um()
    assert last["x"] / 0.25 == pytest.approx(0.8 * (n_frames - 1), abs=0.3)
    assert abs(last["y"] / 0.25) < 0.3
    # drift-corrected positions follow truth minus the ensemble mean motion
    t = res.tracks
    first = t[t[C.FRAME] == 0].set_index(C.PARTICLE)[C.X_UM]
    lastf = t[t[C.FRAME] == n_frames - 1].set_index(C.PARTICLE)[C.X_UM]
    net = (lastf - first).dropna()
    assert abs(net.mean()) < 1e-9 + 0.3 * 0.25 / np.sqrt(len(net)) * 4
    raw_net = (
        t[t[C.FRAME] == n_frames - 1].set_index(C.PARTICLE)[C.X_LOCATED_PX]
        - t[t[C.FRAME] == 0].set_index(C.PARTICLE)[C.X_LOCATED_PX]
    ).dropna()
    assert raw_net.mean() == pytest.approx(0.8 * (n_frames - 1), abs=0.3)


def test_no_drift_correction_keeps_positions():
    rng = np.random.default_rng(10)
    df, _ = _tracks_with_drift(rng, n=50, n_frames=10)
    res = track(
        df, pixel_size_um=0.5, frame_interval_s=0.1, search_range_um=2.0, drift_correction=False
    )
    np.testing.assert_allclose(res.tracks[C.X_UM], res.tracks[C.X_PX] * 0.5)
    assert res.parameters["drift_correction"] is False
    assert abs(res.drift_at_last_frame_um()["x"]) > 0.5  # still reported (imposed 2.7 px)


# --------------------------------------------------------------------------- checkpoint / resume


def test_interrupted_run_resumes_from_checkpoint(tmp_path):
    rng = np.random.default_rng(18)
    frames, _ = random_walk_video(rng, n_frames=16, n_side=4)
    seq = frames_to_seq(frames)
    kw = dict(diameter_px=11, minmass=2000, search_range_um=0.3, processes=2)
    fresh = track(seq, **kw)
    ckpt = tmp_path / "ckpt"

    def stop_after_9(done, total):
        if done >= 9:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        track(seq, **kw, checkpoint_dir=ckpt, progress=stop_after_9)
    assert len(list(ckpt.glob("frames_*.pkl"))) >= 2  # frame 0 + at least one 4-frame chunk
    resumed = track(seq, **kw, checkpoint_dir=ckpt)
    n_resumed = resumed.parameters["frames_resumed_from_checkpoint"]
    assert 9 <= n_resumed < 16
    pd.testing.assert_frame_equal(resumed.tracks, fresh.tracks)
    again = track(seq, **kw, checkpoint_dir=ckpt)
    assert again.parameters["frames_resumed_from_checkpoint"] == 16
    # other locate parameters: the checkpoint is not reused
    other = track(seq, **{**kw, "minmass": 2500}, checkpoint_dir=ckpt)
    assert other.parameters["frames_resumed_from_checkpoint"] == 0


# --------------------------------------------------------------------------- 3D


def test_3d_anisotropic_tracking():
    rng = np.random.default_rng(11)
    voxel = (0.5, 0.1, 0.1)  # z, y, x um
    n_frames = 6
    start = np.array([[8.0, 20.0, 20.0], [10.0, 20.0, 52.0], [9.0, 50.0, 30.0]])
    start += rng.uniform(-0.4, 0.4, start.shape)
    step = np.zeros((n_frames, 1, 3))
    step[:, 0, 2] = 0.5  # all beads move +0.5 px per frame in x
    truth = start + np.cumsum(step, axis=0) - step[0]
    shape = (18, 72, 72)
    vol = np.stack(
        [render(truth[t], shape, sigma=(1.2, 2.0, 2.0), rng=rng) for t in range(n_frames)]
    )
    import tempfile

    path = Path(tempfile.mkdtemp(prefix="trk3d-")) / "zstack.tif"
    tifffile.imwrite(
        path,
        vol,
        imagej=True,
        resolution=(1 / voxel[1], 1 / voxel[2]),
        metadata={"axes": "TZYX", "spacing": voxel[0], "unit": "um", "finterval": 0.2},
    )
    seq = open_frames(path)
    assert seq.voxel_size_um == pytest.approx(voxel)
    assert seq.frame_interval_s == 0.2
    with pytest.warns(PlausibilityWarning, match="only 3 trajectories"):
        res = track(
            seq,
            diameter_px=(7, 11, 11),
            minmass=2000,
            search_range_um=0.3,
            drift_correction=False,
            processes=1,
        )
    assert any("only 3 trajectories" in w for w in res.warnings)
    t = res.tracks
    assert res.dims == 3
    assert res.counts["n_raw_trajectories"] == 3
    assert {C.Z_UM, C.Z_PX, "drift_z_um"} <= set(t.columns) | set(res.drift.columns)
    est = t[[C.Z_PX, C.Y_PX, C.X_PX]].to_numpy()
    true = truth[t[C.FRAME].to_numpy()]
    err = np.abs(est[:, None, :] - true).sum(axis=2).min(axis=1)
    assert err.max() < 0.3  # summed |error| over z, y, x in px/slices (SNR ~ 280)
    np.testing.assert_allclose(t[C.Z_UM], t[C.Z_PX] * 0.5)
    with pytest.raises(InputError, match="max_ecc"):  # trackpy gives no eccentricity in 3D
        filter_appearance(t, max_ecc=0.3)
    np.testing.assert_allclose(t[C.X_UM], t[C.X_PX] * 0.1)
    np.testing.assert_allclose(t[C.T_S], t[C.FRAME] * 0.2)


def test_3d_scalar_diameter_extends_z_by_aspect_ratio(tmp_path):
    rng = np.random.default_rng(12)
    vol = np.stack(
        [
            render([[8.0, 20.0, 20.0]], (16, 40, 40), sigma=(1.0, 2.0, 2.0), rng=rng)
            for _ in range(3)
        ]
    )
    path = tmp_path / "v.tif"
    tifffile.imwrite(path, vol, photometric="minisblack", metadata={"axes": "TZYX"})
    with pytest.warns(PlausibilityWarning, match="only 1 trajectories"):
        res = track(
            path,
            pixel_size_um=0.1,
            frame_interval_s=1.0,
            z_step_um=0.3,
            diameter_px=11,
            minmass=1000,
            search_range_um=0.3,
            processes=1,
        )
    # 11 px x 0.1 um / 0.3 um = 3.7 slices -> 5 (odd, rounded up)
    assert res.parameters["diameter_px"] == [5, 11, 11]


# --------------------------------------------------------------------------- features CSV


def _features_csv(path, rng, n=20, n_frames=8, with_index=True):
    start = grid_positions(int(np.sqrt(n)), 30, 20, rng)
    xy = start + np.cumsum(rng.normal(0, 0.3, (n_frames, len(start), 2)), axis=0)
    df = pd.DataFrame(
        {
            C.Y_PX: xy[..., 0].ravel(),
            C.X_PX: xy[..., 1].ravel(),
            C.MASS: 500.0,
            C.FRAME: np.repeat(np.arange(n_frames), len(start)),
        }
    )
    df.to_csv(path, index=with_index)  # trackpy's f.to_csv() writes its index column
    return df


def test_features_csv_path(tmp_path):
    rng = np.random.default_rng(13)
    src = _features_csv(tmp_path / "features.csv", rng)
    res = track(
        tmp_path / "features.csv", pixel_size_um=0.2, frame_interval_s=0.5, search_range_um=0.4
    )
    assert res.counts["n_features"] == len(src)
    assert res.counts["n_raw_trajectories"] == 16
    assert set(res.tracks.columns) >= {C.FRAME, C.PARTICLE, C.T_S, C.X_UM, C.Y_UM, C.MASS}
    assert "Unnamed: 0" not in res.tracks.columns


def test_features_dataframe_is_validated():
    bad = pd.DataFrame({"x": [1.0, np.nan], "y": [1.0, 2.0], "frame": [0, 1]})
    with pytest.raises(InputError, match="'x'.*row 2"):
        track(bad, pixel_size_um=0.1, frame_interval_s=0.1, search_range_um=1.0)
    with pytest.raises(InputError, match="frame_interval_s.*missing calibration"):
        track(bad.fillna(1.0), pixel_size_um=0.1, search_range_um=1.0)


# --------------------------------------------------------------------------- CLI


def test_cli_track_features_csv(tmp_path):
    rng = np.random.default_rng(14)
    _features_csv(tmp_path / "f.csv", rng)
    out = tmp_path / "out"
    rc = cli(
        [
            "track",
            str(tmp_path / "f.csv"),
            "-o",
            str(out),
            "--pixel-size-um",
            "0.2",
            "--frame-interval-s",
            "0.5",
            "--search-range-um",
            "0.4",
            "--min-length",
            "8",
        ]
    )
    assert rc == 0
    assert sorted(p.name for p in out.iterdir()) == ["drift.csv", "record.json", "tracks.csv"]
    tracks = pd.read_csv(out / "tracks.csv")
    assert list(tracks.columns[:5]) == [C.FRAME, C.PARTICLE, C.T_S, C.X_UM, C.Y_UM]
    rec = json.loads((out / "record.json").read_text())
    assert rec["command"] == "microrheo track"
    assert rec["results"]["n_after_stub_filter"] == 16
    assert set(rec["results"]["drift_last_frame_um"]) == {"x", "y"}
    assert rec["parameters"]["pixel_size_um"] == 0.2


def test_cli_track_stack_uses_metadata(tmp_path, capsys):
    rng = np.random.default_rng(15)
    frames, _ = random_walk_video(rng, n_frames=4, n_side=4)
    path = tmp_path / "v.ome.tif"
    tifffile.imwrite(
        path,
        np.stack(frames),
        ome=True,
        metadata={
            "axes": "TYX",
            "PhysicalSizeX": 0.2,
            "PhysicalSizeY": 0.2,
            "TimeIncrement": 0.05,
            "TimeIncrementUnit": "s",
        },
    )
    out = tmp_path / "out"
    rc = cli(
        [
            "track",
            str(path),
            "-o",
            str(out),
            "--diameter-px",
            "11",
            "--minmass",
            "2000",
            "--search-range-um",
            "0.4",
            "--processes",
            "1",
        ]
    )
    assert rc == 0
    # the checkpoint folder is gone after a successful run
    assert sorted(p.name for p in out.iterdir()) == ["drift.csv", "record.json", "tracks.csv"]
    rec = json.loads((out / "record.json").read_text())
    assert rec["parameters"]["calibration_origin"]["pixel_size_um"] == "OME PhysicalSizeX/Y"
    t = pd.read_csv(out / "tracks.csv")
    np.testing.assert_allclose(t[C.T_S], t[C.FRAME] * 0.05)
    assert "locating: 4/4 frames" in capsys.readouterr().err


def _bad_inputs(tmp_path: Path):
    """(name, argv builder) pairs: each must exit 2 with a one-line message naming a field."""
    rng = np.random.default_rng(16)
    frames, _ = random_walk_video(rng, n_frames=3, n_side=2)
    good = tmp_path / "good.tif"
    tifffile.imwrite(good, np.stack(frames), photometric="minisblack")
    trunc = tmp_path / "trunc.tif"
    trunc.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    from PIL import Image

    Image.fromarray(np.zeros((20, 30), np.uint8)).save(mixed / "f_1.png")
    Image.fromarray(np.zeros((20, 31), np.uint8)).save(mixed / "f_2.png")
    blank = tmp_path / "blank.tif"
    tifffile.imwrite(blank, np.full((3, 40, 40), 7, np.uint16), photometric="minisblack")
    nan_csv = tmp_path / "nan.csv"
    nan_csv.write_text("x,y,frame\n1.0,2.0,0\nnan,3.0,1\n")
    text_csv = tmp_path / "text.csv"
    text_csv.write_text("x,y,frame\n1.0,2.0,0\nabc,3.0,1\n")
    cal = ["--pixel-size-um", "0.1", "--frame-interval-s", "0.05"]
    img = [
        "--diameter-px",
        "11",
        "--minmass",
        "2000",
        "--search-range-um",
        "0.3",
        "--processes",
        "1",
    ]
    return [
        ("missing file", [str(tmp_path / "nope.tif"), *cal, *img], "nope.tif", "INPUT"),
        ("truncated TIFF", [str(trunc), *cal, *img], "trunc.tif", "image data"),
        ("mixed shapes", [str(mixed), *cal, *img], "f_2.png", "frame shape"),
        ("no particles", [str(blank), *cal, *img], "blank.tif", "minmass"),
        (
            "too few trajectories",
            [str(good), *cal, *img, "--min-length", "10"],
            "good.tif",
            "trajectories",
        ),
        ("NaN in CSV", [str(nan_csv), *cal, "--search-range-um", "1"], "nan.csv", "'x'"),
        ("text in CSV", [str(text_csv), *cal, "--search-range-um", "1"], "text.csv", "'x'"),
        (
            "missing calibration",
            [str(good), "--frame-interval-s", "0.05", *img],
            "good.tif",
            "pixel_size_um",
        ),
        (
            "unphysical pixel size",
            [str(good), "--pixel-size-um", "5000", "--frame-interval-s", "0.05", *img],
            "good.tif",
            "pixel_size_um",
        ),
        (
            "unphysical frame interval",
            [str(good), "--pixel-size-um", "0.1", "--frame-interval-s", "-1", *img],
            "good.tif",
            "frame_interval_s",
        ),
        ("no diameter", [str(good), *cal, "--search-range-um", "0.3"], "good.tif", "diameter-px"),
    ]


def test_cli_bad_inputs_exit_2_and_leave_nothing(tmp_path, capsys):
    cases = _bad_inputs(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("user file")
    for name, args, file_part, field_part in cases:
        # --overwrite: a folder holding files is refused without it (labframe.cli); with it, bad
        # input still leaves the folder as it was
        rc = cli(["track", args[0], "-o", str(out), "--overwrite", *args[1:]])
        err = capsys.readouterr().err.strip().splitlines()
        err = [line for line in err if "locating:" not in line]
        assert rc == 2, name
        assert len(err) == 1, (name, err)
        assert file_part in err[0], (name, err[0])
        assert field_part in err[0], (name, err[0])
        assert sorted(p.name for p in out.iterdir()) == ["keep.txt"], name
    # an output folder that did not exist is not created by a failing run
    rc = cli(["track", cases[0][1][0], "-o", str(tmp_path / "fresh"), *cases[0][1][1:]])
    assert rc == 2
    assert not (tmp_path / "fresh").exists()
    capsys.readouterr()


# --------------------------------------------------------------------------- no process-wide state


class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record):
        self.records.append(record)


def test_tracking_silences_trackpy_inside_and_restores_the_users_level():
    log = logging.getLogger("trackpy")
    old, handler = log.level, _Records()
    log.addHandler(handler)
    try:
        rng = np.random.default_rng(4)
        frames, _ = random_walk_video(rng, n_frames=4, n_side=2, step_px=0.5)
        log.setLevel(logging.INFO)  # a notebook user who wants trackpy's progress lines
        # the oracle that the check below can fail: trackpy's linker logs each frame at INFO
        tp.link(locate_features(frames, diameter_px=11, minmass=2000, processes=1), 3)
        assert any(r.levelno == logging.INFO for r in handler.records)
        handler.records.clear()
        with pytest.warns(PlausibilityWarning, match="only 4 trajectories"):  # 2 x 2 beads
            res = track(
                frames_to_seq(frames), diameter_px=11, minmass=2000, search_range_um=0.3,
                processes=1,
            )  # fmt: skip
        assert res.counts["n_raw_trajectories"] == 4
        assert not [r for r in handler.records if r.levelno < logging.WARNING]
        assert log.level == logging.INFO  # was left at WARNING by trackpy.quiet()
        assert handler in log.handlers
    finally:
        log.removeHandler(handler)
        log.setLevel(old)
