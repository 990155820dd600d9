"""``heliform gcs`` against real vehicle processes on the ground: two claiming one sysid (different --uid)
are flagged and refused uploads; a third takes the mission, verified by download."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as m

from gcs import cli
from gcs.fleet import FleetClient, FleetError
from gcs.procstop import stop_processes

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "tests" / "data" / "gcs-pair.yaml"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(tmp: Path, sysid: int, uid: int, port: int, *extra: str) -> subprocess.Popen[bytes]:
    ready = tmp / f"ready-{sysid}-{uid}.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with (tmp / f"vehicle-{sysid}-{uid}.log").open("wb") as out:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "vehicle_sim",
                "--sysid",
                str(sysid),
                "--uid",
                str(uid),
                f"--gcs=udpout:127.0.0.1:{port}",
                "--onboard=udpin:127.0.0.1:0",
                f"--ready-file={ready}",
                *extra,
            ],
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            cwd=ROOT,
        )


@contextlib.contextmanager
def _vehicles(tmp: Path, *specs: tuple[int, int, tuple[str, ...]]) -> Iterator[int]:
    """Vehicles (sysid, uid, extra arguments) sending to one GCS port (yielded), ready; stopped after."""
    port = _free_udp_port()
    procs = []
    try:
        for sysid, uid, extra in specs:
            procs.append(_start(tmp, sysid, uid, port, *extra))
        deadline = time.monotonic() + 90
        while len(list(tmp.glob("ready-*.json"))) < len(specs):
            assert all(p.poll() is None for p in procs), "a vehicle exited early"
            assert time.monotonic() < deadline, "vehicles not ready in time"
            time.sleep(0.05)  # polling files; the deadline bounds it
        yield port
    finally:
        stop_processes(procs, signal.SIGTERM, 10.0)


@pytest.fixture(scope="module")
def vehicles(tmp_path_factory: pytest.TempPathFactory) -> Iterator[int]:
    """Vehicles 7 (uid 0x7a), 7 (uid 0x7b) and 8 sending to one GCS port (returned)."""
    with _vehicles(
        tmp_path_factory.mktemp("gcs-vehicles"), (7, 0x7A, ()), (7, 0x7B, ()), (8, 0x80, ())
    ) as port:
        yield port


def test_status_json_flags_two_vehicles_claiming_one_sysid(
    vehicles: int, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = cli.main(["status", "--json", "--port", str(vehicles), "--listen-s", "2.5"])
    snap = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert snap["port"] == vehicles and snap["zenoh"] is False and snap["bad_frames"] == 0
    rows = {r["sysid"]: r for r in snap["vehicles"]}
    assert set(rows) == {7, 8}
    assert rows[7]["duplicate_sysid"] is True
    assert set(rows[7]["uids"]) == {"0x7a", "0x7b"}
    assert len(rows[7]["addresses"]) == 2
    assert rows[8]["duplicate_sysid"] is False and rows[8]["uid"] == "0x80"
    assert rows[8]["mode_name"] == "STANDBY" and rows[8]["armed"] is False
    assert rows[8]["heartbeat_age_s"] < 1.5 and rows[8]["loss_percent"] == 0.0
    assert rows[8]["role"] is None  # no Zenoh endpoint: unknown
    assert rows[8]["sim_speed"] == 1.0  # its HF_SIM_SPEED, read after the listening window


def test_status_shows_each_vehicles_simulation_speed(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with _vehicles(tmp_path, (9, 0x90, ("--speed", "0.3"))) as port:
        rc = cli.main(["status", "--json", "--port", str(port), "--listen-s", "1.5"])
        snap = json.loads(capsys.readouterr().out)
        assert rc == 0
        (row,) = snap["vehicles"]
        assert row["sysid"] == 9 and row["sim_speed"] == 0.3  # 6 significant digits, not 0.30000001
        rc = cli.main(["status", "--port", str(port), "--listen-s", "0.5", "--interval", "1", "--count", "3"])
        tables = capsys.readouterr().out
        assert rc == 0
        rows = [ln for ln in tables.splitlines() if ln.split()[:1] == ["9"]]  # the vehicle's line per table
        assert len(rows) == 3 and "speed 0.3" in rows[-1]  # once read


@contextlib.contextmanager
def _late_answering_autopilot(gcs_port: int, silent: int) -> Iterator[list[int]]:
    """A scripted autopilot (sysid 5) on a real UDP socket: heartbeats to ``gcs_port``, and HF_SIM_SPEED
    0.5 only from its ``silent`` + 1-th request on (its answers lost, as on a lossy radio). Yields the list
    of the requests' arrival counts so far (one element, updated)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.1)
    mav = m.MAVLink(None, srcSystem=5, srcComponent=1)
    rx = m.MAVLink(None)
    rx.robust_parsing = True
    requests = [0]
    stop = threading.Event()

    def serve() -> None:
        next_hb = 0.0
        while not stop.is_set():
            if time.monotonic() >= next_hb:
                next_hb = time.monotonic() + 0.2
                hb = m.MAVLink_heartbeat_message(m.MAV_TYPE_HELICOPTER, m.MAV_AUTOPILOT_GENERIC, 0, 0, 3, 3)
                sock.sendto(hb.pack(mav), ("127.0.0.1", gcs_port))
            try:
                data, addr = sock.recvfrom(2048)
            except TimeoutError:
                continue
            for msg in rx.parse_buffer(data) or []:
                if msg.get_type() == "PARAM_REQUEST_READ" and msg.param_id == "HF_SIM_SPEED":
                    requests[0] += 1
                    if requests[0] > silent:
                        value = m.MAVLink_param_value_message(
                            b"HF_SIM_SPEED", 0.5, m.MAV_PARAM_TYPE_REAL32, 1, 0
                        )
                        sock.sendto(value.pack(mav), addr)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    try:
        yield requests
    finally:
        stop.set()
        thread.join(timeout=5)
        sock.close()


