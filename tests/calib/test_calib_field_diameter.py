"""Field maps (centre field, homogeneity, separation calibration) and bead diameter from chains."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from calib.diameter import bead_diameter_from_chains
from calib.field import analyze_field_scan, separation_calibration
from calib.synthetic import (
    chain_table,
    field_grid_scan,
    field_line_scan,
    separation_curve,
)
from labframe.errors import InputError, PlausibilityWarning


def test_line_scan_centre_and_homogeneity_noise_free():
    # B = B0 (1 + k x^2): over |x| <= 1 mm the peak-to-peak is k * 1 mm^2 exactly (x = 0 and
    # x = +-1 are on the scan grid)
    k = -2e-3
    df = field_line_scan(B0_mT=216.4, curvature_per_mm2=k, x_mm=np.linspace(-5, 5, 41))
    r = analyze_field_scan(df, region_mm=2.0)
    assert r.center_field_mT == pytest.approx(216.4, rel=1e-12)
    assert r.homogeneity_ppm == pytest.approx(abs(k) * 1e6, rel=1e-9)
    assert r.homogeneity_fit_ppm == pytest.approx(abs(k) * 1e6, rel=1e-9)
    assert r.n_in_region == 9


def test_line_scan_with_noise_has_honest_errors():
    rng_seeds = range(30)
    z = []
    for s in rng_seeds:
        df = field_line_scan(
            B0_mT=100.0, curvature_per_mm2=-1e-3, x_mm=np.linspace(-3, 3, 61), noise_mT=0.01, seed=s
        )
        r = analyze_field_scan(df, region_mm=2.0)
        z.append((r.center_field_mT - 100.0) / r.center_field_stderr_mT)
    # standardized errors of the centre field: sd ~ 1 (30 repeats: +-0.13)
    assert np.std(z) == pytest.approx(1.0, abs=0.35)


def test_grid_scan_area_region():
    g = np.linspace(-2, 2, 17)
    df = field_grid_scan(B0_mT=50.0, kx_per_mm2=-1e-3, ky_per_mm2=5e-4, x_mm=g, y_mm=g)
    # SI: "central 2 mm^2" -> square of side sqrt(2); peak-to-peak of measured points inside
    r = analyze_field_scan(df, region_mm2=2.0)
    inside = df[(df.x_mm.abs() <= np.sqrt(2) / 2) & (df.y_mm.abs() <= np.sqrt(2) / 2)]
    expect = (inside.B_mT.max() - inside.B_mT.min()) / 50.0 * 1e6
    assert r.homogeneity_ppm == pytest.approx(expect, rel=1e-9)
    # the fitted quadratic over the whole square: (1e-3 + 5e-4) * (sqrt(2)/2)^2
    assert r.homogeneity_fit_ppm == pytest.approx(1.5e-3 * 0.5 * 1e6, rel=1e-6)
    assert r.center_field_mT == pytest.approx(50.0, rel=1e-12)


def test_field_bad_inputs():
    df = field_line_scan(B0_mT=100.0, curvature_per_mm2=-1e-3, x_mm=np.linspace(-3, 3, 7))
    with pytest.raises(InputError, match="points inside the region"):
        analyze_field_scan(df, region_mm=0.5)
    with pytest.raises(InputError, match="exactly one"):
        analyze_field_scan(df)
    with pytest.raises(InputError, match="outside the scan"):
        analyze_field_scan(df, region_mm=2.0, center_mm=(10.0, 0.0))
    dup = pd.concat([df, df.iloc[:1]])
    with pytest.raises(InputError, match="duplicated"):
        analyze_field_scan(dup, region_mm=4.0)


def test_separation_calibration_interpolates_and_inverts():
    s = np.linspace(0, 30, 16)
    cal = separation_calibration(separation_curve(separation_mm=s))
    fine = np.array([3.3, 11.7, 25.0])
    truth = 101.0 / (1 + (fine / 8.0) ** 2) ** 1.5
    # PCHIP through 2 mm samples of a smooth curve: < 1 % interpolation error
    np.testing.assert_allclose(cal.field_at(fine), truth, rtol=0.01)
    np.testing.assert_allclose(cal.separation_for(cal.field_at(fine)), fine, rtol=1e-6)
    with pytest.raises(InputError, match="outside the calibrated range"):
        cal.field_at(40.0)
    with pytest.raises(InputError, match="duplicated"):
        separation_calibration(
            pd.DataFrame({"separation_mm": [0, 1, 1, 2.0], "B_mT": [9, 8, 7, 6.0]})
        )


def test_diameter_matches_naive_mean_and_truth():
    df = chain_table(bead_diameter_um=1.48, bead_sd_um=0.13, n_chains=20, seed=4)
    r = bead_diameter_from_chains(df)
    per = df.length_um / df.n_beads
    assert r.diameter_um == pytest.approx(per.mean(), rel=1e-12)
    assert r.stderr_um == pytest.approx(per.std(ddof=1) / np.sqrt(20), rel=1e-12)
    # truth within 4 standard errors
    assert abs(r.diameter_um - 1.48) < 4 * r.stderr_um
    cc = df.assign(length_um=df.length_um * (df.n_beads - 1) / df.n_beads)
    r2 = bead_diameter_from_chains(cc, convention="center-to-center")
    assert r2.diameter_um == pytest.approx(r.diameter_um, rel=1e-12)


def test_diameter_bad_inputs():
    with pytest.raises(InputError, match="bead count"):
        bead_diameter_from_chains(pd.DataFrame({"length_um": [10.0, 12], "n_beads": [7.5, 8]}))
    with pytest.raises(InputError, match="length"):
        bead_diameter_from_chains(pd.DataFrame({"length_um": [10.0, -1], "n_beads": [7, 8]}))
    with pytest.raises(InputError, match="n_beads"):
        bead_diameter_from_chains(pd.DataFrame({"length_um": [10.0, 12]}))
    r = bead_diameter_from_chains(pd.DataFrame({"length_um": [10.0, 12, 11], "n_beads": [7, 8, 7]}))
    assert any("only 3 chains" in w for w in r.warnings)


def test_diameter_uses_counted_chains_only():
    df = chain_table(bead_diameter_um=1.48, bead_sd_um=0.05, n_chains=12, seed=2)
    df["n_beads_counted"] = [True] * 10 + [False] * 2
    df.loc[10:, "n_beads"] = (df.loc[10:, "length_um"] / 2.0).round()  # assumed d = 2 um
    r = bead_diameter_from_chains(df)
    assert r.n_chains == 10
    assert r.diameter_um == pytest.approx((df.length_um / df.n_beads)[:10].mean(), rel=1e-12)
    assert any("left out" in w for w in r.warnings)
    df["n_beads_counted"] = False
    with pytest.raises(InputError, match="counted"):
        bead_diameter_from_chains(df)


# ------------------------------------------------ from the acceptance (QA) round


def test_field_region_given_for_a_separation_curve_is_said_to_be_ignored(tmp_path):
    from calib.steps import run_field
    from calib.synthetic import separation_curve

    separation_curve(separation_mm=np.linspace(0, 30, 16), seed=6).to_csv(
        tmp_path / "sep.csv", index=False
    )
    with pytest.warns(PlausibilityWarning, match="ignored"):
        res = run_field(tmp_path / "sep.csv", tmp_path / "o", region_mm=2.0)
    assert any("ignored" in w for w in res["warnings"])
