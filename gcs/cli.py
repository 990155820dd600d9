"""``heliform gcs``: the ground station on the fleet's MAVLink port (default udpin 127.0.0.1:14550).

Commands::

    heliform gcs status [--json] [--listen-s 2] [--zenoh-connect tcp/127.0.0.1:7447 ...] [--fleet sitl]
    heliform gcs upload MISSION.yaml [--sysids 1 2 3]
    heliform gcs start [--lead-s 1]
    heliform gcs formation NAME [--transition-s S] [--mission MISSION.yaml]
    heliform gcs hold | land
    heliform gcs log [--out FILE.tlog] [--duration S]
    heliform gcs forward --to udpout:127.0.0.1:14551 [--to ...]
    heliform gcs web [--port 8080] [--host 127.0.0.1] [--gcs-port 14550] [--zenoh-connect EP ...]
                     [--fleet sitl] [--token-file FILE] [--mission MISSION.yaml] [--rate-hz 10]

Only one process can bind the fleet port. Next to a running ``heliform fleet up``, start that with
``--forward udpout:127.0.0.1:14551`` (repeatable) and point these commands at ``--port 14551``; or run
``heliform gcs forward`` on the port the vehicles send to and point each ground station at a target.

Exit status: 0 all vehicles did it; 1 some did not (named on stderr); 2 usage error (bad mission file,
unknown formation, no vehicle heard).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from heliform_core import fleet_commands as fc
from heliform_core import jsondoc
from heliform_core.cliargs import (
    non_negative_s,
    port_number,
    positive_hz,
    positive_int,
    positive_s,
    speed,
    sysid,
)
from heliform_core.mission_item import MissionItem

from . import stoppable
from .fleet import FleetClient, FleetError

log = logging.getLogger("heliform.gcs")


class UsageError(Exception):
    """Exit status 2 with this message."""


def zenoh_connect_endpoint(text: str) -> str:
    """An argparse type: a Zenoh endpoint to connect to (``agent.zenoh_link.check_endpoint``)."""
    from agent.zenoh_link import check_endpoint

    try:
        check_endpoint(text, "connect endpoint", listen=False)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--port", type=port_number, default=14550, help="UDP port the vehicles send to (default 14550)"
    )
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")


def _targets(p: argparse.ArgumentParser) -> None:
    _common(p)
    p.add_argument(
        "--sysids", type=sysid, nargs="+", help="these vehicles only (default: every vehicle heard)"
    )
    p.add_argument(
        "--listen-s",
        type=positive_s,
        default=2.0,
        help="seconds to listen for vehicles when --sysids is not given (default 2)",
    )
    p.add_argument(
        "--timeout", type=positive_s, default=10.0, help="seconds to wait for --sysids (default 10)"
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="heliform gcs", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--log-level", default="WARNING", choices=("DEBUG", "INFO", "WARNING", "ERROR"))
    sub = p.add_subparsers(dest="command", required=True)

    st = sub.add_parser("status", help="live fleet table (or --json: one snapshot)")
    _common(st)
    st.add_argument("--json", action="store_true", help="print one JSON snapshot after --listen-s and exit")
    st.add_argument("--listen-s", type=positive_s, default=2.0, help="listen this long before a snapshot (2)")
    st.add_argument("--interval", type=positive_s, default=1.0, help="table refresh period [s] (default 1)")
    st.add_argument(
        "--count", type=positive_int, help="stop after this many table refreshes (default: Ctrl-C)"
    )
    st.add_argument("--fleet", default="sitl", help="Zenoh fleet name (default sitl)")
    st.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        type=zenoh_connect_endpoint,
        metavar="ENDPOINT",
        help="Zenoh endpoint of an agent or router, e.g. tcp/127.0.0.1:7447 (repeatable); "
        "without one, formation role and errors show as unknown",
    )
    st.add_argument("--zenoh-mode", default="peer", choices=("peer", "client"), help="default peer")

    up = sub.add_parser("upload", help="upload a mission to every vehicle, verified by download")
    up.add_argument("mission", type=Path)
    _targets(up)

    s = sub.add_parser("start", help="start the mission on every agent at now + --lead-s")
    _targets(s)
    s.add_argument(
        "--lead-s", type=non_negative_s, default=1.0, help="effective time = now + this [s] (default 1)"
    )
    _speed(s)

    f = sub.add_parser("formation", help="change formation on every agent at now + --lead-s")
    f.add_argument("name", help="formation name (as in the mission file)")
    _targets(f)
    f.add_argument(
        "--lead-s", type=non_negative_s, default=1.0, help="effective time = now + this [s] (default 1)"
    )
    f.add_argument(
        "--transition-s", type=non_negative_s, help="transition duration [s] (default: the mission's)"
    )
    f.add_argument("--mission", type=Path, help="take formation names from this file, not the vehicles")
    _speed(f)

    for name, text in (("hold", "DO_SET_MODE hold (custom mode 1)"), ("land", "MAV_CMD_NAV_LAND")):
        _targets(sub.add_parser(name, help=f"{text} to every autopilot"))

    lg = sub.add_parser("log", help="write everything received to a .tlog (mavlogdump.py reads it)")
    _common(lg)
    lg.add_argument("--out", type=Path, help="output file (default gcs-<time>.tlog)")
    lg.add_argument("--duration", type=positive_s, help="seconds to log (default: until Ctrl-C)")

    fw = sub.add_parser("forward", help="share the fleet port with more ground stations")
    _common(fw)
    fw.add_argument(
        "--to", action="append", required=True, metavar="URL", help="udpout:HOST:PORT (repeatable)"
    )
    fw.add_argument("--duration", type=positive_s, help="seconds to run (default: until Ctrl-C)")

    w = sub.add_parser(
        "web",
        help="live web view of the fleet, with formation/hold/land controls (token-protected)",
        description="Serve a live view of the fleet (top and side views, status table, formation-error "
        "chart, event log, formation/hold/land buttons) at http://HOST:PORT/. The URL printed at start "
        "carries the command token (#token=...); without it the page is read-only.",
    )
    w.add_argument("--port", type=port_number, default=8080, help="HTTP port (default 8080; 0: OS-assigned)")
    w.add_argument(
        "--host", default="127.0.0.1", help="HTTP address to bind (default 127.0.0.1: this machine only)"
    )
    w.add_argument(
        "--gcs-port", type=port_number, default=14550, help="UDP port the vehicles send to (14550)"
    )
    w.add_argument("--gcs-host", default="127.0.0.1", help="UDP address to bind (default 127.0.0.1)")
    w.add_argument("--fleet", default="sitl", help="Zenoh fleet name (default sitl)")
    w.add_argument(
        "--zenoh-connect",
        action="append",
        default=[],
        type=zenoh_connect_endpoint,
        metavar="ENDPOINT",
        help="Zenoh endpoint of an agent or router (repeatable); without one, roles, formation errors, "
        "ghost slots and leader-loss events are unknown",
    )
    w.add_argument("--zenoh-mode", default="peer", choices=("peer", "client"), help="default peer")
    w.add_argument("--token-file", type=Path, help="also write the command token to this file (mode 0600)")
    w.add_argument("--mission", type=Path, help="formation names from this file, not the vehicles' mission")
    w.add_argument(
        "--rate-hz", type=positive_hz, default=10.0, help="push rate of the live view (default 10)"
    )
    w.add_argument("--duration", type=positive_s, help="seconds to serve (default: until Ctrl-C)")
    _speed(w)
    return p


# --- helpers ---------------------------------------------------------------------------------------
async def _targets_of(client: FleetClient, args: argparse.Namespace) -> list[int]:
    if args.sysids:
        try:
            await client.wait_for_vehicles(args.sysids, timeout_s=args.timeout)
        except FleetError as exc:
            raise UsageError(str(exc)) from None
        return sorted(set(args.sysids))
    await asyncio.sleep(args.listen_s)  # the listening window is the point: who is out there
    ids = sorted(s for s, v in client.vehicles.items() if v.last_heartbeat_s >= 0)
    if not ids:
        raise UsageError(f"no vehicle heard on port {args.port} within {args.listen_s:g} s")
    return ids


async def _wait_for_uids(client: FleetClient, ids: Sequence[int], timeout_s: float = 3.0) -> None:
    """Give each vehicle a moment to answer AUTOPILOT_VERSION, so a duplicate sysid is known."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and any(client.vehicles[s].uid is None for s in ids):
        await asyncio.sleep(0.05)
    if any(client.vehicles[s].uid is None for s in ids):
        log.warning("no AUTOPILOT_VERSION yet from %s", [s for s in ids if client.vehicles[s].uid is None])


