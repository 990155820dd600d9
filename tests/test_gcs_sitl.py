"""``heliform gcs`` next to a flying ``heliform fleet up --forward``: status with agents' Zenoh status,
MAVSDK telemetry and MAVProxy's parameter download through the forwarder, a .tlog mavlogdump reads, a
formation change, hold, plots.

One two-helicopter fleet for the whole module (tests run in file order while it flies)."""

from __future__ import annotations

import asyncio
import json
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from gcs import cli
from gcs.procstop import stop_process

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "tests" / "data" / "gcs-pair.yaml"
FLIGHT_S = 50


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Fleet:
    proc: subprocess.Popen[bytes]
    run_dir: Path
    port: int
    """The forward target for ``heliform gcs`` commands."""
    mavsdk_port: int
    mavproxy_port: int
    zenoh: list[str]

    def gcs(self, *args: str) -> list[str]:
        return [*args, "--port", str(self.port)]


def _status(fleet: Fleet, capsys: pytest.CaptureFixture[str], listen_s: float = 1.5) -> dict:
    zargs = [a for ep in fleet.zenoh for a in ("--zenoh-connect", ep)]
    rc = cli.main(fleet.gcs("status", "--json", "--listen-s", str(listen_s), *zargs))
    assert rc == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fleet]:
    run_dir = tmp_path_factory.mktemp("gcs-fleet")
    port, mport, pport = _free_udp_port(), _free_udp_port(), _free_udp_port()
    out = (run_dir / "fleet-up.out").open("wb")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "heliform",
            "fleet",
            "up",
            str(MISSION),
            "--run-dir",
            str(run_dir),
            "--duration",
            str(FLIGHT_S),
            "--quiet",
            "--forward",
            f"udpout:127.0.0.1:{port}",
            "--forward",
            f"udpout:127.0.0.1:{mport}",
            "--forward",
            f"udpout:127.0.0.1:{pport}",
        ],
        cwd=ROOT,
        stdout=out,
        stderr=subprocess.STDOUT,
    )
    try:
        deadline = time.monotonic() + 90
        while not (run_dir / "fleet.json").exists():
            assert proc.poll() is None, (run_dir / "fleet-up.out").read_text()[-3000:]
            assert time.monotonic() < deadline, "fleet not up in time"
            time.sleep(0.05)  # polling a file; the deadline bounds it
        doc = json.loads((run_dir / "fleet.json").read_text())
        assert doc["gcs"]["forward"] == [f"udpout:127.0.0.1:{p}" for p in (port, mport, pport)]
        zenoh = [h["agent"]["zenoh_listen"] for h in doc["helicopters"]]
        yield Fleet(proc, run_dir, port, mport, pport, zenoh)
    finally:
        stop_process(proc, signal.SIGTERM, 30.0)
        out.close()


def _flying(fleet: Fleet, capsys: pytest.CaptureFixture[str]) -> tuple[dict, dict]:
    """Status, once both agents fly the formation (the snapshot and its rows by sysid)."""
    deadline = time.monotonic() + 40
    while True:
        snap = _status(fleet, capsys)
        rows = {r["sysid"]: r for r in snap["vehicles"]}
        if len(rows) == 2 and all(
            r["mode_name"] == "OFFBOARD_FORMATION" and r["errors"] for r in rows.values()
        ):
            return snap, rows
        assert time.monotonic() < deadline, snap


def test_status_shows_modes_link_health_and_the_agents_roles_and_errors(
    fleet: Fleet, capsys: pytest.CaptureFixture[str]
) -> None:
    snap, rows = _flying(fleet, capsys)
    assert snap["zenoh"] is True and snap["bad_frames"] == 0
    assert rows[1]["role"] == "leader" and rows[2]["role"] == "l-alpha" and rows[2]["leaders"] == [1]
    assert set(rows[2]["errors"]) == {"l12", "alpha12", "z12", "psi2"}
    assert rows[2]["formation"] == "trail"
    for r in rows.values():
        assert r["armed"] is True and r["heartbeat_age_s"] < 1.5 and r["loss_percent"] < 1.0
        assert r["uid"] is not None and r["duplicate_sysid"] is False
        assert r["position_ned_m"][2] < -5  # airborne (NED z down)


def test_mavsdk_reads_a_fleet_vehicles_telemetry_through_the_forwarder(fleet: Fleet) -> None:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def main() -> tuple[float, int]:
        async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as m:
            await m.add_any_connection(f"udpin://127.0.0.1:{fleet.mavsdk_port}")
            system = await m.first_autopilot(timeout_s=15)
            tel = TelemetryAsync(system)
            sysid = await system.get_system_id()
            async for pos in tel.subscribe_position_velocity_ned():
                return pos.position.down_m, sysid
        raise AssertionError("no telemetry")

    down_m, sysid = asyncio.run(asyncio.wait_for(main(), 30))
    assert sysid in (1, 2)
    assert down_m < -5


def test_mavproxy_sees_both_vehicles_and_downloads_parameters_through_the_forwarder(
    fleet: Fleet, tmp_path: Path
) -> None:
    """MAVProxy on a forward port: every vehicle detected, and its requests routed back to the one it
    addresses (the parameter download: PARAM_REQUEST_LIST in, each PARAM_VALUE out)."""
    pytest.importorskip("MAVProxy")
    from mavproxy_console import mavproxy

    from vehicle_sim.config import VehicleConfig
    from vehicle_sim.params import vehicle_param_specs

    with mavproxy(f"udpin:127.0.0.1:{fleet.mavproxy_port}", tmp_path / "mavproxy") as console:
        console.expect(r"Detected vehicle 1:1")
        console.expect(r"Detected vehicle 2:1")
        count = int(console.expect(r"Received (\d+) parameters", timeout_s=60).group(1))
    assert count == len(vehicle_param_specs(VehicleConfig().physics_hz))


