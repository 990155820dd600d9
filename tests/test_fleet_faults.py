"""Faults in a real SITL fleet: an agent killed mid-flight and restarted rejoins without losing anyone."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path

from gcs.fleet_run import FleetRun
from mission.load import loads

ROOT = Path(__file__).resolve().parent.parent
FAILSAFE_HOLD, OFFBOARD = 3, 2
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


async def _fly_with_a_crash(run_dir: Path) -> tuple[dict, list[str]]:
    run = FleetRun(loads(LINE_3), run_dir)
    seen: list[str] = []
    figures = {}
    try:
        await run.bring_up()
        flight = asyncio.create_task(run.fly(35.0, status=False))
        assert run.client is not None
        v2 = lambda: run.client.vehicles.get(2)  # noqa: E731
        mission_t = lambda: time.time() - run.started_at_ns * 1e-9 if run.started_at_ns else -1.0  # noqa: E731
        await _wait(lambda: mission_t() > 12.0 or flight.done(), 60, "12 s of mission")
        assert not flight.done(), flight.exception()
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
        await flight
    finally:
        figures = run.close()
    return run.summary(figures), seen


def test_killed_agent_restarts_and_rejoins(tmp_path: Path) -> None:
    doc, seen = asyncio.run(_fly_with_a_crash(tmp_path))
    assert seen[:2] == ["killed", "failsafe"] and seen[2].startswith("rejoined")
    stats = json.loads((tmp_path / "agent-2.json").read_text())
    assert stats["rejoined"] is True and stats["started"] is True
    assert json.loads((tmp_path / "agent-3.json").read_text())["lost_leaders"] == []  # back behind 2
    for hid in ("2", "3"):
        for name, err in doc["vehicles"][hid]["final_error"].items():
            tol = 0.05 if name.startswith(("alpha", "psi")) else 0.10
            assert abs(err) < tol, (hid, name, err)
    assert doc["min_separation_m"] > 2.0
