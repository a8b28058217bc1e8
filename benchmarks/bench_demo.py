"""Time the full ``chainshape demo`` (the README's main command) against its 5-minute budget.

Run: ``python benchmarks/bench_demo.py [--out DIR] [--quick]``. Prints the time of every stage,
the total, and the ratio to the budget (300 s on 2 cores). The peer is the budget itself: the
issue asks for the whole pipeline in under 5 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

BUDGET_S = 300.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", type=Path, default=None, help="demo folder (default: a temp dir)")
    ap.add_argument("--quick", action="store_true", help="the reduced demo of the tests")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    from chainshape.pipeline.demo import run_demo

    out = a.out or Path(tempfile.mkdtemp(prefix="chainshape-demo-"))
    t0 = time.perf_counter()
    summary = run_demo(out, quick=a.quick, workers=a.workers, progress=lambda s: None)
    wall = time.perf_counter() - t0
    print(
        f"chainshape demo ({'quick' if a.quick else 'full'}) on {os.cpu_count()} CPUs, "
        f"{a.workers} sweep workers, output {out}"
    )
    for s in summary["stages"]:
        print(f"  {s['stage']:<14} {s['status']:<12} {s.get('elapsed_s', 0.0):7.1f} s")
    print(
        f"  {'total':<14} {'ok' if summary['ok'] else 'FAILED':<12} {wall:7.1f} s "
        f"= {wall / BUDGET_S:.2f} x the {BUDGET_S:.0f} s budget"
    )
    return 0 if summary["ok"] and wall <= BUDGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
