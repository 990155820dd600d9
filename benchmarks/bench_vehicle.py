"""CPU and memory of one vehicle process: 1 kHz physics, ODOMETRY at 100 Hz, setpoints streamed at 100 Hz.

Run: ``python benchmarks/bench_vehicle.py [--seconds 10]``. Prints a table; target <= 3 % of one core.
The benchmark plays the onboard agent (hover setpoints at 100 Hz in OFFBOARD_FORMATION) and reads the
vehicle's CPU time from /proc/<pid>/stat and its RSS from /proc/<pid>/status.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pymavlink.dialects.v20 import common as m  # noqa: E402

from heliform_core.params import DEFAULT_LIMITS, NOMINAL  # noqa: E402
from heliform_core.trim import trim  # noqa: E402

SYSID = 1
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def physics_step_cost_us(n: int = 20000) -> tuple[float, float]:
    """In-process cost per physics step [us] in batches of 5: external input, built-in controller."""
    from vehicle_sim.config import WindProfile
    from vehicle_sim.sim import Simulator

    x0, u0 = trim(NOMINAL)
    x0[2] = -10.0
    out = []
    for builtin in (False, True):
        s = Simulator(NOMINAL, NOMINAL, DEFAULT_LIMITS, WindProfile(), 1000.0, x0)
        if builtin:
            s.set_builtin(s.hold_reference())
        else:
            s.set_external(u0)
        s.step(5)
        t = time.perf_counter()
        for _ in range(n // 5):
            s.step(5)
        out.append((time.perf_counter() - t) / n * 1e6)
    return out[0], out[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--wake-hz", type=float, default=200.0, help="vehicle loop wake-ups per second")
    ap.add_argument("--profile", metavar="FILE", help="run the vehicle under cProfile, stats to FILE")
    args = ap.parse_args(argv)

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    agent.bind(("127.0.0.1", 0))
    agent.setblocking(False)
    tmp = Path(tempfile.mkdtemp())
    ready = tmp / "ready.json"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    prof = ["-m", "cProfile", "-o", args.profile] if args.profile else []
    cmd = [
        sys.executable,
        *prof,
        "-m",
        "vehicle_sim",
        "--sysid",
        str(SYSID),
        "--gcs",
        f"udpout:127.0.0.1:{gcs.getsockname()[1]}",
        "--onboard",
        "udpin:127.0.0.1:0",
        "--ready-file",
        str(ready),
        "--init-pos=0,0,-10",
        "--physics-hz",
        "1000",
        "--odom-hz",
        "100",
        "--wake-hz",
        str(args.wake_hz),
        "--sp-timeout",
        "0.5",
        "--log-level",
        "INFO",
    ]
    with open(tmp / "vehicle.log", "wb") as log_file:
        proc = subprocess.Popen(cmd, env=env, stderr=log_file)
    try:
        deadline = time.monotonic() + 90
        while not ready.exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                print((tmp / "vehicle.log").read_text(), file=sys.stderr)
                return 1
            time.sleep(0.05)
        info = json.loads(ready.read_text())
        host, port = info["onboard"].split(":")[1:]
        dest = (host, int(port))
        mav = m.MAVLink(None, srcSystem=SYSID, srcComponent=191)
        _x, u = trim(NOMINAL)
        controls = [float(u[i] / DEFAULT_LIMITS.full_scale()[i]) for i in range(4)] + [0.0] * 4

        def send(msg: m.MAVLink_message) -> None:
            agent.sendto(msg.pack(mav), dest)

        send(m.MAVLink_heartbeat_message(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        period = 0.01
        t_next = time.monotonic()
        odometry = 0
        gcs_msgs = 0
        t_start = t_next + 2.0  # settle (numba cache load, first packets) before measuring
        t_end = t_start + args.seconds
        cpu0 = None
        mode_sent = False
        while True:
            now = time.monotonic()
            if now >= t_next:
                send(m.MAVLink_set_actuator_control_target_message(int(now * 1e6), 0, SYSID, 1, controls))
                t_next += period
                if not mode_sent and now > t_start - 1.5:
                    send(
                        m.MAVLink_command_long_message(
                            SYSID, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0
                        )
                    )
                    mode_sent = True
            if cpu0 is None and now >= t_start:
                cpu0, w0, odometry, gcs_msgs = cpu_seconds(proc.pid), now, 0, 0
            if now >= t_end:
                cpu1, w1 = cpu_seconds(proc.pid), now
                break
            for sock in (agent, gcs):
                while True:
                    try:
                        data = sock.recv(65536)
                    except BlockingIOError:
                        break
                    if (
                        sock is agent
                        and len(data) > 7
                        and data[0] == 0xFD
                        and data[7] | (data[8] << 8) == 331
                    ):
                        odometry += 1
                    elif sock is gcs:
                        gcs_msgs += 1
            time.sleep(max(0.0, min(0.002, t_next - time.monotonic())))
        rss = rss_mib(proc.pid)
    finally:
        proc.send_signal(signal.SIGINT)  # clean exit (lets cProfile write its stats)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
        agent.close()
        gcs.close()
    wall = w1 - w0
    cpu_pct = 100.0 * (cpu1 - cpu0) / wall
    ext_us, builtin_us = physics_step_cost_us()
    rows = [
        ("measured wall time", f"{wall:.1f} s"),
        ("vehicle CPU (one core = 100 %)", f"{cpu_pct:.2f} %"),
        ("target", "<= 3 %"),
        ("vehicle RSS", f"{rss:.1f} MiB"),
        ("ODOMETRY received (onboard)", f"{odometry / wall:.1f} /s"),
        ("messages received (GCS link)", f"{gcs_msgs / wall:.1f} /s"),
        ("setpoints sent", f"{1 / period:.0f} /s"),
        ("physics step, external input", f"{ext_us:.2f} us"),
        ("physics step, built-in SMC", f"{builtin_us:.2f} us"),
    ]
    for line in (tmp / "vehicle.log").read_text(errors="replace").splitlines():
        if "loop:" in line:
            rows.append(("vehicle loop (from its log)", line.split("loop:", 1)[1].strip()))
    width = max(len(r[0]) for r in rows)
    print(f"{f'vehicle_sim benchmark (1 kHz physics, wake {args.wake_hz:g} Hz)':<{width}} | value")
    print("-" * (width + 12))
    for k, val in rows:
        print(f"{k:<{width}} | {val}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
