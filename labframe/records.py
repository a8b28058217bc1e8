"""Outputs that are never partial, and the record every command writes.

* :func:`staged_output` stages a command's outputs in a hidden folder inside the output
  directory and moves them into place only when the whole command succeeded (and, should one of
  those moves fail, moves back what it had moved: the folder keeps what it held);
* the ``atomic_write_*`` functions write one file through a temporary file and a rename;
* an output that cannot be written raises :class:`~labframe.errors.OutputError` naming the
  published path (``OUT/x.csv``, not the staging or temporary file) and the cause;
* :func:`build_record` builds ``record.json`` (inputs with SHA-256, parameters, software versions,
  date, results, warnings, and ``outputs``: the files the record describes, relative to its
  folder; :func:`staged_output` fills it in when the command did not).
* :func:`write_record` validates it against
  ``labframe/schemas/record.schema.json`` before writing, :func:`read_record` when reading.
* :func:`check_record_units` states and checks the rule for units in record keys: every number
  in a record has a unit suffix in its key (``_um``, ``_Pa``, ``_mT``...), sits in a quantity
  object ``{"value", "stderr", "unit"}``, names a quantity of the record, or is dimensionless
  by definition (``n_...``, ``..._rel``, :data:`DIMENSIONLESS_KEYS`).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import hashlib
import importlib.metadata
import json
import os
import re
import shutil
import sys
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from labframe.errors import InputError, OutputError
from labframe.jsonio import json_dumps
from labframe.jsonschemas import RECORD_SCHEMA, read_validated, validate_written

__all__ = [
    "atomic_write_bytes",
    "atomic_write_csv",
    "atomic_write_json",
    "atomic_write_text",
    "DIMENSIONLESS_KEYS",
    "UNIT_TOKENS",
    "build_record",
    "check_record_units",
    "file_sha256",
    "json_dumps",
    "public_path",
    "record_outputs",
    "read_record",
    "software_versions",
    "staged_output",
    "toolkit_version",
    "write_record",
]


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


def _current_umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    Raises :class:`~labframe.errors.OutputError` (naming ``path`` as the user will see it, see
    :func:`public_path`) when the file cannot be written; no temporary file is left behind.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise OutputError(public_path(path), exc) from exc
    try:
        os.fchmod(fd, 0o666 & ~_current_umask())  # mkstemp makes 0600; outputs are for sharing
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, OutputError):
            raise OutputError(public_path(path), exc) from exc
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


#: name prefix of the hidden staging folder :func:`staged_output` makes inside the output folder
STAGING_PREFIX = ".staging-"
#: name prefix of the hidden folder holding replaced files while :func:`staged_output` publishes
REPLACED_PREFIX = ".replaced-"
_TMP_NAME = re.compile(r"^\.(?P<name>.+)\.[^.]+\.tmp$")  # atomic_write_bytes' temporary files

#: errors of writing, whichever file they name (a full disk, a quota, a read-only file system)
WRITE_ERRNOS = frozenset(
    e for e in (errno.ENOSPC, getattr(errno, "EDQUOT", None), errno.EROFS, errno.EFBIG) if e
)


def public_path(path: str | os.PathLike) -> Path:
    """The path a user knows for a file written through :func:`staged_output`.

    The hidden staging folder is left out and a temporary file of the ``atomic_write_*``
    functions is named by the file it becomes.

    Examples
    --------
    >>> str(public_path("out/.staging-k2j4/sub/tracks.csv"))
    'out/sub/tracks.csv'
    >>> str(public_path("out/.tracks.csv.a8f3x.tmp"))
    'out/tracks.csv'
    """
    p = Path(os.fspath(path))
    parts = [q for q in p.parts if not q.startswith((STAGING_PREFIX, REPLACED_PREFIX))]
    if parts and (m := _TMP_NAME.match(parts[-1])):
        parts[-1] = m["name"]
    return Path(*parts) if parts else p


def _in_folder(path, folder: Path) -> bool:
    try:
        Path(os.path.abspath(os.fspath(path))).relative_to(os.path.abspath(folder))
    except (TypeError, ValueError):
        return False
    return True


def _output_error(exc: OSError, out: Path, stage: Path) -> OSError:
    """``exc`` raised inside the staging block as an OutputError when it is one of writing."""
    if isinstance(exc, OutputError):
        return exc
    names = [f for f in (exc.filename, exc.filename2) if isinstance(f, (str, os.PathLike))]
    for f in names:
        if _in_folder(f, stage):
            return OutputError(public_path(f), exc)
    if exc.errno in WRITE_ERRNOS:
        return OutputError(public_path(names[0]) if names else out, exc)
    return exc


def _missing_dirs(folder: Path) -> list[Path]:
    """``folder`` and those of its parents that do not exist yet, outermost first."""
    missing = []
    p = folder
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    return missing[::-1]


def _remove_empty(dirs: Sequence[Path]) -> None:
    for d in reversed(dirs):
        with contextlib.suppress(OSError):
            d.rmdir()


def record_outputs(record: Mapping[str, Any]) -> list[str] | None:
    """The files a record says it describes (``outputs``, or ``results.outputs``), or None.

    Paths are relative to the record's folder; absolute paths and ``..`` are dropped.
    """
    outs = record.get("outputs")
    if outs is None and isinstance(record.get("results"), Mapping):
        outs = record["results"].get("outputs")
    if not isinstance(outs, (list, tuple)):
        return None
    keep = []
    for o in outs:
        if isinstance(o, str) and o and not os.path.isabs(o) and ".." not in Path(o).parts:
            keep.append(Path(o).as_posix())
    return keep


def _list_outputs_in_record(stage: Path, files: Sequence[Path]) -> None:
    """Add ``outputs`` (the staged files) to a staged record.json that does not list them."""
    rec_p = stage / "record.json"
    if not rec_p.is_file():
        return
    try:
        rec = json.loads(rec_p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return
    if not isinstance(rec, dict) or "outputs" in rec:
        return
    rec["outputs"] = [f.relative_to(stage).as_posix() for f in files if f.is_file() and f != rec_p]
    atomic_write_json(rec_p, rec)


def _publish(stage: Path, out: Path) -> None:
    """Move every staged file into ``out``; on a failure move everything back (OutputError)."""
    files = sorted(stage.rglob("*"))
    _list_outputs_in_record(stage, files)
    moved: list[tuple[Path, Path | None]] = []  # (published file, the file it replaced)
    made: list[Path] = []
    replaced_dir: Path | None = None
    dst = out
    try:
        for src in files:
            dst = out / src.relative_to(stage)
            if src.is_dir():
                if not dst.is_dir():
                    dst.mkdir()
                    made.append(dst)
                continue
            backup = None
            if dst.is_dir() and not dst.is_symlink():
                raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(dst))
            if dst.exists() or dst.is_symlink():
                if replaced_dir is None:
                    replaced_dir = Path(tempfile.mkdtemp(prefix=REPLACED_PREFIX, dir=out))
                backup = replaced_dir / str(len(moved))
                os.replace(dst, backup)
            moved.append((dst, backup))
            os.replace(src, dst)
    except OSError as exc:
        for published, backup in reversed(moved):
            with contextlib.suppress(OSError):
                if backup is not None:
                    os.replace(backup, published)
                else:
                    os.unlink(published)
        _remove_empty(made)
        if replaced_dir is not None:
            shutil.rmtree(replaced_dir, ignore_errors=True)
        raise OutputError(public_path(dst), exc) from exc
    if replaced_dir is not None:
        shutil.rmtree(replaced_dir, ignore_errors=True)


@contextlib.contextmanager
def staged_output(out_dir: str | os.PathLike) -> Iterator[Path]:
    """Stage a command's outputs and publish them only if the block succeeds.

    Yields a hidden staging folder inside ``out_dir``. Write every output there. On normal exit
    each staged file is moved into ``out_dir`` with an atomic rename; on any exception the staging
    folder is removed and ``out_dir`` keeps exactly what it held before (it is removed again if
    this call created it and it is empty). Should a move fail while publishing (a file in the
    way is a folder, the disk is full...), the files already moved are moved back.

    A staged ``record.json`` that does not say which files it describes gets ``outputs``: the
    staged files, relative to ``out_dir``.

    Raises
    ------
    InputError
        ``out_dir`` exists and is not a folder.
    OutputError
        The folder or a file in it cannot be written (an :class:`OSError` of writing inside the
        block becomes one, naming the published path).

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     out = Path(tmp) / "out"
    ...     with staged_output(out) as stage:
    ...         _ = (stage / "tracks.csv").write_text("frame,particle\\n")
    ...         sorted(p.name for p in out.iterdir())  # only the hidden staging folder yet
    ...     sorted(p.name for p in out.iterdir())
    ['.staging-...']
    ['tracks.csv']
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a directory", file=out, expected="an output folder")
    made = _missing_dirs(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        stage = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
    except OSError as exc:
        _remove_empty(made)
        raise OutputError(out, exc) from exc
    try:
        yield stage
        _publish(stage, out)
    except BaseException as exc:
        shutil.rmtree(stage, ignore_errors=True)
        _remove_empty(made)
        if isinstance(exc, OSError):
            err = _output_error(exc, out, stage)
            if err is not exc:
                raise err from exc
        raise
    shutil.rmtree(stage, ignore_errors=True)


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
        "magpylib",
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
    outputs: Sequence[str] | None = None,
) -> dict[str, Any]:
    """The machine-readable record a command writes as ``record.json``.

    Its schema is ``labframe/schemas/record.schema.json`` (id :data:`labframe.jsonschemas.RECORD_SCHEMA`,
    written into the record as ``"schema"``).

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
    outputs : sequence of str, optional
        The files the record describes, relative to its folder. Omitted, :func:`staged_output`
        lists the files published with the record. ``--overwrite`` (:mod:`labframe.cli`)
        removes the listed files that a later command into the same folder does not write.
    """
    rec_inputs = {}
    for name, p in (inputs or {}).items():
        path = Path(p)
        entry: dict[str, Any] = {"path": str(path.resolve())}
        if path.exists():
            entry["sha256"] = file_sha256(path)
        rec_inputs[name] = entry
    rec = {
        "schema": RECORD_SCHEMA,
        "command": command,
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "software": software_versions(),
        "inputs": rec_inputs,
        "parameters": dict(parameters or {}),
        "results": dict(results or {}),
        "warnings": list(warnings_list or []),
    }
    if outputs is not None:
        rec["outputs"] = [Path(o).as_posix() for o in outputs]
    return rec


