"""GSER: analytic oracles for every method, the dimensionality factor, summaries, bands, errors."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from labframe.errors import InputError
from microrheo.gser import gser, gser_analysis, moduli_crocker
from microrheo.msd import compute_msd
from microrheo.synthetic import (
    kelvin_voigt_trajectories,
    moduli_kelvin_voigt,
    moduli_maxwell,
    moduli_power_law,
    msd_kelvin_voigt,
    msd_maxwell,
    msd_newtonian,
    msd_power_law,
    newtonian_trajectories,
)

A_UM, T_K = 0.75, 295.0
#: lags as a log grid of integer frames at 1 ms, five decades (what compute_msd produces)
LAG = np.unique(np.round(np.geomspace(1, 1e5, 80))) * 1e-3


def table(msd):
    return pd.DataFrame({"lag_s": LAG, "msd_um2": msd})


def rel_err(mod, gp_true, gpp_true):
    """|error| of G' and G'' relative to |G*|, per frequency."""
    ref = np.hypot(gp_true, gpp_true)
    return np.maximum(np.abs(mod.G_storage_Pa - gp_true), np.abs(mod.G_loss_Pa - gpp_true)) / ref


def run(msd, method, dims=2):
    return gser(table(msd), bead_radius_um=A_UM, temperature_K=T_K, dims=dims, method=method)


@pytest.mark.parametrize("alpha", [0.1, 0.5, 0.9, 1.0])
@pytest.mark.parametrize("method", ["mason", "crocker", "evans"])
def test_power_law_oracle(alpha, method):
    A = 0.02
    mod = run(msd_power_law(LAG, A_um2_per_s_alpha=A, alpha=alpha), method)
    gp, gpp = moduli_power_law(
        mod.omega_rad_s,
        A_um2_per_s_alpha=A,
        alpha=alpha,
        dims=2,
        bead_radius_um=A_UM,
        temperature_K=T_K,
    )
    err = rel_err(mod, gp, gpp)
    if method in ("mason", "crocker"):
        # both are exact for a power law: only round-off of the local fits remains
        assert err.max() < 1e-6
    else:
        # piecewise-linear conversion at 200 points per decade with 2-decade power-law
        # extensions: measured 0.3 % for alpha <= 0.5, up to 2.4 % at high frequency for
        # alpha = 0.9 (the kinks of the interpolant over 9 decades add up); 0 for alpha = 1
        assert err.max() < 0.03


@pytest.mark.parametrize("method", ["mason", "crocker", "evans"])
def test_newtonian_oracle(method):
    eta = 2e-3
    mod = run(
        msd_newtonian(LAG, dims=2, bead_radius_um=A_UM, viscosity_Pa_s=eta, temperature_K=T_K),
        method,
    )
    w = mod.omega_rad_s.to_numpy()
    np.testing.assert_allclose(mod.G_loss_Pa / w, eta, rtol=1e-6)
    assert np.all(np.abs(mod.G_storage_Pa) < 1e-6 * eta * w)


def test_kelvin_voigt_oracle_and_documented_bounds():
    G, eta = 1.0, 0.02  # relaxation time 20 ms, four decades of lags around it
    msd = msd_kelvin_voigt(
        LAG, dims=2, bead_radius_um=A_UM, G_Pa=G, viscosity_Pa_s=eta, temperature_K=T_K
    )
    errs = {}
    for method in ("mason", "crocker", "evans"):
        mod = run(msd, method)
        gp, gpp = moduli_kelvin_voigt(mod.omega_rad_s, G_Pa=G, viscosity_Pa_s=eta)
        errs[method] = (mod.omega_rad_s.to_numpy() * eta / G, rel_err(mod, gp, gpp).to_numpy())
    # Evans: exact up to the interpolation (measured 0.2 % at the highest frequency)
    assert errs["evans"][1].max() < 0.005
    # Mason's local power law: 26 % of |G*| at the crossover (w tau = 1), < 7 % a decade and
    # more away from it; Crocker: 17 % at the crossover, < 12 % away (the 0.7-wide Gaussian
    # smoothing of the sharp exponential knee). Bounds are the measured values + ~20 %.
    for method, at_x, away in (("mason", 0.32, 0.08), ("crocker", 0.21, 0.13)):
        x, e = errs[method]
        interior = (x > x.min() * 3) & (x < x.max() / 3)
        far = interior & ((x < 0.1) | (x > 10))
        assert e[interior].max() < at_x
        assert e[far].max() < away
        assert e[interior].max() > 0.1  # the known crossover error is really there


