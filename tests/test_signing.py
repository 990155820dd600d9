"""MAVLink 2 signing on a real vehicle process: signed commands obeyed, unsigned and forged ones refused."""

from __future__ import annotations

import json
import math
import secrets
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs.procstop import stop_process
from heliform_core import signing

ROOT = Path(__file__).resolve().parent.parent


def _key_file(path: Path) -> bytes:
    key = secrets.token_bytes(32)
    path.write_text(key.hex() + "\n")
    return key


class Gcs:
    """A pymavlink ground station on a real UDP socket, with or without a key."""

    def __init__(self, key: bytes | None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True
        if key is not None:
            signing.apply(self.mav, key, link_id=7)
        self.vehicle: tuple[str, int] | None = None

    @property
    def port(self) -> int:
        return int(self.sock.getsockname()[1])

    def recv_until(self, pred, timeout_s: float):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            self.vehicle = addr
            for m in self.rx.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA" and pred(m):
                    return m
        return None

    def send(self, msg) -> None:
        assert self.vehicle is not None
        self.sock.sendto(msg.pack(self.mav), self.vehicle)

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def signed_vehicle(tmp_path: Path) -> Iterator[tuple[bytes, Gcs, Gcs]]:
    key = _key_file(tmp_path / "fleet.key")
    good, plain = Gcs(key), Gcs(None)
    ready = tmp_path / "ready.json"
    # The vehicle's GCS link sends to `good`; `plain` is told the vehicle's address once known.
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vehicle_sim",
            "--sysid",
            "5",
            f"--gcs=udpout:127.0.0.1:{good.port}",
            "--onboard=udpin:127.0.0.1:0",
            f"--ready-file={ready}",
            f"--signing-key={tmp_path / 'fleet.key'}",
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        hb = good.recv_until(lambda m: m.get_type() == "HEARTBEAT", 60)
        assert hb is not None, "no heartbeat from the signed vehicle"
        plain.vehicle = good.vehicle
        json.loads(ready.read_text())
        yield key, good, plain
    finally:
        stop_process(proc, signal.SIGTERM, 10.0)
        good.close()
        plain.close()


def _arm(target: int = 5):
    return mavlink2.MAVLink_command_long_message(
        target, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
    )


def test_telemetry_is_signed_and_readable_without_a_key(signed_vehicle) -> None:
    _key, good, _plain = signed_vehicle
    rx_nokey = mavlink2.MAVLink(None)  # no key: signed frames accepted unchecked (as MAVSDK does)
    m = good.recv_until(lambda m: m.get_type() == "ATTITUDE", 5)
    assert m is not None and m.get_msgbuf()[2] & mavlink2.MAVLINK_IFLAG_SIGNED and math.isfinite(m.roll)
    assert rx_nokey.decode(bytearray(m.get_msgbuf())).get_type() == "ATTITUDE"


def test_signed_command_is_acknowledged_unsigned_and_forged_are_refused(signed_vehicle) -> None:
    _key, good, plain = signed_vehicle
    # Unsigned (the plain GCS) and wrongly signed (another key) commands get no answer at all.
    forger = Gcs(secrets.token_bytes(32))
    forger.vehicle = good.vehicle
    try:
        for g in (plain, forger):
            g.sock.sendto(_arm().pack(g.mav), good.vehicle)
        assert good.recv_until(lambda m: m.get_type() == "COMMAND_ACK", 1.5) is None
        hb = good.recv_until(lambda m: m.get_type() == "HEARTBEAT", 3)
        assert hb is not None and hb.custom_mode == 0  # still STANDBY: the arm was not obeyed
        good.send(_arm())
        ack = good.recv_until(lambda m: m.get_type() == "COMMAND_ACK", 3)
        assert ack is not None and ack.result == mavlink2.MAV_RESULT_ACCEPTED
        # The refusals are counted: SYS_STATUS errors_comm counts the frames the vehicle dropped.
        st = good.recv_until(lambda m: m.get_type() == "SYS_STATUS" and m.errors_comm >= 2, 5)
        assert st is not None
    finally:
        forger.close()


def test_unsigned_mission_upload_is_refused(signed_vehicle) -> None:
    _key, good, plain = signed_vehicle
    plain.sock.sendto(mavlink2.MAVLink_mission_count_message(5, 1, 3, 0).pack(plain.mav), good.vehicle)
    assert good.recv_until(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"), 1.5) is None
    good.send(mavlink2.MAVLink_mission_count_message(5, 1, 1, 0))
    req = good.recv_until(lambda m: m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST"), 3)
    assert req is not None and req.seq == 0


def test_a_bad_key_file_is_a_clear_error(tmp_path: Path) -> None:
    (tmp_path / "bad.key").write_text("not hex")
    with pytest.raises(signing.SigningKeyError, match="not hexadecimal"):
        signing.load_key(tmp_path / "bad.key")
    (tmp_path / "short.key").write_text("ab" * 16)
    with pytest.raises(signing.SigningKeyError, match="16 bytes"):
        signing.load_key(tmp_path / "short.key")
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "vehicle_sim",
            "--sysid",
            "5",
            f"--signing-key={tmp_path / 'short.key'}",
            "--onboard=udpin:127.0.0.1:0",
            "--gcs=udpout:127.0.0.1:9",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 2 and "short.key" in res.stderr


@pytest.mark.fleet
def test_a_signed_sitl_fleet_flies(tmp_path: Path) -> None:
    import asyncio

    from gcs.fleet_run import fleet_up
    from mission.load import load_file

    key_file = tmp_path / "fleet.key"
    _key_file(key_file)
    doc = asyncio.run(
        fleet_up(
            load_file(ROOT / "tests" / "data" / "gcs-pair.yaml"),
            tmp_path / "run",
            15.0,
            status=False,
            signing_key_file=key_file,
        )
    )
    follower = [v for v in doc["vehicles"].values() if v["scheme"] != "leader"]
    assert follower and all(abs(e) < 0.1 for v in follower for e in v["final_error"].values())
    for n in (1, 2):
        stats = json.loads((tmp_path / "run" / f"agent-{n}.json").read_text())
        assert stats["bad_frames"] == 0 and stats["commands"] > 100  # every signed frame verified
