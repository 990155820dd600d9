"""The floor under a SITL fleet here: what 100 Hz processes cost that do heliform's I/O and no work.

.venv/bin/python benchmarks/bench_floor.py [--sizes 4 8 16 32] [--seconds 10] [--json PATH]

Two tables. First, one process alone on an idle machine, per 10 ms tick [µs of CPU]: a bare wake-up
(``time.sleep`` to the next tick), plus one UDP datagram sent and one received (a vehicle's or an agent's
MAVLink exchange), plus one Zenoh put (an agent's neighbour state). Second, a *skeleton fleet* of N
helicopters as 2·N processes shaped like heliform's (a vehicle and an agent each) that do the I/O and skip
all the work: every 10 ms each skeleton vehicle drains its socket and sends its agent a 242-byte
"ODOMETRY"; each skeleton agent drains its socket, sends a 73-byte "setpoint", puts a 200-byte record on
Zenoh (peer mode, explicit TCP endpoints, low-latency transport, as agents run: ``agent.zenoh_link``) and
drains the record of its leader (helicopter N-1: a chain) from a ring subscriber. Per size: CPU per
process, the machine's share, and deadline misses (a tick later than its period, as the agent counts).

The real fleet's processes cost their floor plus their work (``benchmarks/bench_vehicle.py``,
``bench_agent.py``); a fleet size that misses deadlines as a skeleton cannot run at real time for real.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

# The project's packages, lazily imported below (a child process imports only what its role needs).
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PERIOD_S = 0.01
ODOMETRY_BYTES = 242  # MAVLink 2 ODOMETRY frame, as the vehicle sends it
SETPOINT_BYTES = 73  # SET_ACTUATOR_CONTROL_TARGET frame
RECORD_BYTES = 200  # about a neighbour-state record (heliform_core.neighbour)


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system  # every thread of the process (Zenoh's too)


def _zenoh_session(listen: str | None, connect: str | None):  # type: ignore[no-untyped-def]
    import zenoh

    from agent.zenoh_link import ZenohConfig

    cfg = ZenohConfig(listen=(listen,) if listen else (), connect=(connect,) if connect else (), gossip=False)
    return zenoh.open(cfg.build())


def solo(kind: str, ticks: int) -> float:
    """CPU per tick [µs] of one process ticking at 100 Hz, doing ``kind``: "wake", "udp", "zenoh"."""
    a = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    b = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    session = None
    try:
        a.bind(("127.0.0.1", 0))
        b.bind(("127.0.0.1", 0))
        b.setblocking(False)
        dest = b.getsockname()
        pub = None
        if kind == "zenoh":
            session = _zenoh_session(None, None)
            pub = session.declare_publisher("floor/solo")
        frame, record = bytes(ODOMETRY_BYTES), bytes(RECORD_BYTES)
        c0, next_tick = _cpu_s(), time.monotonic()
        for _ in range(ticks):
            next_tick += PERIOD_S
            time.sleep(max(0.0, next_tick - time.monotonic()))
            if kind != "wake":
                a.sendto(frame, dest)
                with contextlib.suppress(OSError):
                    b.recvmsg(65535)
            if pub is not None:
                pub.put(record)
        return (_cpu_s() - c0) / ticks * 1e6
    finally:
        a.close()
        b.close()
        if session is not None:
            session.close()


def child(role: str, sysid: int, start_wall: float, seconds: float, ports: dict[str, int]) -> None:
    """One skeleton process; prints its figures as one JSON line."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", ports[f"{'v' if role == 'vehicle' else 'a'}{sysid}"]))
    sock.setblocking(False)
    peer = ("127.0.0.1", ports[f"{'a' if role == 'vehicle' else 'v'}{sysid}"])
    session = pub = ring = None
    if role == "agent":
        import zenoh

        leader = sysid - 1
        session = _zenoh_session(
            f"tcp/127.0.0.1:{ports[f'z{sysid}']}", f"tcp/127.0.0.1:{ports[f'z{leader}']}" if leader else None
        )
        pub = session.declare_publisher(f"floor/{sysid}/state")
        if leader:
            ring = session.declare_subscriber(f"floor/{leader}/state", zenoh.handlers.RingChannel(1))
    out = bytes(ODOMETRY_BYTES if role == "vehicle" else SETPOINT_BYTES)
    record = bytes(RECORD_BYTES)
    time.sleep(max(0.0, start_wall - time.time()))
    ticks = misses = received = 0
    c0 = _cpu_s()
    t0 = next_tick = time.monotonic()
    end = t0 + seconds
    while (now := time.monotonic()) < end:
        if now >= next_tick:
            ticks += 1
            if now - next_tick > PERIOD_S:
                misses += 1
                next_tick = now
            while True:
                try:
                    sock.recvmsg(65535)
                except OSError:
                    break
            with contextlib.suppress(OSError):
                sock.sendto(out, peer)
            if pub is not None:
                pub.put(record)
            if ring is not None and ring.try_recv() is not None:
                received += 1
            next_tick += PERIOD_S
        time.sleep(max(0.0, min(next_tick - time.monotonic(), PERIOD_S)))
    wall = time.monotonic() - t0
    doc = {"role": role, "sysid": sysid, "cpu_pct": 100 * (_cpu_s() - c0) / wall, "ticks": ticks}
    doc.update(misses=misses, received=received)
    print(json.dumps(doc), flush=True)
    sock.close()
    if session is not None:
        session.close()


