"""``heliform sim {l-alpha,l-l,cube}``: the paper's scenarios, simulated in-process."""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from heliform_core import jsondoc, paper
from heliform_core.cliargs import positive_int, positive_s
from heliform_core.io import LALPHA_FRAMES
from heliform_core.mesh import FormationError
from heliform_core.scenario import Scenario, SimResult, run, settling_time, summary
from heliform_core.smc import PAPER_PRESET, PRESET_100HZ, GainBoundError, preset_for_rate

log = logging.getLogger("heliform.sim")

SCENARIOS = {"l-alpha": paper.l_alpha, "l-l": paper.l_l, "cube": paper.cube}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="heliform sim",
        description="Simulate one of the paper's scenarios in-process (all helicopters in one loop).",
    )
    p.add_argument("scenario", choices=sorted(SCENARIOS), help="l-alpha (Sec. 5.1), l-l (5.2), cube (5.3)")
    wind = p.add_mutually_exclusive_group()
    wind.add_argument("--wind", action="store_true", help="the paper's 10 m/s lateral wind (cube: ramped)")
    wind.add_argument("--compare-wind", action="store_true", help="run without and with wind; overlay plots")
    p.add_argument(
        "--mass-scale", type=float, default=1.0, help="plant mass/inertia scale (controller nominal)"
    )
    p.add_argument("--duration", type=positive_s, default=None, help="seconds (default: 30, cube 35)")
    p.add_argument("--rate", type=float, default=1000.0, help="control rate [Hz] (default 1000)")
    p.add_argument(
        "--gains",
        choices=("paper", "rate"),
        default="paper",
        help="paper: k=100, delta=0.1/pi/40 (needs >= 637 Hz); rate: k scaled so Tc k/delta = 0.5 at --rate",
    )
    p.add_argument("--substeps", type=positive_int, default=1, help="RK4 physics steps per control period")
    p.add_argument("--transition", type=float, default=8.0, help="cube: formation-change duration [s]")
    p.add_argument(
        "--lalpha-frame",
        choices=LALPHA_FRAMES,
        default="body",
        help="frame of the l-alpha outputs: body (the leader's, the paper's) or heading (its yaw only)",
    )
    p.add_argument("--json", type=Path, help="write the result document (README: sim JSON)")
    p.add_argument("--plot", type=Path, help="write the figures as PNG into this directory")
    return p


def make_scenario(args: argparse.Namespace, wind: bool) -> Scenario:
    gains = (
        dict(PAPER_PRESET)
        if args.gains == "paper"
        else {s: preset_for_rate(args.rate, s) for s in PRESET_100HZ}
    )
    kw: dict[str, object] = dict(wind=wind, mass_scale=args.mass_scale, rate_hz=args.rate, gains=gains)
    if args.duration is not None:
        kw["duration_s"] = args.duration
    if args.scenario == "cube":
        kw["transition_s"] = args.transition
    sc = SCENARIOS[args.scenario](**kw)  # type: ignore[operator]
    return replace(sc, substeps=args.substeps, lalpha_frame=args.lalpha_frame)


def _fmt(v: float, unit: str) -> str:
    return f"{v:+.4f} {unit}" if math.isfinite(v) else "never"


def report(res: SimResult, doc: dict, elapsed_s: float) -> str:
    lines = [
        f"scenario {doc['scenario']}  wind={'on' if doc['wind'] else 'off'}  rate={doc['rate_hz']:g} Hz  "
        f"duration={doc['duration_s']:g} s  wall={elapsed_s:.2f} s  "
        f"min CoM separation={doc['min_separation_m']:.2f} m",
        "",
        f"{'heli':<5}{'scheme':<9}{'output':<10}{'final error':>14}{'settle':>9}"
        f"{'roll(ss)':>10}{'roll pp':>9}{'T max':>8}{'sat':>7}",
    ]
    for i, hid in enumerate(res.ids):
        v = doc["vehicles"][hid]
        errs = v["final_error"] or v.get("tracking_error", {})
        first = True
        for k, (name, err) in enumerate(errs.items()):
            angle = name.startswith(("alpha", "beta", "psi"))
            tol = 0.01 if angle else 0.02
            st = settling_time(res.t, res.E[:, i, k], tol)
            head = f"{hid:<5}{v['scheme']:<9}" if first else " " * 14
            tail = (
                f"{v['steady_roll_deg']:>9.2f}°{v['roll_pp_last10s_deg']:>8.2f}°"
                f"{v['max_thrust_N']:>7.1f}N{v['saturation_time_s']:>6.2f}s"
                if first
                else ""
            )
            label = name if v["final_error"] else name + "*"
            unit = "rad" if angle else "m"
            settle = f"{st:>8.2f}s" if math.isfinite(st) else f"{'never':>9}"
            lines.append(f"{head}{label:<10}{_fmt(err, unit):>14}{settle}{tail}")
            first = False
    lines.append("")
    lines.append("settle: time after which |error| stays below 2 cm / 0.01 rad; * leader tracking error")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cases = [False, True] if args.compare_wind else [args.wind]
    results: list[tuple[SimResult, dict]] = []
    for wind in cases:
        try:
            sc = make_scenario(args, wind)
            t0 = time.perf_counter()
            res = run(sc)
            elapsed = time.perf_counter() - t0
        except (FormationError, GainBoundError, ValueError) as exc:
            print(f"heliform sim: {exc}", file=sys.stderr)
            return 2
        doc = summary(res)
        results.append((res, doc))
        print(report(res, doc, elapsed))
        print()
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        doc = results[-1][1]
        if len(results) > 1:
            doc = dict(doc, runs=[d for _r, d in results])
        args.json.write_text(jsondoc.dumps(doc, indent=1, default=_json_default))
        log.info("wrote %s", args.json)
    if args.plot:
        from heliform.plots import plot_scenario

        for path in plot_scenario([r for r, _d in results], args.plot):
            log.info("wrote %s", path)
    return 0


def _json_default(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