def test_maxwell_oracle_and_documented_bounds():
    kw = {"G_Pa": 1.0, "viscosity_Pa_s": 0.02, "solvent_viscosity_Pa_s": 1e-3}
    msd = msd_maxwell(LAG, dims=2, bead_radius_um=A_UM, temperature_K=T_K, **kw)
    for method, bound, inner_bound in (
        ("evans", 0.05, 0.015),
        ("mason", 0.3, 0.3),
        ("crocker", 0.3, 0.3),
    ):
        mod = run(msd, method)
        gp, gpp = moduli_maxwell(mod.omega_rad_s, **kw)
        e = rel_err(mod, gp, gpp).to_numpy()
        w = mod.omega_rad_s.to_numpy()
        inner = (w > w.min() * 10) & (w < w.max() / 10)
        # Evans: 3.4 % of |G*| at the lowest frequency (G' << G'' there, and the fast
        # solvent mode (~1 ms) sits at the first lag), 1 % inside; Mason/Crocker: ~20-25 % at
        # the two crossovers
        assert e.max() < bound, method
        assert e[inner].max() < inner_bound, method


def test_crocker_uses_alpha_prime_not_one_minus_alpha_prime_in_G_storage():
    """The published-port bug puts (1 - alpha') in the G' correction; on a KV gel at low
    frequency (alpha' ~ 0.05, beta' ~ 0.09) that turns a ~6 % error into a ~10 % one."""
    G, eta = 1.0, 0.02
    msd = msd_kelvin_voigt(
        LAG, dims=2, bead_radius_um=A_UM, G_Pa=G, viscosity_Pa_s=eta, temperature_K=T_K
    )
    w, gp, gpp, alpha, beta, a_p, b_p = moduli_crocker(
        LAG, msd, dims=2, bead_radius_um=A_UM, temperature_K=T_K
    )
    pick = np.argmin(np.abs(w * eta / G - 0.05))
    k = math.pi / 2 - 1
    g_pre = gp[pick] / (math.cos(math.pi * a_p[pick] / 2) - k * a_p[pick] * b_p[pick])
    buggy = g_pre * (math.cos(math.pi * a_p[pick] / 2) - k * (1 - a_p[pick]) * b_p[pick])
    assert abs(gp[pick] / G - 1) < 0.09
    assert abs(buggy / G - 1) > abs(gp[pick] / G - 1) + 0.03


def test_dimensionality_factor():
    msd = msd_power_law(LAG, A_um2_per_s_alpha=0.01, alpha=0.4)
    m2 = run(msd, "mason", dims=2)
    m3 = run(msd, "mason", dims=3)
    np.testing.assert_allclose(m3.G_storage_Pa / m2.G_storage_Pa, 1.5, rtol=1e-12)


def test_2d_and_3d_msd_of_the_same_fluid_give_the_same_viscosity():
    eta, a = 5e-3, 0.5
    tr = newtonian_trajectories(
        n_particles=60,
        n_frames=300,
        frame_interval_s=0.01,
        bead_radius_um=a,
        viscosity_Pa_s=eta,
        temperature_K=T_K,
        dims=3,
        box_um=50.0,
        seed=21,
    )
    out = {}
    for d in (2, 3):
        ms = compute_msd(tr, dims=d, localization_error_um=None)
        res = gser_analysis(
            ms, bead_radius_um=a, temperature_K=T_K, dims=d, method="mason", n_bootstrap=100
        )
        out[d] = res.summary
        # 60 x 300 frames: bootstrap stderr ~2 %; 8 % is 4 stderr
        assert res.summary["viscosity_Pa_s"] == pytest.approx(eta, rel=0.08)
        assert res.summary["viscosity_stderr_Pa_s"] < 0.05 * eta
        assert res.summary["viscosity_from_G_loss_Pa_s"] == pytest.approx(eta, rel=0.1)
        assert math.isnan(res.summary["plateau_G_storage_Pa"])
    # the same particles: 2D and 3D estimates share the x, y data, so they agree closely
    assert out[2]["viscosity_Pa_s"] == pytest.approx(out[3]["viscosity_Pa_s"], rel=0.06)
    # and getting d wrong is the factor 1.5 physics.md warns about
    ms3 = compute_msd(tr, dims=3, localization_error_um=None)
    wrong = gser_analysis(ms3, bead_radius_um=a, temperature_K=T_K, dims=2, method="mason")
    assert wrong.summary["viscosity_Pa_s"] / out[3]["viscosity_Pa_s"] == pytest.approx(
        2 / 3, rel=1e-9
    )


@pytest.mark.parametrize("method", ["mason", "evans"])
def test_kelvin_voigt_summary_from_an_analytic_msd(method):
    G, eta = 0.8, 0.01
    lag = np.unique(np.round(np.geomspace(1, 2000, 50))) * 1e-3
    tab = pd.DataFrame(
        {
            "lag_s": lag,
            "msd_um2": msd_kelvin_voigt(
                lag, dims=2, bead_radius_um=A_UM, G_Pa=G, viscosity_Pa_s=eta, temperature_K=T_K
            ),
        }
    )
    res = gser_analysis(tab, bead_radius_um=A_UM, temperature_K=T_K, dims=2, method=method)
    # plateau region: local slope <= 0.2, i.e. w tau <= ~0.3, where both are within 2 %
    assert res.summary["plateau_G_storage_Pa"] == pytest.approx(G, rel=0.02)
    assert math.isnan(res.summary["viscosity_Pa_s"])
    assert any("viscosity not reported" in w for w in res.warnings)
    assert any("no confidence bands" in w for w in res.warnings)
    assert "plateau G' = 0.8" in res.report()


