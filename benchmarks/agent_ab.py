"""Paired CPU comparison of the agent process of two (or more) checkouts or interpreters, one bench_agent
run each per round.

Run: ``python benchmarks/agent_ab.py [OTHER_CHECKOUT ...] [--python PY ...] [--rounds 3] [--seconds 15]``.
Each round runs every contestant's ``benchmarks/bench_agent.py`` (a real vehicle, a Zenoh leader at 100
Hz, one follower) one after the other, the order alternating between rounds, so that a shared VM's load
falls on all of them alike; the load average is read before each run. The contestants: this checkout,
each other checkout, and this checkout under each ``--python`` interpreter (a virtual environment's python
with the project installed; the vehicle and agent processes run on it too). Prints min / median / max per
contestant of the agent's CPU, its main thread, Zenoh's receiving thread, the loop phases and the
vehicle's CPU, each contestant's median difference from the first over the rounds, and the load range.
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


def _run(tree: Path, python: str, seconds: float) -> dict:
    with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
        out = Path(f.name)
    try:
        subprocess.run(
            [
                python,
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
    ap.add_argument("others", nargs="*", type=Path, help="other checkouts to compare with this one")
    ap.add_argument(
        "--python",
        action="append",
        default=[],
        metavar="PY",
        help="also run this checkout under interpreter PY (repeatable)",
    )
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=15.0, help="measured flight time per run [s]")
    args = ap.parse_args(argv)
    if not args.others and not args.python:
        ap.error("nothing to compare with: give another checkout or --python")
    runs = [
        (REPO, sys.executable),
        *((p.resolve(), sys.executable) for p in args.others),
        *((REPO, py) for py in args.python),
    ]
    label = {run: str(run[0]) if run[1] == sys.executable else f"{run[0]} on {run[1]}" for run in runs}
    rows: dict[tuple[Path, str], list[dict]] = {run: [] for run in runs}
    loads: list[float] = []
    for r in range(args.rounds):
        for run in runs if r % 2 == 0 else runs[::-1]:
            loads.append(os.getloadavg()[0])
            doc = _run(*run, args.seconds)
            rows[run].append(doc)
            cpu = doc["cpu_by_thread"]
            print(f"round {r + 1} {label[run]}: agent {100 * sum(cpu.values()):.2f} % (load {loads[-1]:.1f})")

    def fig(doc: dict, what: str) -> float:
        cpu = doc["cpu_by_thread"]
        if what == "agent":
            return 100 * sum(cpu.values())
        if what in ("main", "rx"):
            return 100 * cpu.get(what, 0.0)
        if what == "vehicle":
            return 100 * float(doc["vehicle_cpu"])
        return float(doc.get("tick_cpu_us", {}).get(what, float("nan")))

    print(f"\nload average (1 min) before the runs: {min(loads):.1f}-{max(loads):.1f}")
    what = ["agent", "main", "rx", "read", "periodic", "law", "send", "vehicle"]
    print("contestant | " + " | ".join(f"{w} min/med/max" for w in what))
    for run in runs:
        cells = []
        for w in what:
            v = [fig(d, w) for d in rows[run]]
            cells.append(f"{min(v):.2f} / {statistics.median(v):.2f} / {max(v):.2f}")
        print(f"{label[run]} | " + " | ".join(cells))
    first = rows[runs[0]]
    for run in runs[1:]:  # paired by round: each round's runs shared that round's load
        cells = []
        for w in what:
            diffs = [fig(b, w) - fig(a, w) for a, b in zip(first, rows[run], strict=True)]
            cells.append(f"{statistics.median(diffs):+.2f}")
        print(f"{label[run]} minus the first, median of the rounds | " + " | ".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