def write_record(
    folder: str | os.PathLike,
    command: str,
    *,
    inputs: Mapping[str, str | os.PathLike] | None = None,
    parameters: Mapping[str, Any] | None = None,
    results: Mapping[str, Any] | None = None,
    warnings_list: Sequence[str] | None = None,
    outputs: Sequence[str] | None = None,
) -> Path:
    """Write ``record.json`` (see :func:`build_record`) into ``folder``, atomically.

    The epilogue of every command: call it inside :func:`staged_output` with the staging folder,
    after the outputs are written, so the record is published together with them or not at all.
    """
    rec = build_record(
        command,
        inputs=inputs,
        parameters=parameters,
        results=results,
        warnings_list=warnings_list,
        outputs=outputs,
    )
    validate_written(rec, "labframe", "record.schema.json")
    return atomic_write_json(Path(folder) / "record.json", rec)


def read_record(path: str | os.PathLike) -> dict[str, Any]:
    """Read a ``record.json`` (a file or a folder holding one) and validate it.

    Raises
    ------
    InputError
        When the file is missing, not JSON, or breaks ``labframe/schemas/record.schema.json``
        (naming the file and the dotted path of the offending key). A record written before the
        schemas were published (no ``"schema"`` key) is read if it otherwise validates.
    """
    return read_validated(
        path, "labframe", "record.schema.json", default_name="record.json", what="a record.json"
    )


