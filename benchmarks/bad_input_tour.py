"""Print the bad-input tour of tests/test_bad_input_tour.py as a markdown table (issue 11 note).

Usage: ``python benchmarks/bad_input_tour.py`` from the repository root. Each case runs in a
fresh temporary folder (written TMP in the messages); the table lists the command, the bad input, the exit code and the error
line (or the last stderr line, marked, where the case is a known defect).
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import sys
import tempfile
from pathlib import Path

TEST_FILE = Path(__file__).resolve().parents[1] / "tests" / "test_bad_input_tour.py"


def load_tour():
    spec = importlib.util.spec_from_file_location("bad_input_tour_cases", TEST_FILE)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve the module by name
    spec.loader.exec_module(module)
    return module


class _Capture:
    """The part of pytest's capsys that run_case uses."""

    def __init__(self):
        self.out, self.err = io.StringIO(), io.StringIO()

    def readouterr(self):
        result = type("Captured", (), {"out": self.out.getvalue(), "err": self.err.getvalue()})
        self.out, self.err = io.StringIO(), io.StringIO()
        return result


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ").strip()


def main() -> int:
    tour = load_tour()
    print("| # | command | bad input | exit | message |")
    print("|---|---|---|---|---|")
    for i, case in enumerate(tour.CASES, 1):
        cap = _Capture()
        with tempfile.TemporaryDirectory() as tmp:
            with contextlib.redirect_stdout(cap.out), contextlib.redirect_stderr(cap.err):
                try:
                    rc, line, stderr, _new = tour.run_case(case, Path(tmp), cap)
                except Exception as exc:  # a defect of the tour's own kind: show it, go on
                    rc, line, stderr = "exception", "", f"{type(exc).__name__}: {exc}"
            stderr, line = stderr.replace(tmp, "TMP"), line.replace(tmp, "TMP")
        lines = [s for s in stderr.splitlines() if s.strip()]
        message = line or ("(no error line) " + (lines[-1] if lines else "(no stderr)"))
        if case.xfail:
            message = f"**DEFECT** {message}"
        command = " ".join(
            [case.prog, *case.argv[: 2 if case.argv[0] in ("params", "model", "sim") else 1]]
        )
        print(f"| {i} | `{command}` | {_cell(case.bad)} | {rc} | {_cell(message)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
