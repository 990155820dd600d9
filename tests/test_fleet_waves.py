"""The fleet's agents start in waves: the next wave only once the GCS hears the last one's agents."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink2

from gcs.fleet_bench import mission_text
from gcs.fleet_run import FleetRun
from heliform_core import fleet_commands as fc
from mission.load import loads

STAND_IN = "import signal, sys, time; signal.signal(signal.SIGINT, lambda *_: sys.exit(0)); time.sleep(60)"


def _heartbeat(sysid: int, component: int) -> bytes:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=component)
    return mav.heartbeat_encode(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE
    ).pack(mav)


async def _until(cond, timeout_s: float, what: str) -> None:  # type: ignore[no-untyped-def]
    deadline = asyncio.get_running_loop().time() + timeout_s
    while not cond():
        assert asyncio.get_running_loop().time() < deadline, f"timed out waiting for {what}"
        await asyncio.sleep(0.02)


def test_each_wave_waits_for_the_agents_of_the_one_before(tmp_path: Path) -> None:
    run = FleetRun(loads(mission_text(5, 10.0)), tmp_path)
    spawned: list[int] = []
    procs: list[subprocess.Popen[bytes]] = []

    def spawn(args: list[str], _log: Path) -> subprocess.Popen[bytes]:
        # A stand-in agent process (this test sends its heartbeats): what is under test is the order.
        spawned.append(int(args[args.index("--sysid") + 1]))
        p = subprocess.Popen([sys.executable, "-c", STAND_IN])
        procs.append(p)
        return p

    run._spawn = spawn  # type: ignore[method-assign]
    for m in run.members.values():
        m.onboard_url = "udpin:127.0.0.1:9"
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    async def scenario() -> None:
        port = await run.open_gcs()
        task = asyncio.create_task(run.start_agents_in_waves(wave=2, timeout_s=30.0))
        try:
            await _until(lambda: spawned == [1, 2], 10.0, "the first wave")
            # Not heard yet: the second wave waits (a window, as nothing is to happen in it).
            done, _ = await asyncio.wait({task}, timeout=0.5)
            assert not done and spawned == [1, 2]
            tx.sendto(_heartbeat(1, 1), ("127.0.0.1", port))  # the vehicle's own heartbeat does not count
            tx.sendto(_heartbeat(1, fc.AGENT_COMPONENT), ("127.0.0.1", port))
            done, _ = await asyncio.wait({task}, timeout=0.5)
            assert not done and spawned == [1, 2], "a wave started before all of the last one was heard"
            tx.sendto(_heartbeat(2, fc.AGENT_COMPONENT), ("127.0.0.1", port))
            await _until(lambda: spawned == [1, 2, 3, 4], 10.0, "the second wave")
            for s in (3, 4):
                tx.sendto(_heartbeat(s, fc.AGENT_COMPONENT), ("127.0.0.1", port))
            await asyncio.wait_for(task, 10.0)  # the last wave does not wait
            assert spawned == [1, 2, 3, 4, 5]
        finally:
            task.cancel()
            run.close()

    try:
        asyncio.run(scenario())
    finally:
        tx.close()
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