# --------------------------------------------------------------------------- units in record keys

#: unit tokens a key may end with; a token may carry a power (``um2``, ``m3``), and tokens are
#: joined by ``_`` (a product: ``Pa_s``, ``J_m``; ``rad_s`` is rad/s by the house convention) or
#: ``_per_`` (a quotient: ``Am2_per_kg``, ``um_per_s``); ``frames`` counts frames
UNIT_TOKENS = frozenset(
    "nm um mm cm m px frames "
    "s ms us min h Hz rad deg "
    "Pa kPa mPa J N pN kg g mg "
    "T mT A kA Am2 emu Oe K "
    "ppm percent wt".split()
)

#: keys whose numbers have no unit, each with the reason (the third way of the rule)
DIMENSIONLESS_KEYS: dict[str, str] = {
    "dims": "number of spatial dimensions",
    "seed": "random seed",
    "processes": "number of worker processes",
    "percentile": "trackpy's brightness percentile threshold, 0-100",
    "minmass": "integrated brightness in the image's own intensity scale (camera counts)",
    "band_level": "probability level of the bootstrap bands, 0-1",
    "chi2": "chi-square statistic of a fit",
    "dof": "degrees of freedom of a fit",
    "wall_factor": "Faxen drag factor, >= 1",
    "gradient_direction_xy": "unit vector",
    "frames_resumed_from_checkpoint": "number of frames",
    "ln_G0": "natural logarithm of G0 in Pa",
    "p_value": "probability of a statistical test",
    "false_alarm": "false-alarm probability level of a statistical test",
    "ratio": "ratio of two quantities of the same unit",
}

