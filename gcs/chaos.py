"""Issue #7's chaos flight as real SITL processes (``tests/test_fleet_chaos.py``,
``benchmarks/bench_robustness.py --sitl``): the eight-helicopter cube change (``examples/paper-cube.yaml``)
flown with an impairment on every link (default 10 % loss, delay uniform in 0..20 ms) and one agent
SIGKILLed mid-change and started again, judged by the issue's criteria: formation reached within 20 cm,
minimum separation over 2 m, no vehicle lost.

Eight vehicles, eight agents, two relays and a Zenoh router do not fit a 2-core machine in real time, so
the fleet flies slower than real time (``speed``, default 0.25): every time here is simulated, and the
impairment is applied in simulated time (at 0.25 the relays delay by four times as much wall time). The
same flight modelled in-process: ``benchmarks/bench_robustness.py --chaos`` (:mod:`heliform.loopsim`).
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from pathlib import Path
from typing import Any

from heliform_core.impair import Impairment
from mission.load import load_file

from .fleet_run import write_summary
from .impaired import ImpairedFleetRun

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "examples" / "paper-cube.yaml"
SPEED = 0.25
#: 10 % datagram loss and a delay uniform in 0..20 ms on every link (simulated time).
IMPAIRMENT = Impairment(loss=0.1, delay_s=0.010, jitter_s=0.010)
#: The change to the cube runs from 0 to 8 s; agent 3 (an l-l follower with two followers of its own) is
#: killed at 3 s and started again at 5 s, as in the in-process model.
KILL_AT_S, RESTART_AT_S = 3.0, 5.0
#: Simulated seconds of flight the test flies: the change (to 8 s), the rejoin (at ~9 s) and 5 s of settling
#: after it, in a wind risen to 8 m/s; ~100 s of wall time at 0.25. The whole 35 s mission (the wind's peak
#: of 10 m/s at 17.5 s and its fall) is the benchmark's (``bench_robustness.py --sitl``).
FLIGHT_S = 14.0
VICTIM = 3
OFFBOARD, FAILSAFE_HOLD = 2, 3
#: Neighbour-record age (p99, simulated ms) beyond which the machine, not the impairment, is what the flight
#: measured (see tests/test_fleet_impaired.py: 44-53 ms measured through these relays at speed 1).
OVERLOADED_AGE_P99_MS = 70.0


async def _wait(cond: Any, timeout_s: float, what: str) -> None:
    """Until ``cond()`` holds, or fail after ``timeout_s`` wall seconds."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")
        await asyncio.sleep(0.05)


async def fly_chaos(
    run_dir: Path,
    speed: float = SPEED,
    flight_s: float = FLIGHT_S,
    seed: int = 1,
    impairment: Impairment = IMPAIRMENT,
    mission_path: Path = MISSION,
) -> tuple[dict[str, Any], list[str]]:
    """Fly the chaos flight for ``flight_s`` simulated seconds at ``speed``; returns summary.json's document
    (with ``end_modes``: every vehicle's mode at the end) and the events seen, in order. Every process is
    stopped on the way out, pass or fail."""
    mission = load_file(mission_path)
    run = ImpairedFleetRun(mission, run_dir, impairment, seed, speed=speed)
    run.use_fork_server = True  # as `fleet up --impair` flies (the killed agent is restarted through it too)
    seen: list[str] = []
    modes: dict[int, int | None] = {}
    figures: dict[int, dict[str, dict[str, float]]] = {}
    try:
        await run.bring_up()
        run.duration_s = flight_s
        await run.upload()
        await run.start()
        client = run.client
        assert client is not None
        mode = lambda: getattr(client.vehicles.get(VICTIM), "mode", None)  # noqa: E731

        async def until(t_s: float) -> None:
            while run.mission_time_s() < t_s:
                run._track_separation()
                await asyncio.sleep(0.05)

        await until(KILL_AT_S)
        agent = run.members[VICTIM].agent
        if agent is None or agent.poll() is not None:
            raise RuntimeError(f"agent {VICTIM} died before it was killed; see agent-{VICTIM}.log")
        agent.kill()
        agent.wait(timeout=10)
        seen.append(f"killed at {run.mission_time_s():.1f} s")
        # Its setpoint timeout (0.5 simulated s) puts the vehicle in FAILSAFE_HOLD; heard over the lossy link.
        await _wait(lambda: mode() == FAILSAFE_HOLD, 30, f"vehicle {VICTIM} in FAILSAFE_HOLD")
        seen.append("failsafe")
        await until(RESTART_AT_S)
        run.restart_agent(VICTIM)
        seen.append(f"restarted at {run.mission_time_s():.1f} s")
        await _wait(lambda: mode() == OFFBOARD, 90, f"vehicle {VICTIM} back in OFFBOARD_FORMATION")
        seen.append(f"rejoined at {run.mission_time_s():.1f} s")
        await until(flight_s)
        modes = {s: getattr(client.vehicles.get(s), "mode", None) for s in run.members}
        seen.append("modes at the end " + json.dumps(modes))
    finally:
        figures = run.close()
    return write_summary(run, figures, flight_s, {"end_modes": modes}), seen


#: Lengths and heights within 20 cm; angles within 0.04 rad (20 cm at the cube's 5 m links).
TOL_M, TOL_RAD = 0.20, 0.04
_ANGLES = ("alpha", "psi", "beta")


def _tolerance(output: str) -> float:
    return TOL_RAD if output.startswith(_ANGLES) else TOL_M


def judge(doc: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """The three criteria and what they rest on, from a chaos flight's summary."""
    errs = [
        (hid, name, err)
        for hid, v in doc["vehicles"].items()
        if v["scheme"] != "leader"
        for name, err in (v["final_error"] or {"missing": math.inf}).items()
    ]
    worst_m = max((abs(e) for _h, n, e in errs if not n.startswith(_ANGLES)), default=math.inf)
    worst_rad = max((abs(e) for _h, n, e in errs if n.startswith(_ANGLES)), default=math.inf)
    crashed = [s for s in doc["vehicles"] if "crashed" in (run_dir / f"vehicle-{s}.log").read_text()]
    not_flying = [s for s, m in doc["end_modes"].items() if m != OFFBOARD] if doc["end_modes"] else ["all"]
    # The machine's own delay: record ages of the followers the outage leaves alone (a follower of the
    # killed agent counts the ages of its last records, up to the 0.5 s stale threshold).
    ages = [
        v["neighbour_age_p99_ms"] or 0.0
        for hid, v in doc["vehicles"].items()
        if v["scheme"] != "leader" and int(hid) != VICTIM and VICTIM not in v["leaders"]
    ]
    return {
        "max_error_m": worst_m,
        "max_error_rad": worst_rad,
        "min_separation_m": doc["min_separation_m"],
        "crashed": crashed,
        "not_flying": not_flying,
        "age_p99_ms": max(ages) if ages else math.nan,
        "bad": [(h, n, round(e, 3)) for h, n, e in errs if not abs(e) < _tolerance(n)],
    }
