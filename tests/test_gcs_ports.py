"""Ports for listeners that bind later (gcs.ports): outside the kernel's ephemeral range, so that no
outgoing connection takes one between its choice and its bind; free when handed out; never twice."""

from __future__ import annotations

import os
import random
import socket
from pathlib import Path

import pytest

from gcs.ports import (
    DEFAULT_EPHEMERAL,
    LOWEST_PORT,
    SHARD_ENV,
    candidate_ports,
    ephemeral_range,
    free_port,
    port_shard,
)


def test_ports_are_free_outside_the_ephemeral_range_and_never_handed_out_twice() -> None:
    lo, hi = ephemeral_range()
    for kind in (socket.SOCK_STREAM, socket.SOCK_DGRAM):
        ports = [free_port(kind, rng=random.Random(7)) for _ in range(50)]
        assert len(set(ports)) == 50  # the same seed each time: drawn again, refused as handed out
        assert all(LOWEST_PORT <= p <= 65535 and not lo <= p <= hi for p in ports)
        with socket.socket(socket.AF_INET, kind) as s:
            s.bind(("127.0.0.1", ports[-1]))  # free when handed out


def test_a_port_in_use_is_not_handed_out() -> None:
    with socket.socket() as busy:
        port = free_port(rng=random.Random(3))
        busy.bind(("127.0.0.1", port))
        busy.listen()

        # Every draw of a generator that keeps drawing the busy one is refused: the OS's pick, then.
        class Stuck(random.Random):
            def randrange(self, n: int) -> int:  # type: ignore[override]
                return candidate_ports(ephemeral_range(), port_shard(os.environ.get(SHARD_ENV))).index(port)

        assert free_port(rng=Stuck(), tries=5) != port


def test_the_kernels_range_is_read_and_a_bad_file_falls_back(tmp_path: Path) -> None:
    f = tmp_path / "range"
    f.write_text("40000\t50000\n")
    assert ephemeral_range(f) == (40000, 50000)
    for bad in ("", "x y", "50000 40000", "0 70000"):
        f.write_text(bad)
        assert ephemeral_range(f) == DEFAULT_EPHEMERAL
    assert ephemeral_range(tmp_path / "missing") == DEFAULT_EPHEMERAL
    pool = candidate_ports((32768, 60999))
    assert pool[0] == LOWEST_PORT and 32767 in pool and 32768 not in pool and 61000 in pool


def test_a_shard_keeps_to_its_share_and_shards_never_meet(monkeypatch: pytest.MonkeyPatch) -> None:
    picked: dict[int, set[int]] = {}
    for i in range(3):
        monkeypatch.setenv(SHARD_ENV, f"{i}/3")
        picked[i] = {free_port(rng=random.Random(11)) for _ in range(40)}
        assert all(p % 3 == i for p in picked[i])
    assert not (picked[0] & picked[1]) and not (picked[1] & picked[2]) and not (picked[0] & picked[2])
    assert port_shard(None) == port_shard("") == (0, 1)
    for bad in ("2/2", "-1/2", "1", "a/b", "1/0", "0/2/3"):
        with pytest.raises(ValueError, match=SHARD_ENV):
            port_shard(bad)
    monkeypatch.setenv(SHARD_ENV, "3/2")
    with pytest.raises(ValueError, match="3/2"):
        free_port()
