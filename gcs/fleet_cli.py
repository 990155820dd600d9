"""``heliform fleet up MISSION``: bring a SITL fleet up, fly the mission, tear everything down."""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import time
from pathlib import Path
from typing import Any

from heliform_core import jsondoc
from heliform_core.cliargs import non_negative_s, port_number, positive_int, positive_s, speed, speed_or_auto

from . import stoppable


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="heliform fleet", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)
    up = sub.add_parser("up", help="start one vehicle and one agent per helicopter and fly the mission")
    up.add_argument("mission", type=Path, help="formation mission file (YAML)")
    up.add_argument(
        "--duration",
        type=positive_s,
        help="simulated seconds of flight after the start (default: the mission's simulation duration, "
        "else 30)",
    )
    up.add_argument(
        "--speed",
        type=speed_or_auto,
        default=1.0,
        metavar="X|auto",
        help="simulated seconds per wall second for every vehicle and agent (default 1; e.g. 0.25 to fly "
        "a fleet too big for real time on this machine; auto: the highest speed <= 1 this machine's cores "
        "carry the fleet at, by the estimate of gcs.capacity): --duration, the mission's times and "
        "--impair are simulated time",
    )
    up.add_argument("--run-dir", type=Path, help="run directory (default runs/fleet-<time>)")
    up.add_argument("--json", type=Path, help="copy summary.json here")
    up.add_argument("--quiet", action="store_true", help="no live status table")
    up.add_argument(
        "--strict",
        action="store_true",
        help=f"exit with status {STRICT_EXIT} when the flight ends with a warning: a process that exited in "
        "flight, a vehicle that crashed, an agent not flying its slot at the end (for tests and scripts; "
        "default: exit 0, the warnings on stderr)",
    )
    up.add_argument(
        "--gcs-port",
        type=port_number,
        default=0,
        help="UDP port of the fleet's ground-station link (default 0: OS-assigned; see fleet.json gcs.url)",
    )
    up.add_argument(
        "--forward",
        action="append",
        default=[],
        metavar="URL",
        help="also send everything the fleet port receives to udpout:HOST:PORT, and route that "
        "listener's replies back to the vehicles (repeatable): e.g. heliform gcs status --port PORT",
    )
    up.add_argument(
        "--signing-key",
        type=Path,
        metavar="FILE",
        help="MAVLink 2 signing key (64 hex digits) for every vehicle, agent and this GCS",
    )
    up.add_argument(
        "--restart-agents",
        action="store_true",
        help="start an agent that exits in flight again (at most 3 times per helicopter), as a companion "
        "computer's supervisor would; it rejoins its slot (default: its vehicle's failsafe holds it)",
    )
    up.add_argument(
        "--fork-server",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fork every vehicle and agent from one warmed interpreter (gcs.forkserver; the default) or, "
        "with --no-fork-server, start each afresh: forked, they share compiled code and imports (less CPU "
        "per tick, less memory, a light start)",
    )
    up.add_argument(
        "--wind-tau",
        type=non_negative_s,
        metavar="S",
        help="every agent's wind estimate time constant (heliform agent --wind-tau; default the agent's, "
        "0.5 s; 0: none, the law's model in still air as the paper's)",
    )
    from .impaired import add_arguments as add_impair_arguments

    add_impair_arguments(up)
    from .clock_faults import add_arguments as add_clock_arguments

    add_clock_arguments(up)
    b = sub.add_parser("bench", help="fleets of growing size: real-time factor, misses, latencies, CPU, RSS")
    b.add_argument(
        "--max", type=positive_int, default=32, help="largest fleet to try (sizes 4, 8, 16, ... up to it)"
    )
    b.add_argument(
        "--flight-s", type=positive_s, default=15.0, help="seconds of flight per size (default 15)"
    )
    b.add_argument("--json", type=Path, help="write the figures (with max_realtime_fleet) here")
    b.add_argument(
        "--speed",
        type=speed,
        default=1.0,
        metavar="X",
        help="fly every size at X simulated seconds per wall second (default 1): the verdict is then whether "
        "a size keeps up with X (factor >= 0.99 of it, misses < 1 %%), e.g. to check fleet up --speed auto",
    )
    b.add_argument(
        "--repeat",
        type=positive_int,
        default=1,
        metavar="K",
        help="fly each size K times; its row is the median run (default 1)",
    )
    b.add_argument(
        "--keep-runs",
        type=Path,
        metavar="DIR",
        help="keep every size's run directory as DIR/fleet-<N> (default: keep only the sizes that failed, "
        "under runs/fleet-bench-<time>/)",
    )
    b.add_argument(
        "--fork-server",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="fly every size with forked processes, as fleet up does by default (--no-fork-server: each "
        "process started afresh)",
    )
    return p


