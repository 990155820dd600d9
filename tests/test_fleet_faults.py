"""Faults in a real SITL fleet, one flight: the ground station lost across a formation change (the fleet
carries on, a restarted GCS sees it again), then an agent killed and restarted (it rejoins, nobody lost),
then another frozen past the setpoint timeout and let go (its vehicle is asked back into the formation)."""

from __future__ import annotations

import asyncio
import json
import signal
import sys
import time
from pathlib import Path

import pytest

from gcs.fleet import FleetClient
from gcs.fleet_run import FleetRun
from mission.load import loads

ROOT = Path(__file__).resolve().parent.parent
FAILSAFE_HOLD, OFFBOARD = 3, 2
FLIGHT_S = 35.0
#: Three in a line, an echelon swing at 5 s and back at 20 s.
LINE_3 = """
format_version: 1
name: line-3
fleet:
  - {sysid: 1, start_m: [0, 0, -10]}
  - {sysid: 2, start_m: [-5, 0, -10]}
  - {sysid: 3, start_m: [-10, 0, -10]}
topology:
  - {sysid: 1, scheme: leader}
  - {sysid: 2, scheme: l-alpha, leaders: [1]}
  - {sysid: 3, scheme: l-alpha, leaders: [2]}
formations:
  trail:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 180}
      - {sysid: 3, l_m: 5, alpha_deg: 180}
  echelon:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 135}
      - {sysid: 3, l_m: 5, alpha_deg: 135}
initial_formation: trail
timeline:
  - {at_s: 5, formation: echelon, transition_s: 8}
  - {at_s: 20, formation: trail, transition_s: 8}
path: {velocity_mps: [1, 0, 0]}
control: {rate_hz: 100, gains: rate}
"""


async def _wait(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(0.05)


async def _gcs_status(port: int, zenoh: list[str]) -> dict:
    """A freshly started ground station (``heliform gcs status --json``) on the fleet's GCS port."""
    zargs = [a for ep in zenoh for a in ("--zenoh-connect", ep)]
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "heliform",
        "gcs",
        "status",
        "--port",
        str(port),
        "--json",
        "--listen-s",
        "2.5",
        *zargs,
        cwd=ROOT,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.PIPE,
    )
    try:
        out, err = await asyncio.wait_for(proc.communicate(), 60)
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
    assert proc.returncode == 0, err.decode(errors="replace")[-2000:]
    return json.loads(out)


async def _fly_with_faults(run_dir: Path) -> tuple[dict, list[str], dict]:
    """GCS lost from 2 s to 9 s of mission (the echelon change at 5 s happens without it), a new ground
    station sees the fleet again; then agent 2 killed at 12 s and restarted; agent 3 frozen at 21 s."""
    run = FleetRun(loads(LINE_3), run_dir)
    seen: list[str] = []
    figures = {}
    snapshot: dict = {}
    try:
        port = await run.bring_up()
        run.duration_s = FLIGHT_S
        await run.upload()
        start_ns = await run.start()
        mission_t = lambda: time.time() - start_ns * 1e-9  # noqa: E731
        await _wait(lambda: mission_t() > 2.0, 30, "2 s of mission")
        assert run.client is not None
        run.client.link.close()  # the ground station is gone: nobody listens on its port
        run.client = None
        seen.append("gcs lost")
        zenoh = [
            json.loads((run_dir / "fleet.json").read_text())["helicopters"][i]["agent"]["zenoh_listen"]
            for i in range(3)
        ]
        await _wait(lambda: mission_t() > 9.0, 30, "9 s of mission")
        snapshot = await _gcs_status(port, zenoh)
        seen.append("gcs restarted")
        run.client = await FleetClient.open("127.0.0.1", port)
        await run.client.wait_for_vehicles(run.members, timeout_s=10)
        v2 = lambda: run.client.vehicles.get(2)  # noqa: E731
        await _wait(lambda: mission_t() > 12.0, 30, "12 s of mission")
        assert v2().mode == OFFBOARD
        agent = run.members[2].agent
        assert agent is not None
        agent.kill()
        agent.wait(timeout=10)
        seen.append("killed")
        await _wait(lambda: v2().mode == FAILSAFE_HOLD, 5, "vehicle 2 in FAILSAFE_HOLD")
        seen.append("failsafe")
        run.restart_agent(2)
        await _wait(lambda: v2().mode == OFFBOARD, 20, "vehicle 2 back in OFFBOARD_FORMATION")
        seen.append(f"rejoined at {mission_t():.1f} s")
        # Agent 3 frozen (SIGSTOP) for longer than the setpoint timeout, then let go (SIGCONT): its vehicle
        # holds meanwhile and is asked back into the formation by the same agent, no restart.
        v3 = lambda: run.client.vehicles.get(3)  # noqa: E731
        await _wait(lambda: mission_t() > 21.0 and v3().mode == OFFBOARD, 30, "21 s, vehicle 3 flying")
        agent3 = run.members[3].agent
        assert agent3 is not None
        agent3.send_signal(signal.SIGSTOP)
        try:
            seen.append("stopped")
            await _wait(lambda: v3().mode == FAILSAFE_HOLD, 5, "vehicle 3 in FAILSAFE_HOLD")
            seen.append("failsafe")
            await asyncio.sleep(0.5)  # frozen a while longer, holding
        finally:
            agent3.send_signal(signal.SIGCONT)
        await _wait(lambda: v3().mode == OFFBOARD, 10, "vehicle 3 back in OFFBOARD_FORMATION")
        seen.append(f"resumed at {mission_t():.1f} s")
        while mission_t() < FLIGHT_S:  # the rest of the flight, watching separations
            run._track_separation()
            await asyncio.sleep(0.05)
    finally:
        figures = run.close()
    return run.summary(figures), seen, snapshot


