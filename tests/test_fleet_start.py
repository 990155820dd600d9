"""A fleet start that an agent keeps refusing: the ground station restarts that agent once and the fleet
flies (real vehicle and agent processes, MAVLink, Zenoh)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

import gcs.fleet_run as fleet_run
from gcs.fleet_run import FleetRun, free_tcp_port
from mission.load import load_file

ROOT = Path(__file__).resolve().parent.parent

pytestmark = pytest.mark.fleet


class CutOffFirstAgent2(FleetRun):
    """Helicopter 2's first agent listens on a Zenoh endpoint nobody knows and connects to nobody: it
    never hears its leader's clock, so it refuses the start ("fleet clock not synced") for good. Its
    restart gets the fleet's real arguments."""

    spawned_2 = 0

    def agent_args(self, m: fleet_run.Member) -> list[str]:
        args = super().agent_args(m)
        if m.sysid != 2:
            return args
        self.spawned_2 += 1
        if self.spawned_2 > 1:
            return args
        base = args[: args.index("--zenoh-listen")]
        return [*base, "--zenoh-listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--zenoh-gossip", "off"]


async def _fly(run_dir: Path) -> tuple[dict, CutOffFirstAgent2]:
    run = CutOffFirstAgent2(load_file(ROOT / "tests" / "data" / "gcs-pair.yaml"), run_dir)
    figures = {}
    try:
        await run.bring_up(upload_first=True)
        await run.fly(6.0, status=False)
    finally:
        figures = run.close()
    return run.summary(figures), run


def test_an_agent_that_keeps_refusing_the_start_is_restarted_and_the_fleet_flies(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(fleet_run, "STUCK_AGENT_S", 4.0)
    run_dir = tmp_path / "run"
    doc, run = asyncio.run(_fly(run_dir))
    assert run.spawned_2 == 2  # cut off once, restarted once
    first_life = (run_dir / "agent-2.log").read_text()
    assert "refused a start command: fleet clock not synced" in first_life
    assert "helicopter 1: 0 replies" in first_life  # the log names what the candidate parent answered
    second_life = (run_dir / "agent-2.restart.log").read_text()
    assert "fleet clock synced to helicopter 1" in second_life and "mission started" in second_life
    helicopters = json.loads((run_dir / "fleet.json").read_text())["helicopters"]
    pids = {h["sysid"]: h["agent"]["pid"] for h in helicopters}
    assert run.members[2].agent is not None and pids[2] == run.members[2].agent.pid  # the restarted one
    follower = doc["vehicles"]["2"]["final_error"]
    assert follower and all(abs(e) < 0.1 for e in follower.values()), follower
