"""The lab table reader (labframe.tables) on the files labs really have (acceptance round)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from labframe.errors import InputError
from labframe.tables import read_csv_table


def _euro(df: pd.DataFrame) -> str:
    """The same table as a German/French Excel 'CSV (semicolon)' export: ; and decimal comma."""
    return df.to_csv(index=False, sep=";", decimal=",")


def test_reader_takes_semicolon_decimal_comma_bom_and_tab(tmp_path):
    df = pd.DataFrame({"H_kA_per_m": [0.0, 15.25, -3.5e-3], "M_emu_per_g": [0.017, 5.97, 1.5e2]})
    euro = tmp_path / "euro.csv"
    euro.write_text(_euro(df), encoding="utf-8")
    bom = tmp_path / "bom.csv"
    bom.write_bytes(b"\xef\xbb\xbf" + df.to_csv(index=False).encode())
    tab = tmp_path / "tab.tsv"
    tab.write_text(df.to_csv(index=False, sep="\t"))
    semi_point = tmp_path / "semi.csv"
    semi_point.write_text(df.to_csv(index=False, sep=";"))
    for p in (euro, bom, tab, semi_point):
        got = read_csv_table(p)
        assert list(got.columns) == ["H_kA_per_m", "M_emu_per_g"], p.name
        np.testing.assert_allclose(got.to_numpy(float), df.to_numpy(float), err_msg=p.name)


def test_reader_errors_name_the_problem(tmp_path):
    with pytest.raises(InputError, match="is a directory"):
        read_csv_table(tmp_path, key="TRACKS")
    hdr = tmp_path / "hdr.csv"
    hdr.write_text("frame,particle,t_s,x_um,y_um\n")
    with pytest.raises(InputError, match="header only"):
        read_csv_table(hdr)
    tif = tmp_path / "stack.csv"
    tif.write_bytes(b"II*\x00" + bytes(100))
    with pytest.raises(InputError, match="binary file"):
        read_csv_table(tif)