def _load_mission(path: Path, advise: bool = False) -> Any:
    """The mission file, validated; with ``advise``, its advice (:mod:`mission.advice`) printed on stderr."""
    from mission.load import load_file_advised
    from mission.model import MissionError

    try:
        mission, advice = load_file_advised(path)
        for a in advice if advise else ():
            print(f"warning: {a}", file=sys.stderr)
        return mission
    except MissionError as exc:
        raise UsageError("\n".join(str(p) for p in exc.problems)) from None
    except OSError as exc:
        raise UsageError(str(exc)) from None


def mission_items(mission: Any) -> list[MissionItem]:
    from mission import items as mitems

    return mitems.encode(mission.proper())


def decode_items(items: Sequence[MissionItem]) -> Any:
    """The mission a vehicle holds, from its downloaded items (raises mission.MissionError)."""
    from mission import items as mitems

    return mitems.decode([mitems.from_mavlink(i) for i in items])


def _report(what: str, ids: Sequence[int], failed: Mapping[int, str]) -> int:
    ok = [s for s in ids if s not in failed]
    if ok:
        print(f"{what}: ok for vehicle(s) {', '.join(map(str, ok))}")
    for s, reason in sorted(failed.items()):
        print(f"{what}: vehicle {s}: {reason}", file=sys.stderr)
    if failed:
        print(f"{what}: FAILED for vehicle(s) {', '.join(map(str, sorted(failed)))}", file=sys.stderr)
        return 1
    return 0


