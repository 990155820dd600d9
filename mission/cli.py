"""``heliform mission``: check formation mission files, show their MAVLink items, simulate them.

Exit status: 0 valid, 2 invalid (every problem printed on stderr as ``FILE:LINE: KEY.PATH: ... [rule: R]``),
1 an internal error (reported in one line, never a traceback; ``-v`` logs the traceback). ``check`` also
prints the advice on a valid mission (:mod:`mission.advice`) on stderr as ``warning: FILE:LINE: ...``; it
does not change the exit status.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections.abc import Sequence

from .items import encode
from .load import load_file, load_file_advised
from .model import Mission, MissionError, Problem
from .scenario import mission_error_gains, phase_reports, to_scenario, unsimulated_entries

log = logging.getLogger("heliform.mission")

COMMAND_NAMES = {
    31010: "HEADER",
    31011: "MEMBER",
    31012: "FORMATION",
    31013: "SLOT",
    31014: "TIMELINE",
    31000: "PATH",
    31001: "WAYPOINT",
    31002: "VELOCITY",
    31003: "CONTROL",
    31004: "TEXT",
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="heliform mission",
        description="Formation mission files (format_version 1): validate, encode, simulate.",
    )
    p.add_argument(
        "-v", "--verbose", action="store_true", help="log details (and tracebacks of internal errors)"
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="{check,items}")
    c = sub.add_parser(
        "check",
        help="validate a mission file and print its summary",
        description="Check the schema and every semantic rule (mesh rules, gains vs rate, timeline, "
        "separation). With --simulate, also fly it in the in-process simulator and report the peak "
        "thrust and minimum separation of each formation change.",
    )
    c.add_argument("file", help="mission YAML file")
    c.add_argument("--simulate", action="store_true", help="batch-simulate the mission in-process")
    i = sub.add_parser("items", help="print the MAVLink mission items the file encodes to")
    i.add_argument("file", help="mission YAML file")
    return p


def summary(m: Mission, file: str) -> str:
    topo = {t.sysid: t for t in m.topology}
    lines = [f"{file}: OK  mission {m.name or '(unnamed)'}  format_version {m.format_version}"]
    lines.append(f"helicopters ({len(m.fleet)}):")
    gains = mission_error_gains(m)
    for f in m.fleet:
        t = topo[f.sysid]
        lead = f" follows {', '.join(str(x) for x in t.leaders)}" if t.leaders else ""
        name = f" {f.name!r}" if f.name else ""
        g = gains.get(str(f.sysid), (1.0, ""))
        gain = f"  error gain {g[0]:.2f} (from {g[1]})" if g[0] > 1.0 + 1e-6 else ""
        lines.append(f"  {f.sysid:>3}{name}  {t.scheme}{lead}  start {list(f.start_m)} m{gain}")
    lines.append(f"formations ({len(m.formations)}):")
    for fs in m.formations:
        tag = "  (initial)" if fs.name == m.initial_formation else ""
        lines.append(f"  {fs.name}: {len(fs.slots)} slots{tag}")
    lines.append(f"timeline ({len(m.timeline)}):")
    for e in m.timeline:
        when = f"at {e.at_s:g} s" if e.at_s is not None else f"on command {e.on_command!r}"
        lines.append(f"  {when}: -> {e.formation} ({e.transition_s:g} s transition)")
    p = m.path
    start = list(p.start_m) if p.start_m is not None else "the first leader's start"
    if p.velocity_mps is not None:
        lines.append(f"path: straight at {list(p.velocity_mps)} m/s from {start}, yaw {p.psi_deg:g} deg")
    else:
        lines.append(f"path: {len(p.waypoints)} waypoints from {start}, corner blend {p.blend_s:g} s")
    over = f" + overrides ({', '.join(g.scheme for g in m.control.gains)})" if m.control.gains else ""
    lines.append(
        f"control: {m.control.rate_hz:g} Hz, gains preset {m.control.gains_preset}{over}, "
        f"l-α frame {m.control.lalpha_frame}"
    )
    lines.append(f"encoding: {len(encode(m))} MISSION_ITEM_INT items")
    return "\n".join(lines)


def simulate(m: Mission) -> str:
    sc = to_scenario(m)
    from heliform_core.scenario import run

    t0 = time.perf_counter()
    res = run(sc)
    wall = time.perf_counter() - t0
    lines = [
        f"simulated {sc.duration_s:g} s at {sc.rate_hz:g} Hz in {wall:.2f} s (in-process, nominal model, "
        f"mass scale {m.simulation.mass_scale if m.simulation else 1.0:g})",
        f"{'phase':<44}{'peak thrust':>14}{'after 1 s':>11}{'min separation':>22}",
    ]
    for ph in phase_reports(res):
        sep = f"{ph.min_separation_m:.2f} m ({ph.closest_pair[0]}-{ph.closest_pair[1]})"
        lines.append(
            f"{ph.label:<44}{ph.peak_thrust_n:>8.2f} N ({ph.peak_thrust_helicopter})"
            f"{ph.peak_thrust_after_1s_n:>9.2f} N"
            f"{sep:>22}"
        )
    lines.append(f"overall minimum CoM separation: {res.min_separation_m:.2f} m")
    for e in unsimulated_entries(m):
        lines.append(
            f"not simulated: on command {e.on_command!r} -> {e.formation} (no simulation.commands time)"
        )
    if not math.isfinite(float(res.X.sum())):
        lines.append("warning: the simulation diverged")
    return "\n".join(lines)


def items_table(m: Mission) -> str:
    rows = [
        f"{'seq':>4} {'cmd':>5} {'name':<10}{'frm':>4} {'param1':>12}{'param2':>12}{'param3':>12}"
        f"{'param4':>12}{'x':>12}{'y':>12}{'z':>10}"
    ]
    for it in encode(m):
        rows.append(
            f"{it.seq:>4} {it.command:>5} {COMMAND_NAMES.get(it.command, '?'):<10}{it.frame:>4} "
            f"{it.param1:>12.6g}{it.param2:>12.6g}{it.param3:>12.6g}{it.param4:>12.6g}{it.x:>12}{it.y:>12}"
            f"{it.z:>10.6g}"
        )
    return "\n".join(rows)


def _run(args: argparse.Namespace) -> int:
    advice: list[Problem] = []
    try:
        if args.command == "check":
            m, advice = load_file_advised(args.file)
        else:
            m = load_file(args.file)
    except MissionError as exc:
        for p in exc.problems:
            print(str(p), file=sys.stderr)
        n = len(exc.problems)
        print(f"{args.file}: {n} problem{'s' if n != 1 else ''}", file=sys.stderr)
        return 2
    if args.command == "items":
        print(items_table(m))
        return 0
    print(summary(m, args.file))
    for a in advice:
        print(f"warning: {a}", file=sys.stderr)
    if args.simulate:
        print()
        print(simulate(m))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:  # --help (0) or a usage error (2): argparse has printed it
        return int(exc.code) if isinstance(exc.code, int) else 2
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.WARNING, format="%(message)s")
    try:
        return _run(args)
    except MissionError as exc:  # e.g. from encode of a value the loader let through
        for p in exc.problems:
            print(str(p), file=sys.stderr)
        return 2
    except Exception as exc:  # the CLI edge: one line, never a traceback
        log.debug("internal error", exc_info=True)
        print(f"heliform mission: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
