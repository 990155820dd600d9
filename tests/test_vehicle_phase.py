"""The vehicle moves its wake-ups half a period away from its agent's arrivals (vehicle_sim.runner).

Pure: :func:`wake_phase_shift` on arrivals near and far from a wake-up. Real: a vehicle process flown in
OFFBOARD_FORMATION (its compiled steady loop) by an "agent" (this test's socket) that sends hover
setpoints on a fixed 100 Hz grid timed to arrive just as the vehicle wakes (it learns the phase from the
vehicle's ODOMETRY, sent at each wake-up); the vehicle must move its wake-ups (its ODOMETRY then comes
~half a period after each send) and say so in its log.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as m

from heliform_core.params import DEFAULT_LIMITS, NOMINAL
from heliform_core.trim import trim
from vehicle_sim.runner import PHASE_GUARD, wake_phase_shift

ROOT = Path(__file__).resolve().parent.parent
P = 0.01


@pytest.mark.parametrize("before_s", [0.0, 0.0003, 0.002, -0.0004, -0.002])
def test_an_arrival_at_a_wake_up_moves_the_wake_ups_half_a_period_away(before_s: float) -> None:
    next_wake = 100.0
    arrival = next_wake - before_s  # just before the wake-up (> 0) or just after the previous one (< 0)
    shift = wake_phase_shift(next_wake, arrival, P)
    assert 0.0 < shift < P
    assert ((next_wake + shift - arrival) % P) == pytest.approx(P / 2, abs=1e-9)


@pytest.mark.parametrize("before_s", [PHASE_GUARD * P * 1.01, 0.005, P * (1 - PHASE_GUARD) * 0.99])
def test_an_arrival_away_from_the_wake_ups_leaves_them(before_s: float) -> None:
    assert wake_phase_shift(100.0, 100.0 - before_s, P) == 0.0
    assert wake_phase_shift(100.0, 100.0 - before_s - 7 * P, P) == 0.0  # any earlier period alike


def test_a_vehicle_moves_its_wake_ups_off_an_agent_that_sends_as_it_wakes(tmp_path: Path) -> None:
    agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    proc = None
    log_path = tmp_path / "vehicle.log"
    try:
        agent.bind(("127.0.0.1", 0))
        gcs.bind(("127.0.0.1", 0))
        ready = tmp_path / "ready.json"
        with log_path.open("wb") as out:
            proc = subprocess.Popen(
                [
                    sys.executable, "-m", "vehicle_sim", "--sysid", "3",
                    f"--gcs=udpout:127.0.0.1:{gcs.getsockname()[1]}", "--onboard=udpin:127.0.0.1:0",
                    f"--ready-file={ready}", "--log-level", "INFO", "--init-pos=0,0,-10",
                ],
                stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                env=dict(os.environ, PYTHONPATH=str(ROOT)), cwd=ROOT,
            )  # fmt: skip
        deadline = time.monotonic() + 90
        while not ready.exists():
            assert proc.poll() is None, log_path.read_text()[-2000:]
            assert time.monotonic() < deadline, "vehicle not ready in time"
            time.sleep(0.05)  # polling a file; the deadline bounds it
        host, port = json.loads(ready.read_text())["onboard"].split(":")[1:]
        dest = (host, int(port))
        mav = m.MAVLink(None, srcSystem=3, srcComponent=191)
        _x, u = trim(NOMINAL)
        controls = [float(u[i] / DEFAULT_LIMITS.full_scale()[i]) for i in range(4)] + [0.0] * 4

        def setpoint() -> bytes:
            return bytes(m.MAVLink_set_actuator_control_target_message(0, 0, 3, 1, controls).pack(mav))

        agent.sendto(setpoint(), dest)  # the vehicle streams ODOMETRY to the peers it hears
        agent.settimeout(2.0)
        agent.recv(4096)
        grid0 = time.monotonic()  # just after a wake-up: our sends arrive as it wakes
        phases: list[float] = []  # each ODOMETRY's arrival after our latest send [s]
        k, last_send = 1, grid0
        end = grid0 + 9.0
        agent.setblocking(False)
        while time.monotonic() < end:
            t_send = grid0 + k * P
            while (now := time.monotonic()) < t_send:
                try:
                    agent.recv(4096)
                    phases.append((now - last_send) % P)
                except BlockingIOError:
                    time.sleep(min(0.0005, max(0.0, t_send - now)))  # to the next send; bounded
            agent.sendto(setpoint(), dest)
            if k == 20:  # hover setpoints streaming: into OFFBOARD_FORMATION (the compiled loop)
                mode = m.MAVLink_command_long_message(3, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0)
                agent.sendto(mode.pack(mav), dest)
            last_send, k = t_send, k + 1
    finally:
        if proc is not None:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        agent.close()
        gcs.close()
    text = log_path.read_text()
    shifts = [int(line.rsplit(" ", 2)[-2]) for line in text.splitlines() if "moved off the setpoints" in line]
    assert shifts and shifts[0] >= 1, text[-2000:]
    late = phases[2 * len(phases) // 3 :]  # the last 3 s: the moved wake-ups
    assert len(late) > 100 and abs(statistics.median(late) - P / 2) < P / 5, sorted(late)[:: len(late) // 20]