# --- commands --------------------------------------------------------------------------------------
#: ``gcs status`` (the live table) asks a vehicle that did not give its HF_SIM_SPEED again this often [s].
STATUS_SPEED_RETRY_S = 5.0


async def cmd_status(args: argparse.Namespace) -> int:
    from .agents import AgentStatusFeed
    from .status import render_table, snapshot

    feed = AgentStatusFeed(args.fleet, args.zenoh_connect, args.zenoh_mode) if args.zenoh_connect else None
    client = await FleetClient.open(args.host, args.port)
    t0 = time.monotonic()
    speeds: dict[int, float | None] = {}
    asking: dict[int, asyncio.Task[None]] = {}
    asked_at: dict[int, float] = {}

    async def read_speed(vid: int) -> None:
        speeds[vid] = await client.fleet_speed([vid])

    def ask_speeds() -> None:
        """Each vehicle heard is asked its HF_SIM_SPEED; one that gave no answer (its replies lost, or an
        autopilot without the parameter: silent) is asked again every :data:`STATUS_SPEED_RETRY_S`."""
        now = time.monotonic()
        for vid in client.link.view.vehicles:
            task = asking.get(vid)
            retry = task is not None and task.done() and speeds.get(vid) is None
            if task is None or (retry and now - asked_at[vid] >= STATUS_SPEED_RETRY_S):
                asked_at[vid] = now
                asking[vid] = asyncio.get_running_loop().create_task(read_speed(vid))

    try:

        def snap() -> dict[str, Any]:
            return snapshot(
                client.link.view,
                feed.drain() if feed else None,
                time.monotonic(),
                port=client.link.port,
                fleet=args.fleet,
                listened_s=time.monotonic() - t0,
                datagrams=client.link.datagrams,
                bad_frames=client.link.bad_frames,
                speeds=speeds,
            )

        if args.json:
            await asyncio.sleep(args.listen_s)  # the listening window is the point
            ask_speeds()
            await asyncio.gather(*asking.values(), return_exceptions=True)  # (one read's failure: its null)
            print(jsondoc.dumps(snap(), indent=1))
            return 0
        tty = sys.stdout.isatty()
        n = 0
        while args.count is None or n < args.count:
            await asyncio.sleep(args.interval if n else min(args.interval, args.listen_s))
            ask_speeds()
            text = render_table(snap())
            print(("\x1b[H\x1b[J" if tty else "") + text + ("" if tty else "\n"), flush=True)
            n += 1
        return 0
    finally:
        for task in asking.values():
            task.cancel()
        client.link.close()
        if feed:
            feed.close()


