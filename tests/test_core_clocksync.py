"""Clock agreement: the four-timestamp codec, the min-RTT offset filter and the fleet clock (no I/O)."""

from __future__ import annotations

import random
from dataclasses import dataclass

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heliform_core.clocksync import (
    QUERY_SIZE,
    REPLY_SIZE,
    ClockDecodeError,
    ClockQuery,
    ClockReply,
    ClockSample,
    ClockSyncConfig,
    FleetClock,
    OffsetFilter,
    TimesyncClient,
    decode_query,
    decode_reply,
    encode_query,
    encode_reply,
)

MS = 1_000_000
I64 = st.integers(-(2**62), 2**62)


@dataclass
class Clock:
    """A host clock: local = true + offset + drift * true [ns]."""

    offset_ns: int = 0
    drift: float = 0.0

    def read(self, true_ns: int) -> int:
        return true_ns + self.offset_ns + int(self.drift * true_ns)


def exchange(client: Clock, server: Clock, t_ns: int, up_ns: int, down_ns: int, hold_ns: int = 0):
    """A query leaving at true time t_ns: (sample, true offset server - client at its return)."""
    t1 = client.read(t_ns)
    t2 = server.read(t_ns + up_ns)
    t3 = server.read(t_ns + up_ns + hold_ns)
    back = t_ns + up_ns + hold_ns + down_ns
    t4 = client.read(back)
    return ClockSample(t1, t2, t3, t4), server.read(back) - client.read(back)


# --- codec -------------------------------------------------------------------------------------------
@given(sysid=st.integers(0, 65535), seq=st.integers(0, 2**32 - 1), t1=I64)
def test_query_round_trips(sysid: int, seq: int, t1: int) -> None:
    q = ClockQuery(sysid, seq, t1)
    data = encode_query(q)
    assert len(data) == QUERY_SIZE == 20 and decode_query(data) == q


@given(
    sysid=st.integers(0, 65535),
    seq=st.integers(0, 2**32 - 1),
    ts=st.lists(I64, min_size=4, max_size=4),
    unc=st.integers(0, 2**62),
    synced=st.booleans(),
    stratum=st.integers(0, 255),
)
def test_reply_round_trips(sysid, seq, ts, unc, synced, stratum) -> None:
    r = ClockReply(sysid, seq, ts[0], ts[1], ts[2], ts[3], unc, synced, stratum)
    data = encode_reply(r)
    assert len(data) == REPLY_SIZE == 52 and decode_reply(data) == r


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", "length"),
        (encode_query(ClockQuery(1, 1, 1)) + b"x", "length"),
        (b"XX" + encode_query(ClockQuery(1, 1, 1))[2:], "magic"),
        (b"HC\x02" + encode_query(ClockQuery(1, 1, 1))[3:], "version"),
    ],
)
def test_bad_queries_are_refused_with_a_reason(data: bytes, reason: str) -> None:
    with pytest.raises(ClockDecodeError) as exc:
        decode_query(data)
    assert exc.value.reason == reason


def test_a_reply_is_not_a_query() -> None:
    r = encode_reply(ClockReply(1, 1, 1, 2, 3, 0, 0, True, 0))
    with pytest.raises(ClockDecodeError) as exc:
        decode_query(r)
    assert exc.value.reason == "length"
    with pytest.raises(ClockDecodeError) as exc:
        decode_reply(r[:3] + bytes([1]) + r[4:])  # a reply-sized message that says it is a query
    assert exc.value.reason == "kind"


def test_config_refuses_nonsense() -> None:
    with pytest.raises(ValueError, match="window_s"):
        ClockSyncConfig(window_s=0)
    with pytest.raises(ValueError, match="max_drift"):
        ClockSyncConfig(max_drift=-1e-6)
    with pytest.raises(ValueError, match="min_samples"):
        ClockSyncConfig(min_samples=5, max_samples=2)


# --- the filter ----------------------------------------------------------------------------------------
def test_one_symmetric_exchange_gives_the_offset_and_the_delay() -> None:
    s, truth = exchange(Clock(), Clock(offset_ns=50 * MS), 10**12, 2 * MS, 2 * MS, hold_ns=7 * MS)
    assert s.offset_ns == truth == 50 * MS and s.delay_ns == 4 * MS