def _bench(args: argparse.Namespace) -> int:
    from .fleet_bench import BenchInterrupted, bench, kept_lines, table

    speed = args.speed
    sizes = [n for n in (4, 8, 16, 32, 64, 128, 254) if n <= args.max] or [args.max]
    status = 0
    try:
        doc = bench(
            sizes, args.flight_s, args.keep_runs, args.repeat, fork_server=args.fork_server, speed=speed
        )
    except BenchInterrupted as exc:
        doc = exc.doc
        terminated = doc["interrupted"] == "SIGTERM"
        status = stoppable.TERMINATED_EXIT if terminated else 130
        said = "terminated (SIGTERM)" if terminated else "interrupted"
        print(
            f"heliform fleet bench: {said}; every process stopped; the {len(doc['sizes'])} sizes flown to "
            "their end follow",
            file=sys.stderr,
        )
    print(table(doc["sizes"]))
    print("\n".join(kept_lines(doc)))
    if args.json:
        args.json.write_text(jsondoc.dumps(doc, indent=1))
    return status


#: ``fleet up --strict``'s exit status for a flight that flew to its end with warnings (1: it failed to fly,
#: 2: bad arguments or mission, 130: interrupted, 143: terminated).
STRICT_EXIT = 3


def exit_status(warnings: list[str], strict: bool) -> int:
    """``fleet up``'s exit status for a flight that ran to its end with these :func:`status_warnings`: 0,
    or under ``--strict`` :data:`STRICT_EXIT` if there are any."""
    return STRICT_EXIT if strict and warnings else 0


def status_warnings(summary: dict[str, Any]) -> list[str]:
    """One line per vehicle or agent process that exited in flight (``process_exits``), then per
    helicopter one per crash of its vehicle (``crashes``) and one if its agent did not end the flight
    flying its slot (its last status is not ``ok``): e.g. a follower that never heard its leader and
    stayed on the ground, whose final errors are simply missing from the table above."""
    from .fleet_run import ProcessExit

    out = [ProcessExit.from_doc(e).describe() for e in summary.get("process_exits", [])]
    for h, v in sorted(summary.get("vehicles", {}).items(), key=lambda kv: int(kv[0])):
        for t in v.get("crashes") or ():
            out.append(f"helicopter {h}'s vehicle crashed at t={t:.1f} s (vehicle-{h}.log)")
        status = v.get("status")
        if status != "ok":
            out.append(f"helicopter {h} ended the flight with agent status {status!r} (agent-{h}.log)")
    return out


def _preflight(args: argparse.Namespace, impaired: bool) -> str | None:
    """What stops ``fleet up`` before it starts anything (None: nothing): an unusable signing key, a
    ground-station port another process holds."""
    if args.signing_key is not None:
        if impaired:
            return "--signing-key and --impair together: an impaired fleet's links are not signed"
        from heliform_core.signing import SigningKeyError, load_key

        try:
            load_key(args.signing_key)
        except SigningKeyError as exc:
            return f"--signing-key: {exc}"
    if args.gcs_port:
        import socket

        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            try:
                probe.bind(("127.0.0.1", args.gcs_port))
            except OSError as exc:
                return f"--gcs-port {args.gcs_port}: cannot listen on udp 127.0.0.1:{args.gcs_port}: " + (
                    exc.strerror or str(exc)
                )
    return None


