"""Reading the CSV tables users bring: lab exports as they really come.

One reader for every command that takes a table (tracks, MSDs, VSM curves, rheometer tables,
field scans, chain tables, contours): comma, semicolon, tab or whitespace delimited; the decimal
comma of European spreadsheet exports (with ``;`` or tab as delimiter); a UTF-8 byte-order mark
(Excel "CSV UTF-8") or a Windows-1252 file; ``#`` comment lines. Anything else becomes an
:class:`~labframe.errors.InputError` that names the file.
"""

from __future__ import annotations

import io
import os
import re
from pathlib import Path

import pandas as pd

from labframe.errors import InputError

__all__ = ["read_csv_table"]

_COMMA_DECIMAL = re.compile(r"^\s*[-+]?\d+,\d+([eE][-+]?\d+)?\s*$")
_POINT_DECIMAL = re.compile(r"^\s*[-+]?\d*\.\d+([eE][-+]?\d+)?\s*$")


_QUOTED = re.compile(r'"[^"]*"')


def _delimiter(header: str) -> str:
    """The delimiter of a header row; separators inside double quotes do not count."""
    bare = _QUOTED.sub("", header)
    for sep in ("\t", ",", ";"):
        if sep in bare:
            return sep
    return r"\s+" if bare.strip() and len(header.split()) > 1 else ","


def _decimal(lines: list[str], sep: str) -> str:
    """``','`` when the data use a decimal comma (only possible with ``;`` or tab delimiters)."""
    if sep not in (";", "\t"):
        return "."
    n_comma = n_point = 0
    for ln in lines[1:200]:
        for cell in ln.split(sep):
            if _COMMA_DECIMAL.match(cell):
                n_comma += 1
            elif _POINT_DECIMAL.match(cell):
                n_point += 1
    return "," if n_comma > n_point else "."


def read_csv_table(
    path: str | os.PathLike,
    *,
    what: str = "table",
    key: str | None = None,
) -> pd.DataFrame:
    """Read a delimited text table into a DataFrame (column names stripped).

    Parameters
    ----------
    path : path
        The file.
    what : str
        What the file should be, for messages (e.g. ``"tracks table"``).
    key : str, optional
        The argument the file came from (e.g. ``"TRACKS"``), named in messages.

    Raises
    ------
    InputError
        Missing file, a directory, unreadable or unparsable text, no header, no data rows.
    """
    p = Path(path)
    expected = f"a {what} (CSV: comma, semicolon or tab delimited)"
    if p.is_dir():
        raise InputError("is a directory, not a file", file=p, key=key, expected=expected)
    if not p.is_file():
        raise InputError("file not found", file=p, key=key, expected=expected)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", file=p, key=key) from None
    if b"\x00" in raw[:4096]:
        raise InputError("binary file, not a text table", file=p, key=key, expected=expected)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        text = raw.decode("cp1252", errors="replace")
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError("empty file (no header row)", file=p, key=key, expected=expected)
    sep = _delimiter(lines[0])
    decimal = _decimal(lines, sep)
    try:
        df = pd.read_csv(
            io.StringIO("\n".join(lines)),
            sep=sep,
            decimal=decimal,
            engine="python" if len(sep) > 1 else "c",
        )
    except (pd.errors.ParserError, pd.errors.EmptyDataError, ValueError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"cannot parse: {msg}", file=p, key=key, expected=expected) from None
    df.columns = [str(c).strip() for c in df.columns]
    if len(df) == 0:
        raise InputError(
            f"header only, no data rows (columns {list(df.columns)})",
            file=p,
            key=key,
            expected=f"a {what} with data rows",
        )
    return df