def test_crocker_beta_warning():
    G, eta = 1.0, 0.02
    kv = msd_kelvin_voigt(
        LAG, dims=2, bead_radius_um=A_UM, G_Pa=G, viscosity_Pa_s=eta, temperature_K=T_K
    )
    res = gser_analysis(table(kv), bead_radius_um=A_UM, temperature_K=T_K, dims=2, method="crocker")
    assert any("beta" in w for w in res.warnings)
    pl = gser_analysis(
        table(msd_power_law(LAG, A_um2_per_s_alpha=0.01, alpha=0.5)),
        bead_radius_um=A_UM,
        temperature_K=T_K,
        dims=2,
        method="crocker",
    )
    assert not any("beta" in w for w in pl.warnings)


def test_bootstrap_bands_cover_the_truth():
    G, eta, a = 1.0, 0.05, 0.75
    tr = kelvin_voigt_trajectories(
        n_particles=40,
        n_frames=600,
        frame_interval_s=0.005,
        bead_radius_um=a,
        G_Pa=G,
        viscosity_Pa_s=eta,
        temperature_K=T_K,
        seed=8,
    )
    ms = compute_msd(tr, dims=2, localization_error_um=None, max_lag_s=1.5)
    # Evans is unbiased on a KV gel, so its bands must cover the exact moduli at about the
    # nominal 95 % (measured 92-100 % over seeds 8-11); Mason's bias (1-10 % below w tau = 1)
    # makes its narrower bands miss, which is why the check uses Evans
    res = gser_analysis(
        ms, bead_radius_um=a, temperature_K=T_K, dims=2, method="evans", n_bootstrap=200, seed=1
    )
    mod = res.moduli
    for col in ("G_storage_low_Pa", "G_storage_high_Pa", "G_loss_low_Pa", "G_loss_high_Pa"):
        assert col in mod.columns
    assert np.all(mod.G_storage_low_Pa <= mod.G_storage_high_Pa)
    w = mod.omega_rad_s.to_numpy()
    sel = w * eta / G < 1
    assert sel.sum() >= 20
    in_p = (mod.G_storage_low_Pa <= G) & (mod.G_storage_high_Pa >= G)
    in_pp = (mod.G_loss_low_Pa <= eta * w) & (mod.G_loss_high_Pa >= eta * w)
    assert in_p[sel].mean() >= 0.8
    assert in_pp[sel].mean() >= 0.8
    assert res.summary["bands"]
    assert res.summary["band_level"] == 0.95
    mason = gser_analysis(
        ms, bead_radius_um=a, temperature_K=T_K, dims=2, method="mason", n_bootstrap=200, seed=1
    )
    s = mason.summary
    # bootstrap stderr ~2.4 % plus Mason's +1-3 % bias on the plateau: 8 % is ~3 sigma
    assert s["plateau_G_storage_Pa"] == pytest.approx(G, rel=0.08)
    assert 0.005 < s["plateau_G_storage_stderr_Pa"] < 0.05
    assert mason.moduli.G_storage_low_Pa.iloc[0] < s["plateau_G_storage_Pa"]


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"bead_radius_um": -1.0}, "bead_radius_um"),
        ({"bead_radius_um": 750.0}, "bead_radius_um"),  # nm given as um
        ({"temperature_K": 22.0}, "temperature_K"),  # Celsius given as K
        ({"method": "fourier"}, "method"),
        ({"dims": 4}, "dims"),
    ],
)
def test_bad_parameters_raise_input_error(kwargs, field):
    args = {"bead_radius_um": A_UM, "temperature_K": T_K, "dims": 2, "method": "mason"}
    args.update(kwargs)
    with pytest.raises(InputError) as exc:
        gser(table(msd_power_law(LAG, A_um2_per_s_alpha=0.01, alpha=0.5)), **args)
    assert exc.value.key == field


def test_bad_msd_tables_raise_input_error():
    args = {"bead_radius_um": A_UM, "temperature_K": T_K, "dims": 2, "method": "mason"}
    with pytest.raises(InputError, match="msd_um2"):
        gser(pd.DataFrame({"lag_s": [0.1, 0.2, 0.3]}), **args)
    with pytest.raises(InputError, match="fewer than 3"):
        gser(pd.DataFrame({"lag_s": [0.1, 0.2, 0.3], "msd_um2": [1.0, -1.0, 2.0]}), **args)
    with pytest.raises(InputError, match="duplicate"):
        gser(pd.DataFrame({"lag_s": [0.1, 0.1, 0.3, 0.4], "msd_um2": [1.0, 1, 2, 3]}), **args)
