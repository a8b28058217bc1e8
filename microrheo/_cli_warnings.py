"""Terminal behaviour shared by the command-line tools: one-line warnings, rerun notices.

Python's default warning format (source path, line number and the code line) reads like a crash
to a user. :func:`one_line_warnings`, which ``run_cli`` applies to every command, wraps a command
function so that each warning it emits is shown as one line, ``PROG: warning: message``. Only the *format* is
changed (``warnings.formatwarning``), so ``pytest.warns`` and other recorders still see them.

It also says when the output folder already held results: ``staged_output`` replaces files of
the same name silently, and files of another command stay next to a ``record.json`` that no
longer describes them.
"""

from __future__ import annotations

import functools
import json
import sys
import warnings
from pathlib import Path

__all__ = ["one_line_warnings"]


def _previous_run(args) -> tuple[Path, str | None, dict[str, int]] | None:
    out = next(
        (getattr(args, k) for k in ("out", "out_dir", "output") if getattr(args, k, None)), None
    )
    if out is None:
        return None
    out = Path(out)
    rec = out / "record.json"
    if not (out.is_dir() and rec.is_file()):
        return None
    try:
        command = json.loads(rec.read_text(encoding="utf-8")).get("command")
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        command = None
    files = {
        p.name: p.stat().st_mtime_ns
        for p in out.iterdir()
        if p.is_file() and not p.name.startswith(".")
    }
    return out, command, files


def one_line_warnings(prog: str):
    """Decorator for a ``func(args) -> int`` command: warnings shown as one line each, and a
    notice when the output folder already held results."""

    def deco(func):
        @functools.wraps(func)
        def wrapper(args, *rest, **kwargs):
            old = warnings.formatwarning

            def fmt(message, category, filename, lineno, line=None):
                return f"{prog}: warning: {message}\n"

            warnings.formatwarning = fmt
            before = _previous_run(args)
            try:
                rc = func(args, *rest, **kwargs)
                if before is not None and not rc:
                    out, command, files = before
                    stale = sorted(
                        name
                        for name, mtime in files.items()
                        if name != "record.json"
                        and (out / name).is_file()
                        and (out / name).stat().st_mtime_ns == mtime
                    )
                    msg = f"{prog}: note: {out} already held results"
                    msg += f" of '{command}'" if command and command != prog else ""
                    msg += "; files of the same name were replaced"
                    if command and command != prog and stale:
                        msg += (
                            f"; {len(stale)} other file(s) ({', '.join(stale[:4])}"
                            f"{', ...' if len(stale) > 4 else ''}) stay and are not described "
                            "by the new record.json"
                        )
                    print(msg, file=sys.stderr)
                return rc
            finally:
                warnings.formatwarning = old

        return wrapper

    return deco
