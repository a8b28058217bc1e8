"""Issue 11 point 8: SIGINT / SIGTERM stop ``chainshape demo`` (exit 130 / 143) instead of being
logged as a FAILED stage while the demo goes on; summary.json says where it stopped."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run_and_signal(tmp_path: Path, signum: int, wait_for: str):
    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1", MPLBACKEND="Agg")
    env.update(NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    out = tmp_path / "demo"
    proc = subprocess.Popen(
        [sys.executable, "-m", "chainshape", "demo", "--quick", "--workers", "1", "-o", str(out)],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        env=env,
        cwd=tmp_path,
    )
    lines = []
    deadline = time.monotonic() + 300
    try:
        for line in proc.stderr:
            lines.append(line)
            if wait_for in line:
                time.sleep(0.5)  # inside the stage
                proc.send_signal(signum)
                break
            assert time.monotonic() < deadline, "".join(lines)
        _, rest = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    return proc.returncode, "".join(lines) + rest, out


@pytest.mark.parametrize(
    ("signum", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)], ids=["SIGINT", "SIGTERM"]
)
def test_a_signal_stops_the_demo_with_its_exit_code(tmp_path, signum, code):
    rc, err, out = _run_and_signal(tmp_path, signum, "[demo 1/10] microrheology:")
    assert rc == code, err
    assert "FAILED" not in err
    assert "[demo 2/10]" not in err  # nothing ran after the signal
    summary = json.loads((out / "summary.json").read_text())
    status = {r["stage"]: r["status"] for r in summary["stages"]}
    assert status["microrheology"] == "interrupted"
    assert set(list(status.values())[1:]) == {"not run (interrupted)"}
    assert summary["interrupted"] == signal.Signals(signum).name
    assert summary["ok"] is False
    assert summary["complete"] is True
