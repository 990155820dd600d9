"""A MAVLink forwarder: the fleet's one GCS port shared with more ground stations (``--forward``).

Vehicles send to one UDP port and only one process can bind it. The forwarder re-sends every datagram
it receives there, unchanged, to each extra listener (``udpout:HOST:PORT``, one ephemeral socket per
listener, like MAVProxy's ``--out``), and sends what a listener replies back to the vehicle(s) it is
for: by ``target_system`` to every address that sysid was heard from recently; messages without a
target (or target 0: heartbeats, broadcasts) to every vehicle. Sequence numbers pass unchanged, so a
listener's loss figures are the vehicles' own.

* ``heliform fleet up MISSION --forward udpout:127.0.0.1:14551`` runs it on the fleet port
  (:meth:`Forwarder.attach` taps the fleet's :class:`gcs.link.GcsLink`);
* ``heliform gcs forward --port 14550 --to udpout:127.0.0.1:14551 --to ...`` runs it standalone
  (:meth:`Forwarder.open` binds the port itself).

:class:`ForwardTable` is the pure part (who is where, who gets what); :class:`Forwarder` the sockets.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from heliform_core.mavframes import parse_datagram

from .link import DUPLICATE_WINDOW_S, Address, GcsLink

log = logging.getLogger("heliform.gcs.forward")


class ForwardUrlError(ValueError):
    """A ``--forward`` target that is not ``udpout:HOST:PORT``."""


def parse_target(url: str) -> Address:
    """``udpout:HOST:PORT`` (or ``udp://HOST:PORT`` / ``HOST:PORT``) -> (host, port)."""
    s = url.strip()
    for prefix in ("udpout://", "udpout:", "udp://", "udp:"):
        if s.startswith(prefix):
            s = s[len(prefix) :]
            break
    host, sep, port_s = s.rpartition(":")
    if ":" in host:  # another scheme (tcp:, udpin:, serial:...): rpartition would take it for the host
        scheme = host.split(":", 1)[0]
        raise ForwardUrlError(
            f"forward target {url!r}: {scheme!r} is not a target scheme; expected udpout:HOST:PORT "
            "(the forwarder sends UDP datagrams to it)"
        )
    if not sep or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
        raise ForwardUrlError(f"forward target {url!r}: expected udpout:HOST:PORT")
    return host, int(port_s)


def _header(data: bytes) -> tuple[int, int] | None:
    """(sysid, compid) of the first MAVLink 1/2 frame in ``data``, without decoding the payload."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[5], data[6]
    if len(data) >= 6 and data[0] == 0xFE:
        return data[3], data[4]
    return None


@dataclass
class ForwardTable:
    """Which address each vehicle sysid was last heard from (time passed in, monotonic seconds)."""

    heard: dict[int, dict[Address, float]] = field(default_factory=dict)

    def on_vehicle_datagram(self, data: bytes, addr: Address, now_s: float) -> None:
        h = _header(data)
        if h is not None:
            self.heard.setdefault(h[0], {})[addr] = now_s

    def addresses_for(self, target_system: int | None, now_s: float) -> list[Address]:
        """Where a listener's message for ``target_system`` (None/0: everyone) goes."""
        if target_system:
            seen = self.heard.get(target_system, {})
            recent = [a for a, t in seen.items() if now_s - t <= DUPLICATE_WINDOW_S]
            return recent or sorted(seen, key=lambda a: -seen[a])[:1]
        return sorted({a for seen in self.heard.values() for a, t in seen.items() if now_s - t <= 60.0})


def targets_of(msgs: Sequence[Any]) -> list[int | None]:
    """The target_system of each decoded message (None when it has no target)."""
    out: list[int | None] = []
    for m in msgs:
        out.append(int(m.target_system) if "target_system" in getattr(m, "fieldnames", ()) else None)
    return out


class _ListenerSide(asyncio.DatagramProtocol):
    """One ephemeral socket per listener: out goes the fleet's traffic, in come the listener's replies."""

    def __init__(self, fwd: Forwarder, target: Address) -> None:
        self.fwd = fwd
        self.target = target
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.transport: asyncio.DatagramTransport | None = None
        self.replies = 0

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def error_received(self, exc: Exception) -> None:  # nobody listening there (yet): keep going
        log.debug("forward target %s:%d: %s", *self.target, exc)

    def datagram_received(self, data: bytes, addr: Address) -> None:
        msgs, _bad = parse_datagram(self.parser, data)  # a listener's garbage never stops the forwarder
        if not msgs:
            return
        self.replies += 1
        self.fwd.to_vehicles(data, targets_of(msgs))


class _FleetPort(asyncio.DatagramProtocol):
    def __init__(self, fwd: Forwarder) -> None:
        self.fwd = fwd

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.fwd._vehicle_send = transport.sendto  # type: ignore[attr-defined]
        self.fwd._own_transport = transport

    def error_received(self, exc: Exception) -> None:
        log.debug("fleet port: %s", exc)

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.fwd.from_vehicle(data, addr)


class Forwarder:
    """Re-sends the fleet port's datagrams to ``targets`` and routes their replies back by sysid."""

    def __init__(self, targets: Sequence[Address], clock: Callable[[], float] | None = None) -> None:
        self.targets = list(targets)
        self.table = ForwardTable()
        self.sides: list[_ListenerSide] = []
        self.forwarded = 0
        self._clock = clock or (lambda: asyncio.get_running_loop().time())
        self._vehicle_send: Callable[[bytes, Address], None] | None = None
        self._own_transport: asyncio.BaseTransport | None = None
        self._link: GcsLink | None = None

    async def _open_sides(self) -> None:
        for t in self.targets:
            await self._open_side(t)

    async def _open_side(self, t: Address) -> None:
        bind = "127.0.0.1" if t[0] in ("127.0.0.1", "localhost") else "0.0.0.0"
        loop = asyncio.get_running_loop()
        _tr, side = await loop.create_datagram_endpoint(lambda: _ListenerSide(self, t), local_addr=(bind, 0))
        self.sides.append(side)

    async def add_target(self, target: Address) -> None:
        """Start forwarding to one more listener."""
        self.targets.append(target)
        await self._open_side(target)

    @classmethod
    async def attach(cls, link: GcsLink, targets: Sequence[Address]) -> Forwarder:
        """Forward what ``link`` (the fleet's own GCS link) receives; replies leave from its socket."""
        fwd = cls(targets)
        await fwd._open_sides()
        assert link.transport is not None
        fwd._vehicle_send = link.sendto  # (what a forwarded tool sends goes into the fleet's .tlog too)
        fwd._link = link
        link.raw_listeners.append(fwd.from_vehicle)
        return fwd

    @classmethod
    async def open(cls, host: str, port: int, targets: Sequence[Address]) -> Forwarder:
        """A standalone forwarder that binds the fleet port ``host:port`` itself."""
        fwd = cls(targets)
        await fwd._open_sides()
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: _FleetPort(fwd), local_addr=(host, port))
        return fwd

    @property
    def port(self) -> int | None:
        """The fleet port (standalone forwarder)."""
        if self._own_transport is None:
            return None
        return int(self._own_transport.get_extra_info("sockname")[1])

    def from_vehicle(self, data: bytes, addr: Address) -> None:
        self.table.on_vehicle_datagram(data, addr, self._clock())
        for side in self.sides:
            if side.transport is not None:
                side.transport.sendto(data, side.target)
        self.forwarded += 1

    def to_vehicles(self, data: bytes, targets: Sequence[int | None]) -> None:
        if self._vehicle_send is None:
            return
        now = self._clock()
        dests: set[Address] = set()
        for t in targets:
            dests.update(self.table.addresses_for(t, now))
        for d in dests:
            self._vehicle_send(data, d)

    def close(self) -> None:
        if self._link is not None:
            with contextlib.suppress(ValueError):
                self._link.raw_listeners.remove(self.from_vehicle)
        for side in self.sides:
            if side.transport is not None:
                side.transport.close()
        if self._own_transport is not None:
            self._own_transport.close()


async def run_forwarder(host: str, port: int, targets: Sequence[Address], stop: asyncio.Event) -> Forwarder:
    """Run a standalone forwarder until ``stop`` is set."""
    fwd = await Forwarder.open(host, port, targets)
    log.info("forwarding %s:%d to %s", host, fwd.port or port, ", ".join(f"{h}:{p}" for h, p in fwd.targets))
    try:
        await stop.wait()
    finally:
        fwd.close()
    return fwd