@settings(max_examples=150, deadline=None)
@given(
    offset_ms=st.floats(-1000, 1000),
    drift_ppm=st.floats(-99, 99),
    seed=st.integers(0, 2**32 - 1),
    loss=st.floats(0, 0.5),
    asym_ms=st.floats(0, 50),
)
def test_the_true_offset_is_always_within_the_uncertainty(offset_ms, drift_ppm, seed, loss, asym_ms) -> None:
    """Whatever the asymmetry, jitter, loss and drift (within max_drift), truth lies in the bound."""
    rng = random.Random(seed)
    client, server = Clock(), Clock(int(offset_ms * MS), drift_ppm * 1e-6)
    f = OffsetFilter(ClockSyncConfig())
    t = 10**12
    for _ in range(120):
        t += 250 * MS
        if rng.random() < loss:
            continue
        up = int((0.2 + rng.expovariate(1.0) + asym_ms) * MS)
        down = int((0.2 + rng.expovariate(1.0)) * MS)
        s, _ = exchange(client, server, t, up, down, hold_ns=int(rng.uniform(0, 10) * MS))
        assert f.add(s)
        now_true = t + up + down + 10 * MS
        est = f.estimate(client.read(now_true))
        truth = server.read(now_true) - client.read(now_true)
        assert abs(est.offset_ns - truth) <= est.uncertainty_ns * (1 + 1e-6) + 2, (est, truth)
    assert f.steps == 0  # consistent samples never look like a clock step


def test_jitter_and_loss_converge_to_the_cleanest_exchange() -> None:
    rng = random.Random(1)
    client, server = Clock(offset_ns=-3 * MS), Clock(offset_ns=47 * MS)
    f = OffsetFilter()
    t = 10**12
    for _ in range(40):
        t += 250 * MS
        if rng.random() < 0.3:
            continue
        # 0.1 ms base each way, plus up to 20 ms of one-sided jitter (a busy host answering late).
        s, _ = exchange(client, server, t, int((0.1 + rng.uniform(0, 20)) * MS), int(0.1 * MS))
        f.add(s)
    est = f.estimate(client.read(t + 10 * MS))
    assert est.synced and abs(est.offset_ns - 50 * MS) < 2 * MS
    assert abs(est.offset_ns - 50 * MS) <= est.uncertainty_ns


def test_an_outlier_burst_does_not_move_the_estimate() -> None:
    client, server = Clock(), Clock(offset_ns=-50 * MS)
    f = OffsetFilter()
    t = 10**12
    for _ in range(8):  # clean: 0.3 ms each way
        t += 250 * MS
        f.add(exchange(client, server, t, int(0.3 * MS), int(0.3 * MS))[0])
    good = f.estimate(client.read(t)).offset_ns
    for _ in range(24):  # 6 s of a congested uplink: +80 ms one way, which alone reads as +40 ms of offset
        t += 250 * MS
        f.add(exchange(client, server, t, 80 * MS, int(0.3 * MS))[0])
        est = f.estimate(client.read(t))
        assert abs(est.offset_ns - good) < 1 * MS and abs(est.offset_ns + 50 * MS) < 1 * MS
    assert f.steps == 0


def test_drifting_clocks_are_followed() -> None:
    client, server = Clock(), Clock(offset_ns=20 * MS, drift=50e-6)  # 50 ppm: 3 ms per minute
    f = OffsetFilter()
    t = 10**12
    worst = 0
    for k in range(4 * 120):
        t += 250 * MS
        s, truth = exchange(client, server, t, int(0.5 * MS), int(0.5 * MS))
        f.add(s)
        if k > 10:
            est = f.estimate(s.t4_ns)
            worst = max(worst, abs(est.offset_ns - truth))
            assert abs(est.offset_ns - truth) <= est.uncertainty_ns + 2
    assert worst < 0.1 * MS  # fresh samples win: the window's drift never accumulates


def test_a_clock_step_restarts_the_window() -> None:
    client, server = Clock(), Clock(offset_ns=10 * MS)
    f = OffsetFilter()
    t = 10**12
    for _ in range(10):
        t += 250 * MS
        f.add(exchange(client, server, t, MS, MS)[0])
    server.offset_ns += 30 * MS  # e.g. NTP stepped the server's clock
    t += 250 * MS
    s, truth = exchange(client, server, t, MS, MS)
    f.add(s)
    assert f.steps == 1 and f.estimate(s.t4_ns).offset_ns == truth == 40 * MS


