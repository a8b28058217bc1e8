"""``chainshape sim moduli`` (alias ``shear-modulus``): result.json with the 2D shear and area
moduli and the Poisson ratio, measured and affine; every simulation record carries them."""

from __future__ import annotations

import json
import math

import pytest

from chainshape.cli import main
from chainshape.sim import ChainSpec, SimConfig
from chainshape.sim.run import DRIFT_THRESHOLD, energy_drift, run_simulation


@pytest.mark.parametrize("command", ["moduli", "shear-modulus"])
def test_cli_moduli_writes_result_json(tmp_path, command, capsys):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"area_K": 250.0}))
    out = tmp_path / "out"
    assert main(["sim", command, str(cfg), "-o", str(out), "--nx", "15", "--ny", "15"]) == 0
    res = json.loads((out / "result.json").read_text())
    rec = json.loads((out / "record.json").read_text())
    assert rec["command"] == f"chainshape sim {command}"
    g = res["shear_modulus_2D_kT_per_L2"]
    k = res["area_modulus_2D_kT_per_L2"]
    nu = res["poisson_ratio_2D"]
    assert g["unit"] == k["unit"] == "kT/L^2"
    # the SI's G (1086.99 kT/L^2 with L = 1 um) and K = sqrt(3)/2 45 + 250; strain^2 accuracy
    assert g["value"] == pytest.approx(1086.99, rel=1e-5)
    assert k["value"] == pytest.approx(math.sqrt(3) / 2 * 45 + 250, rel=1e-5)
    assert nu["value"] == pytest.approx((k["value"] - g["value"]) / (k["value"] + g["value"]))
    assert res["area_modulus_2D_kT_per_L2_affine"]["value"] == pytest.approx(k["value"], rel=1e-5)
    assert res["G2D_E_per_L2"] == pytest.approx(g["value"])  # the old shear-modulus fields
    assert "Poisson ratio" in capsys.readouterr().out


def test_bad_config_for_moduli_exits_2_without_output(tmp_path):
    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"area_K": -3.0}))
    out = tmp_path / "out"
    assert main(["sim", "moduli", str(cfg), "-o", str(out)]) == 2
    assert not out.exists()


def test_every_run_record_carries_moduli_knobs_and_drift(tmp_path):
    cfg = SimConfig(
        nx=25,
        ny=17,
        dipole_coupling=50.0,
        area_K=100.0,
        stiff_layer_shells=2,
        chains=[ChainSpec(3, 0.0, 0.0, 0.0)],
        n_steps=400,
        energy_every=20,
        dt=5e-4,  # stiff bonds between free sites (2 shells): omega dt < 0.5
    )
    run_simulation(cfg, tmp_path / "run", progress=False, make_plots=False)
    rec = json.loads((tmp_path / "run" / "record.json").read_text())
    res = rec["results"]
    mod = res["mesh_moduli"]
    assert mod["area_modulus_2D_kT_per_L2"]["value"] == pytest.approx(
        math.sqrt(3) / 2 * 45 + 100, rel=1e-5
    )
    assert mod["poisson_ratio_2D"]["unit"] == "1"
    assert res["model_knobs"]["departs_from_SI"] == ["area_K", "stiff_layer_shells"]
    assert rec["parameters"]["area_K"] == 100.0
    drift = res["energy_drift_last20"]
    assert drift["threshold_relative_over_window"] == DRIFT_THRESHOLD
    assert drift["n_rows"] >= 3
    assert res["chain_integrity"]["n_pieces"] == 1


def test_energy_drift_of_a_known_line():
    import pandas as pd

    t = [0.1 * i for i in range(101)]
    # E = -1000 + 0.5 t: slope 0.5 E/tau over the last 20 % (t = 8 .. 10): relative change
    # 0.5 * 2 / ~995.5
    df = pd.DataFrame({"step": range(101), "time_tau": t, "E_total": [-1000 + 0.5 * x for x in t]})
    d = energy_drift(df)
    assert d["slope_E_per_tau"] == pytest.approx(0.5, rel=1e-9)
    assert d["relative_over_window"] == pytest.approx(1.0 / 995.5, rel=1e-9)
    assert d["converged"] is bool(1.0 / 995.5 < DRIFT_THRESHOLD)
