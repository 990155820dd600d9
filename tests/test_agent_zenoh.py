"""Real Zenoh sessions: peers on loopback, clients of `heliform router`, liveliness, bad records counted."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator

import pytest

from agent.zenoh_link import NeighbourLink, ZenohConfig
from heliform_core.neighbour import NeighbourState, NeighbourTable, encode


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


def _rec(sysid: int, seq: int) -> bytes:
    return encode(NeighbourState(sysid, seq, time.time_ns(), tuple(float(i) for i in range(18))))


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
        payload, rx_ns = b.inbox.popleft()
        table.receive(payload, rx_ns)
    assert table.get(1) is not None and table.accepted >= 1
    _wait(lambda: (1, True) in b.liveliness, 5.0, "liveliness of 1")


def test_forged_and_garbled_payloads_are_counted_not_used(peers: tuple[NeighbourLink, NeighbourLink]) -> None:
    a, b = peers
    _exchange(a, b)
    b.inbox.clear()
    a._pub.put(b"\x00garbage")  # noqa: SLF001 - what a broken publisher on the same key would send
    _wait(lambda: len(b.inbox) > 0, 5.0, "the garbage payload")
    table = NeighbourTable()
    garbage_seen = False
    while b.inbox:
        payload, rx_ns = b.inbox.popleft()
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