def test_impossible_samples_are_refused() -> None:
    f = OffsetFilter()
    assert not f.add(ClockSample(100, 50, 40, 200))  # the server replied before it received
    assert not f.add(ClockSample(100, 50, 60, 90))  # the reply arrived before the query left
    assert not f.add(ClockSample(0, 0, 0, 10**9))  # one second of round trip
    assert f.refused == {"causality": 2, "delay": 1}
    assert not f.estimate(10**9).known


def test_holdover_keeps_the_last_estimate_and_widens_it() -> None:
    f = OffsetFilter(ClockSyncConfig(window_s=2.0))
    client, server = Clock(), Clock(offset_ns=5 * MS)
    t = 10**12
    for _ in range(5):
        t += 250 * MS
        f.add(exchange(client, server, t, MS, MS)[0])
    fresh = f.estimate(t)
    later = f.estimate(t + 60 * 10**9)
    assert fresh.synced and not later.synced and later.samples == 0
    assert later.offset_ns == fresh.offset_ns == 5 * MS and later.uncertainty_ns > fresh.uncertainty_ns


# --- the fleet clock ---------------------------------------------------------------------------------
class FakeFleet:
    """Fleet clocks joined by a fake link with per-direction delays; ``true_ns`` is the true time."""

    def __init__(self, offsets_ms: dict[int, float], leaders: dict[int, list[int]], seed: int = 0) -> None:
        self.hosts = {s: Clock(int(o * MS)) for s, o in offsets_ms.items()}
        self.clocks = {s: FleetClock(s) for s in offsets_ms}
        self.leaders = leaders
        self.rng = random.Random(seed)
        self.true_ns = 10**12
        for s, fc in self.clocks.items():
            fc.track(self._ancestors(s), fast=leaders.get(s, []))

    def _ancestors(self, s: int) -> set[int]:
        out: set[int] = set()
        todo = list(self.leaders.get(s, []))
        while todo:
            h = todo.pop()
            if h not in out:
                out.add(h)
                todo += self.leaders.get(h, [])
        return out

    def run(self, seconds: float, dt_ms: float = 10.0, silent: set[int] = frozenset()) -> None:
        for _ in range(int(seconds * 1000 / dt_ms)):
            self.true_ns += int(dt_ms * MS)
            for s, fc in self.clocks.items():
                local = self.hosts[s].read(self.true_ns)
                fc.update(local, self.leaders.get(s, []), reference=not self.leaders.get(s))
                for peer, q in fc.due_queries(local):
                    if peer in silent or self.rng.random() < 0.1:
                        continue  # lost
                    up, down, hold = (int(self.rng.uniform(0.1, 3) * MS) for _ in range(3))
                    srv = self.hosts[peer]
                    t_at = self.true_ns + up
                    reply = self.clocks[peer].answer(q, srv.read(t_at), srv.read(t_at + hold))
                    assert reply is not None
                    fc.on_reply(reply, self.hosts[s].read(t_at + hold + down), key_sysid=peer)

    def fleet_error_ns(self, s: int, ref: int = 1) -> int:
        """How far s's fleet clock is from the reference's, at the same true instant."""
        me, r = self.clocks[s], self.clocks[ref]
        return (self.hosts[s].read(self.true_ns) + me.fleet_offset_ns) - (
            self.hosts[ref].read(self.true_ns) + r.fleet_offset_ns
        )


def test_a_line_agrees_on_the_leads_clock() -> None:
    fleet = FakeFleet({1: 0, 2: 50, 3: -50, 4: 50}, {2: [1], 3: [2], 4: [3]})
    fleet.run(5.0)
    for s in (2, 3, 4):
        fc = fleet.clocks[s]
        assert fc.synced and fc.parent == s - 1 and fc.stratum == s - 1
        err = fleet.fleet_error_ns(s)
        assert abs(err) <= fc.uncertainty_ns and abs(err) < 3 * MS, (s, err)
    assert fleet.clocks[1].reference and fleet.clocks[1].fleet_offset_ns == 0
    # 4's fleet offset is the lead's clock minus its own: -50 ms.
    assert abs(fleet.clocks[4].fleet_offset_ns + 50 * MS) < 3 * MS


