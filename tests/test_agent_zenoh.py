"""Real Zenoh sessions: peers on loopback, clients of `heliform router`, liveliness, bad records counted."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator

import pytest
import zenoh
from conftest import free_port as _port
from conftest import neighbour_record as _rec
from conftest import wait_until as _wait

from agent.streams import StreamWatch
from agent.zenoh_link import SLOW_EVERY, NeighbourLink, ZenohConfig
from gcs.procstop import stop_process
from heliform_core.neighbour import NeighbourState, NeighbourTable, decode, encode, stamp_of


def _exchange(a: NeighbourLink, b: NeighbourLink) -> None:
    """a publishes until b has received one of its records."""
    seq = 0

    def got() -> bool:
        nonlocal seq
        seq += 1
        a.publish(_rec(a.sysid, seq))
        return len(b.inbox) > 0

    _wait(got, 10.0, f"a record from {a.sysid} at {b.sysid}")


@pytest.fixture
def peers() -> Iterator[tuple[NeighbourLink, NeighbourLink]]:
    pa, pb = _port(), _port()
    a = NeighbourLink(ZenohConfig("peer", (f"tcp/127.0.0.1:{pa}",), (f"tcp/127.0.0.1:{pb}",)), "t", 1, [])
    try:
        b = NeighbourLink(
            ZenohConfig("peer", (f"tcp/127.0.0.1:{pb}",), (f"tcp/127.0.0.1:{pa}",)), "t", 2, [1]
        )
    except Exception:
        a.close()
        raise
    try:
        yield a, b
    finally:
        b.close()
        a.close()


def test_peers_exchange_records_and_see_liveliness(peers: tuple[NeighbourLink, NeighbourLink]) -> None:
    a, b = peers
    _exchange(a, b)
    table = NeighbourTable()
    while b.inbox:
        payload, rx_ns, key_sysid = b.inbox.popleft()
        table.receive(payload, rx_ns, expect_sysid=key_sysid)
    assert table.get(1) is not None and table.accepted >= 1
    _wait(lambda: (1, True) in b.liveliness, 5.0, "liveliness of 1")


_PUT_LAG_NS = 263_000


class _Bursts:
    """Publishes helicopter 1's records from ``pub``, SLOW_EVERY per poll, and collects the sequence
    numbers ``drain`` reads on the other side."""

    def __init__(self, pub: NeighbourLink, drain: Callable[[], list[int]]) -> None:
        self.pub, self.drain = pub, drain
        self.seq = 0
        self.seqs: list[int] = []

    def until(self, n: int, also: Callable[[], bool] = lambda: True) -> Callable[[], bool]:
        """A condition for ``_wait``: one burst, then whether ``n`` records (and ``also``) are in."""

        def cond() -> bool:
            for _ in range(SLOW_EVERY):
                self.seq += 1
                # (as the agent does: the slow copy, and only it, says how long after its stamp it left)
                self.pub.publish(_rec(1, self.seq), _PUT_LAG_NS if self.pub.slow_due else 0)
            self.seqs += self.drain()
            return len(self.seqs) >= n and also()

        return cond


def test_a_peer_that_connects_before_its_peer_listens_links_once_it_does() -> None:
    """Fleets link each pair one way (the higher sysid connects, gcs.agents.zenoh_connects), so the
    connector must keep trying an endpoint that is not up yet: with Zenoh's connect timeout 0 it never
    tried again. b starts first and connects to a's endpoint (its open returns after that first attempt
    has failed); a comes up later, listening only."""
    pa, pb = _port(), _port()
    b = NeighbourLink(ZenohConfig("peer", (f"tcp/127.0.0.1:{pb}",), (f"tcp/127.0.0.1:{pa}",)), "t", 2, [1])
    a = None
    try:
        a = NeighbourLink(ZenohConfig("peer", (f"tcp/127.0.0.1:{pa}",)), "t", 1, [])
        _exchange(a, b)
    finally:
        b.close()
        if a is not None:
            a.close()


def test_a_watched_ancestor_is_heard_on_the_slow_stream_until_it_is_followed(
    peers: tuple[NeighbourLink, NeighbourLink],
) -> None:
    a, b = peers
    b.follow([], watched=[1])
    assert b.following == (set(), {1})

    def from_inbox() -> list[int]:
        seqs = []
        while b.inbox:
            payload, rx_ns, key_sysid = b.inbox.popleft()
            rec = NeighbourTable().receive(payload, rx_ns, expect_sysid=key_sysid)
            assert rec is not None and key_sysid == 1
            seqs.append(rec.seq)
        return seqs

    burst = _Bursts(a, from_inbox)
    _wait(burst.until(5), 10.0, "five records on the slow stream")
    assert all(s % SLOW_EVERY == 0 for s in burst.seqs)  # only every SLOW_EVERY-th record
    b.follow([1], watched=[1])  # followed now: the full stream (and no slow duplicate)
    assert b.following == ({1}, set())
    burst.seqs.clear()
    _wait(burst.until(3 * SLOW_EVERY), 10.0, "the full stream")
    tail = burst.seqs[-2 * SLOW_EVERY :]
    assert tail == list(range(tail[0], tail[0] + len(tail)))  # every record, once


def test_status_is_heard_from_the_watched_members_only() -> None:
    pb = _port()
    b = NeighbourLink(ZenohConfig("peer", (f"tcp/127.0.0.1:{pb}",)), "t", 2, [])
    links = [b]
    try:
        for sysid in (1, 3):
            links.append(NeighbourLink(ZenohConfig("peer", (), (f"tcp/127.0.0.1:{pb}",)), "t", sysid, []))
        a, c = links[1], links[2]
        assert b.status_watched is None  # the whole fleet, at first

        def heard(sysid: int, link: NeighbourLink) -> Callable[[], bool]:
            def cond() -> bool:
                link.publish_status({"sysid": sysid})
                return any(key.split("/")[2] == str(sysid) for key, _raw in b.status_inbox)

            return cond

        _wait(heard(1, a), 10.0, "a's status")
        _wait(heard(3, c), 10.0, "c's status")
        b.watch_status([3, 2])  # c, not a (and b itself, which is never watched)
        assert b.status_watched == {3}
        b.status_inbox.clear()
        # a and c publish alike; once c has been heard ten times, a would have been too. Only what they
        # publish after the switch counts: a status of a's published before it may still be on its way
        # into the inbox (Zenoh's receiving thread) when the inbox is cleared.
        n = 0

        def after_switch(sysid: str) -> list[str]:
            return [
                key
                for key, raw in list(b.status_inbox)
                if key.split("/")[2] == sysid and json.loads(raw).get("after_switch")
            ]

        def c_heard_ten_times() -> bool:
            nonlocal n
            a.publish_status({"sysid": 1, "after_switch": True})
            c.publish_status({"sysid": 3, "after_switch": True})
            n = len(after_switch("3"))
            return n >= 10

        _wait(c_heard_ten_times, 10.0, "c's status ten times")
        assert not after_switch("1")
        b.watch_status([1])
        _wait(heard(1, a), 10.0, "a's status once watched by name")
    finally:
        for link in reversed(links):
            link.close()


def test_forged_and_garbled_payloads_are_counted_not_used(peers: tuple[NeighbourLink, NeighbourLink]) -> None:
    a, b = peers
    _exchange(a, b)
    b.inbox.clear()
    a._pub.put(b"\x00garbage")  # noqa: SLF001 - what a broken publisher on the same key would send
    _wait(lambda: len(b.inbox) > 0, 5.0, "the garbage payload")
    table = NeighbourTable()
    garbage_seen = False
    while b.inbox:
        payload, rx_ns, _key = b.inbox.popleft()
        rec = table.receive(payload, rx_ns)
        garbage_seen |= payload == b"\x00garbage"
        assert rec is None or payload != b"\x00garbage"
    assert garbage_seen and table.dropped == {"length": 1}


def test_clients_of_heliform_router() -> None:
    port = _port()
    router = subprocess.Popen(
        [sys.executable, "-m", "heliform", "router", "--listen", f"tcp/127.0.0.1:{port}"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    links: list[NeighbourLink] = []
    try:
        cfg = ZenohConfig("client", (), (f"tcp/127.0.0.1:{port}",))
        deadline = time.monotonic() + 30
        while True:  # the router needs a moment to listen
            try:
                links.append(NeighbourLink(cfg, "r", 1, []))
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        links.append(NeighbourLink(cfg, "r", 2, [1]))
        _exchange(links[0], links[1])
        _wait(lambda: (1, True) in links[1].liveliness, 5.0, "liveliness through the router")
        first = links.pop(0)
        first.close()
        _wait(lambda: (1, False) in links[0].liveliness, 10.0, "liveliness loss of a closed client")
    finally:
        for link in links:
            link.close()
        router.terminate()
        try:
            router.wait(timeout=10)
        except subprocess.TimeoutExpired:
            router.kill()
            router.wait()


def _auth_link(tmp_path, sysid: int, listen: int, connect: int | None, creds: str | None, leaders=()):
    auth = None
    if creds is not None:
        f = tmp_path / f"creds-{sysid}.txt"
        # own credentials first, then every member the session accepts
        f.write_text(creds + "\nfleet-a:pw-a\nfleet-b:pw-b\n")
        auth = str(f)
    cfg = ZenohConfig(
        "peer", (f"tcp/127.0.0.1:{listen}",), (f"tcp/127.0.0.1:{connect}",) if connect else (), auth_file=auth
    )
    return NeighbourLink(cfg, "sec", sysid, list(leaders))


def test_only_fleet_members_reach_an_authenticated_agent(tmp_path) -> None:
    pa, pb, pc, pd = _port(), _port(), _port(), _port()
    links = []
    try:
        follower = _auth_link(tmp_path, 2, pa, None, "fleet-a:pw-a", leaders=[1])
        links.append(follower)
        member = _auth_link(tmp_path, 1, pb, pa, "fleet-b:pw-b")
        links.append(member)
        outsider = _auth_link(tmp_path, 1, pc, pa, None)  # no credentials at all
        links.append(outsider)
        wrong = _auth_link(tmp_path, 1, pd, pa, "fleet-b:guess")  # a member's name, a wrong password
        links.append(wrong)
        table = NeighbourTable()
        forged = encode(NeighbourState(1, 10**6, time.time_ns(), (9.0,) * 18))
        deadline = time.monotonic() + 10
        seq = 0
        while table.get(1) is None:
            assert time.monotonic() < deadline, "the member's record never arrived"
            seq += 1
            outsider.publish(forged)
            wrong.publish(forged)
            member.publish(_rec(1, seq))
            time.sleep(0.02)
            while follower.inbox:
                payload, rx_ns, key_sysid = follower.inbox.popleft()
                table.receive(payload, rx_ns, expect_sysid=key_sysid)
        # Keep going a while: nothing forged may ever arrive (bounded loop, 50 rounds).
        for _ in range(50):
            outsider.publish(forged)
            wrong.publish(forged)
            time.sleep(0.01)
        while follower.inbox:
            payload, rx_ns, key_sysid = follower.inbox.popleft()
            table.receive(payload, rx_ns, expect_sysid=key_sysid)
        assert table.get(1) is not None and table.get(1).state[0] == 0.0  # the member's, never 9.0
    finally:
        for link in links:
            link.close()


def test_a_member_claiming_another_sysid_is_dropped() -> None:
    table = NeighbourTable()
    assert table.receive(_rec(3, 1), time.time_ns(), expect_sysid=1) is None
    assert table.dropped == {"sysid-mismatch": 1} and table.get(3) is None


class _Routers:
    """``heliform router`` processes on loopback, each started listening; all stopped at the end."""

    def __init__(self) -> None:
        self.procs: dict[int, subprocess.Popen[bytes]] = {}

    def start(self, connect: tuple[int, ...] = ()) -> int:
        port = _port()
        args = [sys.executable, "-m", "heliform", "router", "--listen", f"tcp/127.0.0.1:{port}"]
        for c in connect:
            args += ["--connect", f"tcp/127.0.0.1:{c}"]
        self.procs[port] = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        _wait(lambda: _listening(port), 30.0, f"router on port {port}")
        return port

    def stop(self, port: int) -> None:
        stop_process(self.procs.pop(port), signal.SIGTERM, 10.0)

    def close(self) -> None:
        for port in list(self.procs):
            self.stop(port)


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.mark.parametrize(
    "layout", ["peers-of-one-router", "gossip-peers-of-one-router", "clients-of-two-routers"]
)
def test_a_lost_router_does_not_stop_the_neighbour_traffic(layout: str) -> None:
    """Peers that joined through a router and link to each other directly (given their mesh's endpoints,
    or learning them by the router's gossip), and clients of two joined routers that move to the other:
    the router's loss stops no leader's records. (With both sides of a gossip-learnt pair connecting, a
    pair sometimes never linked: 3 of 50 runs lost a follower's records; agent.zenoh_link now has only
    the greater Zenoh id connect.)"""
    routers = _Routers()
    links: list[NeighbourLink] = []
    try:
        first = routers.start()
        if layout.endswith("peers-of-one-router"):
            cfgs = [ZenohConfig("peer", (f"tcp/127.0.0.1:{_port()}",), (f"tcp/127.0.0.1:{first}",))] * 3
            doomed = first
        else:
            second = routers.start(connect=(first,))
            both = (f"tcp/127.0.0.1:{first}", f"tcp/127.0.0.1:{second}")
            cfgs = [ZenohConfig("client", (), both), ZenohConfig("client", (), both[::-1])] * 2
            doomed = first
        listen: list[str] = []
        for sysid, leaders in ((1, []), (2, [1]), (3, [2])):
            cfg = cfgs[sysid - 1]
            if cfg.mode == "peer":  # each listens on its own port, connects to the router (and its mesh)
                listen.append(f"tcp/127.0.0.1:{_port()}")
                mesh = () if layout.startswith("gossip") else tuple(listen[:-1])
                cfg = ZenohConfig("peer", (listen[-1],), (*cfg.connect, *mesh))
            links.append(NeighbourLink(cfg, "rl", sysid, leaders))
        _exchange(links[0], links[1])
        _exchange(links[1], links[2])
        routers.stop(doomed)
        for link in links[1:]:
            link.inbox.clear()
        seq = 1000

        def both_followers_hear() -> bool:
            nonlocal seq
            seq += 1
            for link in links:
                link.publish(_rec(link.sysid, seq))
            return len(links[1].inbox) > 20 and len(links[2].inbox) > 20

        _wait(both_followers_hear, 10.0, "records after the router was lost")
        if layout.endswith("peers-of-one-router"):  # direct links: nobody even looked gone
            for link in links:
                assert not [ev for ev in link.liveliness if not ev[1]], (link.sysid, list(link.liveliness))
        else:  # a client's tokens go with its router and come back through the other one
            # (followers judge leaders by their records' age, so this blip moves nobody)
            def everyone_alive_again() -> bool:
                for link in links:
                    last = dict(link.liveliness)  # the newest event per sysid
                    if last != {1: True, 2: True, 3: True}:
                        return False
                return True

            _wait(everyone_alive_again, 10.0, "liveliness back through the other router")
    finally:
        for link in links:
            link.close()
        routers.close()


@pytest.fixture
def ring_peers() -> Iterator[tuple[NeighbourLink, NeighbourLink]]:
    """Helicopter 1 and its follower 2, which reads 1's full-rate stream from a ring (as agents do)."""
    pa, pb = _port(), _port()
    a = NeighbourLink(ZenohConfig("peer", (f"tcp/127.0.0.1:{pa}",), (f"tcp/127.0.0.1:{pb}",)), "t", 1, [])
    b = None
    try:
        b = NeighbourLink(
            ZenohConfig("peer", (f"tcp/127.0.0.1:{pb}",), (f"tcp/127.0.0.1:{pa}",)), "t", 2, [1], rings=True
        )
        yield a, b
    finally:
        if b is not None:
            b.close()
        a.close()


def test_ring_streams_give_every_record_in_order_and_probes_their_slow_copies(
    ring_peers: tuple[NeighbourLink, NeighbourLink],
) -> None:
    a, b = ring_peers
    assert set(b.rings) == {1} and b.following == ({1}, set())
    ring, table = b.rings[1], NeighbourTable()

    def from_ring() -> list[int]:
        seqs = []
        while (sample := ring.try_recv()) is not None:  # what the agent's loop does per tick
            rec = table.receive(sample.payload.to_bytes(), time.time_ns(), expect_sysid=1)
            assert rec is not None
            seqs.append(rec.seq)
        return seqs

    burst = _Bursts(a, from_ring)
    _wait(burst.until(3 * SLOW_EVERY, lambda: len(b.probes) >= 2), 10.0, "the full stream through the ring")
    assert not b.inbox  # no callback for the full-rate stream
    tail = burst.seqs[-2 * SLOW_EVERY :]
    assert tail == list(range(tail[0], tail[0] + len(tail)))  # every record, once, in order
    payload, rx_ns = b.probes.popleft()
    probe = decode(payload)
    assert probe.seq % SLOW_EVERY == 0 and rx_ns >= probe.stamp_ns  # a stamped slow copy
    assert stamp_of(payload) == (1, probe.stamp_ns, _PUT_LAG_NS) and stamp_of(b"HF") is None
    b.follow([], watched=[1])  # no longer followed: the ring and its probe go, the slow stream stays
    assert not b.rings and b.following == (set(), {1})


def test_a_full_rate_subscription_that_receives_nothing_is_found_and_declared_again(
    ring_peers: tuple[NeighbourLink, NeighbourLink],
) -> None:
    """The follower's ring subscription is swapped for one that hears nothing (as seen once in a SITL
    fleet: a follower never heard its leader's full-rate stream while the slow copies arrived); the
    watch names the leader and ``refresh`` brings the records back through ``rings``."""
    a, b = ring_peers
    table, watch = NeighbourTable(), StreamWatch(silent_after_s=0.3)
    watch.following(b.rings, time.time_ns())
    real = b.rings[1]
    b.rings[1] = b._subs[(1, False)] = b.session.declare_subscriber(
        "t-nothing/here", zenoh.handlers.RingChannel(8)
    )
    real.undeclare()
    named: list[int] = []

    def drain() -> list[int]:  # the agent loop's ring read and probe handling, with the watch
        now = time.time_ns()
        seqs = []
        while (sample := b.rings[1].try_recv()) is not None:
            rec = table.receive(sample.payload.to_bytes(), now, expect_sysid=1)
            if rec is not None:
                seqs.append(rec.seq)
        while b.probes:
            watch.probed(1, b.probes.popleft()[1])
        for lead in watch.due(now, table.arrived_at_ns):
            named.append(lead)
            b.refresh(lead)
        return seqs

    burst = _Bursts(a, drain)
    _wait(burst.until(2 * SLOW_EVERY), 10.0, "records through the refreshed subscription")
    assert named == [1] and table.accepted_from == {1: len(burst.seqs)}
    assert set(b.rings) == {1} and b.following == ({1}, set())


def test_a_client_waits_for_its_router_and_gives_up_naming_it() -> None:
    # Zenoh will not open a client session without a router; open_session tries again until one is up,
    # so an agent in client mode may start before its router (as peers start in any order).
    import threading

    from agent.zenoh_link import open_session

    port = _port()
    cfg = ZenohConfig("client", connect=(f"tcp/127.0.0.1:{port}",))
    t0 = time.monotonic()
    with pytest.raises(OSError, match=rf"a client of tcp/127.0.0.1:{port}"):
        open_session(cfg, wait_s=0.6)
    assert time.monotonic() - t0 < 5.0
    router_cfg = ZenohConfig("router", listen=(f"tcp/127.0.0.1:{port}",))
    routers: list[zenoh.Session] = []
    starter = threading.Timer(1.0, lambda: routers.append(zenoh.open(router_cfg.build())))
    starter.start()
    try:
        session = open_session(cfg, wait_s=30.0)
        try:
            assert routers and time.monotonic() - t0 >= 1.0  # it waited for the router
            assert any(True for _ in session.info.routers_zid())
        finally:
            session.close()
    finally:
        starter.cancel()
        starter.join()
        for r in routers:
            r.close()
