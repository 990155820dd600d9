"""Zenoh transport for neighbour states (the only module of the agent that touches Zenoh).

Key space (``<fleet>`` a name, ``<sysid>`` the MAVLink system id in decimal):

* ``heliform/<fleet>/<sysid>/state``  — neighbour-state records (binary, :mod:`heliform_core.neighbour`)
* ``heliform/<fleet>/<sysid>/alive``  — liveliness token while the agent runs
* ``heliform/<fleet>/<sysid>/status`` — JSON status at ~2 Hz (mode, formation, errors, loop figures)

Defaults are the embedded set-up: peer mode, multicast scouting off, explicit endpoints only.
Subscriber callbacks run on Zenoh's threads: they only append bytes to a deque the loop drains.
"""

from __future__ import annotations

import json
import time
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh


@dataclass(frozen=True)
class ZenohConfig:
    mode: str = "peer"
    """"peer" (default) or "client" (of a router, e.g. ``heliform router``)."""
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    lease_ms: int = 1000
    """Link lease: a frozen peer's liveliness token disappears after about this long."""
    auth_file: str | None = None
    """Fleet credentials (Zenoh user/password authentication): lines ``user:password``; the first is this
    member's own, all of them are the members it accepts. Sessions without them are refused."""

    def build(self) -> zenoh.Config:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"zenoh mode must be peer, client or router, got {self.mode!r}")
        c = zenoh.Config()
        c.insert_json5("mode", json.dumps(self.mode))
        c.insert_json5("scouting/multicast/enabled", "false")
        if self.listen:
            c.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            c.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.mode != "client":
            # Peers start in any order: never block or fail on a peer that is not up yet.
            c.insert_json5("connect/exit_on_failure", "false")
            c.insert_json5("connect/timeout_ms", "0")
        c.insert_json5("transport/link/tx/lease", str(self.lease_ms))
        if self.auth_file is not None:
            user, password = read_credentials(self.auth_file)
            c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
            c.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(self.auth_file)))
        return c


def read_credentials(path: str) -> tuple[str, str]:
    """This member's ``user:password`` (the first non-empty line of the fleet credentials file)."""
    try:
        lines = [ln.strip() for ln in Path(path).read_text(encoding="utf-8").splitlines() if ln.strip()]
    except OSError as exc:
        raise ValueError(f"zenoh credentials file {path}: {exc}") from None
    if not lines or ":" not in lines[0]:
        raise ValueError(f"zenoh credentials file {path}: expected lines 'user:password'")
    user, _, password = lines[0].partition(":")
    return user, password


def state_key(fleet: str, sysid: int) -> str:
    return f"heliform/{fleet}/{sysid}/state"


def alive_key(fleet: str, sysid: int) -> str:
    return f"heliform/{fleet}/{sysid}/alive"


def status_key(fleet: str, sysid: int) -> str:
    return f"heliform/{fleet}/{sysid}/status"


class NeighbourLink:
    """Publishes this helicopter's records and collects its leaders' (newest-first is the table's job)."""

    def __init__(self, cfg: ZenohConfig, fleet: str, sysid: int, leaders: Sequence[int]) -> None:
        self.fleet = fleet
        self.sysid = sysid
        self.inbox: deque[tuple[bytes, int, int]] = deque(maxlen=1024)
        """(payload, fleet-clock receive time [ns], sysid in the key) triples, stamped on arrival."""
        self.liveliness: deque[tuple[int, bool]] = deque(maxlen=1024)
        self.session = zenoh.open(cfg.build())
        self._pub = self.session.declare_publisher(state_key(fleet, sysid))
        self._status = self.session.declare_publisher(status_key(fleet, sysid))
        self._token = self.session.liveliness().declare_token(alive_key(fleet, sysid))
        self._subs: list[Any] = []
        self.follow(leaders)
        self.status_inbox: deque[tuple[str, bytes]] = deque(maxlen=256)
        self._status_sub = self.session.declare_subscriber(f"heliform/{fleet}/*/status", self._on_status)
        self._live_sub = self.session.liveliness().declare_subscriber(
            f"heliform/{fleet}/*/alive", self._on_alive, history=True
        )

    def follow(self, leaders: Sequence[int]) -> None:
        """Subscribe to exactly these leaders' state keys."""
        for s in self._subs:
            s.undeclare()
        self._subs = [
            self.session.declare_subscriber(state_key(self.fleet, lead), self._on_state)
            for lead in sorted(set(leaders))
        ]

    def _on_state(self, sample: Any) -> None:
        try:
            sysid = int(str(sample.key_expr).split("/")[2])
        except (IndexError, ValueError):
            sysid = -1
        self.inbox.append((bytes(sample.payload.to_bytes()), time.time_ns(), sysid))

    def _on_status(self, sample: Any) -> None:
        self.status_inbox.append((str(sample.key_expr), bytes(sample.payload.to_bytes())))

    def _on_alive(self, sample: Any) -> None:
        try:
            sysid = int(str(sample.key_expr).split("/")[2])
        except (IndexError, ValueError):
            return
        self.liveliness.append((sysid, str(sample.kind).endswith("PUT")))

    def publish(self, payload: bytes) -> None:
        self._pub.put(payload)

    def publish_status(self, doc: dict[str, Any]) -> None:
        self._status.put(json.dumps(doc).encode())

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._live_sub.undeclare()
        self._status_sub.undeclare()
        self._token.undeclare()
        self._pub.undeclare()
        self._status.undeclare()
        self.session.close()