def test_an_l_l_follower_converts_its_second_leaders_stamps() -> None:
    fleet = FakeFleet({1: 0, 2: 30, 3: -20}, {2: [1], 3: [2, 1]})
    fleet.run(5.0)
    c3 = fleet.clocks[3]
    # The reference itself is the more certain parent: 2's bound adds its own to 1's.
    assert c3.parent == 1 and c3.stratum == 1
    local = fleet.hosts[3].read(fleet.true_ns)
    assert c3.correction_ns(1, local) == 0  # the parent's stamps are on our fleet clock already
    # A stamp either leader's fleet clock reads at this true instant, corrected, is our fleet clock's.
    mine = local + c3.fleet_offset_ns
    for lead in (1, 2):
        stamp = fleet.hosts[lead].read(fleet.true_ns) + fleet.clocks[lead].fleet_offset_ns
        assert abs(stamp + c3.correction_ns(lead, local) - mine) < 3 * MS, lead


def test_a_silent_parent_is_replaced_by_an_ancestor_and_the_offset_held_meanwhile() -> None:
    fleet = FakeFleet({1: 0, 2: 40, 3: -40}, {2: [1], 3: [2]})
    fleet.run(4.0)
    c3 = fleet.clocks[3]
    held = c3.fleet_offset_ns
    fleet.run(10.0, silent={2})
    assert not c3.synced and c3.fleet_offset_ns == held  # holdover: 2's window emptied
    fleet.leaders[3] = [1]  # the follower now flies around its lost leader (its leader's leader)
    fleet.run(2.0, silent={2})
    assert c3.synced and c3.parent == 1 and abs(fleet.fleet_error_ns(3)) < 3 * MS


