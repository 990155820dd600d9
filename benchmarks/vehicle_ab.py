"""Paired CPU comparison of the vehicle process of two (or more) checkouts, run at the same time.

Run: ``python benchmarks/vehicle_ab.py OTHER_CHECKOUT [MORE ...] [--rounds 8] [--seconds 8]``. Each round
starts one vehicle per checkout (this one first) side by side, plays the agent for each as
``bench_vehicle.py`` does (hover setpoints at 100 Hz in OFFBOARD_FORMATION, 1 kHz physics, ODOMETRY at
100 Hz) and reads every vehicle's CPU time over the same window, so that the machine's load (other
sessions on a shared VM) falls on all of them alike; the start order alternates between rounds. Prints
a table: median, min and max CPU % per checkout, the median of the per-round differences to this
checkout, RSS and the ODOMETRY rate. (Not a ``bench_*.py``: ``make bench`` has no second checkout.)
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_vehicle import DEFAULT_LIMITS, NOMINAL, cpu_seconds, m, rss_mib, trim  # noqa: E402


def _round(trees: list[Path], seconds: float) -> list[tuple[float, float, float]]:
    """(CPU %, RSS MiB, ODOMETRY per s) of one vehicle per tree, measured over the same window."""
    _x, u = trim(NOMINAL)
    controls = [float(u[i] / DEFAULT_LIMITS.full_scale()[i]) for i in range(4)] + [0.0] * 4
    vs: list[dict] = []
    try:
        for k, tree in enumerate(trees):
            gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            vs.append({"gcs": gcs, "agent": agent, "sysid": k + 1, "odometry": 0})
            for s in (gcs, agent):
                s.bind(("127.0.0.1", 0))
                s.setblocking(False)
            tmp = Path(tempfile.mkdtemp())
            vs[-1]["ready"] = tmp / "ready.json"
            cmd = [
                sys.executable, "-m", "vehicle_sim", "--sysid", str(k + 1),
                "--gcs", f"udpout:127.0.0.1:{gcs.getsockname()[1]}", "--onboard", "udpin:127.0.0.1:0",
                "--ready-file", str(tmp / "ready.json"), "--init-pos=0,0,-10", "--physics-hz", "1000",
                "--odom-hz", "100", "--sp-timeout", "0.5", "--log-level", "WARNING",
            ]  # fmt: skip
            with open(tmp / "vehicle.log", "wb") as log_file:
                vs[-1]["proc"] = subprocess.Popen(
                    cmd, env=dict(os.environ, PYTHONPATH=str(tree)), cwd=tmp, stderr=log_file
                )
            vs[-1]["mav"] = m.MAVLink(None, srcSystem=k + 1, srcComponent=191)
        deadline = time.monotonic() + 120
        for v in vs:
            while not v["ready"].exists():
                if v["proc"].poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"vehicle {v['sysid']} did not start (log in {v['ready'].parent})")
                time.sleep(0.05)
            host, port = json.loads(v["ready"].read_text())["onboard"].split(":")[1:]
            v["dest"] = (host, int(port))
            v["agent"].sendto(m.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(v["mav"]), v["dest"])
        t_next = time.monotonic()
        t_mode, t_start = t_next + 0.5, t_next + 2.5
        t_end = t_start + seconds
        mode_sent, cpu0, w0 = False, None, 0.0
        while True:
            now = time.monotonic()
            if now >= t_next:
                for v in vs:
                    sp = m.MAVLink_set_actuator_control_target_message(
                        int(now * 1e6), 0, v["sysid"], 1, controls
                    )
                    v["agent"].sendto(sp.pack(v["mav"]), v["dest"])
                    if not mode_sent and now > t_mode:
                        cmd_msg = m.MAVLink_command_long_message(
                            v["sysid"], 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0
                        )
                        v["agent"].sendto(cmd_msg.pack(v["mav"]), v["dest"])
                mode_sent = mode_sent or now > t_mode
                t_next += 0.01
            if cpu0 is None and now >= t_start:
                cpu0, w0 = [cpu_seconds(v["proc"].pid) for v in vs], now
                for v in vs:
                    v["odometry"] = 0
            if now >= t_end:
                cpu1, w1 = [cpu_seconds(v["proc"].pid) for v in vs], now
                break
            for v in vs:
                for s in (v["agent"], v["gcs"]):
                    while True:
                        try:
                            d = s.recv(65536)
                        except BlockingIOError:
                            break
                        if s is v["agent"] and len(d) > 9 and d[7] | (d[8] << 8) == 331:
                            v["odometry"] += 1
            time.sleep(max(0.0, min(0.002, t_next - time.monotonic())))
        wall = w1 - w0
        assert cpu0 is not None
        return [
            (100.0 * (c1 - c0) / wall, rss_mib(v["proc"].pid), v["odometry"] / wall)
            for v, c0, c1 in zip(vs, cpu0, cpu1, strict=True)
        ]
    finally:
        for v in vs:
            if "proc" in v:
                v["proc"].send_signal(signal.SIGINT)
        for v in vs:
            if "proc" in v:
                try:
                    v["proc"].wait(timeout=5)
                except subprocess.TimeoutExpired:
                    v["proc"].kill()
                    v["proc"].wait()
            v["agent"].close()
            v["gcs"].close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("others", nargs="+", type=Path, help="other checkouts (repository roots)")
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--seconds", type=float, default=8.0, help="measured window per round [s]")
    args = ap.parse_args(argv)
    trees = [REPO, *(p.resolve() for p in args.others)]
    for t in trees:
        if not (t / "vehicle_sim" / "__main__.py").exists():
            ap.error(f"{t}: not a heliform checkout (no vehicle_sim/__main__.py)")
    runs: list[list[tuple[float, float, float]]] = [[] for _ in trees]
    for r in range(args.rounds):
        order = list(range(len(trees)))[:: 1 if r % 2 == 0 else -1]
        got = _round([trees[i] for i in order], args.seconds)
        for i, g in zip(order, got, strict=True):
            runs[i].append(g)
        cpus = ", ".join(f"{runs[i][-1][0]:.2f} %" for i in range(len(trees)))
        print(f"round {r + 1}/{args.rounds}: {cpus}", flush=True)
    base = [c for c, _r, _o in runs[0]]
    name_w = max(len(str(t)) for t in trees)
    print(f"{'checkout':<{name_w}} | CPU % median (min-max) | diff to first, median | RSS MiB | ODOMETRY /s")
    print("-" * (name_w + 80))
    for t, rs in zip(trees, runs, strict=True):
        cpu = [c for c, _r, _o in rs]
        diff = statistics.median(c - b for c, b in zip(cpu, base, strict=True))
        rss = statistics.median(r for _c, r, _o in rs)
        odometry = statistics.median(o for _c, _r, o in rs)
        print(
            f"{str(t):<{name_w}} | {statistics.median(cpu):.2f} ({min(cpu):.2f}-{max(cpu):.2f}) | {diff:+.2f}"
            f" | {rss:.1f} | {odometry:.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
