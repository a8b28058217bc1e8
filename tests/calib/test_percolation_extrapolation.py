"""Issue 11 point 9: the percolation inversion (c from G') flags extrapolations outside the
fitted range (warning + ``extrapolated: true``) and refuses them beyond 10 x that range."""

from __future__ import annotations

import json

from calib.cli import main as calib_main


def test_percolation_inversion_flags_and_refuses_extrapolation(calib_inputs, tmp_path, capsys):
    perc_file = calib_inputs / "perc.csv"
    # G' of the table spans ~0.4-500 Pa
    out = tmp_path / "in"
    assert calib_main(["percolation", str(perc_file), "-o", str(out), "--invert-G-storage-Pa",
                       "50", "1500"]) == 0  # fmt: skip
    inv = json.loads((out / "result.json").read_text())["details"]["inverse"]
    assert inv[0]["extrapolated"] is False
    assert inv[0]["extrapolation_factor_rel"] == 1.0
    assert inv[1]["extrapolated"] is True
    assert 1.0 < inv[1]["extrapolation_factor_rel"] < 10.0
    res = json.loads((out / "result.json").read_text())
    assert any("extrapolation" in w for w in res["warnings"])
    # 1e6 Pa: three decades beyond the data (the 2693 wt%): refused, nothing written
    bad = tmp_path / "bad"
    rc = calib_main(["percolation", str(perc_file), "-o", str(bad), "--invert-G-storage-Pa", "1e6"])
    err = capsys.readouterr().err
    assert rc == 2
    assert "outside the fitted range" in err
    assert not bad.exists()
