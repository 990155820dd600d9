"""Paired CPU comparison of the agent process of two (or more) checkouts, one bench_agent run each per round.

Run: ``python benchmarks/agent_ab.py OTHER_CHECKOUT [MORE ...] [--rounds 3] [--seconds 15]``. Each round
runs every checkout's own ``benchmarks/bench_agent.py`` (a real vehicle, a Zenoh leader at 100 Hz, one
follower) one after the other, the order alternating between rounds, so that a shared VM's load falls on
all of them alike; the load average is read before each run. Prints min / median / max per checkout of
the agent's CPU, its main thread, Zenoh's receiving thread and the loop phases, and the load range.
(Not a ``bench_*.py``: ``make bench`` has no second checkout.)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _run(tree: Path, seconds: float) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        out = Path(f.name)
    try:
        subprocess.run(
            [
                sys.executable,
                str(tree / "benchmarks" / "bench_agent.py"),
                "--seconds",
                str(seconds),
                "--json",
                str(out),
            ],
            env=dict(os.environ, PYTHONPATH=str(tree)),
            check=True,
            stdout=subprocess.DEVNULL,
        )
        return dict(json.loads(out.read_text()))
    finally:
        out.unlink(missing_ok=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("others", nargs="+", type=Path, help="other checkouts to compare with this one")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=15.0, help="measured flight time per run [s]")
    args = ap.parse_args(argv)
    trees = [REPO, *(p.resolve() for p in args.others)]
    rows: dict[Path, list[dict]] = {t: [] for t in trees}
    loads: list[float] = []
    for r in range(args.rounds):
        for tree in trees if r % 2 == 0 else trees[::-1]:
            loads.append(os.getloadavg()[0])
            doc = _run(tree, args.seconds)
            rows[tree].append(doc)
            cpu = doc["cpu_by_thread"]
            print(f"round {r + 1} {tree}: agent {100 * sum(cpu.values()):.2f} % (load {loads[-1]:.1f})")

    def fig(doc: dict, what: str) -> float:
        cpu = doc["cpu_by_thread"]
        if what == "agent":
            return 100 * sum(cpu.values())
        if what in ("main", "rx"):
            return 100 * cpu.get(what, 0.0)
        return float(doc.get("tick_cpu_us", {}).get(what, float("nan")))

    print(f"\nload average (1 min) before the runs: {min(loads):.1f}-{max(loads):.1f}")
    what = ["agent", "main", "rx", "read", "periodic", "law", "send"]
    print("checkout | " + " | ".join(f"{w} min/med/max" for w in what))
    for tree in trees:
        cells = []
        for w in what:
            v = [fig(d, w) for d in rows[tree]]
            cells.append(f"{min(v):.2f} / {statistics.median(v):.2f} / {max(v):.2f}")
        print(f"{tree} | " + " | ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
