"""The formation's robustness envelope under link impairment, from the in-process SITL-loop model.

:mod:`heliform.loopsim` flies a mission through a model of the SITL loop (real controller, neighbour
table, vehicle physics and flight modes; impaired links from :mod:`heliform_core.impair`) in seconds, so
a grid of loss × jitter × link scope × seeds runs in minutes. One row per grid point: how many seeds
converged (every follower within 10 cm / 0.05 rad at the end, no crash), the worst final errors, the
minimum separation, crashes and failsafes.

    python benchmarks/bench_robustness.py                          # line-4 and paper-cube, default grid
    python benchmarks/bench_robustness.py --missions line-4 --seeds 4 --grid 0.1,10,10 0,5,5
    python benchmarks/bench_robustness.py --chaos          # also kill agent 3 mid-change, restart it 2 s on
    python benchmarks/bench_robustness.py --variant before # the agent before the robustness changes
    python benchmarks/bench_robustness.py --sitl [--seeds N] [--speed 0.25] [--flight-s 35]
        # issue #7's chaos flight as real processes (gcs.chaos): paper-cube, 10 % + 0-20 ms on every link,
        # agent 3 killed at 3 s and restarted at 5 s, slower than real time; one row per seed
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import tempfile
import time
from pathlib import Path
from typing import Any

from heliform.loopsim import VARIANTS, AgentOutage, LinkImpairments, LoopConfig, run
from heliform_core.impair import parse_impairment_spec
from mission.load import load_file

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = {"line-4": ROOT / "examples" / "line-4.yaml", "paper-cube": ROOT / "examples" / "paper-cube.yaml"}
#: LOSS,DELAY_MS,JITTER_MS (jitter is the half-width: 10,10 = uniform 0..20 ms)
GRID = ("0,0,0", "0.1,0,0", "0,5,5", "0.1,5,5", "0.1,10,10", "0.2,10,10", "0.1,20,20", "0.3,20,20")
SCOPES = {"all": ("gcs", "onboard", "zenoh"), "radio": ("gcs", "zenoh"), "onboard": ("onboard",)}


def fly(mission_name: str, spec: str, scope: str, seed: int, variant: str, chaos: bool) -> dict[str, Any]:
    mission = load_file(MISSIONS[mission_name])
    imp = parse_impairment_spec(spec)
    outages = (AgentOutage(3, 3.0, 5.0),) if chaos else ()
    cfg = LoopConfig(
        LinkImpairments.every(imp, SCOPES[scope]), seed=seed, outages=outages, **VARIANTS[variant]
    )
    t = time.perf_counter()
    r = run(mission, cfg)
    err_m, err_rad = r.worst()
    return {
        "mission": mission_name,
        "spec": spec,
        "scope": scope,
        "seed": seed,
        "variant": variant,
        "converged": r.converged,
        "max_error_m": err_m,
        "max_error_rad": err_rad,
        "min_separation_m": r.min_separation_m,
        "crashed": sum(h.crashed for h in r.helicopters.values()),
        "failsafes": sum(h.failsafes for h in r.helicopters.values()),
        "wall_s": time.perf_counter() - t,
    }


def table(groups: list[list[dict[str, Any]]]) -> str:
    out = [
        f"{'mission':<10} {'loss':>5} {'delay ms':>9} {'scope':<7} {'converged':>9} {'max err m':>10} "
        f"{'max err rad':>11} {'min sep m':>9} {'crashed':>7} {'failsafes':>9}"
    ]
    for rows in groups:
        r0 = rows[0]
        loss, d, j = (float(x) for x in r0["spec"].split(","))
        delay = f"{d - j:g}-{d + j:g}" if j else f"{d:g}"
        em = max(r["max_error_m"] for r in rows)
        er = max(r["max_error_rad"] for r in rows)
        out.append(
            f"{r0['mission']:<10} {loss:>5.0%} {delay:>9} {r0['scope']:<7} "
            f"{sum(r['converged'] for r in rows):>4}/{len(rows):<4} "
            f"{em:>10.3f} {er:>11.3f} {min(r['min_separation_m'] for r in rows):>9.2f} "
            f"{sum(r['crashed'] for r in rows):>7} {sum(r['failsafes'] for r in rows):>9}"
        )
    return "\n".join(out)


def sitl_rows(seeds: int, speed: float, flight_s: float, keep: Path | None) -> list[dict[str, Any]]:
    """The chaos flight as SITL processes, one per seed (``gcs.chaos``); the criteria per flight."""
    from gcs.chaos import OVERLOADED_AGE_P99_MS, TOL_M, TOL_RAD, fly_chaos, judge

    rows = []
    for seed in range(1, seeds + 1):
        with tempfile.TemporaryDirectory(prefix="bench-chaos-") as tmp:
            run_dir = keep / f"seed-{seed}" if keep is not None else Path(tmp)
            run_dir.mkdir(parents=True, exist_ok=True)
            t = time.perf_counter()
            doc, seen = asyncio.run(fly_chaos(run_dir, speed=speed, flight_s=flight_s, seed=seed))
            j = judge(doc, run_dir)
        ok = (
            j["max_error_m"] < TOL_M
            and j["max_error_rad"] < TOL_RAD
            and j["min_separation_m"] > 2.0
            and not j["crashed"]
            and not j["not_flying"]
        )
        wall_s = time.perf_counter() - t
        row = {"seed": seed, "speed": speed, "flight_s": flight_s, "ok": ok, "wall_s": wall_s}
        row.update({k: v for k, v in j.items() if k != "bad"})
        row["rejoined"] = next((e for e in seen if e.startswith("rejoined")), "no")
        row["speed_achieved_min"] = doc.get("speed_achieved_min")
        row["overloaded"] = j["age_p99_ms"] > OVERLOADED_AGE_P99_MS
        rows.append(row)
        print(sitl_table([row]).splitlines()[-1], flush=True)
    return rows


def sitl_table(rows: list[dict[str, Any]]) -> str:
    out = [
        f"{'seed':>4} {'speed':>5} {'flight s':>8} {'ok':>3} {'max err m':>9} {'max err rad':>11} "
        f"{'min sep m':>9} {'crashed':>8} {'age p99 ms':>10} {'speed kept':>10} {'rejoined':>18} "
        f"{'wall s':>6}"
    ]
    for r in rows:
        kept = r["speed_achieved_min"] / r["speed"] if r["speed_achieved_min"] else float("nan")
        out.append(
            f"{r['seed']:>4} {r['speed']:>5g} {r['flight_s']:>8g} {'yes' if r['ok'] else 'NO':>3} "
            f"{r['max_error_m']:>9.3f} {r['max_error_rad']:>11.3f} {r['min_separation_m']:>9.2f} "
            f"{','.join(r['crashed']) or '-':>8} {r['age_p99_ms']:>10.0f} {kept:>10.3f} {r['rejoined']:>18} "
            f"{r['wall_s']:>6.0f}"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--missions", nargs="+", default=list(MISSIONS), choices=list(MISSIONS))
    p.add_argument("--grid", nargs="+", default=list(GRID), metavar="LOSS,DELAY_MS,JITTER_MS")
    p.add_argument("--scopes", nargs="+", default=["all"], choices=list(SCOPES))
    p.add_argument("--seeds", type=int, default=3, help="seeds per grid point (1, 2, ...)")
    p.add_argument("--variant", default="robust", choices=list(VARIANTS))
    p.add_argument("--chaos", action="store_true", help="also kill agent 3 at 3 s and restart it at 5 s")
    p.add_argument("--json", type=Path, help="write every flight here")
    p.add_argument(
        "--sitl",
        action="store_true",
        help="fly issue #7's chaos flight (paper-cube, 10 %% + 0-20 ms, agent 3 killed and restarted) as "
        "real processes instead of the model, --seeds times",
    )
    p.add_argument("--speed", type=float, default=0.25, help="--sitl: simulated s per wall s (default 0.25)")
    p.add_argument("--flight-s", type=float, default=35.0, help="--sitl: simulated seconds (default 35)")
    p.add_argument("--keep", type=Path, help="--sitl: keep each flight's run directory under this one")
    args = p.parse_args(argv)
    if args.sitl:
        t0 = time.perf_counter()
        rows = sitl_rows(args.seeds, args.speed, args.flight_s, args.keep)
        print()
        print(f"chaos flight as SITL processes; {args.seeds} seeds; {time.perf_counter() - t0:.0f} s")
        print(sitl_table(rows))
        if args.json:
            args.json.write_text(json.dumps(rows, indent=1))
        return 0
    logging.getLogger("vehicle_sim").setLevel(logging.CRITICAL)  # crashes are counted in the table
    groups: list[list[dict[str, Any]]] = []
    t0 = time.perf_counter()
    for name in args.missions:
        for scope in args.scopes:
            for spec in args.grid:
                rows = [fly(name, spec, scope, s, args.variant, args.chaos) for s in range(1, args.seeds + 1)]
                groups.append(rows)
                print(table([rows]).splitlines()[-1], flush=True)
    print()
    print(
        f"variant {args.variant}{', agent 3 killed at 3 s, restarted at 5 s' if args.chaos else ''}; "
        f"{args.seeds} seeds per row; {time.perf_counter() - t0:.0f} s"
    )
    print(table(groups))
    if args.json:
        args.json.write_text(json.dumps([r for g in groups for r in g], indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
