"""``heliform agent --sysid N``: the onboard formation-control agent of one helicopter."""

from __future__ import annotations

import argparse
import gc
import logging
import math
import signal
import sys
from dataclasses import replace
from pathlib import Path

from heliform_core.cliargs import non_negative_s, positive_s, speed

from .zenoh_link import RUNTIME_AGENT, ZenohConfig, configure_runtime


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="heliform agent",
        description="Onboard controller: reads its vehicle over MAVLink, exchanges neighbour states over "
        "Zenoh, runs the formation law and streams SET_ACTUATOR_CONTROL_TARGET.",
    )
    p.add_argument("--sysid", type=int, required=True, help="MAVLink system id of this helicopter (1..254)")
    p.add_argument("--fleet", default="default", help="fleet name: the Zenoh key space heliform/<fleet>/...")
    p.add_argument(
        "--vehicle", default="", help="vehicle onboard link (default udpout:127.0.0.1:<14540+sysid>)"
    )
    p.add_argument("--zenoh-mode", choices=("peer", "client"), default="peer", help="default peer")
    p.add_argument(
        "--zenoh-listen",
        action="append",
        default=[],
        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7448 (repeatable)",
    )
    p.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        help="Zenoh endpoint (peer or router) to connect to (repeatable)",
    )
    p.add_argument(
        "--zenoh-gossip",
        choices=("on", "off"),
        default="on",
        help="peer mode: learn of further peers from the connected ones and link to them too (default "
        "on); off: link only to the --zenoh-connect endpoints and to whoever connects",
    )
    p.add_argument(
        "--zenoh-auth",
        metavar="FILE",
        help="fleet credentials file (lines user:password; the first is this agent's): Zenoh sessions "
        "without valid credentials are refused",
    )
    p.add_argument("--stats-file", type=Path, help="write loop and formation figures here as JSON on exit")
    p.add_argument("--signing-key", type=Path, help="MAVLink 2 signing key file (64 hex digits)")
    p.add_argument("--no-offboard", action="store_true", help="never ask the vehicle for offboard mode")
    p.add_argument(
        "--clock-sync",
        choices=("on", "off"),
        default="on",
        help="agree on the fleet clock (the lead's) with the peers over Zenoh (default on); off: take "
        "this host's clock as the fleet's",
    )
    p.add_argument(
        "--clock-offset-ms",
        type=float,
        default=0.0,
        metavar="MS",
        help="fault injection: shift every clock reading of this agent by MS milliseconds",
    )
    p.add_argument(
        "--speed",
        type=speed,
        default=1.0,
        metavar="X",
        help="simulated seconds per wall second, as the fleet's vehicles run (default 1): fleet time, "
        "the control period and every threshold are simulated time; give every agent the same X",
    )
    p.add_argument(
        "--wind-tau",
        type=non_negative_s,
        metavar="S",
        help="time constant of the wind estimate the law's model flies in, from this helicopter's own "
        "ODOMETRY [simulated s] (default 0.5, heliform_core.windest.TAU_S); 0: none, the paper's "
        "still-air model",
    )
    p.add_argument("--duration", type=positive_s, help="exit after this many (simulated) seconds")
    p.add_argument("-v", "--verbose", action="store_true")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format=f"%(asctime)s agent{args.sysid} %(levelname)s %(message)s",
    )
    if not 1 <= args.sysid <= 254:
        print(f"heliform agent: --sysid must be 1..254, got {args.sysid}", file=sys.stderr)
        return 2
    if not math.isfinite(args.clock_offset_ms) or abs(args.clock_offset_ms) > 3.6e6:
        print(
            f"heliform agent: --clock-offset-ms must be within ±1 h, got {args.clock_offset_ms}",
            file=sys.stderr,
        )
        return 2
    from .plan import plan_from_items
    from .runner import WIND_TAU_S, Agent, AgentConfig

    configure_runtime(RUNTIME_AGENT)  # (before the session opens: Zenoh reads it then)
    try:
        zenoh_cfg = ZenohConfig(
            args.zenoh_mode,
            tuple(args.zenoh_listen),
            tuple(args.zenoh_connect),
            auth_file=args.zenoh_auth,
            gossip=args.zenoh_gossip == "on",
        )
    except ValueError as exc:
        print(f"heliform agent: {exc}", file=sys.stderr)
        return 2
    cfg = AgentConfig(
        sysid=args.sysid,
        fleet=args.fleet,
        vehicle=args.vehicle,
        zenoh=zenoh_cfg,
        stats_file=args.stats_file,
        auto_offboard=not args.no_offboard,
        signing_key=None,
        clock_offset_ns=round(args.clock_offset_ms * 1e6),
        clock_sync=args.clock_sync == "on",
        speed=args.speed,
        wind_tau_s=WIND_TAU_S if args.wind_tau is None else args.wind_tau,
    )
    if args.signing_key is not None:
        from heliform_core.signing import SigningKeyError, load_key

        try:
            cfg = replace(cfg, signing_key=load_key(args.signing_key))
        except SigningKeyError as exc:
            print(f"heliform agent: {exc}", file=sys.stderr)
            return 2
    logging.getLogger("heliform.agent").info(
        "agent %d starting: vehicle %s", args.sysid, cfg.vehicle or "default"
    )
    try:
        agent = Agent(cfg, plan_from_items)
    except (ValueError, OSError) as exc:
        print(f"heliform agent: {exc}", file=sys.stderr)
        return 2

    def stop(_sig: int, _frm: object) -> None:
        agent.running = False

    signal.signal(signal.SIGINT, stop)
    signal.signal(signal.SIGTERM, stop)
    # What start-up made (modules, compiled kernels, ~120k objects) lives as long as the process: frozen,
    # the collector's full passes skip it instead of stalling the loop for ~30 ms to scan it.
    gc.freeze()
    agent.run(args.duration)
    return 0