def _cut_short(run_dir: Path, json_copy: Path | None) -> str:
    """For a flight that ended early: where its summary is (copied to ``--json`` too), or ''."""
    summary = run_dir / "summary.json"
    if not summary.exists():  # ended before the start: nothing was flown
        return ""
    try:
        at_s = json.loads(summary.read_text())["interrupted"]["at_mission_s"]
    except (ValueError, KeyError, TypeError):
        at_s = None
    if json_copy:
        shutil.copy(summary, json_copy)
    when = f" at mission time {at_s:.1f} s" if isinstance(at_s, float | int) else ""
    return f"; the flight's summary{when}: {summary}"


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    if args.command == "bench":
        return _bench(args)
    from mission.load import load_file_advised
    from mission.model import MissionError

    try:
        mission, advice = load_file_advised(args.mission)
    except MissionError as exc:
        for prob in exc.problems:
            print(str(prob), file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"heliform fleet: {exc}", file=sys.stderr)
        return 2
    from .capacity import advice as capacity_advice
    from .capacity import fitting_speed, fleet_cores, usable_cores

    cores, n = usable_cores(), len(mission.fleet)
    if args.speed == "auto":
        fit = fitting_speed(n, cores)
        if fit is None:
            print(
                f"heliform fleet: --speed auto: {n} helicopters do not fit this machine's {cores} cores at "
                f"any speed (each costs ~{fleet_cores(1, 0.0) * 100:.1f} % of a core standing still): fly "
                "fewer or use more cores",
                file=sys.stderr,
            )
            return 2
        speed = fit
        print(
            f"--speed auto: {speed:g} ({n} helicopters, {cores} cores: about {fleet_cores(n, speed):.1f} "
            "cores by the estimate)",
            file=sys.stderr,
        )
    else:
        speed = args.speed
        if warning := capacity_advice(n, cores, speed):
            print(f"warning: {warning}", file=sys.stderr)
    for a in advice:
        print(f"warning: {a}", file=sys.stderr)
    sim = mission.simulation
    duration = args.duration or (sim.duration_s if sim and sim.duration_s else 30.0)
    run_dir = args.run_dir or Path("runs") / time.strftime("fleet-%Y%m%d-%H%M%S")
    from .fleet_run import fleet_up
    from .forward import ForwardUrlError, parse_target

    try:
        for url in args.forward:
            parse_target(url)
    except ForwardUrlError as exc:
        print(f"heliform fleet: --forward: {exc}", file=sys.stderr)
        return 2

    from .impaired import ImpairmentError, impaired_fleet_up, impairment_from_args

    try:
        impaired = impairment_from_args(args)
    except ImpairmentError as exc:
        print(f"heliform fleet: {exc}", file=sys.stderr)
        return 2
    from .clock_faults import ClockFaultError, clock_faults_from_args

    try:
        clocks = clock_faults_from_args(args)
        clocks.check({f.sysid for f in mission.fleet})
    except ClockFaultError as exc:
        print(f"heliform fleet: {exc}", file=sys.stderr)
        return 2
    if (why := _preflight(args, impaired is not None)) is not None:
        print(f"heliform fleet: {why}", file=sys.stderr)
        return 2
    try:
        if impaired is None:
            doc = stoppable.run(
                fleet_up(
                    mission,
                    run_dir,
                    duration,
                    speed,
                    status=not args.quiet,
                    gcs_port=args.gcs_port,
                    forward=args.forward,
                    signing_key_file=args.signing_key,
                    clocks=clocks,
                    restart_agents=args.restart_agents,
                    fork_server=args.fork_server,
                    wind_tau_s=args.wind_tau,
                )
            )
        else:
            doc = stoppable.run(
                impaired_fleet_up(
                    mission,
                    run_dir,
                    duration,
                    impaired[0],
                    args.impair_seed,
                    speed,
                    status=not args.quiet,
                    gcs_port=args.gcs_port,
                    forward=args.forward,
                    links=impaired[1],
                    clocks=clocks,
                    restart_agents=args.restart_agents,
                    fork_server=args.fork_server,
                    wind_tau_s=args.wind_tau,
                )
            )
    except (RuntimeError, TimeoutError) as exc:
        print(f"heliform fleet: {exc} (logs in {run_dir}){_cut_short(run_dir, args.json)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        cut = _cut_short(run_dir, args.json)
        print(f"heliform fleet: interrupted; every process stopped{cut}", file=sys.stderr)
        return 130
    except stoppable.Terminated:
        cut = _cut_short(run_dir, args.json)
        print(f"heliform fleet: terminated (SIGTERM); every process stopped{cut}", file=sys.stderr)
        return stoppable.TERMINATED_EXIT
    print(json.dumps({h: v["final_error"] for h, v in doc["vehicles"].items()}, indent=1))
    print(f"min separation {doc['min_separation_m']:.2f} m; run directory {run_dir}")
    warnings = status_warnings(doc)
    for line in warnings:
        print(f"warning: {line}", file=sys.stderr)
    if args.json:
        shutil.copy(run_dir / "summary.json", args.json)
    return exit_status(warnings, args.strict)