def _peer_measured(fc: FleetClock, peer: int, t_ns: int, delay_ns: int, its_bound_ns: int) -> None:
    """Give ``fc`` three exchanges with ``peer`` (round trip ``delay_ns``) and the peer's own bound."""
    for k in range(3):
        t1 = t_ns - (3 - k) * 100 * MS
        fc.peers[peer].filt.add(ClockSample(t1, t1 + delay_ns // 2, t1 + delay_ns // 2, t1 + delay_ns))
    p = fc.peers[peer]
    p.synced, p.uncertainty_ns, p.stratum = True, its_bound_ns, 1 if its_bound_ns else 0


def test_the_parent_is_the_most_certain_candidate_and_is_held_until_another_is_twice_as_certain() -> None:
    t = 10**12
    fc = FleetClock(3, ClockSyncConfig(max_drift=0.0))
    fc.track([2, 1], fast=[2, 1])
    _peer_measured(fc, 1, t, 2 * MS, 0)  # the reference: +-1 ms
    _peer_measured(fc, 2, t, MS // 5, 2 * MS)  # a leader +-2 ms off the reference, close to us
    fc.update(t, [2, 1], reference=False)
    assert fc.synced and fc.parent == 1 and fc.uncertainty_ns == pytest.approx(1 * MS)
    # The leader back from a restart (the chaos flight's case) or settling: slightly more certain than
    # the parent is not enough to step the fleet clock over to it ...
    fc.peers[2].uncertainty_ns = int(0.7 * MS)
    fc.update(t, [2, 1], reference=False)
    assert fc.parent == 1
    # ... under half the parent's bound is.
    fc.peers[2].uncertainty_ns = int(0.3 * MS)
    fc.update(t, [2, 1], reference=False)
    assert fc.parent == 2 and fc.stratum == 2 and fc.uncertainty_ns == pytest.approx(0.4 * MS)
    # Equal bounds on a fresh choice: the first candidate.
    fresh = FleetClock(4, ClockSyncConfig(max_drift=0.0))
    fresh.track([2, 1])
    _peer_measured(fresh, 1, t, 2 * MS, 0)
    _peer_measured(fresh, 2, t, MS, MS // 2)
    fresh.update(t, [2, 1], reference=False)
    assert fresh.parent == 2


def test_only_answers_to_own_queries_count() -> None:
    a, b = FleetClock(1), FleetClock(2)
    b.track([1], fast=[1])
    a.update(0, [], reference=True)
    ((peer, q),) = b.due_queries(1000)
    reply = a.answer(q, 2000, 2100)
    assert reply is not None
    assert not b.on_reply(reply, 3000, key_sysid=3)  # the transport says it came from someone else
    assert b.on_reply(reply, 3000, key_sysid=1)
    assert not b.on_reply(reply, 3100, key_sysid=1)  # a duplicate
    assert not b.on_reply(b"garbage", 3200)
    forged = encode_reply(ClockReply(1, 99, 1000, 0, 0, 0, 0, True, 0))
    assert not b.on_reply(forged, 3300, key_sysid=1)
    assert b.dropped == {"sysid-mismatch": 1, "unsolicited": 2, "length": 1}
    assert a.answer(b"nope", 0, 0) is None and a.dropped == {"query-length": 1}


def test_unanswered_queries_time_out() -> None:
    b = FleetClock(2)
    b.track([1], fast=[1])
    assert len(b.due_queries(0)) == 1
    assert b.due_queries(100 * MS) == []  # not due yet
    b.due_queries(2000 * MS)
    assert b.dropped.get("timeout") == 1


# --- TIMESYNC with the vehicle -------------------------------------------------------------------------
def test_timesync_maps_vehicle_instants_onto_our_clock() -> None:
    """The vehicle's clock is its simulated time since boot; t2 = t3 = its tc1."""
    agent, vehicle = Clock(offset_ns=50 * MS), Clock(offset_ns=-(10**12) + 3 * 10**9)  # booted 3 s ago
    ts = TimesyncClient()
    rng = random.Random(3)
    t = 10**12
    for _ in range(20):
        t += 50 * MS
        ts1 = ts.due(agent.read(t))
        if ts1 is None:
            continue
        up, down = int(rng.uniform(0.05, 5) * MS), int(rng.uniform(0.05, 5) * MS)
        assert ts.on_reply(vehicle.read(t + up), ts1, agent.read(t + up + down))
    assert not ts.on_reply(123, 456, agent.read(t))  # not a request of ours
    now = agent.read(t + 10 * MS)
    est = ts.estimate(now)
    assert est.synced and ts.replies >= 3 and ts.dropped == 1
    # An ODOMETRY stamped 7 ms before now on the vehicle's clock is 7 ms old on ours, within the bound.
    measured = vehicle.read(t + 3 * MS)
    local = ts.to_local_ns(measured, now)
    assert local is not None and abs(local - agent.read(t + 3 * MS)) <= est.uncertainty_ns + 2


def test_timesync_is_not_synced_without_replies() -> None:
    ts = TimesyncClient()
    assert ts.due(0) == 0 and ts.due(1) is None and ts.to_local_ns(5, 10) is None


def _exchange(client: FleetClock, server: FleetClock, client_ns: int, server_ahead_ns: int) -> None:
    """One query of ``client`` to ``server`` (whose clock reads ``server_ahead_ns`` more) and its reply,
    1 ms each way."""
    for peer, q in client.due_queries(client_ns):
        assert peer == server.sysid
        t2 = client_ns + MS + server_ahead_ns
        reply = server.answer(q, t2, t2 + 100_000)
        assert reply is not None
        client.on_reply(reply, client_ns + 2 * MS + 100_000, key_sysid=server.sysid)


def test_the_reference_by_our_mission_is_followed_before_it_holds_the_mission_itself() -> None:
    lead_ahead = 40 * MS  # the lead's host clock against the follower's
    lead = FleetClock(1)  # no mission yet: follows no one, says it is not synced
    follower, other = FleetClock(2), FleetClock(3)
    for fc in (follower, other):
        fc.track([1], fast=[1])
    t = 10**12
    for _ in range(8):
        _exchange(follower, lead, t, lead_ahead)
        _exchange(other, lead, t, lead_ahead)
        follower.update(t, [1], reference=False, reference_id=1)
        other.update(t, [1], reference=False)  # a peer that is not the reference by its mission
        t += 300 * MS
    assert follower.synced and follower.parent == 1 and follower.stratum == 1
    assert abs(follower.fleet_offset_ns - lead_ahead) < MS
    assert not other.synced
    # The lead's mission arrives: it becomes the reference on the same clock, and nothing steps.
    before = follower.fleet_offset_ns
    lead.update(t, [], reference=True)
    _exchange(follower, lead, t, lead_ahead)
    follower.update(t, [1], reference=False, reference_id=1)
    assert follower.synced and abs(follower.fleet_offset_ns - before) < MS
    # A lead that follows someone else (its own clock disciplined, not yet synced again) is no reference.
    lead.reference, lead.synced, lead.stratum, lead.fleet_offset_ns = False, False, 2, 5 * MS
    third = FleetClock(4)
    third.track([1], fast=[1])
    for _ in range(8):
        _exchange(third, lead, t, lead_ahead)
        third.update(t, [1], reference=False, reference_id=1)
        t += 300 * MS
    assert not third.synced
