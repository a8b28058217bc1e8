"""microrheo figures: MSD on log-log axes with slope guides and per-particle curves behind the
ensemble; G'/G'' with bands and the crossover (checked against analytic Kelvin-Voigt moduli)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from labframe import columns as C
from microrheo.plots import crossovers, plot_moduli, plot_msd
from microrheo.synthetic import moduli_kelvin_voigt


def _log_slope(line) -> float:
    x, y = (np.asarray(v, float) for v in line.get_data())
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


@pytest.fixture
def msd_tables():
    lag = np.geomspace(0.01, 1.0, 15)
    rng = np.random.default_rng(3)
    # a Kelvin-Voigt-like MSD: diffusive at short lags, a plateau at long ones
    ens = 0.01 * (1 - np.exp(-lag / 0.1))
    pp = pd.concat(
        pd.DataFrame({C.PARTICLE: p, C.LAG_S: lag, C.MSD_UM2: ens * rng.lognormal(0, 0.3)})
        for p in range(7)
    )
    table = pd.DataFrame({C.LAG_S: lag, C.MSD_UM2: ens, C.MSD_SEM_UM2: 0.05 * ens})
    return table, pp


def test_msd_plot_is_log_log_with_guides_and_faint_particles_behind(msd_tables, tmp_path):
    table, pp = msd_tables
    fig = plot_msd(table, per_particle=pp, title="t")
    assert isinstance(fig, Figure)
    (ax,) = fig.axes
    assert (ax.get_xscale(), ax.get_yscale()) == ("log", "log")
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert _log_slope(lines["slope 1 (free diffusion)"]) == pytest.approx(1.0, abs=1e-9)
    assert _log_slope(lines["slope 0 (elastic plateau)"]) == pytest.approx(0.0, abs=1e-9)
    singles = [ln for ln in ax.get_lines() if ln.get_color() == "0.55"]
    assert len(singles) == 7
    ens_z = max(c.get_zorder() for c in ax.containers[0].get_children())
    assert all(ln.get_alpha() <= 0.5 and ln.get_zorder() < ens_z for ln in singles)
    # with a path, the PNG is written and its path returned (the command layer's use)
    p = plot_msd(table, tmp_path / "m.png", per_particle=pp)
    assert p.read_bytes()[:4] == b"\x89PNG"


def test_msd_fit_label_carries_uncertainties(msd_tables):
    from microrheo.msd import PowerLawFit

    fit = PowerLawFit(A_um2_per_s_n=0.05, n=0.512, A_stderr_um2_per_s_n=0.004, n_stderr=0.031,
                      lag_range_s=(0.01, 0.1), n_points=6)  # fmt: skip
    fig = plot_msd(msd_tables[0], fit=fit)
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert any("n = 0.512 ± 0.031" in s and "A = 0.0500 ± 0.0040" in s for s in labels), labels


def test_crossover_of_kelvin_voigt_moduli_is_G_over_eta():
    # G' = G, G'' = eta w: they cross at w = G / eta exactly, and the log-log interpolation of a
    # straight line in log-log is exact, so only float round-off remains
    w = np.geomspace(0.1, 1000, 37)
    G, eta = 0.8, 0.02
    gp, gpp = moduli_kelvin_voigt(w, G_Pa=G, viscosity_Pa_s=eta)
    mod = pd.DataFrame({C.OMEGA_RAD_S: w, C.G_STORAGE_PA: gp, C.G_LOSS_PA: gpp})
    assert crossovers(mod) == pytest.approx([G / eta], rel=1e-9)
    # a purely elastic solid never crosses
    assert crossovers(mod.assign(**{C.G_LOSS_PA: 1e-3 * w / w.max()})) == []


def test_moduli_plot_marks_crossover_and_draws_bands(tmp_path):
    w = np.geomspace(0.1, 1000, 37)
    gp, gpp = moduli_kelvin_voigt(w, G_Pa=0.8, viscosity_Pa_s=0.02)
    mod = pd.DataFrame({C.OMEGA_RAD_S: w, C.G_STORAGE_PA: gp, C.G_LOSS_PA: gpp,
                        C.G_STORAGE_LOW_PA: 0.8 * gp, C.G_STORAGE_HIGH_PA: 1.2 * gp,
                        C.G_LOSS_LOW_PA: 0.8 * gpp, C.G_LOSS_HIGH_PA: 1.2 * gpp})  # fmt: skip
    summary = {"band_level": 0.95, "plateau_G_storage_Pa": 0.8, "plateau_G_storage_stderr_Pa": 0.05,
               "viscosity_Pa_s": None}  # fmt: skip
    fig = plot_moduli(mod, summary=summary)
    (ax,) = fig.axes
    assert (ax.get_xscale(), ax.get_yscale()) == ("log", "log")
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert "crossover G' = G'': ω = 40 rad/s" in labels
    assert "G' 95 % bootstrap band" in labels
    assert "plateau G' = 0.800 ± 0.050 Pa" in labels
    (cross,) = [ln for ln in ax.get_lines() if ln.get_label().startswith("crossover")]
    assert cross.get_xdata()[0] == pytest.approx(40.0, rel=1e-9)
    assert len(ax.collections) == 2  # the two bands
