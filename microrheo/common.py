"""Shared infrastructure for the three packages: errors, atomic outputs, records, the CLI frame.

Every command of ``microrheo``, ``calib`` and ``chainshape`` follows the same conventions:

* bad input raises :class:`InputError`, which names the file, the field and what was expected;
  the CLI prints it as one line on stderr and exits with code 2;
* outputs are written into a hidden staging folder inside the output directory and moved into
  place only when the whole command succeeded (:func:`staged_output`), so a failed run leaves
  nothing partial behind;
* every command writes ``record.json`` (inputs with SHA-256, parameters, software versions,
  date, results) next to its outputs (:func:`build_record`).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import hashlib
import importlib
import importlib.metadata
import json
import math
import os
import shutil
import sys
import tempfile
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: Boltzmann constant, J/K (exact, SI 2019).
K_B_J_PER_K = 1.380649e-23
#: Vacuum permeability, T m / A (CODATA 2018).
MU0_T_M_PER_A = 1.25663706212e-6

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130

__all__ = [
    "K_B_J_PER_K",
    "MU0_T_M_PER_A",
    "InputError",
    "PlausibilityWarning",
    "atomic_write_bytes",
    "atomic_write_csv",
    "atomic_write_json",
    "atomic_write_text",
    "build_record",
    "check_finite_columns",
    "check_range",
    "file_sha256",
    "json_dumps",
    "run_cli",
    "software_versions",
    "staged_output",
    "subcommand_group",
    "toolkit_version",
]


class InputError(ValueError):
    """Bad user input: names the file, the field and what was expected.

    Parameters
    ----------
    message : str
        What is wrong, in plain words.
    file : str or Path, optional
        The file (or directory) the bad value came from.
    field : str, optional
        The column, key, option or parameter that is wrong.
    expected : str, optional
        What would have been accepted.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | os.PathLike | None = None,
        field: str | None = None,
        expected: str | None = None,
    ):
        self.message = message
        self.file = None if file is None else str(file)
        self.field = field
        self.expected = expected
        super().__init__(self._compose())

    def _compose(self) -> str:
        parts = []
        if self.file:
            parts.append(f"{self.file}:")
        if self.field:
            parts.append(f"field '{self.field}':")
        parts.append(self.message)
        text = " ".join(parts)
        if self.expected:
            text += f" (expected {self.expected})"
        return text


class PlausibilityWarning(UserWarning):
    """A number was computed but is outside the physically plausible range for these systems."""


