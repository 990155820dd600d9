"""CPU and memory of one vehicle process: 1 kHz physics, ODOMETRY at 100 Hz, setpoints streamed at 100 Hz.

Run: ``python benchmarks/bench_vehicle.py [--seconds 10] [--repeat 3] [--signing]``. Prints a table;
target <= 3 % of one core. The benchmark plays the onboard agent (hover setpoints at 100 Hz in
OFFBOARD_FORMATION) and reads the vehicle's CPU time from /proc/<pid>/schedstat (the scheduler's
nanosecond run time; /proc/<pid>/stat's 10 ms ticks as a fallback) and its RSS from /proc/<pid>/status.
Other processes on the machine change the figure (cache pollution, wake-up latency): ``--repeat N``
runs N vehicles one after another and adds the spread (min / median / max). The in-process "loop
work" rows measure the same loop's work per 10 ms of flight without that noise (warm caches, and cold
as after a sleep on a busy VM). ``--signing`` gives both links a signing key (the benchmark's agent
signs its setpoints). To compare two checkouts under the same load, run their vehicles side by side
with ``benchmarks/vehicle_ab.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import select
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from pymavlink.dialects.v20 import common as m  # noqa: E402

from heliform_core.params import DEFAULT_LIMITS, NOMINAL  # noqa: E402
from heliform_core.trim import trim  # noqa: E402

SYSID = 1
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    """CPU time [s] the process has run: schedstat's exact figure, else utime + stime in ticks."""
    try:
        return int(Path(f"/proc/{pid}/schedstat").read_text().split()[0]) / 1e9
    except (OSError, ValueError, IndexError):
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK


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


def run_once(args: argparse.Namespace) -> dict | None:
    """One vehicle process measured; None if it did not start."""
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    agent.bind(("127.0.0.1", 0))
    agent.setblocking(False)
    tmp = Path(tempfile.mkdtemp())
    ready = tmp / "ready.json"
    key = secrets.token_bytes(32) if args.signing else None
    if key is not None:
        (tmp / "fleet.key").write_text(key.hex())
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
        *([f"--wake-hz={args.wake_hz}"] if args.wake_hz else []),
        "--sp-timeout",
        "0.5",
        "--log-level",
        "INFO",
        *([f"--signing-key={tmp / 'fleet.key'}"] if key is not None else []),
    ]
    with open(tmp / "vehicle.log", "wb") as log_file:
        proc = subprocess.Popen(cmd, env=env, stderr=log_file)
    try:
        deadline = time.monotonic() + 90
        while not ready.exists():
            if proc.poll() is not None or time.monotonic() > deadline:
                print((tmp / "vehicle.log").read_text(), file=sys.stderr)
                return None
            time.sleep(0.05)
        info = json.loads(ready.read_text())
        host, port = info["onboard"].split(":")[1:]
        dest = (host, int(port))
        mav = m.MAVLink(None, srcSystem=SYSID, srcComponent=191)
        if key is not None:
            from heliform_core.signing import apply

            apply(mav, key, link_id=1)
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
        gcs_parser = m.MAVLink(None)
        gcs_parser.robust_parsing = True
        modes: set[int] = set()  # the vehicle's modes heard while measuring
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
                modes.clear()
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
                        for msg in gcs_parser.parse_buffer(data) or []:
                            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                                modes.add(int(msg.custom_mode))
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
    loop = ""
    for line in (tmp / "vehicle.log").read_text(errors="replace").splitlines():
        if "loop:" in line:
            loop = line.split("loop:", 1)[1].strip()
    return {
        "wall_s": wall,
        "cpu_pct": 100.0 * (cpu1 - cpu0) / wall,
        "rss_mib": rss,
        "odometry_hz": odometry / wall,
        "gcs_hz": gcs_msgs / wall,
        "setpoint_hz": 1 / period,
        "modes": sorted(modes),
        "loop": loop,
    }


class _InProcessVehicle(NamedTuple):
    """A real VehicleRunner on 127.0.0.1 sockets (kernels loaded) and the sockets that play its peers."""

    runner: Any
    agent: socket.socket
    """Plays the onboard agent: sends to ``dest``."""
    gcs: socket.socket
    """The ground station the runner streams to (non-blocking; drain it)."""
    dest: tuple[str, int]
    mav: Any
    """A pymavlink packer as the agent (sysid SYSID, component 191)."""
    controls: list[float]
    """Hover setpoint controls (normalised, 8 values)."""

    def close(self) -> None:
        self.runner.close()
        self.agent.close()
        self.gcs.close()


