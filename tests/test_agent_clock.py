"""Clock agreement over real Zenoh peers: agents with ±50 ms host-clock errors agree on the lead's clock."""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Iterator

import pytest

from agent.clock import AgentClock, enable_rx_timestamps, recv_stamped, reference_of
from agent.control import FormationController, Plan
from agent.zenoh_link import NeighbourLink, ZenohConfig
from heliform_core import paper
from heliform_core.mesh import Formation, Slot
from heliform_core.neighbour import NeighbourState
from heliform_core.smc import PRESET_100HZ

MS = 1_000_000
OFFSETS_MS = {1: 0.0, 2: 50.0, 3: -50.0}


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _plan() -> Plan:
    sc = paper.l_alpha(rate_hz=100.0, gains=dict(PRESET_100HZ), duration_s=1.0)
    line = Formation(
        "line",
        (
            Slot("1", "leader"),
            Slot("2", "l-alpha", ("1",), (5.0, math.pi, 0.0, 0.0)),
            Slot("3", "l-alpha", ("2",), (5.0, math.pi, 0.0, 0.0)),
        ),
    )
    return Plan({"line": line}, "line", sc.path, sc.gains, 100.0)


Agents = dict[int, tuple[NeighbourLink, AgentClock, FormationController]]


def _agents(sync: bool, speed: float = 1.0) -> Iterator[Agents]:
    ports = {s: _port() for s in OFFSETS_MS}
    plan = _plan()
    out: Agents = {}
    try:
        for s, off in OFFSETS_MS.items():
            clock = AgentClock(s, int(off * MS), sync=sync, speed=speed)
            cfg = ZenohConfig(
                "peer",
                (f"tcp/127.0.0.1:{ports[s]}",),
                tuple(f"tcp/127.0.0.1:{p}" for o, p in ports.items() if o != s),
            )
            out[s] = (
                NeighbourLink(cfg, "clk", s, [], local_ns=clock.local_ns),
                clock,
                FormationController(s, plan),
            )
        yield out
    finally:
        for link, _, _ in out.values():
            link.close()


@pytest.fixture
def agents() -> Iterator[Agents]:
    yield from _agents(sync=True)


@pytest.fixture
def unsynced_agents() -> Iterator[Agents]:
    yield from _agents(sync=False)


@pytest.fixture
def quarter_speed_agents() -> Iterator[Agents]:
    yield from _agents(sync=True, speed=0.25)