def test_status_asks_again_a_vehicle_whose_speed_did_not_come(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(cli, "STATUS_SPEED_RETRY_S", 0.5)
    port = _free_udp_port()
    with _late_answering_autopilot(port, silent=3) as requests:  # the first read's 3 tries go unanswered
        rc = cli.main(["status", "--port", str(port), "--listen-s", "0.3", "--interval", "1", "--count", "5"])
    tables = capsys.readouterr().out
    assert rc == 0
    rows = [ln for ln in tables.splitlines() if ln.split()[:1] == ["5"]]  # the vehicle's line per table
    assert len(rows) == 5
    assert "speed" not in rows[0] and "speed 0.5" in rows[-1]  # null at first, then read on a second ask
    assert requests[0] >= 4


def test_upload_refuses_the_duplicate_sysid_and_verifies_the_others(
    vehicles: int, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = cli.main(["upload", str(MISSION), "--port", str(vehicles), "--listen-s", "1.5"])
    out, err = capsys.readouterr()
    assert rc == 1
    assert "ok for vehicle(s) 8" in out
    assert "vehicle 7: " in err and "two vehicles claim sysid 7" in err
    assert "FAILED for vehicle(s) 7" in err


def test_unknown_sysid_and_unknown_formation_are_usage_errors(
    vehicles: int, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = cli.main(["hold", "--port", str(vehicles), "--sysids", "99", "--timeout", "1"])
    assert rc == 2 and "99" in capsys.readouterr().err
    rc = cli.main(["formation", "nope", "--port", str(vehicles), "--sysids", "8", "--mission", str(MISSION)])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown formation 'nope'" in err and "echelon, trail" in err


def test_start_names_the_vehicles_whose_agent_did_not_acknowledge(
    vehicles: int, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = cli.main(["start", "--port", str(vehicles), "--sysids", "8", "--lead-s", "1"])
    err = capsys.readouterr().err
    assert rc == 1  # no agent behind vehicle 8: nobody acknowledges the fleet command
    assert "vehicle 8: no COMMAND_ACK for command 31014" in err and "FAILED for vehicle(s) 8" in err


def test_fleet_client_command_takes_a_prebuilt_command_int_and_refuses_one_addressed_otherwise(
    vehicles: int,
) -> None:
    def request(target: int, command: int) -> m.MAVLink_command_int_message:
        return m.MAVLink_command_int_message(
            target,
            1,
            m.MAV_FRAME_LOCAL_NED,
            command,
            0,
            0,
            m.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    async def run() -> None:
        async with await FleetClient.open("127.0.0.1", vehicles) as client:
            await client.wait_for_vehicles([8], timeout_s=10)
            cmd = m.MAV_CMD_REQUEST_MESSAGE
            assert await client.command(8, cmd, msg=request(8, cmd)) == m.MAV_RESULT_ACCEPTED
            with pytest.raises(
                ValueError, match="msg is command 512 for 7/1; the ACK awaited is .* from 8/1"
            ):
                await client.command(8, cmd, msg=request(7, cmd))
            with pytest.raises(ValueError, match="msg is command 400"):
                await client.command(8, cmd, msg=request(8, m.MAV_CMD_COMPONENT_ARM_DISARM))

    asyncio.run(run())


def test_commands_read_the_fleet_speed_from_the_vehicles_and_refuse_when_they_disagree(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    async def run(port: int) -> None:
        async with await FleetClient.open("127.0.0.1", port) as client:
            await client.wait_for_vehicles([9, 10], timeout_s=10)
            assert await client.fleet_speed([9]) == 0.3  # exactly: the REAL32 (0.30000001) read to 6 digits
            with pytest.raises(
                FleetError, match=r"vehicle 9: HF_SIM_SPEED = 0.3; vehicle 10: HF_SIM_SPEED = 0.25"
            ):
                await client.fleet_speed([9, 10])

    with _vehicles(tmp_path, (9, 0x90, ("--speed", "0.3")), (10, 0xA0, ("--speed", "0.25"))) as port:
        asyncio.run(run(port))
        for argv in (["start"], ["formation", "echelon", "--mission", str(MISSION)]):
            rc = cli.main([*argv, "--port", str(port), "--sysids", "9", "10"])
            err = capsys.readouterr().err
            assert rc == 2, err
            assert "the vehicles disagree" in err and "HF_SIM_SPEED = 0.25" in err and "give --speed" in err
