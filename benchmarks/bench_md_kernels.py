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

``--split`` times, on one thread (CPU time, best of ``--repeats``), the parts of a step
separately: the whole step (``advance``); pass 1 alone (:func:`_kernels._row_coeffs` over all
rows: bond vectors, spring directions and angles, (S22) coefficients); the bodies
(:func:`_kernels.step_bodies`); the noise stream alone (two numbers per site); the gather +
Langevin update is the whole minus pass 1 and the bodies.

Usage::

    python benchmarks/bench_md_kernels.py                      # 601 x 301, 200 steps, 1 and 2 threads
    python benchmarks/bench_md_kernels.py --nx 201 --ny 101 --steps 400
    python benchmarks/bench_md_kernels.py --split --steps 40   # per-kernel split, 1 thread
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
#: sqrt count 1 each): bond vectors 6 (the other 3 are the neighbours'), 3 atan2 x 24 = 72,
#: angles as direction differences 6 + 2 (pi) = 8, angle (S22) coefficients with their domain
#: test (two compares with its ends) 6 x 6 = 36, bond r^2/sqrt/(S22)/(1/r^2) with the domain
#: test 3 x 14 = 42, gather 6 x 14 = 84, Langevin update 20 (the noise is 32-bit integer work:
#: 2 x 12 integer operations, not counted)
FLOPS_PER_SITE_STEP = 6 + 72 + 8 + 36 + 42 + 84 + 20
#: divide/sqrt unit operations per site-step: 3 (atan2) + 6 (angle S22) + 3 (bond S22 shared
#: with 1/r^2) divisions, 3 square roots
DIVS_PER_SITE_STEP, SQRTS_PER_SITE_STEP = 12, 3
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


def _split(args) -> None:
    """Per-kernel split on one thread (CPU ns per site-step, best of args.repeats)."""
    import numba
    import numpy as np
    from numba import njit

    from chainshape.sim import _kernels as K
    from chainshape.sim.integrate import Workspace, advance
    from chainshape.sim.system import build_system

    numba.set_num_threads(1)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from bench_md import make_config

    s = build_system(make_config(args.nx, args.ny, args.chains, args.beads, 10, 100_000))
    ws = Workspace.for_system(s)
    advance(s, max(args.warmup, 1), workspace=ws)
    nx, ny, n, steps = s.nx, s.ny, s.n_sites, args.steps

    @njit
    def pass1(steps, x, neighbors, offsets, dir_kind, bparams, kind3, bx0, binvh, aparams, ax0,
              ainvh, n_tab, err_code, err_site, err_val):  # fmt: skip
        cb = np.empty((3, 6, nx))
        gb = np.empty((3, 3, nx))
        ib = np.empty((3, 3, nx))
        sux = np.empty((3, 3, nx))
        suy = np.empty((3, 3, nx))
        sph = np.empty((3, 3, nx))
        sth = np.empty((6, nx))
        sdp = np.empty((3, nx))
        acc = 0.0
        for _ in range(steps):
            for jj in range(ny):
                sl = jj % 3
                pr = (jj + 2) % 3
                K._row_coeffs(x, jj, nx, ny, neighbors, offsets, dir_kind, bparams, kind3, bx0,
                              binvh, aparams, ax0, ainvh, n_tab, False, cb[sl], gb[sl], ib[sl],
                              err_code, err_site, err_val, 0, sux[sl], suy[sl], sph[sl],
                              sux[pr], suy[pr], sph[pr], sth, sdp)  # fmt: skip
                acc += cb[sl, 0, 1]
        return acc

    @njit(fastmath=True)
    def noise(steps, n, seed):
        key = K.seed_key_of(seed)
        acc = 0.0
        for t in range(steps):
            k1, k2 = K.step_keys(key, t)
            for i in range(n):
                acc += K.centred_uniform(k1, k2, 2 * i) + K.centred_uniform(k1, k2, 2 * i + 1)
        return acc

    bstate = (s.body_positions, s.body_orientations, s.body_velocities)

    def bodies():
        bp, bo, bv = (a.copy() for a in bstate)
        bw = s.body_angular_velocities.copy()
        key = K.seed_key_of(1)
        for t in range(steps):
            K.step_bodies(s.positions, ws.x_b, ws.f_virtual, s.body_sites, s.body_offsets, bp,
                          bo, bv, bw, s.dipole_coupling, s.bead_diameter, 0.0, s.wca_epsilon,
                          s.wca_sigma, s.dt, s.body_mass, s.body_inertia, s.gamma, 1.0, 1.0,
                          key, t, 2 * n, ws.bf, ws.btq, False)  # fmt: skip

    a1 = (s.positions, s.neighbors, ws.offsets, s.dir_kind, s.bond_params, ws.kind3, ws.bx0,
          ws.binvh, s.angle_params, ws.ax0, ws.ainvh, ws.n_tab, ws.err_code, ws.err_site,
          ws.err_val)  # fmt: skip
    pass1(1, *a1)
    noise(1, n, 1)

    def best(fn):
        b = float("inf")
        for _ in range(args.repeats):
            c0 = time.process_time()
            fn()
            b = min(b, time.process_time() - c0)
        return b / (steps * n) * 1e9

    full = best(lambda: advance(s, steps, workspace=ws))
    p1 = best(lambda: pass1(steps, *a1))
    nz = best(lambda: noise(steps, n, 1))
    bd = best(bodies) if s.n_bodies else 0.0
    print(
        json.dumps(
            {"full": full, "pass1": p1, "gather_update": full - p1 - bd, "noise": nz, "bodies": bd}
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
    p.add_argument(
        "--split", action="store_true", help="per-kernel time split on one thread (CPU time)"
    )
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.split and not args.child:
        env = dict(os.environ, NUMBA_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
        argv_c = [a for a in (argv if argv is not None else sys.argv[1:])]
        out = subprocess.run(
            [sys.executable, os.path.abspath(__file__), *argv_c, "--child"],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        print(
            f"mesh {args.nx} x {args.ny}, {args.chains} chains x {args.beads} beads, "
            f"{args.steps} steps, best of {args.repeats}, 1 thread, load average "
            f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores: CPU ns per site-step"
        )
        names = {
            "full": "whole step (advance)",
            "pass1": "pass 1: bond vectors, directions, angles, (S22) coefficients",
            "gather_update": "gather + Langevin update incl. noise (whole - pass 1 - bodies)",
            "noise": "  of which noise stream alone (2 numbers per site)",
            "bodies": "bodies (forces, torques, dipoles, WCA, update)",
        }
        for k, label in names.items():
            print(f"  {label:<66}{r[k]:7.1f}")
        return 0
    if args.child and args.split:
        _split(args)
        return 0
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