async def cmd_upload(args: argparse.Namespace) -> int:
    mission = _load_mission(args.mission, advise=True)
    items = mission_items(mission)
    async with await FleetClient.open(args.host, args.port) as client:
        ids = await _targets_of(client, args)
        await _wait_for_uids(client, ids)
        failed = await client.upload_all(items, ids, verify=True)
    return _report(f"upload {args.mission.name} ({len(items)} items)", ids, failed)


def _speed(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--speed",
        type=speed,
        metavar="X",
        help="the fleet's --speed: the instant is sent as simulated fleet time (default: the vehicles' "
        "HF_SIM_SPEED parameter; 1 for autopilots without it)",
    )


async def _fleet_speed(client: FleetClient, ids: Sequence[int], args: argparse.Namespace) -> float:
    """``--speed``, or else the speed the vehicles ``ids`` simulate at (1 if none says)."""
    if args.speed is not None:
        return float(args.speed)
    try:
        got = await client.fleet_speed(ids)
    except FleetError as exc:
        raise UsageError(f"{exc}; give --speed") from None
    return 1.0 if got is None else got


def _fleet_ns(speed: float, wall_ns: int) -> int:
    """The fleet-time instant [ns] at wall instant ``wall_ns`` for a fleet at ``speed``."""
    from heliform_core.simtime import SimTime

    return SimTime(speed).from_wall_ns(wall_ns)


async def cmd_start(args: argparse.Namespace) -> int:
    async with await FleetClient.open(args.host, args.port) as client:
        ids = await _targets_of(client, args)
        fleet_speed = await _fleet_speed(client, ids, args)
        start_wall_ns = time.time_ns() + int(args.lead_s * 1e9)
        cmd = fc.FleetCommand(fc.ACTION_START, _fleet_ns(fleet_speed, start_wall_ns))
        # The same instant to the refusing agents again until half the lead time (at most 1 s) is left.
        margin_ns = int(min(1.0, args.lead_s / 2) * 1e9)
        failed = await client.offer(cmd, ids, start_wall_ns - margin_ns)
    return _report(f"start at {cmd.at_ns * 1e-9:.3f}", ids, failed)


async def cmd_formation(args: argparse.Namespace) -> int:
    from mission.model import UnknownFormation

    given = None
    if args.mission:  # checked before listening: a bad file or name is the user's to hear first
        mission = _load_mission(args.mission)
        given = [f.name for f in mission.formations]
        try:
            mission.formation(args.name)
        except UnknownFormation as exc:
            raise UsageError(f"{args.mission}: {exc}") from None
    async with await FleetClient.open(args.host, args.port) as client:
        ids = await _targets_of(client, args)
        names_of: dict[int, list[str]] = {}
        failed: dict[int, str] = {}
        if given is not None:
            names_of = dict.fromkeys(ids, given)
        else:
            from mission.model import MissionError

            async def names_on(s: int) -> None:
                try:
                    names_of[s] = [f.name for f in decode_items(await client.download(s)).formations]
                except FleetError as exc:
                    failed[s] = str(exc)
                except MissionError as exc:
                    failed[s] = "the vehicle's mission does not decode: " + "; ".join(map(str, exc.problems))

            await asyncio.gather(*(names_on(s) for s in ids))
        if names_of and all(args.name not in ns for ns in names_of.values()):
            known = (n for ns in names_of.values() for n in ns)
            raise UsageError(f"on the vehicles' missions: {UnknownFormation(args.name, known)}")
        fleet_speed = await _fleet_speed(client, ids, args)
        at_wall_ns = time.time_ns() + int(args.lead_s * 1e9)
        at_ns = _fleet_ns(fleet_speed, at_wall_ns)
        dur = math.nan if args.transition_s is None else float(args.transition_s)
        send: dict[int, fc.FleetCommand] = {}
        for s, ns in names_of.items():
            if args.name in ns:
                send[s] = fc.FleetCommand(fc.ACTION_FORMATION, at_ns, ns.index(args.name), dur)
            else:
                failed[s] = f"its mission has no formation {args.name!r} (it has {', '.join(ns)})"
        # Offered again to an agent whose copy or acknowledgement was lost, until after the instant.
        failed.update(await client.change_formation(send, at_wall_ns))
    return _report(f"formation {args.name}", ids, failed)


