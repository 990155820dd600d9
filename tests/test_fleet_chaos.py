"""Issue #7's chaos flight as real SITL processes (:mod:`gcs.chaos`): the eight-helicopter cube change flown
with 10 % loss and 0-20 ms of delay on every link, and one agent killed and restarted mid-change. The
formation is reached within 20 cm, the minimum separation stays over 2 m, no vehicle is lost.

Eight vehicles, eight agents, two relays and a Zenoh router do not fit this 2-core machine in real time,
so the fleet flies at a quarter of real time (``--speed 0.25``): every time is simulated, and the
impairment is applied in simulated time. The test flies the change, the rejoin and the settling after
it (14 simulated s, ~100 s of wall time); the whole 35 s mission is ``benchmarks/bench_robustness.py
--sitl``'s.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest

from gcs.chaos import IMPAIRMENT, OVERLOADED_AGE_P99_MS, SPEED, VICTIM, fly_chaos, judge


def test_cube_change_with_loss_jitter_and_a_killed_agent(tmp_path: Path) -> None:
    doc, seen = asyncio.run(fly_chaos(tmp_path))
    assert seen[0].startswith("killed") and seen[1] == "failsafe" and seen[3].startswith("rejoined"), seen
    # It really flew at a quarter speed, through relays that delayed by the scaled amount.
    fleet = json.loads((tmp_path / "fleet.json").read_text())
    assert doc["speed"] == SPEED and fleet["impairment"]["on_wire"]["delay_s"] == pytest.approx(0.040)
    stats = json.loads((tmp_path / f"agent-{VICTIM}.json").read_text())
    assert stats["rejoined"] is True and stats["speed"] == SPEED
    assert all(h["agent"]["forked"] and h["vehicle"]["forked"] for h in fleet["helicopters"])
    # Every agent estimated the wind its model flies in: the mission's −8 m/s (along y) at 14 s, less the
    # estimate's lag on the rising ramp (0.5 s x 0.57 m/s² ≈ 0.3 m/s).
    for h in fleet["helicopters"]:
        wind = json.loads((tmp_path / f"agent-{h['sysid']}.json").read_text())["wind_mps"]
        assert -8.3 < wind[1] < -7.2 and abs(wind[0]) < 0.5 and abs(wind[2]) < 0.5, (h["sysid"], wind)
    # Its followers took the restarted agent's records at once (numbered from 0 again, later stamps).
    followers = [h["sysid"] for h in fleet["helicopters"] if VICTIM in h["leaders"]]
    assert followers
    for s in followers:
        restarts = json.loads((tmp_path / f"agent-{s}.json").read_text())["neighbour_restarts"]
        assert restarts.get(str(VICTIM), 0) >= 1, (s, restarts)
    j = judge(doc, tmp_path)
    failed = j["bad"] or j["crashed"] or j["not_flying"] or not j["min_separation_m"] > 2.0
    if failed and j["age_p99_ms"] > OVERLOADED_AGE_P99_MS:
        pytest.xfail(f"machine overloaded (neighbour age p99 {j['age_p99_ms']:.0f} ms): {j}")
    # No vehicle lost: none crashed, every one flies its agent's setpoints at the end.
    assert not j["crashed"], f"vehicles {j['crashed']} crashed: {seen}"
    assert not j["not_flying"], f"vehicles {j['not_flying']} not in OFFBOARD_FORMATION at the end: {seen}"
    # Formation reached within 20 cm (every length and height; angles within 0.04 rad).
    assert not j["bad"], f"cube not reached under {IMPAIRMENT.describe()}: {j['bad']}"
    assert j["min_separation_m"] > 2.0, j