def _in_process_vehicle() -> _InProcessVehicle:
    from vehicle_sim.config import VehicleConfig
    from vehicle_sim.runner import VehicleRunner

    agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    agent.bind(("127.0.0.1", 0))
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.setblocking(False)
    cfg = VehicleConfig(
        sysid=SYSID, gcs=f"udpout:127.0.0.1:{gcs.getsockname()[1]}", onboard="udpin:127.0.0.1:0",
        init_pos=(0.0, 0.0, -10.0),
    )  # fmt: skip
    try:
        runner = VehicleRunner(cfg, uid=1)
    except BaseException:
        agent.close()
        gcs.close()
        raise
    runner.core.warm_up()
    _x, u = trim(NOMINAL)
    controls = [float(u[i] / DEFAULT_LIMITS.full_scale()[i]) for i in range(4)] + [0.0] * 4
    mav = m.MAVLink(None, srcSystem=SYSID, srcComponent=191)
    return _InProcessVehicle(runner, agent, gcs, runner.links[1].sock.getsockname(), mav, controls)


def loop_work_us(wakes: int = 600, evict: bool = False) -> float:
    """Median CPU work [us] of the vehicle loop per 10 ms of flight, in this process (no sleeping).

    A real VehicleRunner on 127.0.0.1 sockets, driven wake-up by wake-up with a hover setpoint every
    10 ms, as in the subprocess measurement. The figure does not depend on what else the machine runs,
    unlike the process's CPU time; ``evict`` sweeps 96 MiB between wake-ups, so that every wake-up starts
    with cold caches (what a VM shared with other work sees).
    """
    import numpy as np

    from vehicle_sim.runner import SimClock

    v = _in_process_vehicle()
    runner, agent, gcs, dest, mav, controls = v.runner, v.agent, v.gcs, v.dest, v.mav, v.controls
    cfg, core = runner.cfg, runner.core
    try:
        junk = np.zeros(96 * 2**20 // 8)
        period = 1.0 / cfg.wake_hz
        per_10ms = round(0.01 / period)
        now = time.monotonic()
        clock = SimClock(1.0, now, core.sim.t_s)
        costs = []
        for k in range(wakes):
            now += period
            sent = k % per_10ms == 0
            if sent:
                agent.sendto(
                    m.MAVLink_set_actuator_control_target_message(k, 0, SYSID, 1, controls).pack(mav), dest
                )
            if k == 20:
                cmd = m.MAVLink_command_long_message(SYSID, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0)
                agent.sendto(cmd.pack(mav), dest)
            if evict:
                junk[::8] += 1.0
            if sent:
                select.select([runner.links[1].sock], [], [], 0.1)  # the datagram is there
            t0 = time.perf_counter()
            runner._wake(now, clock, clock.target(now))
            if k > 50:
                costs.append(time.perf_counter() - t0)
            for sock in (agent, gcs):
                sock.setblocking(False)
                try:
                    while True:
                        sock.recv(65536)
                except BlockingIOError:
                    pass
        return float(np.median(costs)) * 1e6 * per_10ms
    finally:
        v.close()


def calls_per_wake(wakes: int = 300) -> tuple[float, float]:
    """Python-level calls (Python functions and C functions called from Python, as ``sys.setprofile``
    sees them) per wake-up of the real :meth:`VehicleRunner.run` loop, in this process: (median, mean).

    An agent thread streams hover setpoints at 100 Hz and asks for OFFBOARD_FORMATION; the wake-ups
    are counted once it flies offboard. What a wake-up touches is what it costs on a VM's cold caches.
    A compiled run of wake-ups (:mod:`vehicle_sim.steady`) counts its calls (the run's set-up and
    write-back) spread over the wake-ups it served.
    """
    import threading

    from vehicle_sim.modes import Mode

    v = _in_process_vehicle()
    runner, agent, gcs, dest, mav, controls = v.runner, v.agent, v.gcs, v.dest, v.mav, v.controls
    agent.setblocking(False)
    done = threading.Event()

    def play_agent() -> None:
        t, k = time.monotonic(), 0
        while not done.is_set():
            agent.sendto(
                m.MAVLink_set_actuator_control_target_message(k, 0, SYSID, 1, controls).pack(mav), dest
            )
            if k == 20:
                cmd = m.MAVLink_command_long_message(SYSID, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0)
                agent.sendto(cmd.pack(mav), dest)
            for sock in (agent, gcs):
                try:
                    while True:
                        sock.recv(65536)
                except BlockingIOError:
                    pass
            k += 1
            t += 0.01
            time.sleep(max(0.0, t - time.monotonic()))

    counts: list[float] = []
    n = [0]

    def profile(_frame: object, event: str, _arg: object) -> None:
        if event == "call" or event == "c_call":
            n[0] += 1

    woken = [0]

    def should_stop() -> bool:  # called between two wake-ups, or two compiled runs of wake-ups
        sys.setprofile(None)
        done_now = runner.wakes - woken[0]
        woken[0] = runner.wakes
        if runner.core.mode == Mode.OFFBOARD_FORMATION and done_now:
            counts.extend([n[0] / done_now] * done_now)  # spread over the wake-ups it served
        n[0] = 0
        if len(counts) >= wakes:
            return True
        sys.setprofile(profile)
        return False

    thread = threading.Thread(target=play_agent, daemon=True)
    thread.start()
    try:
        runner.run(should_stop)  # closes the runner's sockets
    finally:
        sys.setprofile(None)
        done.set()
        thread.join()
        v.close()  # (run() closed the runner's sockets already; closing again is harmless)
    counts = counts[5:]  # the first ones counted began before the mode change
    return float(statistics.median(counts)), statistics.fmean(counts)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=1, help="measure N vehicle processes one after another")
    ap.add_argument("--wake-hz", type=float, help="vehicle loop wake-ups per second (default: the vehicle's)")
    ap.add_argument("--signing", action="store_true", help="both links signed (MAVLink 2 signing key)")
    ap.add_argument("--profile", metavar="FILE", help="run the vehicle under cProfile, stats to FILE")
    args = ap.parse_args(argv)
    runs = []
    for _ in range(max(1, args.repeat)):
        r = run_once(args)
        if r is None:
            return 1
        runs.append(r)
    last = runs[-1]
    ext_us, builtin_us = physics_step_cost_us()
    work_warm, work_cold = loop_work_us(), loop_work_us(evict=True)
    calls_median, calls_mean = calls_per_wake()
    cpus = [r["cpu_pct"] for r in runs]
    rows = [
        ("measured wall time", f"{last['wall_s']:.1f} s"),
        ("vehicle CPU (one core = 100 %)", f"{last['cpu_pct']:.2f} %"),
    ]
    if len(runs) > 1:
        rows.append(
            (
                f"vehicle CPU over {len(runs)} runs",
                f"min {min(cpus):.2f} / median {statistics.median(cpus):.2f} / max {max(cpus):.2f} %",
            )
        )
    rows += [
        ("target", "<= 3 %"),
        ("vehicle RSS", f"{last['rss_mib']:.1f} MiB"),
        ("links signed", "yes" if args.signing else "no"),
        ("ODOMETRY received (onboard)", f"{last['odometry_hz']:.1f} /s"),
        ("messages received (GCS link)", f"{last['gcs_hz']:.1f} /s"),
        ("setpoints sent", f"{last['setpoint_hz']:.0f} /s"),
        ("vehicle modes while measured", ", ".join(str(x) for x in last["modes"]) + " (2 = OFFBOARD)"),
        ("physics step, external input", f"{ext_us:.2f} us"),
        ("physics step, built-in SMC", f"{builtin_us:.2f} us"),
        (
            "loop work per 10 ms of flight, in-process (Python wake-up path)",
            f"{work_warm:.0f} us warm, {work_cold:.0f} us cold caches",
        ),
        ("Python-level calls per wake-up, in-process", f"median {calls_median:.0f}, mean {calls_mean:.1f}"),
    ]
    if last["loop"]:
        rows.append(("vehicle loop (from its log)", last["loop"]))
    width = max(len(r[0]) for r in rows)
    wake = f"{args.wake_hz:g} Hz" if args.wake_hz else "default"
    print(f"{f'vehicle_sim benchmark (1 kHz physics, wake-ups {wake})':<{width}} | value")
    print("-" * (width + 12))
    for k, val in rows:
        print(f"{k:<{width}} | {val}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