def test_log_writes_a_tlog_that_mavlogdump_reads(fleet: Fleet, tmp_path: Path) -> None:
    out = tmp_path / "gcs.tlog"
    assert cli.main(fleet.gcs("log", "--out", str(out), "--duration", "2")) == 0
    dump = subprocess.run(
        [
            sys.executable,
            "-m",
            "pymavlink.tools.mavlogdump",
            "--types",
            "HEARTBEAT,LOCAL_POSITION_NED",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert dump.returncode == 0, dump.stderr
    lines = dump.stdout.splitlines()
    assert sum("HEARTBEAT" in ln for ln in lines) >= 2
    assert sum("LOCAL_POSITION_NED" in ln for ln in lines) >= 10


def _count_copies(monkeypatch: pytest.MonkeyPatch, lose_to_2: int = 0) -> list[tuple[int, bool]]:
    """Wraps every FleetClient's fleet_command_all: returns the (sysid, lost by the test) of each formation
    command's copy, the first ``lose_to_2`` to helicopter 2 lost (never sent; no acknowledgement)."""
    from gcs.fleet import FleetClient, Refusal
    from heliform_core import fleet_commands as fc

    copies: list[tuple[int, bool]] = []
    sent = FleetClient.fleet_command_all

    async def counted(self, cmd, sysids, until_wall_ns=None):  # type: ignore[no-untyped-def]
        if cmd.action != fc.ACTION_FORMATION:
            return await sent(self, cmd, sysids, until_wall_ns)
        lost = {s for s in sysids if s == 2 and sum(c == (2, True) for c in copies) < lose_to_2}
        copies.extend((s, s in lost) for s in sysids)
        kept = [s for s in sysids if s not in lost]
        failed = await sent(self, cmd, kept, until_wall_ns) if kept else {}
        return {**failed, **{s: Refusal("no COMMAND_ACK (lost by the test)", lost=True) for s in lost}}

    monkeypatch.setattr(FleetClient, "fleet_command_all", counted)
    return copies


def test_a_formation_change_at_another_speed_is_refused_once_naming_the_speed(
    fleet: Fleet, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    _flying(fleet, capsys)  # (a formation change before the start is refused for that)
    copies = _count_copies(monkeypatch)
    # The fleet flies at speed 1: at 0.5 the instant, as fleet time, lies months in the past.
    rc = cli.main(fleet.gcs("formation", "echelon", "--speed", "0.5", "--lead-s", "0.5"))
    out, err = capsys.readouterr()
    assert rc == 1, out
    assert "the sender's --speed or clock is not the fleet's" in err, err
    assert "vehicle 1" in err and "vehicle 2" in err, err
    assert sorted(copies) == [(1, False), (2, False)], copies  # DENIED is final: not asked again
    rows = {r["sysid"]: r for r in _status(fleet, capsys, 1.0)["vehicles"]}
    assert rows[2]["formation"] == "trail", rows


def test_formation_change_by_name_reaches_every_agent_when_its_first_copies_are_lost(
    fleet: Fleet, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    _flying(fleet, capsys)
    copies = _count_copies(monkeypatch, lose_to_2=2)
    rc = cli.main(fleet.gcs("formation", "echelon", "--lead-s", "1.5", "--transition-s", "3"))
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "formation echelon: ok for vehicle(s) 1, 2" in out
    assert [lost for s, lost in copies if s == 2] == [True, True, False], copies
    deadline = time.monotonic() + 15
    while True:
        rows = {r["sysid"]: r for r in _status(fleet, capsys, 1.0)["vehicles"]}
        if all(r["formation"] == "echelon" for r in rows.values()):
            break
        assert time.monotonic() < deadline, rows


def test_hold_puts_every_vehicle_in_hold(fleet: Fleet, capsys: pytest.CaptureFixture[str]) -> None:
    rc = cli.main(fleet.gcs("hold"))
    out, err = capsys.readouterr()
    assert rc == 0, err
    assert "hold: ok for vehicle(s) 1, 2" in out
    rows = {r["sysid"]: r for r in _status(fleet, capsys, 1.5)["vehicles"]}
    assert {r["mode_name"] for r in rows.values()} <= {"HOLD", "FAILSAFE_HOLD"}


def test_plot_writes_the_figures_of_the_run(fleet: Fleet, tmp_path: Path) -> None:
    from heliform import plot_cli

    fleet.proc.wait(timeout=FLIGHT_S + 60)
    assert fleet.proc.returncode == 0, (fleet.run_dir / "fleet-up.out").read_text()[-3000:]
    for name in ("fleet.json", "summary.json", "agent-1.json", "agent-2.json", "gcs.tlog"):
        assert (fleet.run_dir / name).is_file(), name
    assert plot_cli.main([str(fleet.run_dir), "--out", str(tmp_path)]) == 0
    for name in ("formation-errors.png", "paths-3d.png", "inputs.png"):
        p = tmp_path / name
        assert p.is_file() and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 10_000
    assert plot_cli.main([str(tmp_path)]) == 2  # not a run directory
