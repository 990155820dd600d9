"""Does a fleet's CPU per tick drop when its processes share their compiled code (fork after warm-up)?

Run: ``python benchmarks/bench_fork_share.py [--workers 32] [--seconds 12] [--rounds 2]``. Prints a table.

On this VM a 100 Hz tick is priced by how much memory it touches after a 10 ms sleep (docs/scale.md):
caches and TLBs are cold. Processes started one by one (as ``fleet up`` starts its vehicles and agents) each
hold a private copy of numba's machine code and of the interpreter's objects; processes forked from one
parent after its imports and kernel loads share those pages until written, so the same code of 32
processes lands on the same physical cache lines. This bench prices that with ``--workers`` stand-ins of
an agent's tick — the l-l law kernel (``heliform_core.lawstep.ll_record_step``), the own-state replay's RK4
(three ``heliform_core.predictjit.rk4_span`` calls) and a neighbour record packed and unpacked — each on
its own 10 ms grid, started either as fresh interpreters (``spawn``) or forked from one warmed parent
(``fork``), the two alternating over ``--rounds``. Figures: thread CPU per tick (median of the workers'
means) and PSS per worker. No sockets or Zenoh: only the compiled and Python work of a tick.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RECORD = struct.Struct("<BIq18d")


def warm() -> tuple[Any, ...]:
    """The kernels loaded (compiled or from numba's cache) and their arguments."""
    import numpy as np

    from heliform_core import lawstep
    from heliform_core.params import DEFAULT_LIMITS, NOMINAL
    from heliform_core.predictjit import rk4_span
    from heliform_core.smc import ANGLE_MASK, PRESET_100HZ

    P, wind = NOMINAL.packed(), np.zeros(3)
    x = np.zeros(12)
    x[2] = -10.0
    lead1 = tuple([0.0, -5.0, -10.0] + [0.0] * 15)
    lead2 = tuple([-5.0, 0.0, -10.0] + [0.0] * 15)
    args = (
        x,
        lead1,
        0.003,
        lead2,
        0.003,
        np.zeros((3, 4)),
        PRESET_100HZ["l-l"].packed(),
        ANGLE_MASK["l-l"],
        DEFAULT_LIMITS.lower(),
        DEFAULT_LIMITS.upper(),
        P,
        wind,
        np.empty(lawstep.OUT_SIZE),
    )
    u, y = np.array([NOMINAL.mass_kg * 9.81, 0.0, 0.0, 0.0]), np.empty(12)
    lawstep.ll_record_step(*args)
    rk4_span(x, u, 0.0, 0.01, 0.001, P, wind, y)
    return lawstep.ll_record_step, args, rk4_span, (x, u, 0.0, 0.01, 0.001, P, wind, y)


def tick_loop(kernels: tuple[Any, ...], seconds: float, k: int) -> float:
    """CPU per tick [µs] of ``seconds`` of ticks on a 10 ms grid."""
    law, law_args, rk4, rk4_args = kernels
    period = 0.01
    next_t = time.monotonic() + period
    end = next_t + seconds
    ticks = 0
    c0 = time.thread_time()
    while next_t < end:
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        next_t += period
        for _ in range(3):
            rk4(*rk4_args)
        law(*law_args)
        rec = RECORD.unpack(RECORD.pack(1, k, ticks, *law_args[1]))
        ticks += rec[0]
    return (time.thread_time() - c0) / ticks * 1e6


def pss_mib() -> float:
    for line in Path("/proc/self/smaps_rollup").read_text().splitlines():
        if line.startswith("Pss:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def spawned(workers: int, seconds: float) -> list[tuple[float, float]]:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    procs = [
        subprocess.Popen(
            [sys.executable, __file__, "--child", str(k), "--seconds", str(seconds)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        for k in range(workers)
    ]
    # Every worker imported and warmed before any measures: one's start-up would pollute the others' ticks.
    for p in procs:
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
    for p in procs:
        assert p.stdin is not None
        p.stdin.write("go\n")
        p.stdin.flush()
    out = []
    for p in procs:
        text, _ = p.communicate(timeout=seconds + 120)
        cpu, pss = text.split()
        out.append((float(cpu), float(pss)))
    return out


def forked(workers: int, seconds: float) -> list[tuple[float, float]]:
    kernels = warm()
    gc.freeze()  # the parent's objects out of the collector: a child's collections do not write them
    r, w = os.pipe()
    pids = []
    for k in range(workers):
        pid = os.fork()
        if pid == 0:  # the child: measure, report one line, leave without the parent's cleanup
            os.close(r)
            cpu = tick_loop(kernels, seconds, k)
            os.write(w, f"{cpu} {pss_mib()}\n".encode())
            os._exit(0)
        pids.append(pid)
    os.close(w)
    with os.fdopen(r) as f:
        lines = f.read().split("\n")
    for pid in pids:
        os.waitpid(pid, 0)
    return [(float(a), float(b)) for a, b in (ln.split() for ln in lines if ln.strip())]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--workers", type=int, default=32)
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        kernels = warm()
        print("ready", flush=True)
        sys.stdin.readline()
        cpu = tick_loop(kernels, args.seconds, args.child)
        print(cpu, pss_mib())
        return 0
    rows: list[tuple[str, int, float, float, float]] = []
    for r in range(args.rounds):
        for mode in ("spawn", "fork") if r % 2 == 0 else ("fork", "spawn"):
            # Each arm in a fresh interpreter: the fork arm's parent must not carry the other's state.
            text = subprocess.run(
                [sys.executable, __file__, "--arm", mode, str(args.workers), str(args.seconds)],
                capture_output=True,
                text=True,
                check=True,
                env=dict(os.environ, PYTHONPATH=str(ROOT)),
                timeout=args.seconds * 3 + 300,
            ).stdout.split()
            rows.append((mode, r + 1, float(text[0]), float(text[1]), os.getloadavg()[0]))
    print(f"{'arm':6} | {'round':5} | {'CPU per tick µs (median)':24} | {'PSS per worker MiB':18} | load")
    for mode, r, cpu, pss, load in rows:
        print(f"{mode:6} | {r:5} | {cpu:24.0f} | {pss:18.1f} | {load:.2f}")
    for mode in ("spawn", "fork"):
        cpus = [c for m, _r, c, _p, _l in rows if m == mode]
        print(f"{mode}: median over rounds {statistics.median(cpus):.0f} µs per tick")
    return 0


if __name__ == "__main__" and len(sys.argv) > 2 and sys.argv[1] == "--arm":
    _mode, _n, _s = sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
    res = (spawned if _mode == "spawn" else forked)(_n, _s)
    print(statistics.median(c for c, _ in res), statistics.median(p for _, p in res))
elif __name__ == "__main__":
    sys.exit(main())
