"""Does timer slack make a fleet's wake-ups cheaper here? Prints a table.

.venv/bin/python benchmarks/bench_timer_slack.py [--procs 64] [--seconds 10] [--rounds 2]
[--slack-us 0 500 2000] [--json PATH]

A fleet of N helicopters is 2·N processes that each wake 100 times a second, at phases of their own (a
vehicle's from its start, an agent's from the fleet clock). With timer slack (``prctl(PR_SET_TIMERSLACK)``)
the kernel may expire a sleeper's timer up to that late, and so serve the wake-ups that fall in one window
with one timer interrupt: on a VM, fewer exits and fewer halts of an idle vCPU. This forks ``--procs``
stand-ins on 10 ms grids at random phases, half doing an agent-like and half a vehicle-like amount of
Python per tick, and measures for each slack: the CPU per tick of the median process (its thread's
``schedstat`` run time, so including the kernel's work for it) and the tick lateness. Rounds alternate the
slacks so that a drifting host shows as spread, not as an effect.

Session 15 (64 stand-ins, 2 rounds, load 0.2): no gain — median CPU per tick 231 / 189 µs without slack,
273 / 179 µs at 0.5 ms, 204 / 197 µs at 2 ms; median lateness 67-174 µs, 0.5-1.1 ms, 1.8-1.9 ms
(docs/scale.md).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import random
import statistics
import sys
import time
from pathlib import Path

PERIOD_S = 0.01
PR_SET_TIMERSLACK = 29
WARM_TICKS = 100


def _work(n: int) -> float:
    """About n × 0.09 µs of interpreted arithmetic and dict stores (a tick's Python, warm)."""
    s = 0.0
    d: dict[int, float] = {}
    for i in range(n):
        s += i * 0.5
        d[i & 15] = s
    return s


def _run_ns() -> int:
    with open("/proc/thread-self/schedstat") as f:
        return int(f.read().split()[0])


def _child(phase_s: float, ticks: int, work: int, slack_ns: int, out_fd: int) -> None:
    if slack_ns:
        ctypes.CDLL(None).prctl(PR_SET_TIMERSLACK, slack_ns, 0, 0, 0)
    k = int(time.monotonic() / PERIOD_S) + 50  # a grid 0.5 s ahead: every child starts before it
    late: list[float] = []
    c0 = 0
    for i in range(ticks + WARM_TICKS):
        due = k * PERIOD_S + phase_s
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        late.append(time.monotonic() - due)
        if i == WARM_TICKS:
            c0 = _run_ns()
        _work(work)
        k += 1
    cpu_us = (_run_ns() - c0) / ticks / 1e3
    late = sorted(late[WARM_TICKS:])
    row = [cpu_us, late[len(late) // 2] * 1e6, late[int(len(late) * 0.99)] * 1e6]
    os.write(out_fd, (json.dumps(row) + "\n").encode())


def fleet(procs: int, ticks: int, slack_ns: int, seed: int) -> dict[str, float]:
    """One measurement: ``procs`` stand-ins for ``ticks`` ticks at ``slack_ns``; medians over processes."""
    rng = random.Random(seed)
    r, w = os.pipe()
    pids = []
    for j in range(procs):
        phase = rng.random() * PERIOD_S
        work = 600 if j % 2 else 3000  # vehicle-like ~55 µs, agent-like ~275 µs warm
        pid = os.fork()
        if pid == 0:
            try:
                os.close(r)
                _child(phase, ticks, work, slack_ns, w)
            finally:
                os._exit(0)
        pids.append(pid)
    os.close(w)
    with os.fdopen(r) as f:
        rows = [json.loads(line) for line in f]
    for pid in pids:
        os.waitpid(pid, 0)
    cpu = [x[0] for x in rows]
    return {
        "slack_us": slack_ns / 1e3,
        "cpu_per_tick_us_median": statistics.median(cpu),
        "fleet_cpu_pct": sum(cpu) / (PERIOD_S * 1e6) * 100,
        "late_p50_us_median": statistics.median(x[1] for x in rows),
        "late_p99_us_max": max(x[2] for x in rows),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--procs", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--slack-us", type=float, nargs="+", default=[0.0, 500.0, 2000.0])
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    ticks = int(args.seconds / PERIOD_S)
    rows = []
    print(f"{args.procs} stand-ins, {args.seconds:g} s each, load {os.getloadavg()[0]:.2f} at the start")
    print(f"{'round':>5} {'slack µs':>9} {'CPU/tick µs (median)':>21} {'all, % of a core':>17} "
          f"{'late p50 µs':>12} {'late p99 µs (max)':>18}")  # fmt: skip
    for rnd in range(args.rounds):
        order = args.slack_us if rnd % 2 == 0 else list(reversed(args.slack_us))
        for slack in order:
            row = {"round": rnd + 1, **fleet(args.procs, ticks, int(slack * 1e3), seed=rnd)}
            rows.append(row)
            print(f"{row['round']:>5} {row['slack_us']:>9.0f} {row['cpu_per_tick_us_median']:>21.1f} "
                  f"{row['fleet_cpu_pct']:>17.1f} {row['late_p50_us_median']:>12.0f} "
                  f"{row['late_p99_us_max']:>18.0f}", flush=True)  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
