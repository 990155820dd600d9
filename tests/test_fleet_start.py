"""The fleet's commands when they do not get through at first (real vehicle and agent processes, MAVLink,
Zenoh): a start that an agent keeps refusing (the ground station restarts that agent once and the fleet
flies), a start instant lost (never re-timed: late agents join at it), a timed formation command lost at
first (offered again, acknowledged before its instant)."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import TypeVar

import pytest

import gcs.fleet_run as fleet_run
from gcs.fleet import Refusal
from gcs.fleet_run import FleetRun, free_tcp_port
from heliform_core import fleet_commands as fc
from mission.load import load_file

ROOT = Path(__file__).resolve().parent.parent
R = TypeVar("R", bound=FleetRun)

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


PAIR = ROOT / "tests" / "data" / "gcs-pair.yaml"


async def _fly(kind: type[R], run_dir: Path, duration_s: float, mission: Path = PAIR) -> tuple[dict, R]:
    """Fly ``mission`` (tests/data/gcs-pair.yaml) as a ``kind`` for ``duration_s``; (summary, the run)."""
    run = kind(load_file(mission), run_dir)
    figures = {}
    try:
        await run.bring_up(upload_first=True)
        await run.fly(duration_s, status=False)
    finally:
        figures = run.close()
    return run.summary(figures), run


def test_an_agent_that_keeps_refusing_the_start_is_restarted_and_the_fleet_flies(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(fleet_run, "STUCK_AGENT_S", 4.0)
    run_dir = tmp_path / "run"
    doc, run = asyncio.run(_fly(CutOffFirstAgent2, run_dir, 6.0))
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


class LoseTheInstant(FleetRun):
    """Every copy of the start instant (not the readiness hold) to helicopter 2 is lost, and helicopter 1's
    until 3 s after the instant: the lead gets it late, the follower never."""

    LATE_S = 3.0

    async def bring_up(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        await super().bring_up(*args, **kwargs)
        client = self.client
        assert client is not None
        sent = client.fleet_command_all

        async def lossy(cmd: fc.FleetCommand, sysids, until_wall_ns=None):  # type: ignore[no-untyped-def]
            hold = cmd.at_ns > self.fleet_ns(time.time_ns() + int(30e9))
            if cmd.action != fc.ACTION_START or hold:
                return await sent(cmd, sysids, until_wall_ns)
            late = time.time_ns() < self.time.to_wall_ns(cmd.at_ns) + int(self.LATE_S * 1e9)
            lost = {s for s in sysids if s == 2 or (s == 1 and late)}
            failed = await sent(cmd, [s for s in sysids if s not in lost], until_wall_ns)
            await asyncio.sleep(0.2)  # a lost round takes time too
            return {**failed, **{s: Refusal("no COMMAND_ACK (lost by the test)", lost=True) for s in lost}}

        client.fleet_command_all = lossy  # type: ignore[method-assign]


def test_a_lost_start_instant_is_never_re_timed_late_agents_join_the_fleet_at_it(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    doc, run = asyncio.run(_fly(LoseTheInstant, run_dir, 10.0))
    start_ns = run.started_at_ns
    assert start_ns is not None and doc["start_ns"] == start_ns
    lead = (run_dir / "agent-1.log").read_text()
    assert "after its instant: joining in formation trail" in lead  # the late copy: the rejoin blend
    follower = (run_dir / "agent-2.log").read_text()
    assert f"rejoined the fleet's mission (start {start_ns}" in follower  # from the flying lead's status
    for s in (1, 2):  # one start instant for all
        assert json.loads((run_dir / f"agent-{s}.json").read_text())["t0_ns"] == start_ns
        assert doc["vehicles"][str(s)]["t0_ns"] == start_ns
    assert doc["vehicles"]["2"]["crashes"] == [] and doc["vehicles"]["1"]["crashes"] == []
    err = doc["vehicles"]["2"]["final_error"]
    assert err and all(abs(e) < 0.1 for e in err.values()), err


class LoseTheFirstCopies(FleetRun):
    """Every copy of the timed formation command to helicopter 2 is lost for :attr:`LOST_S` after the
    first was sent (each lost one answered after an acknowledgement's wait), with the command sent 3 s
    ahead of its instant."""

    LOST_S = 1.5

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.command_lead_s = 3.0
        self.copies: list[tuple[int, int, int, bool]] = []
        """(wall ns sent, wall ns of the command's instant, sysid, acknowledged) per copy."""

    async def bring_up(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        await super().bring_up(*args, **kwargs)
        client = self.client
        assert client is not None
        sent = client.fleet_command_all
        first_ns: dict[int, int] = {}

        async def lossy(cmd: fc.FleetCommand, sysids, until_wall_ns=None):  # type: ignore[no-untyped-def]
            if cmd.action != fc.ACTION_FORMATION:
                return await sent(cmd, sysids, until_wall_ns)
            now = time.time_ns()
            since_first_ns = now - first_ns.setdefault(cmd.at_ns, now)
            lost = {s for s in sysids if s == 2 and since_first_ns < self.LOST_S * 1e9}
            kept = [s for s in sysids if s not in lost]
            failed = await sent(cmd, kept, until_wall_ns) if kept else {}
            if lost:
                await asyncio.sleep(0.5)  # a lost copy's wait for its acknowledgement
            failed = {**failed, **{s: Refusal("no COMMAND_ACK (lost by the test)", lost=True) for s in lost}}
            instant_ns = self.time.to_wall_ns(cmd.at_ns)
            self.copies += [(now, instant_ns, s, s not in failed) for s in sysids]
            return failed

        client.fleet_command_all = lossy  # type: ignore[method-assign]


def test_a_timed_formation_command_lost_at_first_is_offered_again_before_its_instant(tmp_path: Path) -> None:
    mission = tmp_path / "pair.yaml"
    text = PAIR.read_text()
    assert "simulation:\n  duration_s: 30\n" in text
    mission.write_text(text.replace("simulation:\n", "simulation:\n  commands: {regroup: 4}\n"))
    doc, run = asyncio.run(_fly(LoseTheFirstCopies, tmp_path / "run", 14.0, mission))
    to_2 = [c for c in run.copies if c[2] == 2]
    assert [ok for *_, ok in to_2][:2] == [False, False], to_2  # the first copies were lost ...
    acked = [(sent_ns, instant_ns) for sent_ns, instant_ns, _s, ok in to_2 if ok]
    assert acked and acked[0][0] < acked[0][1], to_2  # ... and a later one acknowledged before the instant
    assert all(ok for _t, _i, s, ok in run.copies if s == 1)
    assert "formation change to echelon over 4.0 s" in (tmp_path / "run" / "agent-2.log").read_text()
    err = doc["vehicles"]["2"]["final_error"]  # against echelon's slot (3.8 m from trail's): flown there
    assert err and all(abs(e) < 0.1 for e in err.values()), err