async def cmd_hold(args: argparse.Namespace) -> int:
    async with await FleetClient.open(args.host, args.port) as client:
        ids = await _targets_of(client, args)
        failed = await client.set_mode_all(1, ids)
    return _report("hold", ids, failed)


async def cmd_land(args: argparse.Namespace) -> int:
    async with await FleetClient.open(args.host, args.port) as client:
        ids = await _targets_of(client, args)
        failed = await client.land_all(ids)
    return _report("land", ids, failed)


async def cmd_log(args: argparse.Namespace) -> int:
    from .link import GcsLink

    out = args.out or Path(time.strftime("gcs-%Y%m%d-%H%M%S.tlog"))
    link = await GcsLink.open(args.host, args.port, tlog=out, housekeeping=False)
    try:
        if args.duration is not None:
            await asyncio.sleep(args.duration)  # logging for a set time is the point
        else:
            await asyncio.Event().wait()
    finally:
        link.close()
        n = len(link.view.vehicles)
        print(f"{link.datagrams} datagrams ({link.bad_frames} bad) from {n} vehicle(s) to {out}")
    return 0


async def cmd_forward(args: argparse.Namespace) -> int:
    from .forward import Forwarder, ForwardUrlError, parse_target

    try:
        targets = [parse_target(t) for t in args.to]
    except ForwardUrlError as exc:
        raise UsageError(str(exc)) from None
    fwd = await Forwarder.open(args.host, args.port, targets)
    log.warning("forwarding port %d to %s", fwd.port, ", ".join(f"{h}:{p}" for h, p in targets))
    try:
        if args.duration is not None:
            await asyncio.sleep(args.duration)
        else:
            await asyncio.Event().wait()
    finally:
        fwd.close()
    return 0


async def cmd_web(args: argparse.Namespace) -> int:
    from .web import WebConfig, serve
    from .webview import new_token

    if not 0 < args.rate_hz <= 50:
        raise UsageError("--rate-hz must be in (0, 50]")
    if args.mission is not None:
        _load_mission(args.mission)  # a bad file is a usage error before anything is opened
    cfg = WebConfig(
        host=args.host,
        port=args.port,
        fleet=args.fleet,
        zenoh_connect=tuple(args.zenoh_connect),
        zenoh_mode=args.zenoh_mode,
        rate_hz=args.rate_hz,
        mission=args.mission,
        speed=args.speed,
    )
    return await serve(cfg, args.gcs_host, args.gcs_port, new_token(), args.token_file, args.duration)


COMMANDS = {
    "status": cmd_status,
    "upload": cmd_upload,
    "start": cmd_start,
    "formation": cmd_formation,
    "hold": cmd_hold,
    "land": cmd_land,
    "log": cmd_log,
    "forward": cmd_forward,
    "web": cmd_web,
}


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, args.log_level), format="%(asctime)s %(name)s %(message)s")
    try:
        return stoppable.run(COMMANDS[args.command](args))
    except UsageError as exc:
        print(f"heliform gcs {args.command}: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        port = getattr(args, "port", None) if args.command != "web" else None  # (web's is its HTTP port)
        where = f"udp {getattr(args, 'host', '127.0.0.1')}:{port}: " if port is not None else ""
        print(f"heliform gcs {args.command}: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except (KeyboardInterrupt, stoppable.Terminated):  # stopped as asked: its clean-up ran
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        return 0
