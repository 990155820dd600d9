"""The in-process model of the SITL loop (heliform.loopsim): the envelope it shows and issue #7's chaos case.

Each flight is the whole 35 s mission through the modelled loop (real controller, neighbour table,
vehicle physics and flight modes, impaired links); a few seconds each.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from heliform.loopsim import VARIANTS, AgentOutage, LinkImpairments, LoopConfig, Starvation, run
from heliform_core.impair import Impairment
from mission.load import load_file

ROOT = Path(__file__).resolve().parent.parent
#: Issue #7: 10 % loss and 20 ms of jitter (delay uniform in 0..20 ms, order kept) on every link.
CHAOS = LinkImpairments.every(Impairment(loss=0.1, delay_s=0.010, jitter_s=0.010))


def test_unimpaired_line4_flies_its_formations_to_the_millimetre() -> None:
    r = run(load_file(ROOT / "examples" / "line-4.yaml"), LoopConfig())
    assert r.converged and r.worst()[0] < 0.005 and r.worst()[1] < 0.002, r.helicopters
    assert r.min_separation_m > 4.5
    assert all(h.mode == "OFFBOARD_FORMATION" and not h.failsafes for h in r.helicopters.values())


def test_the_agent_before_loses_the_tail_of_line4_and_the_robust_one_does_not() -> None:
    mission = load_file(ROOT / "examples" / "line-4.yaml")
    before = run(mission, LoopConfig(CHAOS, seed=1, **VARIANTS["before"]))
    assert not before.converged
    assert not all(before.helicopters[s].converged for s in (3, 4))  # the chain's tail
    robust = run(mission, LoopConfig(CHAOS, seed=1))
    assert robust.converged and robust.worst()[0] < 0.05, robust.helicopters
    assert not any(h.crashed for h in robust.helicopters.values())


@pytest.mark.parametrize("seed", [1, 2])
def test_cube_chaos_formation_reached_with_an_agent_restarted_mid_change(seed: int) -> None:
    # Agent 3 (l-l, leader of 4 and 8) dies 3 s into the 8 s grid -> cube change and restarts 2 s later.
    mission = load_file(ROOT / "examples" / "paper-cube.yaml")
    r = run(mission, LoopConfig(CHAOS, seed=seed, outages=(AgentOutage(3, 3.0, 5.0),)))
    assert r.helicopters[3].failsafes == 1  # its vehicle really held on its own meanwhile
    assert all(not h.crashed and h.mode == "OFFBOARD_FORMATION" for h in r.helicopters.values())
    assert r.worst()[0] < 0.20 and r.worst()[1] < 0.05, r.helicopters  # issue #7: within 20 cm
    assert r.min_separation_m > 2.0


def test_the_wind_estimate_keeps_the_cube_on_its_slots_in_the_wind_through_jitter() -> None:
    # 14 s in, the paper's wind has risen to 8 m/s across the cube. With the law's model in still air,
    # leader and follower predicted over different delays disagree by the wind's drag (1.7 m/s²), and the
    # l-alpha angles settle off their slots; the estimate puts the drag back into the model.
    mission = load_file(ROOT / "examples" / "paper-cube.yaml")

    def worst_angle(wind_tau_s: float) -> float:
        r = run(mission, LoopConfig(CHAOS, seed=1, duration_s=14.0, wind_tau_s=wind_tau_s))
        assert r.converged and r.min_separation_m > 3.0, r.helicopters
        return r.worst()[1]

    still, estimated = worst_angle(0.0), worst_angle(0.5)
    assert estimated < 0.01 < still, (estimated, still)
    assert estimated < 0.3 * still


def test_followers_fly_around_a_restarted_leader_until_it_has_rejoined() -> None:
    # Agent 3 of line-4 (leader of 4) dies at 6 s and restarts at 8 s; its new process numbers its records
    # from 0 and is taken at once (later stamps). While it blends back into its slot (5 s) it manoeuvres
    # hard, and its records say so (FLAG_REJOINING): 4 keeps flying around it. Without the flag 4 followed
    # that manoeuvre through its body-frame slot and crashed 3.5 s after the restart.
    from agent.control import FormationController
    from heliform_core.neighbour import FLAG_REJOINING

    seen: list[tuple[float, tuple[int, ...], int]] = []
    step = FormationController.step

    def watched(self: FormationController, t_ns: int, x, neighbours):  # type: ignore[no-untyped-def]
        out = step(self, t_ns, x, neighbours)
        if self.sysid == 4 and (lead := neighbours.get(3)) is not None:
            seen.append((self.mission_time_s(t_ns), self.lost, lead.flags))
        return out

    FormationController.step = watched  # type: ignore[method-assign]
    try:
        r = run(load_file(ROOT / "examples" / "line-4.yaml"), LoopConfig(outages=(AgentOutage(3, 6.0, 8.0),)))
    finally:
        FormationController.step = step  # type: ignore[method-assign]
    assert r.converged and not any(h.crashed for h in r.helicopters.values()), r.helicopters
    assert all(lost == (3,) for t, lost, flags in seen if flags & FLAG_REJOINING)  # around it meanwhile
    rejoined = [t for t, _lost, flags in seen if flags & FLAG_REJOINING]
    assert rejoined and 8.0 <= rejoined[0] < 8.5 and 12.5 < rejoined[-1] <= 13.1
    assert all(lost == () for t, lost, _flags in seen if t > 14.5)  # and follows it again a second on


def test_a_bad_predictor_name_is_refused() -> None:
    with pytest.raises(ValueError, match="predictor 'smith'"):
        LoopConfig(predictor="smith")


def test_a_starved_agent_loses_its_ticks_and_a_bridging_vehicle_flies_its_gaps() -> None:
    mission = load_file(ROOT / "examples" / "line-4.yaml")
    base = run(mission, LoopConfig(duration_s=14.0))
    starve = Starvation(chance=0.1, gap_s=0.1, sysids=(4,))  # a 100 ms gap at a tenth of its ticks
    held = run(mission, LoopConfig(duration_s=14.0, starvation=starve))
    bridged = run(mission, LoopConfig(duration_s=14.0, starvation=starve, bridge_after_s=0.03))
    for r in (held, bridged):
        # Each gap costs 9 ticks: 0.9 / 1.9 of them lost (47 %); the other agents tick as before.
        assert 0.42 < r.helicopters[4].commands / base.helicopters[4].commands < 0.64, r.helicopters[4]
        assert all(abs(r.helicopters[s].commands - base.helicopters[s].commands) <= 2 for s in (1, 2, 3))
        assert r.converged and not any(h.crashed or h.failsafes for h in r.helicopters.values())
    assert held.series[4] != base.series[4]  # the gaps are flown, not skipped
    assert all(h.bridges == 0 for h in held.helicopters.values())  # vehicle_sim's way: the last setpoint held
    assert bridged.helicopters[4].bridges > 20 and all(bridged.helicopters[s].bridges == 0 for s in (1, 2, 3))
