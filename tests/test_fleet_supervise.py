"""The ground station watches its fleet's processes in flight: an exit is reported once, with its log's
last line, in the log and in summary.json; with ``restart_agents`` an exited agent is started again (at
most :data:`gcs.fleet_run.AGENT_RESTARTS_MAX` times) and rejoins its slot."""

from __future__ import annotations

import asyncio
import json
import logging
import signal
from pathlib import Path

import pytest
from conftest import wait_until

import gcs.fleet_run as fleet_run
from gcs.fleet_cli import status_warnings
from gcs.fleet_run import FleetRun, ProcessExit
from gcs.forkserver import ForkedProcess
from mission.load import load_file

ROOT = Path(__file__).resolve().parent.parent
PAIR = ROOT / "tests" / "data" / "gcs-pair.yaml"
SLEEPER = "import signal, sys, time; signal.signal(signal.SIGINT, lambda *_: sys.exit(0)); time.sleep(60)"
CRASHER = "import sys; print('agent: boom in the law', flush=True); sys.exit(3)"


class StandIns(FleetRun):
    """Stand-in processes (what is under test is the watch): helicopter 2's agent crashes, every time."""

    def agent_args(self, m: fleet_run.Member) -> list[str]:
        return ["-c", CRASHER if m.sysid == 2 else SLEEPER]


