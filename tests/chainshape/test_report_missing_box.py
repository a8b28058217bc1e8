"""Issue 11 point 8 (reports): chainshape report and calib report list failed, skipped,
interrupted and missing stages / sections in a visible box instead of leaving them out."""

from __future__ import annotations

import html
import json
import re

import pytest

from calib.cli import main as calib_main
from calib.synthetic import chain_table
from chainshape.cli import main as cs_main
from labframe.report_status import STATUS_TITLE


def _box(page: str) -> str:
    """The text of the status section's highlighted box."""
    i = page.index(html.escape(STATUS_TITLE))
    m = re.search(r'<div class="warnings" role="alert">(.*?)</div>', page[i:], re.S)
    assert m, "no highlighted box in the status section"
    return html.unescape(m.group(1))


@pytest.fixture
def demo_like(tmp_path):
    """A demo folder whose compare stage failed and report stage was skipped, with one real
    calib step folder in it."""
    demo = tmp_path / "demo"
    step = demo / "calibration" / "diameter"
    step.parent.mkdir(parents=True)
    chain_table(bead_diameter_um=1.48, bead_sd_um=0.02, n_chains=12, seed=1).to_csv(
        tmp_path / "chains.csv", index=False
    )
    assert calib_main(["diameter", str(tmp_path / "chains.csv"), "-o", str(step)]) == 0
    stages = [
        {"stage": "calibration", "status": "done"},
        {"stage": "compare", "status": "failed", "error": "RuntimeError: boom", "log": "x.log"},
        {"stage": "sweep", "status": "skipped", "reason": "needs the output of: ['feed']"},
        {"stage": "model", "status": "not requested"},
    ]
    (demo / "summary.json").write_text(json.dumps({"ok": False, "stages": stages}))
    return demo, step


def test_chainshape_report_lists_failed_stages_and_missing_sections(demo_like, tmp_path):
    demo, step = demo_like
    out = tmp_path / "rep"
    assert cs_main(["report", "-o", str(out), str(step)]) == 0
    box = _box((out / "report.html").read_text())
    assert "demo stage compare: FAILED: RuntimeError: boom (traceback in x.log)" in box
    assert "demo stage sweep: SKIPPED: needs the output of: ['feed']" in box
    assert "model" not in re.findall(r"demo stage (\w+)", box)  # not requested: not a gap
    assert "section 'Measured chains': missing" in box
    assert "section 'Calibration summary'" not in box  # it has its input


def test_calib_report_lists_missing_steps(demo_like, tmp_path):
    _, step = demo_like
    out = tmp_path / "calrep"
    assert calib_main(["report", "-o", str(out), str(step)]) == 0
    box = _box((out / "report.html").read_text())
    for name in ("magnetization", "magnetophoresis", "percolation", "field"):
        assert f"step 'calib {name}': missing" in box
    assert "calib diameter" not in box
    rec = json.loads((out / "record.json").read_text())
    assert len(rec["results"]["missing"]) >= 4