def fleet(n: int, seconds: float) -> dict[str, float]:
    """Run a skeleton fleet of ``n`` helicopters (2·n processes) for ``seconds``; its figures."""
    from gcs.fleet_run import free_tcp_port

    ports = {f"{k}{i}": free_tcp_port() for i in range(1, n + 1) for k in "vaz"}
    start_wall = time.time() + 3.0 + 0.1 * n  # every process imported and linked by then
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--child",
                role,
                str(i),
                repr(start_wall),
                str(seconds),
                json.dumps(ports),
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        for i in range(1, n + 1)
        for role in ("vehicle", "agent")
    ]
    docs = []
    try:
        for p in procs:
            stdout, _ = p.communicate(timeout=seconds + 60 + n)
            docs.append(json.loads(stdout.strip().splitlines()[-1]))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    veh = [d for d in docs if d["role"] == "vehicle"]
    agents = [d for d in docs if d["role"] == "agent"]
    miss = [d["misses"] / max(1, d["ticks"]) * 100 for d in docs]
    return {
        "helicopters": n,
        "processes": 2 * n,
        "vehicle_cpu_pct": statistics.median(d["cpu_pct"] for d in veh),
        "agent_cpu_pct": statistics.median(d["cpu_pct"] for d in agents),
        "machine_pct": sum(d["cpu_pct"] for d in docs) / (os.cpu_count() or 1),
        "miss_pct_median": statistics.median(miss),
        "miss_pct_max": max(miss),
        "records_heard_pct": 100
        * sum(d["received"] for d in agents)
        / max(1, sum(d["ticks"] for d in agents if d["sysid"] > 1)),
    }


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        role, sysid, start, seconds, ports = sys.argv[2:7]
        child(role, int(sysid), float(start), float(seconds), json.loads(ports))
        return
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--sizes", type=int, nargs="+", default=[4, 8, 16, 32])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    ticks = int(args.seconds / PERIOD_S)
    solo_rows = {kind: solo(kind, ticks) for kind in ("wake", "udp", "zenoh")}
    print(f"one process, idle machine ({os.cpu_count()} cores), CPU per 10 ms tick [µs]")
    print(f"{'tick does':<40}{'µs':>8}{'% core':>8}")
    labels = {"wake": "wake only", "udp": "+ send and receive a datagram", "zenoh": "+ a Zenoh put"}
    for kind, label in labels.items():
        print(f"{label:<40}{solo_rows[kind]:>8.0f}{solo_rows[kind] / 100:>8.2f}")
    rows = [fleet(n, args.seconds) for n in args.sizes]
    print(f"\nskeleton fleets, {args.seconds:g} s each")
    head = ("helis", "procs", "vehicle %", "agent %", "machine %", "miss % med", "miss % max", "heard %")
    print("".join(f"{h:>11}" for h in head))
    for r in rows:
        print("".join(f"{v:>11.2f}" if isinstance(v, float) else f"{v:>11}" for v in r.values()))
    if args.json:
        args.json.write_text(json.dumps({"solo_us_per_tick": solo_rows, "fleets": rows}, indent=1))


if __name__ == "__main__":
    main()