def test_an_exited_agent_is_reported_once_and_restarted_at_most_three_times(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    run = StandIns(load_file(PAIR), tmp_path)
    run.restart_agents = True
    caplog.set_level(logging.WARNING, logger="heliform.fleet")
    seen: list[ProcessExit] = []
    try:
        for m in run.members.values():
            m.vehicle = run._spawn(["-c", SLEEPER], tmp_path / f"vehicle-{m.sysid}.log")
        run.start_agents()

        def watched() -> bool:
            seen.extend(run.watch_processes())
            return len(seen) == fleet_run.AGENT_RESTARTS_MAX + 1

        wait_until(watched, 30.0, "the crashing agent's four exits")
        assert run.watch_processes() == []  # each exit once; the last one is not started again
        agent_2 = run.members[2].agent
        assert agent_2 is not None and agent_2.poll() == 3
    finally:
        run.close()
    assert [(e.helicopter, e.process, e.returncode) for e in seen] == [(2, "agent", 3)] * 4
    assert [e.restarted for e in seen] == [True, True, True, False]
    assert [e.log for e in seen] == [
        "agent-2.log",
        "agent-2.restart.log",
        "agent-2.restart-2.log",
        "agent-2.restart-3.log",
    ]
    warnings = [r.getMessage() for r in caplog.records if "exited with status 3" in r.getMessage()]
    assert len(warnings) == 4 and all(w.endswith(": agent: boom in the law") for w in warnings), warnings
    assert "before the start; started again (see agent-2.log)" in warnings[0]
    # summary.json's entries, and the lines `fleet up` prints from them.
    doc = run.summary({})
    assert doc["process_exits"][3] == {
        "helicopter": 2,
        "process": "agent",
        "returncode": 3,
        "t_s": None,
        "log": "agent-2.restart-3.log",
        "restarted": False,
    }
    assert [ProcessExit.from_doc(d).doc() for d in doc["process_exits"]] == [e.doc() for e in seen]
    lines = status_warnings(doc)
    assert (
        lines[0]
        == "helicopter 2's agent exited with status 3 before the start; started again (see agent-2.log)"
    )
    assert len(lines) == 4 + 2  # the four exits, then both agents without a final status


def test_a_vehicle_that_exits_is_reported_and_never_restarted(tmp_path: Path) -> None:
    run = StandIns(load_file(PAIR), tmp_path)
    run.restart_agents = True
    try:
        for m in run.members.values():
            code = "import sys; sys.exit(0)" if m.sysid == 1 else SLEEPER
            m.vehicle = run._spawn(["-c", code], tmp_path / f"vehicle-{m.sysid}.log")
        seen: list[ProcessExit] = []
        wait_until(lambda: seen.extend(run.watch_processes()) or seen, 10.0, "vehicle 1's exit")
        assert [(e.helicopter, e.process, e.returncode, e.log, e.restarted) for e in seen] == [
            (1, "vehicle", 0, "vehicle-1.log", False)
        ]
        assert run.members[1].vehicle is not None and run.members[1].vehicle.poll() == 0  # the same one
    finally:
        run.close()


async def _fly_killing_agent_2(run: FleetRun, flight_s: float, kill_at_s: float) -> dict:
    figures = {}
    try:
        await run.bring_up(upload_first=True)
        flight = asyncio.create_task(run.fly(flight_s, status=False))
        while run.started_at_ns is None or run.mission_time_s() < kill_at_s:
            assert not flight.done(), flight
            await asyncio.sleep(0.05)
        victim = run.members[2].agent
        assert victim is not None and victim.poll() is None
        victim.send_signal(signal.SIGKILL)
        await flight
    finally:
        figures = run.close()
    return run.summary(figures)


@pytest.mark.fleet
@pytest.mark.parametrize("fork_server", [False, True], ids=["started", "forked"])
def test_an_agent_killed_in_flight_is_started_again_and_rejoins(tmp_path: Path, fork_server: bool) -> None:
    run_dir = tmp_path / "run"
    run = FleetRun(load_file(PAIR), run_dir)
    run.restart_agents = True
    run.use_fork_server = fork_server  # (gcs.forkserver: the restart is forked too)
    doc = asyncio.run(_fly_killing_agent_2(run, flight_s=16.0, kill_at_s=3.0))
    (exit_,) = doc["process_exits"]
    assert exit_["helicopter"] == 2 and exit_["process"] == "agent" and exit_["returncode"] == -signal.SIGKILL
    assert exit_["restarted"] and 3.0 <= exit_["t_s"] < 5.0, exit_
    second_life = (run_dir / "agent-2.restart.log").read_text()
    assert "mission" in second_life and "loaded" in second_life, second_life[-2000:]
    pids = {
        h["sysid"]: h["agent"]["pid"] for h in json.loads((run_dir / "fleet.json").read_text())["helicopters"]
    }
    assert run.members[2].agent is not None and pids[2] == run.members[2].agent.pid
    assert all(isinstance(m.agent, ForkedProcess) == fork_server for m in run.members.values())
    follower = doc["vehicles"]["2"]
    assert follower["status"] == "ok", follower["status"]
    assert follower["final_error"] and all(abs(e) < 0.1 for e in follower["final_error"].values()), follower


def test_an_impaired_runs_relay_and_router_are_watched_too(tmp_path: Path) -> None:
    from gcs.impaired import ImpairedFleetRun
    from heliform_core.impair import Impairment

    run = ImpairedFleetRun(load_file(PAIR), tmp_path, Impairment(loss=0.1))
    run.restart_agents = True
    try:
        run.relays["gcs"] = run._spawn(
            ["-c", "import sys; print('relay: port taken'); sys.exit(1)"], tmp_path / "relay-gcs.log"
        )
        run.router = run._spawn(["-c", SLEEPER], tmp_path / "router.log")
        seen: list[ProcessExit] = []
        wait_until(lambda: seen.extend(run.watch_processes()) or seen, 10.0, "the relay's exit")
        assert [e.doc() for e in seen] == [
            {
                "helicopter": None,
                "process": "relay gcs",
                "returncode": 1,
                "t_s": None,
                "log": "relay-gcs.log",
                "restarted": False,
            }
        ]
        assert (
            seen[0].describe()
            == "the fleet's relay gcs exited with status 1 before the start (see relay-gcs.log)"
        )
        assert run.router.poll() is None and run.watch_processes() == []
    finally:
        run.close()
