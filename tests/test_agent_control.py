"""The onboard controller, stepped against simulated plants, agrees with the in-process simulator."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agent.control import FormationController, Plan, TimelineEntry, leaders_of
from heliform_core import model, paper
from heliform_core.mesh import Formation, Slot, topological_order
from heliform_core.neighbour import decode, encode
from heliform_core.scenario import Scenario, run
from heliform_core.smc import PRESET_100HZ

RATE = 100.0


def _scenario(kind: str) -> Scenario:
    sc = getattr(paper, kind)(rate_hz=RATE, gains=dict(PRESET_100HZ), duration_s=20.0)
    return replace(sc, log_hz=RATE)


def fly_with_agents(sc: Scenario, plan: Plan, delay_ticks: int = 0) -> dict[str, np.ndarray]:
    """Every helicopter an agent; records go through the binary codec; plants integrated with RK4."""
    ids = [v.helicopter for v in sc.vehicles]
    X = {h: np.array(v.x0) for h, v in zip(ids, sc.vehicles, strict=True)}
    P = {h: sc.params.scaled(v.mass_scale).packed() for h, v in zip(ids, sc.vehicles, strict=True)}
    agents = {h: FormationController(int(h), plan) for h in ids}
    for a in agents.values():
        a.start(0)
    order = topological_order(sc.formation)
    dt = 1.0 / RATE
    n = int(round(sc.duration_s * RATE))
    history: list[dict[int, object]] = []
    table: dict[int, object] = {}
    errors = {h: np.zeros((n + 1, 4)) for h in ids}
    applied: dict[str, np.ndarray] = {}
    for k in range(n + 1):
        t_ns = int(round(k * dt * 1e9))
        fresh: dict[int, object] = {}
        if delay_ticks and k >= delay_ticks:
            table.update(history[k - delay_ticks])  # what was published delay_ticks ticks ago arrives
        for h in order:
            view = {**table, **(fresh if delay_ticks == 0 else {})}
            st = agents[h].step(t_ns, X[h], view)  # type: ignore[arg-type]
            if st.u is None:  # only while the first delayed records are on their way
                assert k < delay_ticks and st.stale_leaders, st.status
                applied[h] = np.array(sc.vehicles[ids.index(h)].u0)
                continue
            errors[h][k] = st.error
            fresh[int(h)] = decode(encode(st.record))  # type: ignore[arg-type]
            applied[h] = st.u
        history.append(fresh)
        if not delay_ticks:
            table.update(fresh)
        if k == n:
            break
        w = sc.wind.sample(np.array([k * dt]))[0]
        for h, v in zip(ids, sc.vehicles, strict=True):
            X[h] = model.rk4_step(X[h], applied[h], dt, P[h], w * v.wind_gain)
    return errors


def _plan(sc: Scenario) -> Plan:
    forms = {sc.formation.name: sc.formation}
    timeline = []
    for ch in sc.changes:
        forms[ch.formation.name] = ch.formation
        timeline.append(TimelineEntry(ch.formation.name, ch.t_s, ch.duration_s))
    return Plan(forms, sc.formation.name, sc.path, sc.gains, RATE, tuple(timeline))


@pytest.mark.parametrize("kind", ["l_alpha", "l_l"])
def test_agents_reproduce_the_in_process_simulator(kind: str) -> None:
    sc = _scenario(kind)
    ref = run(sc)
    errs = fly_with_agents(sc, _plan(sc))
    for h, s in zip(ref.ids, ref.schemes, strict=True):
        if s == "leader":
            continue
        diff = np.abs(errs[h] - ref.E[:, ref.index(h)])
        assert diff.max() < 1e-6, (h, diff.max(axis=0))


def test_cube_change_through_agents_converges() -> None:
    sc = replace(paper.cube(rate_hz=RATE, gains=dict(PRESET_100HZ), duration_s=30.0), log_hz=RATE)
    errs = fly_with_agents(sc, _plan(sc))
    for h, e in errs.items():
        if h != "1":
            assert np.all(np.abs(e[-1]) < 0.05), (h, e[-1])


def test_delay_is_compensated_by_extrapolation() -> None:
    # 100 ms of transport delay: without compensation a follower of a 1 m/s leader would sit ~10 cm off.
    sc = _scenario("l_alpha")
    errs = fly_with_agents(sc, _plan(sc), delay_ticks=10)
    assert abs(errs["2"][-1, 0]) < 0.01 and abs(errs["2"][-1, 1]) * 10 < 0.01


def test_missing_leader_and_unstarted_mission_give_no_command() -> None:
    sc = _scenario("l_alpha")
    c = FormationController(2, _plan(sc))
    st = c.step(0, np.array(sc.vehicles[1].x0), {})
    assert st.u is None and "mission start" in st.status
    c.start(0)
    st = c.step(0, np.array(sc.vehicles[1].x0), {})
    assert st.u is None and st.stale_leaders == (1,)
    assert leaders_of(c.plan, 2) == {1}


def test_formation_switch_does_not_step_the_reference() -> None:
    f1 = Formation("a", (Slot("1", "leader"), Slot("2", "l-alpha", ("1",), (10.0, math.pi / 2, 0.0, 0.0))))
    f2 = Formation("b", (Slot("1", "leader"), Slot("2", "l-alpha", ("1",), (6.0, math.pi / 2, -3.0, 0.0))))
    sc = _scenario("l_alpha")
    c = FormationController(2, Plan({"a": f1, "b": f2}, "a", sc.path, sc.gains, RATE))
    c.start(0)
    c.switch("b", 2_000_000_000, 5.0)
    assert c._blend is not None
    before = c._blend.ref(2.0)
    assert before[0, 0] == 10.0 and before[1, 0] == 0.0
    mid = c._blend.ref(4.5)
    assert 6.0 < mid[0, 0] < 10.0 and mid[1, 0] < 0
    assert c._blend.ref(7.0)[0].tolist() == [6.0, math.pi / 2, -3.0, 0.0]
