"""An agent loads its compiled kernels when the mission loads, not in flight.

A kernel's first call in a process costs 0.1-0.5 s even from numba's cache. In a loaded 16-helicopter
fleet, left to the flight, it fell on the first control step after the start and on the first own-state
replay after the OFFBOARD grant: agents stalled for up to 0.47 s while their vehicles held a command made
for a state long gone, and deep followers crashed. :meth:`FormationController.warm_up` and the agent's
replay call at mission load must leave nothing for the flight to compile: checked in a fresh process
(this one may have every kernel loaded already) by the kernels' compiled signatures before and after
flying the steps an agent flies.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from heliform_core.jit import JIT_ENABLED

REPO = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import json, sys
from collections import deque
import numpy as np
from agent.control import FormationController
from agent.plan import plan_from_mission
from agent.predict import SETPOINT_LATENCY_S, hold_lead_s, replayed_state
from agent.runner import FEEDFORWARD_TAU_S, MODE_ARMED_IDLE, ODOMETRY_AGE_S, record_for_followers
from heliform_core import fleetsim, lawstep, predictjit
from heliform_core.neighbour import decode, encode
from heliform_core.params import NOMINAL
from heliform_core.trim import trim
from mission.load import load_file

KERNELS = {
    "lalpha_record_step": lawstep.lalpha_record_step,
    "ll_record_step": lawstep.ll_record_step,
    "tracker_step": lawstep.tracker_step,
    "smooth_blend": fleetsim.smooth_blend,
    "rk4_span": predictjit.rk4_span,
}
def compiled():
    return {name: len(k.signatures) for name, k in KERNELS.items()}

mission = load_file(sys.argv[1])
plan = plan_from_mission(mission)
ids = [m.sysid for m in mission.fleet]
ctl = {i: FormationController(i, plan, feedforward_tau_s=FEEDFORWARD_TAU_S) for i in ids}
for i in ids:  # what Agent._load_kernels does at mission load
    step = ctl[i].warm_up()
    u = step.u if step.u is not None else np.zeros(4)
    replayed_state(np.zeros(12), ODOMETRY_AGE_S, [(0.0, u)], 0.01, SETPOINT_LATENCY_S, lead_s=0.005)
    assert ctl[i].t0_ns is None and ctl[i].seq == 0, "the warm-up changed the controller"
before = compiled()

# The flight: start, steps with records off the wire, a formation change, OFFBOARD replays.
x_trim, _u = trim(NOMINAL, (1.0, 0.0, 0.0))
start = {m.sysid: np.array(m.start_m, dtype=float) for m in mission.fleet}
for c in ctl.values():
    c.start(0)
published, sent = {}, {i: deque(maxlen=16) for i in ids}
other = [f.name for f in mission.formations if f.name != mission.initial_formation][0]  # a change
for k in range(60):
    t_s = 0.01 * k
    if k == 30:
        for c in ctl.values():
            c.switch(other, int(t_s * 1e9), 2.0)
    for i in ids:  # in topological order as listed (a leader before its followers)
        x = x_trim.copy()
        x[0:3] = start[i] + np.array([t_s, 0.0, 0.0])
        xp = replayed_state(x, ODOMETRY_AGE_S, sent[i], t_s, SETPOINT_LATENCY_S, lead_s=hold_lead_s(0.01))
        step = ctl[i].step(int(t_s * 1e9), xp, published)
        if step.record is not None:
            rec = step.record if k > 10 else record_for_followers(step.record, MODE_ARMED_IDLE)
            published[i] = decode(encode(rec))
        if step.u is not None and k > 10:
            sent[i].append((t_s, step.u))
print(json.dumps({"before": before, "after": compiled()}))
"""


@pytest.mark.skipif(not JIT_ENABLED, reason="without numba nothing is compiled")
@pytest.mark.parametrize("mission", ["paper-cube.yaml", "line-4.yaml"])
def test_a_flight_compiles_nothing_the_mission_load_did_not(mission: str) -> None:
    done = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(REPO / "examples" / mission)],
        env={**os.environ, "PYTHONPATH": str(REPO)},
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout.strip().splitlines()[-1])
    assert doc["before"] == doc["after"]
    assert doc["before"]["rk4_span"] >= 1 and doc["before"]["smooth_blend"] >= 1
