"""Ports for listeners that bind them later (an agent's Zenoh endpoint, a MAVSDK listener): outside the
kernel's ephemeral range.

A port the OS hands out for ``bind(0)`` comes from the ephemeral range (Linux:
``/proc/sys/net/ipv4/ip_local_port_range``, 32768-60999 here), the same range every outgoing TCP
connection and every unbound UDP send takes its local port from. Chosen that way and released, it stayed
free only until the next connection took it: a 32-helicopter fleet's agents open hundreds of Zenoh links
while later waves of agents are still to bind their chosen endpoints, and one agent of 32 failed to start
with "Address already in use" (``heliform fleet bench``, session 20). A port outside that range is never
taken by a connection; it is checked free by binding it, and not handed out twice by this process.

Several processes that choose ports side by side (a test runner's workers, each starting fleets) can
each be given their own share of the pool: ``HF_PORT_SHARD=i/n`` (``0 <= i < n``) keeps to the ports
``p`` with ``p % n == i``, so that no two of them ever hand out the same port. Processes a sharded one
starts inherit the variable, and with it the share.
"""

from __future__ import annotations

import os
import random
import socket
from pathlib import Path

#: Linux's default ephemeral range, if the running kernel's cannot be read.
DEFAULT_EPHEMERAL = (32768, 60999)
#: The lowest port handed out (below: well-known and registered services more often bound).
LOWEST_PORT = 20000
_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
#: The environment variable naming this process's share of the pool, ``i/n``.
SHARD_ENV = "HF_PORT_SHARD"
_handed_out: set[int] = set()


def ephemeral_range(path: Path = _RANGE_FILE) -> tuple[int, int]:
    """The kernel's ephemeral port range (first, last), or :data:`DEFAULT_EPHEMERAL`."""
    try:
        lo, hi = (int(v) for v in path.read_text().split())
    except (OSError, ValueError):
        return DEFAULT_EPHEMERAL
    return (lo, hi) if 0 < lo <= hi <= 65535 else DEFAULT_EPHEMERAL


def port_shard(spec: str | None) -> tuple[int, int]:
    """``(i, n)`` of a :data:`SHARD_ENV` value ``"i/n"``; ``(0, 1)`` (the whole pool) when unset or empty.

    Raises ValueError naming the variable and the value for anything else, so that a mistyped shard
    is not silently the whole pool (and a collision again)."""
    if not spec:
        return 0, 1
    try:
        i_text, n_text = spec.split("/")
        i, n = int(i_text), int(n_text)
    except ValueError:
        i, n = -1, 0
    if not 0 <= i < n:
        raise ValueError(f"{SHARD_ENV}={spec!r}: expected i/n with 0 <= i < n, e.g. 0/2")
    return i, n


def candidate_ports(ephemeral: tuple[int, int], shard: tuple[int, int] = (0, 1)) -> list[int]:
    """Ports at or above :data:`LOWEST_PORT` outside ``ephemeral``, in the share ``shard`` = (i, n)."""
    lo, hi = ephemeral
    i, n = shard
    return [p for p in range(LOWEST_PORT, 65536) if not lo <= p <= hi and p % n == i]


def free_port(
    kind: int = socket.SOCK_STREAM,
    host: str = "127.0.0.1",
    rng: random.Random | None = None,
    tries: int = 200,
) -> int:
    """A ``kind`` (TCP or UDP) port on ``host``, free now, outside the ephemeral range, in this process's
    share (:data:`SHARD_ENV`) and not handed out before by this process; if none is found in ``tries``
    draws, one the OS picks (``bind(0)``)."""
    pick = rng or random.SystemRandom()
    pool = candidate_ports(ephemeral_range(), port_shard(os.environ.get(SHARD_ENV)))
    for _ in range(tries if pool else 0):
        port = pool[pick.randrange(len(pool))]
        if port in _handed_out:
            continue
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind((host, port))
            except OSError:
                continue
        _handed_out.add(port)
        return port
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])
