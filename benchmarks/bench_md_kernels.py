"""Speed of the bundled MD kernels (``chainshape.sim.integrate.advance``, numba engine).

Prints ns per site-step (wall and CPU time) for 1 and 2 numba threads on one mesh (default:
the paper's 601 x 301 with 6 chains x 10 beads = 60 particles), the cycles per site-step at the
nominal clock, an estimate of the floating-point work per site-step and how far the measured
figure is from two arithmetic bounds (FMA peak; divide/sqrt unit), and optionally the
instruction count per site-step from ``valgrind --tool=callgrind`` (deterministic on a loaded
machine). The comparison with LAMMPS is ``benchmarks/bench_md.py``.

Each thread count runs in its own subprocess (``NUMBA_NUM_THREADS`` fixes the pool); the
timed section is ``advance(system, steps)`` after a warm-up, best of ``--repeats``. CPU time
(``time.process_time``, all threads) is the stable figure when the machine is shared; wall time
on 2 threads is what a user waits for.

Usage::

    python benchmarks/bench_md_kernels.py                      # 601 x 301, 200 steps, 1 and 2 threads
    python benchmarks/bench_md_kernels.py --nx 201 --ny 101 --steps 400
    python benchmarks/bench_md_kernels.py --callgrind          # + instructions (201 x 101, 10 steps)
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time

#: floating-point operations per site-step, counted from chainshape/sim/_kernels.py (divide and
#: sqrt count 1 each): bond vectors 12, cross/dot 36, 6 atan2 x 24 = 144, r^2/sqrt/(1/r^2) 15,
#: table index + fraction 27, interpolations 18, -V'/r 6, gather 6 x 14 = 84, Langevin update 20
FLOPS_PER_SITE_STEP = 12 + 36 + 144 + 15 + 27 + 18 + 6 + 84 + 20
#: divide/sqrt unit operations per site-step: 6 (atan2) + 3 (1/r^2) divisions, 3 square roots
DIVS_PER_SITE_STEP, SQRTS_PER_SITE_STEP = 9, 3
#: throughput in cycles per double (AVX2/AVX-512 on recent Intel cores: vdivpd ~2, vsqrtpd ~3)
DIV_CYCLES, SQRT_CYCLES = 2.0, 3.0
#: peak double-precision flops per cycle and core (2 x 512-bit FMA units)
PEAK_FLOPS_PER_CYCLE = 32.0


def _child(args) -> None:
    import numba

    from chainshape.sim.config import ChainSpec, SimConfig
    from chainshape.sim.integrate import Workspace, advance
    from chainshape.sim.system import build_system

    numba.set_num_threads(args.threads)
    a = 0.4933
    sx = (args.nx - 1) * a / 2
    sy = (args.ny - 1) * a * 0.866 / 2
    xs = (-0.5 * sx, 0.0, 0.5 * sx)
    ys = (-0.5 * sy, 0.5 * sy)
    chains = [ChainSpec(args.beads, x, y, 0.0) for x in xs for y in ys][: args.chains]
    cfg = SimConfig(nx=args.nx, ny=args.ny, dipole_coupling=50.0, dt=0.001, chains=chains)
    s = build_system(cfg)
    ws = Workspace.for_system(s)
    if args.warmup:
        advance(s, args.warmup, workspace=ws)
    best_cpu = best_wall = float("inf")
    for _ in range(args.repeats if args.steps else 0):
        c0, w0 = time.process_time(), time.perf_counter()
        advance(s, args.steps, workspace=ws)
        best_cpu = min(best_cpu, time.process_time() - c0)
        best_wall = min(best_wall, time.perf_counter() - w0)
    n = max(args.steps, 1) * s.n_sites
    print(
        json.dumps(
            {
                "threads": numba.get_num_threads(),
                "n_sites": s.n_sites,
                "n_bodies": s.n_bodies,
                "cpu_ns": best_cpu / n * 1e9,
                "wall_ns": best_wall / n * 1e9,
            }
        )
    )


def _run_child(args, threads: int, steps: int, warmup: int, repeats: int, prefix=()):
    cmd = [
        *prefix,
        sys.executable,
        os.path.abspath(__file__),
        "--child",
        f"--threads={threads}",
        f"--nx={args.nx}",
        f"--ny={args.ny}",
        f"--chains={args.chains}",
        f"--beads={args.beads}",
        f"--steps={steps}",
        f"--warmup={warmup}",
        f"--repeats={repeats}",
    ]
    env = dict(os.environ, NUMBA_NUM_THREADS=str(threads), OPENBLAS_NUM_THREADS="1")
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def _clock_ghz() -> float | None:
    try:
        with open("/proc/cpuinfo") as fh:
            mhz = [float(m) for m in re.findall(r"cpu MHz\s*:\s*([\d.]+)", fh.read())]
        return max(mhz) / 1000.0 if mhz else None
    except OSError:
        return None


def _callgrind_ir(args, steps: int) -> int:
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "cg.out")
        prefix = ("valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", "-q")
        _run_child(args, 1, steps, 1, 1, prefix=prefix)
        with open(out) as fh:
            m = re.search(r"^(?:summary|totals):\s*(\d+)", fh.read(), re.M)
        return int(m.group(1))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--nx", type=int, default=601, help="mesh sites along x (default 601)")
    p.add_argument("--ny", type=int, default=301, help="mesh sites along y (default 301)")
    p.add_argument("--chains", type=int, default=6, help="chains (at most 6; default 6)")
    p.add_argument("--beads", type=int, default=10, help="beads per chain (default 10)")
    p.add_argument("--steps", type=int, default=200, help="timed steps (default 200)")
    p.add_argument("--warmup", type=int, default=5, help="untimed steps first (default 5)")
    p.add_argument("--repeats", type=int, default=3, help="best of N timings (default 3)")
    p.add_argument("--threads", default="1,2", help="numba thread counts (default 1,2)")
    p.add_argument(
        "--callgrind",
        action="store_true",
        help="also count instructions per site-step with valgrind (1 thread, --cg-steps)",
    )
    p.add_argument("--cg-steps", type=int, default=10, help="steps under callgrind (10)")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        args.threads = int(args.threads)
        _child(args)
        return 0

    ghz = _clock_ghz()
    print(
        f"mesh {args.nx} x {args.ny}, {args.chains} chains x {args.beads} beads, "
        f"{args.steps} steps (best of {args.repeats}), clock {ghz or float('nan'):.2f} GHz, "
        f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )
    res = {}
    for t in (int(x) for x in args.threads.split(",")):
        r = _run_child(args, t, args.steps, args.warmup, args.repeats)
        res[t] = r
        cyc = f", {r['cpu_ns'] * ghz:.0f} core-cycles" if ghz else ""
        print(
            f"  {r['threads']} thread(s): wall {r['wall_ns']:6.1f} ns/site-step, "
            f"CPU {r['cpu_ns']:6.1f} core-ns/site-step{cyc}"
        )
    print(f"flops per site-step (estimate from the code): {FLOPS_PER_SITE_STEP}")
    if ghz and 1 in res:
        cyc = res[1]["cpu_ns"] * ghz
        fma_bound = FLOPS_PER_SITE_STEP / PEAK_FLOPS_PER_CYCLE
        div_bound = DIVS_PER_SITE_STEP * DIV_CYCLES + SQRTS_PER_SITE_STEP * SQRT_CYCLES
        print(
            f"  1 thread: {FLOPS_PER_SITE_STEP / cyc:.2f} flop/cycle; arithmetic bounds: "
            f"FMA peak {fma_bound:.0f} cycles ({cyc / fma_bound:.1f}x away), "
            f"divide/sqrt unit {div_bound:.0f} cycles ({cyc / div_bound:.1f}x away)"
        )
    if 2 in res and 1 in res:
        print(f"  2 threads vs 1: wall speed-up {res[1]['wall_ns'] / res[2]['wall_ns']:.2f}x")
    if 2 in res:
        paper_s = res[2]["wall_ns"] * 1e-9 * 601 * 301 * 1e5
        print(
            f"  paper run (601 x 301, 1e5 steps) at the 2-thread wall rate: {paper_s / 60:.1f} min"
        )
    if args.callgrind:
        if shutil.which("valgrind") is None:
            print("callgrind: valgrind not found (apt-get install valgrind)")
        else:
            ir_n = _callgrind_ir(args, args.cg_steps)
            ir_0 = _callgrind_ir(args, 0)
            n = res[next(iter(res))]["n_sites"] if res else args.nx * args.ny
            print(
                f"callgrind: {(ir_n - ir_0) / (args.cg_steps * n):.0f} instructions "
                f"per site-step (1 thread, {args.cg_steps} steps minus 0 steps)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
