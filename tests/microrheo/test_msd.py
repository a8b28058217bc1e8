"""MSD: FFT vs a naive double loop, trackpy's emsd as a peer, statistics, static error, errors."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pandas as pd
import pytest

from labframe.errors import InputError
from microrheo.msd import (
    compute_msd,
    fit_power_law,
    lag_grid,
    particle_msd,
    qian_effective_n,
)
from microrheo.synthetic import msd_newtonian, newtonian_trajectories

T_K = 295.0


def ragged_tracks(seed=0, n_particles=25, dims=2, drop=0.15):
    """Random walks of random length and start, with random gaps (linker memory)."""
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(n_particles):
        n = int(rng.integers(15, 160))
        f0 = int(rng.integers(0, 40))
        keep = rng.random(n) > drop
        keep[0] = keep[-1] = True
        xyz = np.cumsum(rng.normal(0, 0.1, (n, dims)), axis=0) + rng.uniform(0, 50, dims)
        for f, pos in zip((f0 + np.arange(n))[keep], xyz[keep], strict=True):
            rows.append((p, f, *pos))
    cols = ["particle", "frame", *["x_um", "y_um", "z_um"][:dims]]
    df = pd.DataFrame(rows, columns=cols)
    df["t_s"] = df["frame"] * 0.05
    return df


def naive_msd(frames, pos, lag):
    """Plain double loop over all pairs of observed frames."""
    total, count = 0.0, 0
    for i in range(len(frames)):
        for j in range(i + 1, len(frames)):
            if frames[j] - frames[i] == lag:
                total += float(np.sum((pos[j] - pos[i]) ** 2))
                count += 1
    return (total / count if count else math.nan), count


@pytest.mark.parametrize("dims", [1, 2, 3])
def test_per_particle_fft_matches_naive_double_loop(dims):
    df = ragged_tracks(seed=dims, n_particles=6, dims=dims)
    cols = ["x_um", "y_um", "z_um"][:dims]
    lags = np.arange(1, 60)
    for _, g in df.groupby("particle"):
        fr, pos = g["frame"].to_numpy(), g[cols].to_numpy()
        m_fft, n_fft = particle_msd(fr, pos, lags, method="fft")
        m_dir, n_dir = particle_msd(fr, pos, lags, method="direct")
        for k, lag in enumerate(lags):
            ref, cnt = naive_msd(fr, pos, lag)
            assert n_fft[k] == cnt == n_dir[k]
            if cnt:
                # FFT sums of ~1e3 um^2 terms: 1e-9 relative is far above round-off
                assert m_fft[k] == pytest.approx(ref, rel=1e-9, abs=1e-12)
                assert m_dir[k] == pytest.approx(ref, rel=1e-12, abs=1e-14)
            else:
                assert np.isnan(m_fft[k])
                assert np.isnan(m_dir[k])


def test_ensemble_displacement_weighting_is_pooled_naive_mean():
    df = ragged_tracks(seed=7, n_particles=8)
    lags = [1, 2, 5, 13, 40]
    res = compute_msd(
        df,
        dims=2,
        lag_frames=lags,
        localization_error_um=None,
        weighting="displacements",
        n_bootstrap=20,
    )
    for lag, row in zip(lags, res.table.itertuples(), strict=True):
        tot, cnt = 0.0, 0
        for _, g in df.groupby("particle"):
            m, c = naive_msd(g["frame"].to_numpy(), g[["x_um", "y_um"]].to_numpy(), lag)
            if c:
                tot += m * c
                cnt += c
        assert row.msd_um2 == pytest.approx(tot / cnt, rel=1e-9)
        assert row.lag_s == pytest.approx(lag * 0.05)


def test_ensemble_matches_trackpy_emsd_with_gaps():
    """trackpy's emsd (a peer implementation) weights particles by Qian's effective number."""
    tp = pytest.importorskip("trackpy")
    df = ragged_tracks(seed=3, n_particles=30)
    res = compute_msd(
        df, dims=2, lag_frames=range(1, 101), localization_error_um=None, n_bootstrap=20
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        em = tp.emsd(df.rename(columns={"x_um": "x", "y_um": "y"}), 1.0, 20.0, max_lagtime=100)
    ref = pd.Series(em.to_numpy(), index=np.rint(em.index.to_numpy() * 20).astype(int))
    ours = res.table.set_index("lag_frames")["msd_um2"]
    assert len(ours) == 100
    np.testing.assert_allclose(ours.to_numpy(), ref.reindex(ours.index).to_numpy(), rtol=1e-10)


def test_qian_effective_number():
    # N positions, lag 1: K = N - 1 displacements, relative variance (4K + 2K + 1 - 1)/(6K^2)
    assert qian_effective_n(101, 1) == pytest.approx(100.0)
    # beyond the track: zero; continuous across n = K (both branches agree there)
    assert qian_effective_n(10, 10) == 0.0
    a = qian_effective_n(100, 50)
    assert qian_effective_n(100.0, 50 - 1e-9) == pytest.approx(a, rel=1e-6)


def test_lag_grid_and_default_max_lag():
    lags = lag_grid(1000, 30)
    assert lags[0] == 1
    assert lags[-1] == 1000
    assert np.all(np.diff(lags) > 0)
    assert len(lags) <= 30
    ratios = lags[10:] / lags[9:-1]
    assert np.all(ratios < 1.5)  # log spacing where integer rounding no longer bites
    df = ragged_tracks(seed=1)
    res = compute_msd(df, dims=2, localization_error_um=None, n_bootstrap=10)
    span = df.groupby("particle")["frame"].agg(lambda f: f.max() - f.min() + 1).max()
    assert res.table["lag_frames"].max() == span // 4
    res2 = compute_msd(df, dims=2, max_lag_s=0.5, localization_error_um=None, n_bootstrap=10)
    assert res2.table["lag_s"].max() == pytest.approx(0.5)


def test_newtonian_msd_and_standard_errors():
    eta, a, dt = 1e-3, 0.5, 0.01
    tr = newtonian_trajectories(
        n_particles=60,
        n_frames=400,
        frame_interval_s=dt,
        bead_radius_um=a,
        viscosity_Pa_s=eta,
        temperature_K=T_K,
        seed=11,
    )
    res_b = compute_msd(tr, dims=2, max_lag_s=0.5, localization_error_um=None, seed=1)
    res_q = compute_msd(tr, dims=2, max_lag_s=0.5, localization_error_um=None, error="qian")
    tab = res_b.table
    true = msd_newtonian(
        tab["lag_s"], dims=2, bead_radius_um=a, viscosity_Pa_s=eta, temperature_K=T_K
    )
    z = (tab["msd_um2"] - true) / tab["msd_sem_um2"]
    # a correct SEM puts the truth within 3.5 SEM at (nearly) every lag
    assert np.mean(np.abs(z) < 3.5) >= 0.95
    # bootstrap and Qian's formula estimate the same thing for diffusion (factor 1.5 covers
    # the bootstrap's own ~10 % scatter with 200 resamples and lag-to-lag correlations)
    ratio = tab["msd_sem_um2"] / res_q.table["msd_sem_um2"]
    assert 0.67 < float(np.median(ratio)) < 1.5
    # frame interval taken from t_s; n_independent = sum ceil(pairs / lag)
    assert res_b.frame_interval_s == pytest.approx(dt)
    lag1 = tab.iloc[0]
    assert lag1["lag_frames"] == 1
    assert lag1["n_independent"] == 60 * 399
    assert lag1["n_particles"] == 60


def test_static_error_estimated_and_subtracted():
    eta, a, dt, sigma = 0.02, 0.5, 0.01, 0.02
    tr = newtonian_trajectories(
        n_particles=50,
        n_frames=300,
        frame_interval_s=dt,
        bead_radius_um=a,
        viscosity_Pa_s=eta,
        temperature_K=T_K,
        seed=5,
    )
    rng = np.random.default_rng(9)
    noisy = tr.copy()
    noisy["x_um"] += rng.normal(0, sigma, len(tr))
    noisy["y_um"] += rng.normal(0, sigma, len(tr))
    clean = compute_msd(tr, dims=2, localization_error_um=None, n_bootstrap=50)
    raw = compute_msd(noisy, dims=2, localization_error_um=None, n_bootstrap=50)
    auto = compute_msd(noisy, dims=2, localization_error_um="auto", n_bootstrap=100)
    given = compute_msd(noisy, dims=2, localization_error_um=sigma, n_bootstrap=50)
    # noise floor 2 d sigma^2 = 1.6e-3 um^2 vs MSD(1 frame) = 8.6e-4 um^2: the intercept is
    # estimated from 50 x 300 positions; 10 % on sigma is several bootstrap stderr
    assert auto.localization_error_um == pytest.approx(sigma, rel=0.1)
    assert auto.localization_error_stderr_um < 0.005
    assert auto.noise_floor_um2 == pytest.approx(4 * auto.localization_error_um**2)
    assert given.noise_floor_um2 == pytest.approx(4 * sigma**2)
    np.testing.assert_allclose(given.table["msd_um2"], raw.table["msd_um2"] - 4 * sigma**2)
    np.testing.assert_allclose(raw.table["msd_uncorrected_um2"], raw.table["msd_um2"])
    # after subtraction the first lags agree with the noise-free MSD within 15 % (before: 2-3x)
    first = slice(0, 5)
    rel = auto.table["msd_um2"][first] / clean.table["msd_um2"][first]
    assert np.all(np.abs(rel - 1) < 0.15)
    assert np.all(raw.table["msd_um2"][:2] / clean.table["msd_um2"][:2] > 1.9)
    assert any("noise floor" in w for w in auto.warnings)
    # per-particle MSDs carry the same subtraction: their weighted mean is the ensemble
    pp = auto.per_particle
    g = pp.assign(wm=pp.msd_um2 * pp.weight).groupby("lag_frames")
    ens = (g["wm"].sum() / g["weight"].sum()).to_numpy()
    np.testing.assert_allclose(ens, auto.table["msd_um2"], rtol=1e-9, atol=1e-12)


def test_subtract_drift_removes_a_uniform_flow():
    tr = newtonian_trajectories(
        n_particles=40,
        n_frames=200,
        frame_interval_s=0.01,
        bead_radius_um=0.5,
        viscosity_Pa_s=1e-3,
        temperature_K=T_K,
        seed=2,
    )
    drifted = tr.copy()
    drifted["x_um"] += 0.05 * drifted["frame"]  # 5 um/s flow
    base = compute_msd(tr, dims=2, localization_error_um=None, n_bootstrap=10)
    bad = compute_msd(drifted, dims=2, localization_error_um=None, n_bootstrap=10)
    fixed = compute_msd(
        drifted, dims=2, localization_error_um=None, n_bootstrap=10, subtract_drift=True
    )
    assert bad.table["msd_um2"].iloc[-1] > 2 * base.table["msd_um2"].iloc[-1]
    # removing the ensemble mean also removes the particles' mean random motion (1/40 of the
    # MSD), so allow 10 %
    np.testing.assert_allclose(fixed.table["msd_um2"], base.table["msd_um2"], rtol=0.1)
    # the drift removed includes the particles' mean random walk: sqrt(2 D t / 40) = 0.2 um
    # per axis after 199 frames, so 3 sigma = 0.6 um
    assert fixed.parameters["drift_removed_last_frame_um"]["x_um"] == pytest.approx(
        0.05 * 199, abs=0.6
    )


def test_power_law_fit_is_exact_on_a_power_law():
    lag = np.arange(1, 101) / 24.0
    tab = pd.DataFrame({"lag_s": lag, "msd_um2": 1.602 * lag**1.08})
    fit = fit_power_law(tab)
    assert fit.n == pytest.approx(1.08, rel=1e-12)
    assert fit.A_um2_per_s_n == pytest.approx(1.602, rel=1e-12)
    assert "n = 1.0800" in fit.report()


def test_frame_interval_rules():
    df = ragged_tracks(seed=4)
    with pytest.raises(InputError, match="frame_interval_s"):
        compute_msd(df.drop(columns="t_s"), dims=2)
    res = compute_msd(
        df.drop(columns="t_s"),
        dims=2,
        frame_interval_s=0.1,
        n_bootstrap=10,
        localization_error_um=None,
    )
    assert res.frame_interval_s == 0.1
    res = compute_msd(df, dims=2, frame_interval_s=0.1, n_bootstrap=10, localization_error_um=None)
    assert any("differs" in w for w in res.warnings)
    bad = df.copy()
    bad.loc[5, "t_s"] += 0.01
    with pytest.raises(InputError, match="t_s"):
        compute_msd(bad, dims=2)


@pytest.mark.parametrize(
    ("mutate", "field"),
    [
        (lambda d: d.drop(columns="y_um"), "y_um"),
        (lambda d: pd.concat([d, d.iloc[[0]]]), "frame"),
        (lambda d: d.assign(x_um=d.x_um.where(d.index != 3, np.nan)), "x_um"),
        (lambda d: d.assign(frame=d.frame + 0.5), "frame"),
    ],
)
def test_bad_tracks_raise_input_error(mutate, field):
    df = ragged_tracks(seed=4)
    with pytest.raises(InputError) as exc:
        compute_msd(mutate(df), dims=2, source="tracks.csv")
    assert exc.value.key == field
    assert exc.value.file == "tracks.csv"


def test_bad_options_raise_input_error():
    df = ragged_tracks(seed=4)
    with pytest.raises(InputError, match="z_um"):
        compute_msd(df, dims=3)
    with pytest.raises(InputError, match="dims"):
        compute_msd(df, dims=4)
    with pytest.raises(InputError, match="error"):
        compute_msd(df, dims=2, error="jackknife")
    with pytest.raises(InputError, match="localization_error_um"):
        compute_msd(df, dims=2, localization_error_um="guess")
    with pytest.raises(InputError, match="max_lag_s"):
        compute_msd(df, dims=2, max_lag_s=0.001)