def check_range(
    name: str,
    value: float,
    low: float,
    high: float,
    unit: str,
    *,
    file: str | os.PathLike | None = None,
) -> float:
    """Raise :class:`InputError` unless ``low <= value <= high`` and finite; return float(value)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(
            f"not a number: {value!r}", file=file, field=name, expected=f"a number in {unit}"
        ) from None
    if not math.isfinite(v) or v < low or v > high:
        raise InputError(
            f"value {value!r} {unit} is outside the physical range",
            file=file,
            field=name,
            expected=f"{low:g} <= {name} <= {high:g} {unit}",
        )
    return v


def check_finite_columns(df, columns: Iterable[str], *, file: str | os.PathLike | None = None):
    """Raise :class:`InputError` if a column is missing, non-numeric or holds NaN/inf."""
    import pandas as pd

    for col in columns:
        if col not in df.columns:
            raise InputError(
                "column missing", file=file, field=col, expected=f"columns {list(columns)}"
            )
        values = pd.to_numeric(df[col], errors="coerce")
        bad = ~np.isfinite(values.to_numpy(dtype=float))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            value = df[col].iloc[row]
            value = value.item() if isinstance(value, np.generic) else value
            raise InputError(
                f"non-numeric or NaN value {value!r} in data row {row + 1}",
                file=file,
                field=col,
                expected="finite numbers",
            )


# --------------------------------------------------------------------------- JSON, hashes


def _json_default(obj: Any):
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return _clean_float(float(obj))
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (_dt.datetime, _dt.date)):
        return obj.isoformat()
    if hasattr(obj, "to_dict"):
        return _clean(obj.to_dict())
    raise TypeError(f"cannot serialise {type(obj).__name__} to JSON")


def _clean_float(x: float):
    return x if math.isfinite(x) else None


def _clean(obj: Any):
    """Replace NaN/inf by None recursively (JSON has no NaN)."""
    if isinstance(obj, float):
        return _clean_float(obj)
    if isinstance(obj, np.floating):
        return _clean_float(float(obj))
    if isinstance(obj, Mapping):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


def json_dumps(obj: Any) -> str:
    """Serialise to strict JSON (NaN and inf become null; numpy types become Python types)."""
    return json.dumps(_clean(obj), default=_json_default, indent=2, allow_nan=False) + "\n"


def file_sha256(path: str | os.PathLike, *, chunk_bytes: int = 1 << 20) -> str:
    """SHA-256 hex digest of a file, read in chunks; of a directory, of its sorted files."""
    p = Path(path)
    h = hashlib.sha256()
    files = sorted(q for q in p.rglob("*") if q.is_file()) if p.is_dir() else [p]
    for f in files:
        if p.is_dir():
            h.update(str(f.relative_to(p)).encode())
        with open(f, "rb") as fh:
            while block := fh.read(chunk_bytes):
                h.update(block)
    return h.hexdigest()


# --------------------------------------------------------------------------- atomic outputs


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_current_umask())  # mkstemp makes 0600; outputs are for sharing
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write text (UTF-8) atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    """Write strict JSON atomically (see :func:`json_dumps`)."""
    return atomic_write_text(path, json_dumps(obj))


def atomic_write_csv(path: str | os.PathLike, df, **to_csv_kwargs) -> Path:
    """Write a DataFrame as CSV atomically (no index unless asked)."""
    to_csv_kwargs.setdefault("index", False)
    return atomic_write_text(path, df.to_csv(**to_csv_kwargs))


@contextlib.contextmanager
def staged_output(out_dir: str | os.PathLike) -> Iterator[Path]:
    """Stage a command's outputs and publish them only if the block succeeds.

    Yields a hidden staging folder inside ``out_dir``. Write every output there. On normal exit
    each staged file is moved into ``out_dir`` with an atomic rename; on any exception the staging
    folder is removed and ``out_dir`` keeps exactly what it held before (it is removed again if
    this call created it and it is empty).

    Examples
    --------
    >>> with staged_output(tmp_path / "out") as stage:           # doctest: +SKIP
    ...     (stage / "tracks.csv").write_text("frame,particle\\n")
    """
    out = Path(out_dir)
    created = not out.exists()
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a directory", file=out, expected="an output folder")
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".staging-", dir=out))
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        if created:
            with contextlib.suppress(OSError):
                out.rmdir()
        raise
    for src in sorted(stage.rglob("*")):
        rel = src.relative_to(stage)
        dst = out / rel
        if src.is_dir():
            dst.mkdir(parents=True, exist_ok=True)
        else:
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
    shutil.rmtree(stage, ignore_errors=True)


# --------------------------------------------------------------------------- records


def toolkit_version() -> str:
    """Version of the installed toolkit distribution (``0+unknown`` when not installed)."""
    try:
        return importlib.metadata.version("softgel-toolkit")
    except importlib.metadata.PackageNotFoundError:
        return "0+unknown"


def software_versions() -> dict[str, str]:
    """Versions of Python, the toolkit and the scientific libraries it computes with."""
    out = {"python": sys.version.split()[0], "softgel-toolkit": toolkit_version()}
    for dist in (
        "numpy",
        "scipy",
        "pandas",
        "trackpy",
        "scikit-image",
        "tifffile",
        "numba",
        "matplotlib",
        "h5py",
    ):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


def build_record(
    command: str,
    *,
    inputs: Mapping[str, str | os.PathLike] | None = None,
    parameters: Mapping[str, Any] | None = None,
    results: Mapping[str, Any] | None = None,
    warnings_list: Sequence[str] | None = None,
) -> dict[str, Any]:
    """The machine-readable record a command writes as ``record.json``.

    Parameters
    ----------
    command : str
        The command, e.g. ``"microrheo track"``.
    inputs : mapping of name -> path
        Input files or folders; each is recorded with its absolute path and SHA-256.
    parameters : mapping
        Every parameter the step used, with units in the names.
    results : mapping, optional
        Headline results (small; big tables go to CSV).
    warnings_list : sequence of str, optional
        Plain-language warnings raised while computing.
    """
    rec_inputs = {}
    for name, p in (inputs or {}).items():
        path = Path(p)
        entry: dict[str, Any] = {"path": str(path.resolve())}
        if path.exists():
            entry["sha256"] = file_sha256(path)
        rec_inputs[name] = entry
    return {
        "command": command,
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "software": software_versions(),
        "inputs": rec_inputs,
        "parameters": dict(parameters or {}),
        "results": dict(results or {}),
        "warnings": list(warnings_list or []),
    }


# --------------------------------------------------------------------------- CLI frame


def subcommand_group(subparsers, name: str, *, help: str):
    """The sub-command group ``name`` (e.g. ``chainshape sim``), created on first use.

    Lets several command modules add sub-commands to one group: each calls
    ``subcommand_group(subparsers, "sim", help=...).add_parser(...)``.
    Returns the group's own subparsers action.
    """
    if name in subparsers.choices:
        return subparsers.choices[name]._toolkit_group
    parser = subparsers.add_parser(name, help=help, description=help)
    group = parser.add_subparsers(dest=f"{name}_command", metavar="COMMAND")
    parser._toolkit_group = group
    parser.set_defaults(func=lambda args, _p=parser: (_p.print_help(), EXIT_BAD_INPUT)[1])
    return group


def run_cli(
    prog: str,
    description: str,
    command_modules: Sequence[str],
    argv: Sequence[str] | None = None,
) -> int:
    """Build an argparse CLI from command modules and run it with the toolkit's error policy.

    Each module in ``command_modules`` defines ``register(subparsers)``, which adds its
    sub-commands and sets ``func`` (a callable taking the parsed namespace and returning an exit
    code or None) as the parser default. :class:`InputError` becomes a one-line message on stderr
    and exit code 2; Ctrl-C exits with 130.
    """
    parser = argparse.ArgumentParser(prog=prog, description=description)
    parser.add_argument("--version", action="version", version=f"%(prog)s {toolkit_version()}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in command_modules:
        importlib.import_module(name).register(subparsers)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    func: Callable | None = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    name = " ".join([prog, *_command_path(parser, argv)])
    from microrheo._cli_warnings import one_line_warnings

    func = one_line_warnings(name)(func)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("default")
            rc = func(args)
    except InputError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    return int(rc or 0)


def _command_path(parser: argparse.ArgumentParser, argv: Sequence[str]) -> list[str]:
    """The sub-command names that argparse followed for ``argv`` (e.g. ``["model", "fit"]``)."""
    names: list[str] = []
    tokens = [t for t in argv if not t.startswith("-")]
    while True:
        action = next(
            (a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None
        )
        token = next((t for t in tokens if action is not None and t in action.choices), None)
        if token is None:
            return names
        names.append(token)
        parser = action.choices[token]
        tokens = tokens[tokens.index(token) + 1 :]