#: dimensionless by their name: counts (``n_...``) and relative values (``..._rel``)
DIMENSIONLESS_PREFIXES = ("n_",)
DIMENSIONLESS_SUFFIXES = ("_rel",)


def _has_unit_suffix(key: str) -> bool:
    parts = key.split("_")
    i, seen = len(parts), 0
    while i > 1:
        tok = parts[i - 1]
        if tok in UNIT_TOKENS or tok.rstrip("0123456789") in UNIT_TOKENS:
            seen += 1
            i -= 1
            if i > 1 and parts[i - 1] == "per":
                i -= 1
            continue
        break
    return seen > 0


def _is_quantity(obj) -> bool:
    return isinstance(obj, Mapping) and isinstance(obj.get("unit"), str) and "value" in obj


def _quantity_names(obj: Any, out: set[str]) -> set[str]:
    if isinstance(obj, Mapping):
        for k, v in obj.items():
            if _is_quantity(v):
                out.add(str(k))
            _quantity_names(v, out)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            _quantity_names(v, out)
    return out


def check_record_units(obj: Any) -> list[str]:
    """Paths of the numbers in a record that break the unit rule (empty: the record obeys it).

    The rule, for every JSON record a command writes (``record.json``, ``result.json``,
    ``parameters.json``, ``summary.json``): every number (int or float; booleans and null are
    not numbers) has its unit stated in one of these ways:

    1. its key ends with a unit: tokens of :data:`UNIT_TOKENS` joined by ``_`` or ``_per_``
       (``radius_um``, ``lag_s``, ``G_storage_Pa``, ``moment_Am2``, ``velocity_um_per_s``,
       ``viscosity_Pa_s``); a list or an object of components under such a key
       (``"drift_last_frame_px": {"x": .., "y": ..}``) shares it;
    2. it sits in an object with a ``"unit"`` string: a quantity object
       ``{"value", "stderr", "unit"}`` (``"1"`` for a dimensionless one);
    3. its key is the name of a quantity object of the same record (``"ci95": {"G0": [lo, hi]}``
       beside ``"G0": {"value", "stderr", "unit": "Pa"}``);
    4. its key is dimensionless by definition: a count ``n_...``, a relative value ``..._rel``,
       or one of :data:`DIMENSIONLESS_KEYS` (each listed with its reason);
    5. it is an entry of a covariance or correlation matrix whose parameters are named, every
       name obeying 1, 3 or 4: ``{"parameters": [names], "matrix": [[...]]}``, or a
       ``"covariance"`` list beside a ``"parameter_order"`` list.

    A number in a list takes the key of the list.

    Parameters
    ----------
    obj : dict, list or scalar
        A record as read with :func:`json.load`.

    Returns
    -------
    list of str
        Dotted paths (``results.ci95.t[0]``) of the offending numbers.

    Examples
    --------
    >>> check_record_units({"radius_um": 0.5, "G0": {"value": 1.0, "stderr": None, "unit": "Pa"}})
    []
    >>> check_record_units({"results": {"plateau": 0.8, "n_tracks": 12}})
    ['results.plateau']
    """
    names = _quantity_names(obj, set())

    def key_ok(key) -> bool:
        return key is not None and (
            _has_unit_suffix(key)
            or key in names
            or key in DIMENSIONLESS_KEYS
            or key.startswith(DIMENSIONLESS_PREFIXES)
            or key.endswith(DIMENSIONLESS_SUFFIXES)
        )

    def named_matrix(parameters) -> bool:
        return (
            isinstance(parameters, (list, tuple))
            and len(parameters) > 0
            and all(isinstance(n, str) and key_ok(n) for n in parameters)
        )

    def walk(o: Any, key: str | None, path: str, covered: bool):
        if isinstance(o, bool) or o is None or isinstance(o, str):
            return
        if isinstance(o, (int, float, np.integer, np.floating)):
            if not (covered or key_ok(key)):
                yield path or "<top>"
            return
        if isinstance(o, Mapping):
            covered = covered or isinstance(o.get("unit"), str)
            matrix_ok = "matrix" in o and named_matrix(o.get("parameters"))
            cov_ok = "covariance" in o and named_matrix(o.get("parameter_order"))
            for k, v in o.items():
                k = str(k)
                inner = (
                    covered
                    or _has_unit_suffix(k)
                    or (k == "matrix" and matrix_ok)
                    or (k == "covariance" and cov_ok)
                )
                yield from walk(v, k, f"{path}.{k}" if path else k, inner)
            return
        if isinstance(o, (list, tuple)):
            for i, v in enumerate(o):
                yield from walk(v, key, f"{path}[{i}]", covered)

    return list(walk(obj, None, "", False))
