"""Our linker gives trackpy's trajectories: ``trackpy.link_iter`` (its defaults) is the reference.

The ids must be identical, feature by feature, on bulk_water (the walkthrough's features, memory
3 and 0) and on synthetic videos and 3D trajectories. One thing trackpy leaves to chance: when
one subnetwork leaves two or more new features unclaimed, their new ids follow the iteration
order of a Python set of objects (their memory addresses); ours follow the frame order. On dense
noise-dominated cases this permutes new ids born in the same frame; there the test requires the
same partition into trajectories and the same set of ids born in every frame, which together
allow nothing but that permutation.
"""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from labframe import columns as C
from labframe.errors import InputError
from microrheo._link_fast import FastLinker
from microrheo._locate_fast import FastLocator
from microrheo.io import open_frames
from microrheo.synthetic import make_synthetic_video, newtonian_trajectories
from microrheo.track import _resolve_link_engine, link_features, track


def trackpy_ids(frames, search_range, memory):
    import trackpy as tp

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = [ids for _, ids in tp.link_iter(iter(frames), search_range, memory=memory)]
    return np.concatenate([np.asarray(i, np.int64) for i in out])


def our_ids(frames, search_range, memory):
    linker = FastLinker(search_range, frames[0].shape[1], memory)
    return np.concatenate([linker.link(f) for f in frames])


def same_up_to_new_id_order(frame, a, b) -> bool:
    """Same partition into trajectories and the same ids born in every frame."""
    pairs = set(zip(a.tolist(), b.tolist(), strict=True))
    if not len(pairs) == len(set(a.tolist())) == len(set(b.tolist())):
        return False
    df = pd.DataFrame({"f": frame, "a": a, "b": b})
    born_a = df.groupby("a")["f"].min()
    born_b = df.groupby("b")["f"].min()
    return all(
        sorted(born_a.index[born_a == t]) == sorted(born_b.index[born_b == t])
        for t in np.unique(frame)
    )


def split_frames(feats: pd.DataFrame, pos) -> list[np.ndarray]:
    fr = feats[C.FRAME].to_numpy()
    return np.split(feats[pos].to_numpy(np.float64), np.flatnonzero(np.diff(fr)) + 1)


# --------------------------------------------------------------------------- bulk_water


@pytest.fixture(scope="module")
def bulk_features(bulk_water_dir):
    """The walkthrough's features of all 300 frames (the fused locate: trackpy's features)."""
    seq = open_frames(bulk_water_dir, channel=1, pixel_size_um=0.3509, frame_interval_s=1 / 24)
    loc = FastLocator(11, seq.dtype, minmass=20, invert=True)
    parts = []
    for i in range(len(seq)):
        f = loc(seq.raw(i))
        f[C.FRAME] = i
        parts.append(f)
    return pd.concat(parts, ignore_index=True)


def test_bulk_water_ids_identical_to_trackpy(bulk_features):
    frames = split_frames(bulk_features, [C.Y_PX, C.X_PX])
    assert len(frames) == 300
    n_traj = {}
    for memory in (3, 0):  # the walkthrough's memory, and none
        want = trackpy_ids(frames, 5, memory)
        got = our_ids(frames, 5, memory)
        assert len(got) == len(want) == len(bulk_features)
        np.testing.assert_array_equal(got, want)
        n_traj[memory] = len(np.unique(got))
    assert n_traj[3] < 0.6 * n_traj[0]  # memory joins trajectories (13 715 against 26 748)


# --------------------------------------------------------------------------- synthetic


@pytest.fixture(scope="module")
def synthetic_features():
    """A 2D video of 40 beads, located without a mass threshold (beads and noise maxima), with
    10 % of the features dropped at random (gaps for the memory)."""
    video = make_synthetic_video(
        model="newtonian", viscosity_Pa_s=0.01, n_particles=40, n_frames=60,
        shape_px=(200, 200), seed=3,
    )  # fmt: skip
    loc = FastLocator(9, video.frames[0].dtype, minmass=0)
    rng = np.random.default_rng(1)
    parts = []
    for i, frame in enumerate(video.frames):
        f = loc(frame)
        f[C.FRAME] = i
        parts.append(f[rng.random(len(f)) > 0.1])
    return pd.concat(parts, ignore_index=True)


@pytest.mark.parametrize("memory", [0, 2])
def test_synthetic_video_beads_identical_to_trackpy(synthetic_features, memory):
    beads = synthetic_features[synthetic_features[C.MASS] > 500]  # the beads (noise < 100)
    frames = split_frames(beads, [C.Y_PX, C.X_PX])
    assert 30 < np.mean([len(f) for f in frames]) < 45
    want = trackpy_ids(frames, 4.0, memory)
    np.testing.assert_array_equal(our_ids(frames, 4.0, memory), want)


@pytest.mark.parametrize(("memory", "search_px"), [(0, 4.0), (2, 4.0), (2, 8.0)])
def test_synthetic_video_with_noise_maxima(synthetic_features, memory, search_px):
    frames = split_frames(synthetic_features, [C.Y_PX, C.X_PX])
    assert np.mean([len(f) for f in frames]) > 100  # noise maxima: many competing links
    want = trackpy_ids(frames, search_px, memory)
    got = our_ids(frames, search_px, memory)
    frame = synthetic_features[C.FRAME].to_numpy()
    assert same_up_to_new_id_order(frame, got, want)
    # the permutation is rare: at most 1 % of the features
    assert np.mean(got != want) < 0.01


