"""What ±50 ms host-clock errors do to line-4, with and without clock agreement, in a SITL fleet.

Flies ``examples/line-4.yaml`` (``heliform fleet up`` machinery) three times: one shared clock; agents 2,
3, 4 with clocks +50, −50, +50 ms off and clock sync on; the same offsets with ``--clock-sync off``.
Prints one row per flight: each follower's estimated fleet-clock offset (lead's clock minus its own,
expected −50, +50, −50 ms), the agents' own largest final error (what they believe), the *true* mean
length error of each follower over the last 4 s from the vehicles' telemetry (:mod:`gcs.truth`), and
how far apart on the host clock the agents took the start and the commanded regroup.

    python benchmarks/bench_clock.py                 # three flights, ~3 min
    python benchmarks/bench_clock.py --offset-ms 20 --json out.json
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import tempfile
from pathlib import Path
from typing import Any

from gcs.clock_faults import ClockFaults
from gcs.fleet_run import fleet_up
from gcs.truth import lalpha_errors
from mission.load import load_file

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "examples" / "line-4.yaml"


def fly(name: str, clocks: ClockFaults, run_dir: Path) -> dict[str, Any]:
    mission = load_file(MISSION)
    duration = float(mission.simulation.duration_s if mission.simulation else 35.0)
    doc = asyncio.run(fleet_up(mission, run_dir, duration, status=False, clocks=clocks))
    true = lalpha_errors(run_dir, mission, "trail", duration - 4.0, duration, doc["start_ns"])
    believed = max(
        (
            abs(e)
            for v in doc["vehicles"].values()
            if v["scheme"] != "leader"
            for e in v["final_error"].values()
        ),
        default=math.nan,
    )
    spread: dict[str, float] = {}
    instants: dict[str, list[int]] = {}
    for s in doc["vehicles"]:
        stats = json.loads((run_dir / f"agent-{s}.json").read_text())
        for ev in stats["clock"]["instants"]:
            instants.setdefault(ev["label"], []).append(ev["host_ns"])
    for label, ts in instants.items():
        spread[label] = (max(ts) - min(ts)) * 1e-6
    return {
        "name": name,
        "injected_ms": {s: clocks.offsets_ms.get(int(s), 0.0) for s in doc["vehicles"]},
        "estimated_ms": {s: v["clock"]["fleet_offset_ms"] for s, v in doc["vehicles"].items()},
        "uncertainty_ms": {s: v["clock"]["uncertainty_ms"] for s, v in doc["vehicles"].items()},
        "believed_max_error": believed,
        "true_length_error_m": {s: next(iter(e.values())) for s, e in true.items()},
        "true_errors": true,
        "instant_spread_ms": spread,
        "min_separation_m": doc["min_separation_m"],
    }


def table(rows: list[dict[str, Any]]) -> str:
    out = [
        f"{'flight':<16} {'est. offset 2/3/4 ms':>22} {'agents believe':>14} {'true l12/l23/l34 m':>24} "
        f"{'start/regroup spread ms':>24}"
    ]
    for r in rows:
        est = "/".join(f"{r['estimated_ms'].get(s, math.nan):+.2f}" for s in ("2", "3", "4"))
        tl = "/".join(f"{r['true_length_error_m'].get(s, math.nan):+.4f}" for s in ("2", "3", "4"))
        sp = "/".join(f"{r['instant_spread_ms'].get(k, math.nan):.2f}" for k in ("start", "trail"))
        out.append(f"{r['name']:<16} {est:>22} {r['believed_max_error']:>14.4f} {tl:>24} {sp:>24}")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--offset-ms", type=float, default=50.0, help="injected error: +X, -X, +X on 2, 3, 4")
    p.add_argument("--json", type=Path, help="write the rows here")
    p.add_argument("--keep", type=Path, help="keep the run directories under this directory")
    args = p.parse_args(argv)
    x = args.offset_ms
    offsets = {2: x, 3: -x, 4: x}
    flights = [
        ("one clock", ClockFaults()),
        ("offsets, sync", ClockFaults(offsets, sync=True)),
        ("offsets, no sync", ClockFaults(offsets, sync=False)),
    ]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-clock-") as tmp:
        base = args.keep or Path(tmp)
        for k, (name, clocks) in enumerate(flights):
            rows.append(fly(name, clocks, base / f"flight-{k}"))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(table(rows))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
