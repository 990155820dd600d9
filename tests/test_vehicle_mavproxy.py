"""MAVProxy, ArduPilot's ground station, sees a vehicle process as a vehicle: it detects it, downloads
its parameters (after an FTP answer, not an FTP timeout) and sets one, uploads and downloads a mission,
arms and disarms it. Real MAVProxy (its console on a pipe) and a real vehicle over UDP on 127.0.0.1."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from mavproxy_console import Console, mavproxy, stop

from vehicle_sim.config import VehicleConfig
from vehicle_sim.params import vehicle_param_specs

pytest.importorskip("MAVProxy")

ROOT = Path(__file__).resolve().parent.parent
SYSID = 37

#: Three waypoints in QGroundControl's WPL 110 text format (MAVProxy's `wp load`): home, then two.
WAYPOINTS = """QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t47.397742\t8.545594\t0\t1
1\t0\t3\t16\t0\t0\t0\t0\t47.398000\t8.546000\t10\t1
2\t0\t3\t16\t0\t0\t0\t0\t47.398500\t8.546500\t12\t1
"""


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def console(tmp_path: Path) -> Iterator[Console]:
    port = _free_udp_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with (tmp_path / "vehicle.log").open("wb") as log:
        vehicle = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "vehicle_sim",
                "--sysid",
                str(SYSID),
                f"--gcs=udpout:127.0.0.1:{port}",
                "--onboard=udpin:127.0.0.1:0",
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            cwd=tmp_path,
        )
    try:
        with mavproxy(f"udpin:127.0.0.1:{port}", tmp_path / "mavproxy", env) as c:
            yield c
    finally:
        stop(vehicle)


def test_mavproxy_sees_a_vehicle(console: Console, tmp_path: Path) -> None:
    console.expect(rf"Detected vehicle {SYSID}:1 on link 0")
    console.expect(rf"online system {SYSID}")
    # Parameters: MAVProxy asks for @PARAM/param.pck over FTP first; the NAK sends it to PARAM_REQUEST_LIST.
    count = int(console.expect(r"Received (\d+) parameters", timeout_s=60).group(1))
    assert count == len(vehicle_param_specs(VehicleConfig().physics_hz))
    assert not any("FTP: request timed out" in ln for ln in console.lines)
    at = console.mark()
    console.send("param show HF_SIM_SPEED")
    assert float(console.expect(r"HF_SIM_SPEED\s+(\S+)", start=at).group(1)) == 1.0
    # A parameter set (PARAM_SET, answered by the new PARAM_VALUE), and a read-only one refused.
    at = console.mark()
    console.send("param set HF_SP_TIMEOUT 1.5")
    console.send("param set HF_SIM_SPEED 2")
    console.expect(r"param HF_SIM_SPEED is read-only", start=at)
    console.expect(r"Failed to set HF_SIM_SPEED", start=at)
    at = console.mark()
    console.send("param show HF_SP_TIMEOUT")
    assert float(console.expect(r"HF_SP_TIMEOUT\s+(\S+)", start=at).group(1)) == 1.5
    # A mission up and down again over the mission protocol.
    (tmp_path / "wp3.txt").write_text(WAYPOINTS)
    at = console.mark()
    console.send(f"wp load {tmp_path / 'wp3.txt'}")
    console.expect(r"Got MISSION_ACK: TYPE_MISSION: ACCEPTED", start=at)
    at = console.mark()
    console.send("wp list")
    console.expect(r"Requesting 3 waypoints", start=at)
    console.expect(r"Saved 3 waypoints", start=at)
    got = [ln for ln in console.lines[at:] if ln.startswith("16 3 ")]
    assert [float(ln.split()[4]) for ln in got] == [10.0, 12.0]  # the two waypoints' altitudes
    # Commands: arm and disarm on the ground.
    at = console.mark()
    console.send("arm throttle")
    console.expect(r"COMPONENT_ARM_DISARM: ACCEPTED", start=at)
    console.expect(r"^ARMED", start=at)
    at = console.mark()
    console.send("disarm")
    console.expect(r"^DISARMED", start=at)
    # Its health bits: no spurious alarm (a clear geofence health bit reads as a breach to MAVProxy).
    assert not any("fence breach" in ln for ln in console.lines)
