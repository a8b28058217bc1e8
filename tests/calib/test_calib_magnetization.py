"""Magnetization curves: units, branches, hysteresis, Langevin recovery (synthetic oracles)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from calib.cli import main as calib_main
from calib.magnetization import (
    LangevinFit,
    analyze_magnetization,
    fit_langevin,
    langevin,
    read_magnetization,
    split_branches,
)
from calib.synthetic import vsm_curve
from labframe.constants import K_B_J_PER_K, MU0_T_M_PER_A
from labframe.errors import InputError

MS, MU = 20.0, 2.0e-19  # A m^2/kg; A m^2 (an ~8 nm magnetite core: 2e-19 A m^2)


def test_langevin_function_series_and_limits():
    x = np.array([1e-6, 1e-4, 0.5, 3.0, 50.0, 1e4])
    # reference: three-term series below 0.01 (error < x^7), closed form above
    ref = np.array(
        [v / 3 - v**3 / 45 + 2 * v**5 / 945 if v < 1e-2 else 1 / np.tanh(v) - 1 / v for v in x]
    )
    np.testing.assert_allclose(langevin(x), ref, rtol=1e-10)
    np.testing.assert_allclose(langevin(-x), -ref, rtol=1e-10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_langevin_recovers_Ms_and_moment_within_2_percent(tmp_path, seed):
    # realistic VSM noise: 0.5 % of Ms per point, 0 -> 900 kA/m -> 0 as in SI Fig. S1b
    df = vsm_curve(Ms_Am2_per_kg=MS, core_moment_Am2=MU, noise_sd_Am2_per_kg=0.1, seed=seed)
    p = tmp_path / "vsm.csv"
    df.to_csv(p, index=False)
    an = analyze_magnetization(p, temperature_K=295.0)
    assert an.fit.Ms_Am2_per_kg == pytest.approx(MS, rel=0.02)
    assert an.fit.core_moment_Am2 == pytest.approx(MU, rel=0.02)
    # the standard errors are honest: truth within 4 sigma
    assert abs(an.fit.Ms_Am2_per_kg - MS) < 4 * an.fit.Ms_stderr_Am2_per_kg
    assert abs(an.fit.core_moment_Am2 - MU) < 4 * an.fit.core_moment_stderr_Am2
    assert an.hysteresis.superparamagnetic is True
    # model-free noise estimate close to the 0.1 truth (119 points: +-15 %)
    assert an.hysteresis.noise_sd_Am2_per_kg == pytest.approx(0.1, rel=0.2)
    assert an.warnings == ()


def test_linear_term_recovered():
    df = vsm_curve(
        Ms_Am2_per_kg=MS, core_moment_Am2=MU, chi_m3_per_kg=2e-6, noise_sd_Am2_per_kg=0.02, seed=3
    )
    H = df["H_kA_per_m"].to_numpy() * 1e3
    f = fit_langevin(H, df["M_Am2_per_kg"].to_numpy(), temperature_K=295.0, linear_term=True)
    assert f.chi_m3_per_kg == pytest.approx(2e-6, rel=0.05)
    assert f.Ms_Am2_per_kg == pytest.approx(MS, rel=0.02)
    f0 = fit_langevin(H, df["M_Am2_per_kg"].to_numpy(), temperature_K=295.0)
    assert f0.residual_rms_Am2_per_kg > 3 * f.residual_rms_Am2_per_kg


def test_units_emu_per_g_oersted_and_mT_give_the_same_fit(tmp_path):
    df = vsm_curve(Ms_Am2_per_kg=MS, core_moment_Am2=MU, noise_sd_Am2_per_kg=0.05, seed=5)
    H = df["H_kA_per_m"].to_numpy() * 1e3
    ref = fit_langevin(H, df["M_Am2_per_kg"].to_numpy(), temperature_K=295.0)
    variants = {
        "emu_Oe.csv": pd.DataFrame(
            {"H_Oe": H * 4 * np.pi / 1e3, "M_emu_per_g": df["M_Am2_per_kg"]}
        ),
        "mT.tsv": pd.DataFrame(
            {"B_mT": H * MU0_T_M_PER_A * 1e3, "M_Am2_per_kg": df["M_Am2_per_kg"]}
        ),
        "A.csv": pd.DataFrame({"H_A_per_m": H, "M_Am2_per_kg": df["M_Am2_per_kg"]}),
    }
    for name, d in variants.items():
        p = tmp_path / name
        d.to_csv(p, index=False, sep="\t" if name.endswith("tsv") else ",")
        an = analyze_magnetization(p, temperature_K=295.0)
        assert an.fit.Ms_Am2_per_kg == pytest.approx(ref.Ms_Am2_per_kg, rel=1e-8), name
        assert an.fit.core_moment_Am2 == pytest.approx(ref.core_moment_Am2, rel=1e-7), name


def test_bare_columns_need_units(tmp_path):
    p = tmp_path / "bare.csv"
    pd.DataFrame({"H": [0.0, 100, 200, 300], "M": [0.0, 5, 8, 9]}).to_csv(p, index=False)
    with pytest.raises(InputError, match="no unit"):
        read_magnetization(p)
    d = read_magnetization(p, field_unit="kA/m", magnetization_unit="emu/g")
    np.testing.assert_allclose(d.H_A_per_m, [0, 1e5, 2e5, 3e5])
    with pytest.raises(InputError, match="unknown field unit"):
        read_magnetization(p, field_unit="G", magnetization_unit="emu/g")


def test_unknown_column_units_are_an_error(tmp_path):
    p = tmp_path / "x.csv"
    pd.DataFrame({"H_Gauss": [0.0, 1, 2], "M_Am2_per_kg": [0.0, 1, 2]}).to_csv(p, index=False)
    with pytest.raises(InputError, match="no field column"):
        read_magnetization(p)


def test_duplicated_and_non_monotonic_fields_are_errors():
    with pytest.raises(InputError, match="duplicated field value"):
        split_branches(np.array([0.0, 1, 2, 2, 3]))
    with pytest.raises(InputError, match="non-monotonic"):
        split_branches(np.array([0.0, 1, 2, 1.5, 3, 4, 5]))
    b, d = split_branches(np.array([0.0, 1, 2, 3, 2, 1, 0, -1, -2]))
    assert d == ("up", "down")
    np.testing.assert_array_equal(b, [0, 0, 0, 0, 1, 1, 1, 1, 1])


def test_hysteresis_detected_when_branches_differ():
    # a loop offset 5x the noise on the down branch must be flagged
    df = vsm_curve(
        Ms_Am2_per_kg=MS,
        core_moment_Am2=MU,
        noise_sd_Am2_per_kg=0.05,
        loop_offset_Am2_per_kg=0.5,
        seed=7,
    )
    d = df.rename(columns={"H_kA_per_m": "H_kA_per_m"})
    from calib.magnetization import MagnetizationData

    H = d["H_kA_per_m"].to_numpy() * 1e3
    b, dirs = split_branches(H)
    an = analyze_magnetization(MagnetizationData(H, d["M_Am2_per_kg"].to_numpy(), b, dirs))
    assert an.hysteresis.superparamagnetic is False
    assert an.hysteresis.max_gap_Am2_per_kg == pytest.approx(0.5, rel=0.3)
    assert any("hysteresis" in w for w in an.warnings)


def test_one_branch_says_hysteresis_not_checked():
    df = vsm_curve(Ms_Am2_per_kg=MS, core_moment_Am2=MU, n_per_branch=40, seed=1)
    up = df.iloc[:40]
    H = up["H_kA_per_m"].to_numpy() * 1e3
    b, dirs = split_branches(H)
    from calib.magnetization import MagnetizationData

    an = analyze_magnetization(MagnetizationData(H, up["M_Am2_per_kg"].to_numpy(), b, dirs))
    assert an.hysteresis.superparamagnetic is None
    assert any("not checked" in w for w in an.warnings)


def test_too_few_points_is_an_error():
    with pytest.raises(InputError, match="cannot determine"):
        fit_langevin(np.array([0.0, 1e5]), np.array([0.0, 10.0]), temperature_K=295.0)


def test_callable_fit_interpolant_and_round_trip():
    df = vsm_curve(Ms_Am2_per_kg=MS, core_moment_Am2=MU, noise_sd_Am2_per_kg=0.02, seed=9)
    H = df["H_kA_per_m"].to_numpy() * 1e3
    b, dirs = split_branches(H)
    from calib.magnetization import MagnetizationData

    an = analyze_magnetization(MagnetizationData(H, df["M_Am2_per_kg"].to_numpy(), b, dirs))
    a_true = MU * MU0_T_M_PER_A / (K_B_J_PER_K * 295.0)
    h = np.array([1e3, 2.6e4, 3e5, 2e6])  # the last one beyond the measured range
    truth = MS * langevin(a_true * h)
    np.testing.assert_allclose(an.fit(h), truth, rtol=0.02)
    interp = an.interpolant()
    np.testing.assert_allclose(interp(h[1:]), truth[1:], rtol=0.02)
    g = LangevinFit.from_dict(an.fit.to_dict())
    np.testing.assert_allclose(g(h), an.fit(h), rtol=1e-12)
    m1, s1 = g.magnetization_at(h)
    m2, s2 = an.fit.magnetization_at(h)
    np.testing.assert_allclose(s1, s2, rtol=1e-9)
    assert np.all(s1 > 0)


def test_full_loop_in_oersted_and_emu(tmp_path):
    # 0 -> +900 -> -900 -> +900 kA/m, coarse 30 kA/m steps, exported in Oe and emu/g
    a = MU * MU0_T_M_PER_A / (K_B_J_PER_K * 295.0)
    H = np.concatenate(
        [np.linspace(0, 9e5, 30), np.linspace(9e5, -9e5, 60)[1:], np.linspace(-9e5, 9e5, 60)[1:]]
    )
    M = MS * langevin(a * H) + np.random.default_rng(0).normal(0, 0.05, H.size)
    p = tmp_path / "loop.csv"
    pd.DataFrame({"H_Oe": H * 4 * np.pi / 1e3, "M_emu_per_g": M}).to_csv(p, index=False)
    an = analyze_magnetization(p)
    assert an.data.direction == ("up", "down", "up")
    assert an.hysteresis.superparamagnetic is True
    # robust noise estimate despite the coarse steep part: 0.05 +- 20 %
    assert an.hysteresis.noise_sd_Am2_per_kg == pytest.approx(0.05, rel=0.2)
    assert an.fit.Ms_Am2_per_kg == pytest.approx(MS, rel=0.02)
    assert an.fit.core_moment_Am2 == pytest.approx(MU, rel=0.02)


# ------------------------------------------------ from the acceptance (QA) round


def _euro(df: pd.DataFrame) -> str:
    """The same table as a German/French Excel 'CSV (semicolon)' export: ; and decimal comma."""
    return df.to_csv(index=False, sep=";", decimal=",")


def test_calib_magnetization_on_a_european_export_equals_the_plain_csv(tmp_path, capsys):
    df = vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1)
    df = df.rename(columns={"M_Am2_per_kg": "M_emu_per_g"})
    (tmp_path / "plain.csv").write_text(df.to_csv(index=False))
    (tmp_path / "euro.csv").write_text(_euro(df))
    assert (
        calib_main(["magnetization", str(tmp_path / "plain.csv"), "-o", str(tmp_path / "a")]) == 0
    )
    assert calib_main(["magnetization", str(tmp_path / "euro.csv"), "-o", str(tmp_path / "b")]) == 0
    a = json.loads((tmp_path / "a" / "result.json").read_text())
    b = json.loads((tmp_path / "b" / "result.json").read_text())
    # same numbers parsed -> the same deterministic fit, to rounding of the CSV text
    assert b["saturation_magnetization"]["value"] == pytest.approx(
        a["saturation_magnetization"]["value"], rel=1e-9
    )
    assert 19.9 < a["saturation_magnetization"]["value"] < 20.1  # 1 emu/g = 1 A m^2/kg


def test_magnetization_at_25_K_warns_about_celsius(tmp_path):
    from calib.magnetization import analyze_magnetization

    df = vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, noise_sd_Am2_per_kg=0.05, seed=1)
    p = tmp_path / "vsm.csv"
    df.to_csv(p, index=False)
    res = analyze_magnetization(p, temperature_K=25.0)
    assert any("Celsius" in w for w in res.warnings)


def test_vsm_total_moment_column_gets_a_mass_hint(tmp_path, capsys):
    df = vsm_curve(Ms_Am2_per_kg=20, core_moment_Am2=2e-19, seed=1)
    df.rename(columns={"M_Am2_per_kg": "M_emu"}).to_csv(tmp_path / "v.csv", index=False)
    assert calib_main(["magnetization", str(tmp_path / "v.csv"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "total moment" in err
    assert "mass" in err
