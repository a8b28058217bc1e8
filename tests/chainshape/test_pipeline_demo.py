"""``chainshape demo``: the whole pipeline on self-generated data (reduced size for CI).

The full demo (``chainshape demo --out DIR``) is timed in ``benchmarks/bench_demo.py``.
"""

from __future__ import annotations

import json

import pandas as pd
import pytest

from chainshape.pipeline.demo import DEMO_TRUTH, STAGES, _moment_true_Am2
from labframe.cli import run_cli


@pytest.mark.slow
def test_quick_demo_runs_every_stage_and_recovers_the_truth(tmp_path, capsys):
    out = tmp_path / "demo"
    rc = run_cli(
        "chainshape",
        "t",
        ["chainshape._cli_pipeline"],
        ["demo", "--out", str(out), "--quick", "--workers", "1"],
    )
    err = capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    status = {s["stage"]: s["status"] for s in summary["stages"]}
    assert status == {s.name: "done" for s in STAGES}, (status, err[-3000:])
    assert rc == 0
    assert summary["ok"]
    # progress was shown for every stage
    for s in STAGES:
        assert f"] {s.name}: done in" in err
    res = {s["stage"]: s.get("outputs", {}) for s in summary["stages"]}
    # the microrheology recovers the generated gel: 0.6 Pa within 15 % (its own tests pin the
    # accuracy; 15 % is several standard errors here)
    G = res["microrheology"]["G_storage_Pa"]
    assert G == pytest.approx(DEMO_TRUTH["gel_G_storage_Pa"], rel=0.15)
    # the calibration recovers the moment at the experiment field within 10 %
    m_true = _moment_true_Am2(DEMO_TRUTH["experiment_field_mT"])
    assert res["calibration"]["moment_Am2"] == pytest.approx(m_true, rel=0.10)
    # the images of the simulated chain give back its bead count
    chains = pd.read_csv(out / "contours" / "chains.csv")
    sim_chains = pd.read_csv(out / "simulation" / "experiment" / "chains.csv")
    assert sorted(chains["n_beads"]) == sorted(sim_chains["n_beads"])
    # the comparison has the three kinds of shape for every chain
    comp = pd.read_csv(out / "compare" / "comparison.csv")
    assert {"measured", "model_none", "model_cubic", "simulation"} <= set(comp["source"])
    # the feed marks nothing as an SI default: every input was generated and measured
    mi = json.loads((out / "feed" / "model_input.json").read_text())
    assert mi["si_defaults"] == []
    page = (out / "report" / "report.html").read_text()
    for title in (
        "Calibration summary",
        "Gel modulus",
        "Images vs model vs simulation",
        "Sweep",
        "Every parameter with its provenance",
    ):
        assert title in page
    assert len(pd.read_csv(out / "sweep" / "members.csv")) == 2


def test_demo_skips_what_a_failed_stage_blocks(tmp_path, monkeypatch):
    """A stage that fails is 'failed', those that need its output are 'skipped'; not ok."""
    import dataclasses

    import chainshape.pipeline.demo as demo

    def no_simulator(ctx):
        raise RuntimeError("simulator unavailable")

    stages = tuple(
        dataclasses.replace(s, func=no_simulator) if s.name == "simulation" else s
        for s in demo.STAGES
    )
    monkeypatch.setattr(demo, "STAGES", stages)
    lines = []
    summary = demo.run_demo(
        tmp_path / "d",
        quick=True,
        stages=("calibration", "simulation", "microscopy", "report"),
        progress=lines.append,
    )
    status = {s["stage"]: s["status"] for s in summary["stages"]}
    assert status["calibration"] == "done"
    assert status["simulation"] == "failed"
    assert "simulator unavailable" in next(
        s["error"] for s in summary["stages"] if s["stage"] == "simulation"
    )
    assert status["microscopy"] == "skipped"
    assert status["microrheology"] == "not requested"
    assert status["report"] == "done"
    assert not summary["ok"]  # a requested stage did not run: the demo must not say "ok"
    assert any("FAILED" in ln for ln in lines)
    assert (tmp_path / "d" / "report" / "report.html").is_file()
