"""The command-line frame of all three tools: sub-command groups, the error policy, warnings.

:func:`run_cli` builds an argparse CLI from command modules and runs it: :class:`InputError`
becomes one line on stderr and exit code 2, Ctrl-C exits with 130, each warning is shown as one
line ``PROG: warning: message`` (only the *format* changes, so ``pytest.warns`` and other
recorders still see them), and a notice says when the output folder already held results.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import json
import sys
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from labframe.errors import EXIT_BAD_INPUT, EXIT_INTERRUPTED, InputError
from labframe.records import toolkit_version

__all__ = ["one_line_warnings", "run_cli", "subcommand_group"]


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