def _run_until(agents: Agents, cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(
                f"timed out waiting for {what}: " + str({s: c.status() for s, (_, c, _) in agents.items()})
            )
        for link, clock, ctl in agents.values():
            clock.poll(link, ctl)
        time.sleep(0.01)


def test_followers_agree_on_the_leads_clock(agents: Agents) -> None:
    assert reference_of(agents[1][2]) == 1
    _run_until(agents, lambda: all(c.fleet.synced for _, c, _ in agents.values()), 20.0, "every clock synced")
    # A few more seconds of exchanges so that the min-RTT filter has clean samples.
    t_end = time.monotonic() + 2.0
    _run_until(agents, lambda: time.monotonic() > t_end, 10.0, "2 s more")
    c1, c2, c3 = (agents[s][1] for s in (1, 2, 3))
    assert c1.fleet.reference and c1.fleet.fleet_offset_ns == 0
    # 2's only candidate is the lead; 3 follows the more certain of 2 and the lead (itself an ancestor).
    assert c2.fleet.parent == 1 and c2.fleet.stratum == 1
    assert c3.fleet.parent in (1, 2) and c3.fleet.stratum == c3.fleet.parent
    # Fleet offset = the lead's clock minus one's own: -50 ms for 2, +50 ms for 3.
    assert abs(c2.fleet.fleet_offset_ns + 50 * MS) < 2 * MS, c2.status()
    assert abs(c3.fleet.fleet_offset_ns - 50 * MS) < 2 * MS, c3.status()
    # Read at (nearly) the same instant, all three fleet clocks agree; the estimate's bound holds.
    reads = [(c.now_ns(), c) for c in (c1, c2, c3)]
    for t, c in reads[1:]:
        assert abs(t - reads[0][0]) < 2 * MS
        assert abs(t - reads[0][0]) <= c.fleet.uncertainty_ns + 1 * MS
    # 3 converts records of its fallback ancestor 1 (stamped on 1's fleet clock) to its own.
    rec = NeighbourState(1, 1, 10**18, tuple(0.0 for _ in range(18)))
    conv = c3.convert({1: rec, 2: rec})
    assert abs(conv[1].stamp_ns - rec.stamp_ns) < 2 * MS
    status = c3.status()
    assert status["injected_offset_ms"] == -50.0 and status["peers"]["2"]["samples"] >= 3


def test_without_sync_every_agent_keeps_its_own_clock(unsynced_agents: Agents) -> None:
    agents = unsynced_agents
    t_end = time.monotonic() + 1.0
    _run_until(agents, lambda: time.monotonic() > t_end, 10.0, "1 s")
    for s, (_, c, _) in agents.items():
        assert c.ready and c.fleet.fleet_offset_ns == 0 and not c.fleet.peers, s
        assert c.fleet.synced and c.fleet.stratum == 0  # a peer with sync on may still follow it
    t1, t2 = agents[1][1].now_ns(), agents[2][1].now_ns()
    assert 45 * MS < t2 - t1 < 55 * MS  # the injected error, unfiltered


def test_datagrams_carry_their_kernel_receive_time() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        tx.bind(("127.0.0.1", 0))
        assert enable_rx_timestamps(rx)
        before = time.time_ns()
        tx.sendto(b"hello", rx.getsockname())
        rx.settimeout(5.0)
        data, addr, kernel_ns = recv_stamped(rx)
        after = time.time_ns()
        assert data == b"hello" and addr == tx.getsockname()
        assert kernel_ns is not None and before <= kernel_ns <= after
        clock = AgentClock(1, offset_ns=50 * MS)
        assert clock.rx_local_ns(kernel_ns) == kernel_ns + 50 * MS
    finally:
        rx.close()
        tx.close()


def test_at_a_quarter_speed_the_clocks_sync_on_the_wall_and_fleet_time_is_simulated(
    quarter_speed_agents: Agents,
) -> None:
    agents = quarter_speed_agents
    _run_until(agents, lambda: all(c.fleet.synced for _, c, _ in agents.values()), 20.0, "every clock synced")
    c1, c2, c3 = (agents[s][1] for s in (1, 2, 3))
    # The exchange measures the hosts' wall clocks: the same ±50 ms offsets as at speed 1.
    assert abs(c2.fleet.fleet_offset_ns + 50 * MS) < 2 * MS, c2.status()
    assert abs(c3.fleet.fleet_offset_ns - 50 * MS) < 2 * MS, c3.status()
    # Fleet time runs a quarter of the wall clock, from the same epoch for everyone.
    local = c2.local_ns()
    assert c2.to_fleet(local + 4_000 * MS) - c2.to_fleet(local) == 1_000 * MS
    # Read at (nearly) the same instant, the fleet clocks agree (a wall error ε is a simulated ε/4).
    reads = [c.now_ns() for c in (c1, c2, c3)]
    assert max(reads) - min(reads) < 1 * MS
    # A record's stamp is converted on the simulated scale; a fleet instant falls on the same host instant.
    _run_until(agents, lambda: 1 in c3.corrections, 5.0, "a correction for 1")
    assert c3.corrections[1] == round(c3.fleet.correction_ns(1, c3.local_ns()) * 0.25)
    t_fleet = c1.now_ns() + 2_000 * MS
    c1.note("x", t_fleet)
    c3.note("x", t_fleet)
    assert abs(c1.instants[-1]["host_ns"] - c3.instants[-1]["host_ns"]) < 3 * MS
    assert c3.status()["speed"] == 0.25


def test_timesync_with_a_vehicle_compares_simulated_clocks() -> None:
    """A SITL vehicle's clock (simulated time since its boot) against the agent's at a quarter speed: the
    offset is steady and an ODOMETRY stamped now by the vehicle is read as (nearly) fresh."""
    clock = AgentClock(2, speed=0.25)
    boot_sim_ns = clock.local_sim_ns() - 7_000 * MS  # the vehicle booted 7 simulated seconds ago
    for _ in range(5):
        clock.vehicle._next_ns = 0  # a request now (the client otherwise asks every 0.25 simulated s)
        ts1 = clock.vehicle.due(clock.local_sim_ns())
        assert ts1 is not None
        clock.on_timesync(clock.local_sim_ns() - boot_sim_ns, ts1, clock.local_ns())
    est = clock.vehicle.estimate(clock.local_sim_ns())
    assert est.synced and abs(est.offset_ns + boot_sim_ns) < 5 * MS
    age_s = clock.odometry_age((clock.local_sim_ns() - boot_sim_ns) // 1000)
    assert 0.0 <= age_s < 0.005
