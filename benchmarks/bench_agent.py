"""CPU and memory of one agent process: a real vehicle process, one leader's records over Zenoh at 100 Hz.

Run: ``python benchmarks/bench_agent.py [--seconds 20] [--status-peers 31] [--profile FILE]
[--count-calls FILE]``. Prints a
table; the issue's target is <= 3 % of one core per process (32 helicopters on 2 cores).

Set-up, all on loopback: a real ``python -m vehicle_sim`` (sysid 2, 1 kHz physics, ODOMETRY at 100 Hz,
cruising at 1 m/s), one ``python -m agent`` (sysid 2, l-alpha follower of helicopter 1) and, in this
process, the ground station (uploads the two-helicopter bench mission of :mod:`gcs.fleet_bench` to the
vehicle and starts it) and the leader: helicopter 1's neighbour records published over Zenoh at 100 Hz on
the 10 ms grid, as a real lead agent does, plus the 2 Hz status documents of ``--status-peers`` further
fleet members (the status traffic every agent of a 32-helicopter fleet hears). The agent's CPU time is
read per thread from /proc/<pid>/task (so the Zenoh runtime's threads show apart from the loop), its
memory from /proc/<pid>/status and smaps_rollup, and the loop's per-tick phase costs from its stats file
(thread CPU time, see :mod:`agent.phases`).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402

from agent.zenoh_link import ZenohConfig, state_key, status_key  # noqa: E402
from gcs.fleet import FleetClient  # noqa: E402
from gcs.fleet_bench import mission_text  # noqa: E402
from gcs.fleet_run import free_tcp_port  # noqa: E402
from gcs.overload import thread_cpu_s  # noqa: E402
from heliform_core import fleet_commands as fc  # noqa: E402
from heliform_core.model import kinematics  # noqa: E402
from heliform_core.neighbour import NeighbourState, encode  # noqa: E402
from heliform_core.params import NOMINAL  # noqa: E402
from heliform_core.trim import trim  # noqa: E402
from mission import items as mitems  # noqa: E402
from mission.load import loads  # noqa: E402

FLEET = "bench"
LEADER, FOLLOWER = 1, 2
SPEED_MPS = 1.0


def memory_mib(pid: int) -> dict[str, float]:
    """VmRSS, and from smaps_rollup PSS (shared pages split among their users) and private (USS) [MiB]."""
    out: dict[str, float] = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            out["rss"] = int(line.split()[1]) / 1024.0
    kb: dict[str, int] = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
        k, _, v = line.partition(":")
        if v.strip().endswith("kB"):
            kb[k] = int(v.split()[0])
    out["pss"] = kb.get("Pss", 0) / 1024.0
    out["uss"] = (kb.get("Private_Clean", 0) + kb.get("Private_Dirty", 0)) / 1024.0
    return out


def import_cost() -> tuple[float, float]:
    """CPU seconds and max RSS [MiB] of a fresh interpreter importing what ``heliform agent`` imports."""
    code = (
        "import resource, time\n"
        "import agent.runner, agent.plan\n"
        "ru = resource.getrusage(resource.RUSAGE_SELF)\n"
        "print(ru.ru_utime + ru.ru_stime, ru.ru_maxrss / 1024)\n"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    cpu, rss = out.stdout.split()
    return float(cpu), float(rss)


class FakeLeader:
    """Helicopter 1 as its followers see it: records at ``rate_hz`` on the wall-clock tick grid, flying
    straight and level at 1 m/s along +x from (0, 0, -10) m at ``anchor_s``; status documents at 2 Hz
    for itself and ``peers`` further members."""

    def __init__(self, session: zenoh.Session, anchor_s: float, peers: int, rate_hz: float = 100.0) -> None:
        self.session = session
        self.anchor_s = anchor_s
        self.rate_hz = rate_hz
        x, u = trim(NOMINAL, velocity_mps=(SPEED_MPS, 0.0, 0.0))
        x[2] = -10.0
        self.base = kinematics(x, u, NOMINAL.packed(), np.zeros(3))
        self.pub = session.declare_publisher(state_key(FLEET, LEADER))
        self.status_pubs = [
            session.declare_publisher(status_key(FLEET, s))
            for s in range(LEADER, LEADER + 1 + peers)
            if s != FOLLOWER
        ]
        self.t0_ns: int | None = None
        self.sent = 0
        self.running = True
        self.thread = threading.Thread(target=self._run, name="fake-leader", daemon=True)

    def status_doc(self, sysid: int) -> bytes:
        # Shaped like a real agent's status document (same keys, similar size); never "started" before
        # the start instant, so the agent under test does not try to rejoin a flying fleet.
        started = self.t0_ns is not None and time.time_ns() >= self.t0_ns
        doc = {
            "sysid": sysid,
            "status": "ok" if started else "mission loaded",
            "vehicle_mode": 2,
            "mission_id": None,
            "formation": "tight",
            "started": started,
            "t0_ns": self.t0_ns if started else None,
            "rejoined": False,
            "role": "l-alpha",
            "leaders": [1],
            "lost_leaders": [],
            "path_offset": None,
            "error": {"l12": 0.001, "alpha12": 0.0001, "z12": 0.0002, "psi2": 0.0},
        }
        return json.dumps(doc).encode()

    def _run(self) -> None:
        period_ns = int(1e9 / self.rate_hz)
        seq = 0
        next_status = 0.0
        t = (time.time_ns() // period_ns + 1) * period_ns
        while self.running:
            delay = (t - time.time_ns()) * 1e-9
            if delay > 0:
                time.sleep(delay)
            dt = t * 1e-9 - self.anchor_s
            vec = self.base.copy()
            vec[0] += SPEED_MPS * dt
            seq += 1
            self.pub.put(encode(NeighbourState(LEADER, seq, t, tuple(float(v) for v in vec))))
            self.sent += 1
            if time.monotonic() >= next_status:
                next_status = time.monotonic() + 0.5
                for p in self.status_pubs:
                    p.put(self.status_doc(int(str(p.key_expr).split("/")[2])))
            t += period_ns
            now = time.time_ns()
            if now > t + period_ns:  # preempted for longer than a tick: do not burst
                t = (now // period_ns + 1) * period_ns

    def stop(self) -> None:
        self.running = False
        self.thread.join(timeout=2)
        self.pub.undeclare()
        for p in self.status_pubs:
            p.undeclare()


def spawn(
    args: list[str], log_path: Path, profile: str | None = None, count_calls: str | None = None
) -> subprocess.Popen[bytes]:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    prof = ["-m", "cProfile", "-o", profile] if profile else []
    if count_calls:  # python benchmarks/_count_calls.py OUT AGENT-ARGS (instead of -m agent)
        args = [str(REPO / "benchmarks" / "_count_calls.py"), count_calls, *args[2:]]
    with log_path.open("wb") as out:
        return subprocess.Popen(
            [sys.executable, *prof, *args],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )


def wait_file(path: Path, proc: subprocess.Popen[bytes], timeout_s: float, log_path: Path) -> dict[str, str]:
    deadline = time.monotonic() + timeout_s
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"process exited with {proc.returncode}:\n{log_path.read_text()[-3000:]}")
        if path.exists():
            try:
                return dict(json.loads(path.read_text()))
            except json.JSONDecodeError:
                pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} not written after {timeout_s:g} s")
        time.sleep(0.05)


def stop(proc: subprocess.Popen[bytes] | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGINT)  # a clean exit writes the stats file (and cProfile's output)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


async def run(args: argparse.Namespace, tmp: Path) -> dict[str, object]:
    mission = loads(mission_text(2, 3600.0))
    items = mitems.encode(mission.proper())
    bench_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    agent_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = zenoh.open(ZenohConfig(listen=(bench_ep,)).build())
    # Followers of the agent under test, each its own session with its own link to the agent (as
    # separate agent processes have): the agent's records really go out, once per follower.
    follower_eps = [f"tcp/127.0.0.1:{free_tcp_port()}" for _ in range(args.followers)]
    followers = [zenoh.open(ZenohConfig(listen=(ep,)).build()) for ep in follower_eps]
    received = [0] * args.followers

    def counter(i: int) -> Any:
        def on_sample(_sample: Any) -> None:
            received[i] += 1

        return on_sample

    follower_subs = [
        f.declare_subscriber(state_key(FLEET, FOLLOWER), counter(i)) for i, f in enumerate(followers)
    ]
    vehicle = agent = None
    leader: FakeLeader | None = None
    client = await FleetClient.open(port=0)
    try:
        ready = tmp / "vehicle.ready.json"
        vlog = tmp / "vehicle.log"
        vehicle = spawn(
            [
                "-m",
                "vehicle_sim",
                "--sysid",
                str(FOLLOWER),
                f"--gcs=udpout:127.0.0.1:{client.link.port}",
                "--onboard=udpin:127.0.0.1:0",
                f"--ready-file={ready}",
                "--init-pos=0,6,-10",
                f"--init-vel={SPEED_MPS},0,0",
            ],
            vlog,
        )
        info = await asyncio.to_thread(wait_file, ready, vehicle, 120.0, vlog)
        leader = FakeLeader(session, time.time(), args.status_peers)
        leader.thread.start()
        alog = tmp / "agent.log"
        stats_path = tmp / "agent.json"
        agent = spawn(
            [
                "-m",
                "agent",
                "--sysid",
                str(FOLLOWER),
                "--fleet",
                FLEET,
                "--vehicle",
                info["onboard"].replace("udpin:", "udpout:", 1),
                "--zenoh-listen",
                agent_ep,
                "--zenoh-connect",
                bench_ep,
                "--stats-file",
                str(stats_path),
                # The fake leader shares this host's clock and answers no clock queries: without this the
                # agent would refuse the start (its instant is on a fleet clock it has not agreed yet).
                "--clock-sync",
                "off",
                *(a for ep in follower_eps for a in ("--zenoh-connect", ep)),
            ],
            alog,
            args.profile,
            args.count_calls,
        )
        await client.wait_for_vehicles([FOLLOWER], timeout_s=60)
        await client.upload(FOLLOWER, items)
        deadline = time.monotonic() + 90
        while True:  # the agent accepts the start once it has downloaded the mission
            start = fc.FleetCommand(fc.ACTION_START, time.time_ns() + 2_000_000_000)
            if not await client.fleet_command_all(start, [FOLLOWER]):
                break
            if agent.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"agent did not accept the start:\n{alog.read_text()[-3000:]}")
            await asyncio.sleep(0.5)
        leader.t0_ns = start.at_ns
        await asyncio.sleep((start.at_ns - time.time_ns()) * 1e-9 + args.settle_s)
        cpu0, w0, sent0, recv0 = thread_cpu_s(agent.pid), time.monotonic(), leader.sent, sum(received)
        vcpu0 = thread_cpu_s(vehicle.pid)
        await asyncio.sleep(args.seconds)
        cpu1, w1, sent1, recv1 = thread_cpu_s(agent.pid), time.monotonic(), leader.sent, sum(received)
        vcpu1 = thread_cpu_s(vehicle.pid)
        mem = memory_mib(agent.pid)
        mode = client.vehicles[FOLLOWER].mode
    finally:
        if leader is not None:
            leader.stop()
        stop(agent)
        stop(vehicle)
        client.link.close()
        for sub in follower_subs:
            sub.undeclare()
        for f in followers:
            f.close()
        session.close()
    stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
    wall = w1 - w0
    return {
        "wall_s": wall,
        "cpu_by_thread": {k: (cpu1.get(k, 0.0) - cpu0.get(k, 0.0)) / wall for k in sorted(cpu1)},
        "vehicle_cpu": (sum(vcpu1.values()) - sum(vcpu0.values())) / wall,
        "records_per_s": (sent1 - sent0) / wall,
        "follower_records_per_s": (recv1 - recv0) / wall / max(1, args.followers),
        "memory_mib": mem,
        "vehicle_mode": mode,
        "stats": stats,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="measured flight time [s]")
    ap.add_argument("--settle-s", type=float, default=3.0, help="flight time before measuring [s]")
    ap.add_argument("--status-peers", type=int, default=31, help="further fleet members' status at 2 Hz")
    ap.add_argument(
        "--followers", type=int, default=1, help="Zenoh sessions subscribed to the agent's records"
    )
    ap.add_argument("--profile", metavar="FILE", help="run the agent under cProfile, stats to FILE")
    ap.add_argument(
        "--count-calls",
        metavar="FILE",
        help="count the agent's Python calls per steady-flight tick (sys.setprofile), JSON to FILE",
    )
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args(argv)
    imp_cpu, imp_rss = import_cost()
    with tempfile.TemporaryDirectory(prefix="bench-agent-") as d:
        doc = asyncio.run(run(args, Path(d)))
    doc["import_cpu_s"], doc["import_rss_mib"] = imp_cpu, imp_rss
    by_thread: dict[str, float] = doc["cpu_by_thread"]  # type: ignore[assignment]
    stats: dict[str, object] = doc["stats"]  # type: ignore[assignment]
    mem: dict[str, float] = doc["memory_mib"]  # type: ignore[assignment]
    total = sum(by_thread.values())
    rate = float(stats.get("achieved_rate_hz", 100.0) or 100.0)  # type: ignore[arg-type]
    rows = [
        ("measured flight time", f"{doc['wall_s']:.1f} s"),
        ("agent CPU (one core = 100 %)", f"{100 * total:.2f} %"),
        ("target", "<= 3 %"),
    ]
    rows += [
        (f"  thread {k}", f"{100 * v:.2f} %") for k, v in sorted(by_thread.items(), key=lambda kv: -kv[1])
    ]
    rows += [
        ("agent CPU per tick", f"{total / rate * 1e6:.0f} us"),
    ]
    phases: dict[str, float] = stats.get("tick_cpu_us", {})  # type: ignore[assignment]
    main_us = by_thread.get("main", 0.0) / rate * 1e6
    for k, v in phases.items():
        rows.append((f"  loop phase {k} (main-thread CPU)", f"{v:.1f} us"))
    if phases:
        rows.append(
            ("  main thread outside the phases (sleep, loop)", f"{main_us - sum(phases.values()):.1f} us")
        )
    rows += [
        ("agent RSS / PSS / private", f"{mem['rss']:.1f} / {mem['pss']:.1f} / {mem['uss']:.1f} MiB"),
        (
            "import agent.runner+plan: CPU, max RSS",
            f"{doc['import_cpu_s']:.2f} s, {doc['import_rss_mib']:.1f} MiB",
        ),
        ("control rate achieved", f"{rate:.1f} Hz"),
        ("deadline misses", f"{100 * float(stats.get('deadline_miss_fraction', 0.0)):.2f} %"),  # type: ignore[arg-type]
        ("law compute p99", f"{stats.get('compute_p99_ms', float('nan')):.3f} ms"),
        ("leader records sent to the agent", f"{doc['records_per_s']:.1f} /s"),
        ("agent records received per follower", f"{doc['follower_records_per_s']:.1f} /s"),
        (
            "neighbour age p50 / p99",
            f"{stats.get('neighbour_age_p50_ms', 0):.1f} / {stats.get('neighbour_age_p99_ms', 0):.1f} ms",
        ),
        ("agent status at the end", f"{stats.get('status')} (vehicle mode {doc['vehicle_mode']})"),
        (
            "formation error at the end",
            json.dumps({k: round(v, 3) for k, v in dict(stats.get("error") or {}).items()}),
        ),  # type: ignore[call-overload]
        ("vehicle process CPU (for reference)", f"{100 * float(doc['vehicle_cpu']):.2f} %"),  # type: ignore[arg-type]
        ("load average (1 min) at the end", f"{os.getloadavg()[0]:.2f}"),
    ]
    width = max(len(r[0]) for r in rows)
    title = f"agent benchmark (100 Hz, {args.followers} follower(s), {args.status_peers} status peers)"
    print(f"{title:<{width}} | value")
    print("-" * (width + 30))
    for k, val in rows:
        print(f"{k:<{width}} | {val}")
    if args.json:
        doc.pop("stats")
        args.json.write_text(json.dumps({**doc, "tick_cpu_us": phases}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