@pytest.mark.parametrize("memory", [0, 2])
def test_3d_anisotropic_trajectories_identical_to_trackpy(memory):
    tr = newtonian_trajectories(
        n_particles=200, n_frames=40, frame_interval_s=0.01, bead_radius_um=0.5,
        viscosity_Pa_s=0.002, temperature_K=295.0, dims=3, box_um=(20, 20, 6), seed=2,
    )  # fmt: skip
    rng = np.random.default_rng(3)
    f = pd.DataFrame(
        {C.FRAME: tr[C.FRAME], "z": tr["z_um"] / 0.3, "y": tr["y_um"] / 0.1, "x": tr["x_um"] / 0.1}
    )
    f = f[rng.random(len(f)) > 0.1].sample(frac=1, random_state=4)
    f = f.sort_values(C.FRAME, kind="stable").reset_index(drop=True)
    kw = dict(search_range_um=0.5, pixel_size_um=0.1, z_step_um=0.3, memory=memory)
    want = link_features(f, **kw, link_engine="trackpy")[C.PARTICLE].to_numpy()
    got = link_features(f, **kw, link_engine="fast")[C.PARTICLE].to_numpy()
    np.testing.assert_array_equal(got, want)
    # anisotropic: the z range (1.67 slices) differs from the lateral one (5 px)
    frames = split_frames(f, ["z", "y", "x"])
    np.testing.assert_array_equal(our_ids(frames, (0.5 / 0.3, 5.0, 5.0), memory), want)


@pytest.mark.parametrize("seed", [0, 1])
def test_random_dense_cases(seed):
    """Random 2D/3D scenes with features vanishing and appearing, near the oversize limit."""
    import trackpy as tp

    rng = np.random.default_rng(60 + seed)
    n_exact = n_oversize = 0
    for _ in range(60):
        ndim = int(rng.choice([2, 3]))
        base = rng.uniform(0, 20, (int(rng.integers(1, 40)), ndim))
        frames = []
        for _ in range(int(rng.integers(2, 8))):
            seen = base[rng.random(len(base)) > 0.2]
            f = np.concatenate(
                [seen + rng.normal(0, 1.0, seen.shape), rng.uniform(0, 20, (3, ndim))]
            )
            frames.append(rng.permutation(f))
            base = base + rng.normal(0, 0.5, base.shape)
        sr = 2.5 if ndim == 2 or rng.random() < 0.5 else (1.5, 2.5, 2.5)
        memory = int(rng.integers(0, 3))
        try:
            want = trackpy_ids(frames, sr, memory)
        except tp.linking.SubnetOversizeException:
            from microrheo._link_fast import SubnetOversize

            with pytest.raises(SubnetOversize):
                our_ids(frames, sr, memory)
            n_oversize += 1
            continue
        got = our_ids(frames, sr, memory)
        frame = np.repeat(np.arange(len(frames)), [len(f) for f in frames])
        assert same_up_to_new_id_order(frame, got, want)
        n_exact += np.array_equal(got, want)
    assert n_exact > 30


# --------------------------------------------------------------------------- engines


def test_oversize_subnetwork_names_the_search_range():
    rng = np.random.default_rng(6)
    base = rng.uniform(0, 12, (60, 2))
    feats = pd.DataFrame(
        [dict(frame=f, y=a, x=b) for f in range(3) for a, b in base + rng.normal(0, 0.05, (60, 2))]
    )
    for engine in ("fast", "trackpy"):
        with pytest.raises(InputError, match="search_range_um") as err:
            link_features(feats, search_range_um=6.0, pixel_size_um=1.0, link_engine=engine)
        assert err.value.key == "search_range_um"


def test_link_engine_choice_and_record():
    assert _resolve_link_engine("auto", adaptive=False) == ("fast", None)
    assert _resolve_link_engine("auto", adaptive=True)[0] == "trackpy"
    assert _resolve_link_engine("trackpy", adaptive=False) == ("trackpy", None)
    with pytest.raises(InputError, match="adaptive"):
        _resolve_link_engine("fast", adaptive=True)
    with pytest.raises(InputError, match="link_engine"):
        _resolve_link_engine("hungarian", adaptive=False)
    rng = np.random.default_rng(8)
    base = rng.uniform(0, 100, (30, 2))
    feats = pd.DataFrame(
        [
            dict(frame=f, y=a, x=b, mass=100.0)
            for f in range(30)
            for a, b in base + rng.normal(0, 0.3, (30, 2)) * f**0.5
        ]
    )
    kw = dict(pixel_size_um=0.2, frame_interval_s=0.1, search_range_um=1.0, min_length=5)
    fast = track(feats, **kw)
    assert fast.parameters["link_engine"] == "fast"
    slow = track(feats, **kw, link_engine="trackpy")
    assert slow.parameters["link_engine"] == "trackpy"
    pd.testing.assert_frame_equal(fast.tracks, slow.tracks)
    adaptive = track(feats, **kw, adaptive_stop_um=0.5)
    assert adaptive.parameters["link_engine"] == "trackpy"
    assert any("link engine trackpy (auto)" in c for c in adaptive.choices)
