"""How line-4's final formation errors grow with link impairment (loss, delay, jitter) in a SITL fleet.

Flies ``examples/line-4.yaml`` with ``heliform fleet up --impair`` machinery (:mod:`gcs.impaired`: an
impairing ``heliform relay`` in front of the chosen links) once per impairment and link scope, and prints
one row per flight: the largest final follower error (length/height [m], angle [rad]), the minimum
separation, and whether the formation converged (lengths < 0.10 m and angles < 0.05 rad, as in
tests/test_fleet_sitl.py). Scopes: ``all`` = GCS, agent-vehicle and Zenoh links; ``radio`` = GCS and
Zenoh only (the agent-vehicle link is onboard: a serial line or loopback on a real helicopter).

    python benchmarks/bench_impairment.py                       # the default grid, ~12 min
    python benchmarks/bench_impairment.py --repeats 3           # three seeds per point (crashes are random)
    python benchmarks/bench_impairment.py --scopes all --grid 0.1,0,20 --json out.json
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import tempfile
from pathlib import Path
from typing import Any

from gcs.impaired import LINKS, impaired_fleet_up
from heliform_core.impair import parse_impairment_spec
from mission.load import load_file

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "examples" / "line-4.yaml"
#: LOSS,DELAY_MS,JITTER_MS
GRID = ("0,0,0", "0.1,0,0", "0.3,0,0", "0,50,20", "0,100,20")
SCOPES = {"all": LINKS, "radio": ("gcs", "zenoh"), "onboard": ("onboard",)}


def errors(doc: dict[str, Any]) -> tuple[float, float]:
    """(largest |length/height error| [m], largest |angle error| [rad]) over the followers at the end."""
    worst_m = worst_rad = 0.0
    for v in doc["vehicles"].values():
        if v["scheme"] == "leader":
            continue
        fe = v.get("final_error") or {}
        if len(fe) < 4:
            return math.inf, math.inf
        for name, err in fe.items():
            e = abs(err) if math.isfinite(err) else math.inf
            if name.startswith(("alpha", "psi")):
                worst_rad = max(worst_rad, e)
            else:
                worst_m = max(worst_m, e)
    return worst_m, worst_rad


def fly(spec: str, scope: str, seed: int, run_dir: Path) -> dict[str, Any]:
    mission = load_file(MISSION)
    duration = float(mission.simulation.duration_s if mission.simulation else 35.0)
    imp = parse_impairment_spec(spec)
    try:
        doc = asyncio.run(
            impaired_fleet_up(mission, run_dir, duration, imp, seed, status=False, links=SCOPES[scope])
        )
    except (RuntimeError, TimeoutError) as exc:
        return {"spec": spec, "scope": scope, "error": str(exc)}
    err_m, err_rad = errors(doc)
    crashed = sum(
        "crashed" in (run_dir / f"vehicle-{s}.log").read_text(errors="replace") for s in doc["vehicles"]
    )
    return {
        "spec": spec,
        "scope": scope,
        "max_error_m": err_m,
        "max_error_rad": err_rad,
        "min_separation_m": doc["min_separation_m"],
        "crashed": crashed,
        "neighbour_age_p50_ms": max(
            (v["neighbour_age_p50_ms"] or 0.0 for v in doc["vehicles"].values() if v["scheme"] != "leader"),
            default=math.nan,
        ),
        "converged": err_m < 0.10 and err_rad < 0.05 and not crashed,
    }


def table(rows: list[dict[str, Any]]) -> str:
    out = [
        f"{'loss':>5} {'delay ms':>9} {'scope':<6} {'max err m':>10} {'max err rad':>11} {'min sep m':>9} "
        f"{'nbr age ms':>10} {'crashed':>7} {'converged':>9}"
    ]
    for r in rows:
        loss, d, j = r["spec"].split(",")
        delay = f"{d}±{j}" if float(j) else d
        if "error" in r:
            out.append(f"{float(loss):>5.0%} {delay:>9} {r['scope']:<6} failed: {r['error']}")
            continue
        out.append(
            f"{float(loss):>5.0%} {delay:>9} {r['scope']:<6} {r['max_error_m']:>10.3f} "
            f"{r['max_error_rad']:>11.3f} "
            f"{r['min_separation_m']:>9.2f} {r['neighbour_age_p50_ms']:>10.1f} {r['crashed']:>7} "
            f"{'yes' if r['converged'] else 'NO':>9}"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--grid", nargs="+", default=list(GRID), metavar="LOSS,DELAY_MS,JITTER_MS")
    p.add_argument("--scopes", nargs="+", default=["all", "radio"], choices=list(SCOPES))
    p.add_argument("--seed", type=int, default=1, help="relay seed of the first repeat (then +1, +2, ...)")
    p.add_argument("--repeats", type=int, default=1, help="flights per impairment and scope, one seed each")
    p.add_argument("--json", type=Path, help="write the rows here")
    p.add_argument("--keep", type=Path, help="keep the run directories under this directory")
    args = p.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-impair-") as tmp:
        base = args.keep or Path(tmp)
        for scope in args.scopes:
            for k, spec in enumerate(args.grid):
                if scope != args.scopes[0] and not any(float(x) for x in spec.split(",")):
                    continue  # no impairment: the same flight whatever the scope
                for rep in range(args.repeats):
                    row = fly(spec, scope, args.seed + rep, base / f"{scope}-{k}-{rep}")
                    row["seed"] = args.seed + rep
                    rows.append(row)
                    print(table([row]).splitlines()[-1], flush=True)
    print()
    print(table(rows))
    print()
    for scope in args.scopes:
        parts = []
        for spec in args.grid:
            mine = [r for r in rows if r["scope"] == scope and r["spec"] == spec]
            if mine:
                parts.append(f"{spec}: {sum(bool(r.get('converged')) for r in mine)}/{len(mine)}")
        print(
            f"{scope}: flights converged (< 10 cm, no crash) per LOSS,DELAY_MS,JITTER_MS: {'; '.join(parts)}"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