@pytest.fixture(scope="module")
def faulty_flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, list[str], dict]:
    run_dir = tmp_path_factory.mktemp("faults")
    return (run_dir, *asyncio.run(_fly_with_faults(run_dir)))


def test_fleet_carries_on_without_its_gcs_and_a_new_gcs_sees_it(faulty_flight) -> None:
    run_dir, _doc, seen, snap = faulty_flight
    assert seen[:2] == ["gcs lost", "gcs restarted"]
    rows = {r["sysid"]: r for r in snap["vehicles"]}
    assert sorted(rows) == [1, 2, 3] and snap["zenoh"] is True
    for r in rows.values():
        assert r["mode_name"] == "OFFBOARD_FORMATION" and r["armed"] is True, r
        assert r["heartbeat_age_s"] < 1.5 and r["duplicate_sysid"] is False
        assert r["formation"] == "echelon", r  # the timeline's change at 5 s happened while no GCS listened
        # Following the blended references of the change under way, no ground station involved.
        if r["role"] != "leader":
            assert r["errors"] and all(abs(e) < 0.2 for e in r["errors"].values()), r


def test_killed_agent_restarts_and_rejoins(faulty_flight) -> None:
    tmp_path, doc, seen, _snap = faulty_flight
    assert seen[2:4] == ["killed", "failsafe"] and seen[4].startswith("rejoined")
    stats = json.loads((tmp_path / "agent-2.json").read_text())
    assert stats["rejoined"] is True and stats["started"] is True
    assert json.loads((tmp_path / "agent-3.json").read_text())["lost_leaders"] == []  # back behind 2
    for hid in ("2", "3"):
        for name, err in doc["vehicles"][hid]["final_error"].items():
            tol = 0.05 if name.startswith(("alpha", "psi")) else 0.10
            assert abs(err) < tol, (hid, name, err)
    assert doc["min_separation_m"] > 2.0


def test_frozen_agent_takes_its_vehicle_back_from_failsafe(faulty_flight) -> None:
    tmp_path, doc, seen, _snap = faulty_flight
    assert seen[5:7] == ["stopped", "failsafe"] and seen[7].startswith("resumed"), seen
    stats = json.loads((tmp_path / "agent-3.json").read_text())
    assert stats["rejoined"] is False and stats["vehicle_mode"] == OFFBOARD  # the same process, flying
    assert doc["vehicles"]["3"]["final_error"], doc["vehicles"]["3"]
