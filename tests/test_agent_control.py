"""The onboard controller, stepped against simulated plants, agrees with the in-process simulator."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from agent.control import FormationController, Plan, TimelineEntry, direct_leaders_of, leaders_of
from heliform_core import model, paper
from heliform_core.mesh import Formation, Slot, topological_order
from heliform_core.neighbour import decode, encode
from heliform_core.scenario import Scenario, run
from heliform_core.smc import PRESET_100HZ

RATE = 100.0


def _scenario(kind: str) -> Scenario:
    sc = getattr(paper, kind)(rate_hz=RATE, gains=dict(PRESET_100HZ), duration_s=20.0)
    return replace(sc, log_hz=RATE)


def fly_with_agents(
    sc: Scenario,
    plan: Plan,
    delay_ticks: int = 0,
    dies: dict[str, float] | None = None,
    out: dict | None = None,
) -> dict[str, np.ndarray]:
    """Every helicopter an agent; records go through the binary codec; plants integrated with RK4.

    ``dies``: helicopter -> mission time its agent stops (no more records; its plant is left out).
    ``out``: filled with the final states and the agents.
    """
    dies = dies or {}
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
            if k * dt >= dies.get(h, math.inf):
                continue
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
            if k * dt < dies.get(h, math.inf):
                X[h] = model.rk4_step(X[h], applied[h], dt, P[h], w * v.wind_gain)
    if out is not None:
        out.update(X=X, agents=agents)
    return errors


def _plan(sc: Scenario) -> Plan:
    forms = {sc.formation.name: sc.formation}
    timeline = []
    for ch in sc.changes:
        forms[ch.formation.name] = ch.formation
        timeline.append(TimelineEntry(ch.formation.name, ch.t_s, ch.duration_s))
    return Plan(
        forms, sc.formation.name, sc.path, sc.gains, RATE, tuple(timeline), lalpha_frame=sc.lalpha_frame
    )


@pytest.mark.parametrize("kind", ["l_alpha", "l_alpha heading", "l_l"])
def test_agents_reproduce_the_in_process_simulator(kind: str) -> None:
    kind, _, frame = kind.partition(" ")
    sc = replace(_scenario(kind), lalpha_frame=frame or "body")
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
    c.leader_fallback = False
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


def _line(n: int = 4) -> tuple[Scenario, Plan]:
    """A 1 m/s line: 1 leads, each next one follows the previous by l-alpha 5 m behind."""
    slots = [Slot("1", "leader")] + [
        Slot(str(i), "l-alpha", (str(i - 1),), (5.0, math.pi, 0.0, 0.0)) for i in range(2, n + 1)
    ]
    base = _scenario("l_alpha")
    from heliform_core.scenario import Vehicle
    from heliform_core.trim import trim

    vehicles = []
    for i in range(1, n + 1):
        x, u = trim(base.params, (1.0, 0.0, 0.0))
        x[0:3] = (-5.0 * (i - 1), 0.0, -10.0)
        vehicles.append(Vehicle(str(i), tuple(x), tuple(u)))  # type: ignore[arg-type]
    from heliform_core.model import control_point
    from heliform_core.scenario import StraightPath

    p0, _ = control_point(np.array(vehicles[0].x0), base.params.packed())
    sc = replace(
        base,
        vehicles=tuple(vehicles),
        formation=Formation("line", tuple(slots)),
        path=StraightPath(tuple(float(v) for v in p0), (1.0, 0.0, 0.0)),  # type: ignore[arg-type]
        duration_s=25.0,
    )
    return sc, _plan(sc)


def test_follower_of_a_lost_leader_follows_its_leaders_leader_with_the_composed_offset() -> None:
    sc, plan = _line()
    out: dict = {}
    fly_with_agents(sc, plan, dies={"2": 5.0}, out=out)
    a3 = out["agents"]["3"]
    assert a3.lost == (2,) and a3.slot.leaders == ("1",) and a3.slot.scheme == "l-alpha"
    assert a3.slot.params[0] == pytest.approx(10.0) and a3.slot.params[1] == pytest.approx(math.pi)
    X = out["X"]
    p1, _ = model.control_point(X["1"], sc.params.packed())
    p3, _ = model.control_point(X["3"], sc.params.packed())
    p4, _ = model.control_point(X["4"], sc.params.packed())
    assert np.linalg.norm(p3 - p1 - np.array([-10.0, 0.0, 0.0])) < 0.1  # in its slot, 10 m behind 1
    assert np.linalg.norm(p4 - p3 - np.array([-5.0, 0.0, 0.0])) < 0.1  # 4 still follows 3
    assert out["agents"]["4"].lost == ()


def test_loss_of_the_lead_hands_the_virtual_leader_to_its_followers() -> None:
    sc, plan = _line(3)
    out: dict = {}
    fly_with_agents(sc, plan, dies={"1": 5.0}, out=out)
    a2 = out["agents"]["2"]
    assert a2.lost == (1,) and a2.slot.scheme == "leader"
    # 2 now flies where the virtual leader puts its slot: 5 m behind the (planned, anchored) path.
    p2, _ = model.control_point(out["X"]["2"], sc.params.packed())
    vl = np.array(sc.path.start_m) + np.array(sc.path.velocity_mps) * sc.duration_s
    assert np.linalg.norm(p2 - (vl + np.array([-5.0, 0.0, 0.0]))) < 0.15


def test_a_leader_never_heard_is_waited_for_not_flown_around() -> None:
    sc, plan = _line(3)
    c = FormationController(3, plan)
    c.start(0)
    st = c.step(0, np.array(sc.vehicles[2].x0), {1: decode(encode(_record_of(sc, 1, 0)))})
    assert st.u is None and st.stale_leaders == (2,) and c.lost == ()


def test_a_recovered_leader_is_followed_again() -> None:
    sc, plan = _line(3)
    c = FormationController(3, plan)
    c.start(0)
    x3 = np.array(sc.vehicles[2].x0)
    rec = {n: decode(encode(_record_of(sc, n, 0))) for n in (1, 2)}
    assert c.step(0, x3, rec).u is not None and c.lost == ()
    only1 = {1: decode(encode(_record_of(sc, 1, 1_000_000_000))), 2: rec[2]}  # 2's last record is 1 s old
    c.step(1_000_000_000, x3, only1)
    assert c.lost == (2,) and c.slot.leaders == ("1",)
    back = {n: decode(encode(_record_of(sc, n, t))) for n in (1, 2) for t in (2_000_000_000,)}
    c.step(2_000_000_000, x3, back)
    assert c.lost == (2,)  # not before a second of fresh records
    back = {n: decode(encode(_record_of(sc, n, 3_100_000_000))) for n in (1, 2)}
    c.step(3_100_000_000, x3, back)
    assert c.lost == () and c.slot.leaders == ("2",)


def _record_of(sc: Scenario, n: int, t_ns: int):
    from heliform_core.neighbour import NeighbourState

    v = sc.vehicles[n - 1]
    vec = model.kinematics(np.array(v.x0), np.array(v.u0), sc.params.packed(), np.zeros(3))
    return NeighbourState(n, t_ns // 1_000_000 + 1, t_ns, tuple(float(q) for q in vec))


def test_blend_from_a_moving_start_meets_every_boundary_condition() -> None:
    from agent.control import _Blend

    start, target, rate = (
        np.array([1.0, 2.0, -1.0, 0.5]),
        np.array([3.0, 2.0, 4.0, -0.5]),
        np.array([0.7, -1, 0, 2]),
    )
    b = _Blend(10.0, 4.0, start, target, rate)
    r0, r1 = b.ref(10.0), b.ref(14.0)
    np.testing.assert_allclose(r0[0], start, atol=1e-12)
    np.testing.assert_allclose(r0[1], rate, atol=1e-12)
    np.testing.assert_allclose(r0[2], 0.0, atol=1e-12)
    np.testing.assert_allclose(r1[0], target, atol=1e-12)
    np.testing.assert_allclose(r1[1:], 0.0, atol=1e-12)
    # continuous just before the end, and the rate is the derivative of the value
    eps = 1e-6
    np.testing.assert_allclose(b.ref(14.0 - eps)[0], target, atol=1e-5)
    mid = 12.3
    np.testing.assert_allclose(
        (b.ref(mid + eps)[0] - b.ref(mid - eps)[0]) / (2 * eps), b.ref(mid)[1], atol=1e-5
    )
    np.testing.assert_allclose(
        (b.ref(mid + eps)[1] - b.ref(mid - eps)[1]) / (2 * eps), b.ref(mid)[2], atol=1e-4
    )


def test_a_fallback_skips_an_ancestor_straight_below_for_one_it_can_follow_by_l_alpha() -> None:
    # The cube: 8 follows 3 and sits 5 m straight above 2 (3's leader); 1 is 5 m to the side.
    sc = replace(paper.cube(rate_hz=RATE, gains=dict(PRESET_100HZ)), log_hz=RATE)
    plan = _plan(sc)
    c = FormationController(8, plan)
    c.start(0)
    c.switch("cube", 0, 0.0)
    recs = {n: decode(encode(_record_of(sc, n, 0))) for n in (1, 2)}
    slot, _ = c.fallback_slot({3}, recs, 0)
    assert slot.scheme == "l-alpha" and slot.leaders == ("1",), slot
    assert slot.params[0] == pytest.approx(5.0) and slot.params[2] == pytest.approx(-5.0)


def test_direct_leaders_are_followed_ancestors_only_watched() -> None:
    sc = replace(paper.cube(rate_hz=RATE, gains=dict(PRESET_100HZ), duration_s=1.0), log_hz=RATE)
    plan = _plan(sc)
    # Fig. 16: 4 follows 3 and 1 by l-l; 3 follows 2 and 1; 2 follows 1. 8 follows 3 by l-alpha.
    assert direct_leaders_of(plan, 4) == {3, 1} and leaders_of(plan, 4) == {3, 2, 1}
    assert direct_leaders_of(plan, 8) == {3} and leaders_of(plan, 8) == {3, 2, 1}
    assert direct_leaders_of(plan, 1) == set() == leaders_of(plan, 1)
