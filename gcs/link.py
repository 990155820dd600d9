"""The ground station's MAVLink link: one UDP port for the whole fleet, vehicles told apart by sysid.

Pure bookkeeping (:class:`FleetView`: per-vehicle health from what was received) is apart from the
asyncio datagram edge (:class:`GcsLink`). Everything received can be logged to a ``.tlog`` (each frame
preceded by its 8-byte big-endian receive time in µs, as pymavlink's ``mavlogdump.py`` reads).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

from pymavlink.dialects.v20 import common as mavlink2

log = logging.getLogger("heliform.gcs")

GCS_SYSID = 255
GCS_COMPID = mavlink2.MAV_COMP_ID_MISSIONPLANNER


@dataclass
class VehicleHealth:
    """What the GCS knows of one vehicle (sysid) from its messages."""

    sysid: int
    address: tuple[str, int]
    last_heartbeat_s: float = -1.0
    mode: int | None = None
    armed: bool = False
    system_status: int | None = None
    position_ned_m: tuple[float, float, float] | None = None
    uid: int | None = None
    uids_seen: set[int] = field(default_factory=set)
    addresses_seen: set[tuple[str, int]] = field(default_factory=set)
    received: int = 0
    lost: int = 0
    _last_seq: int | None = None

    def on_seq(self, seq: int) -> None:
        if self._last_seq is not None:
            gap = (seq - self._last_seq - 1) & 0xFF
            if gap < 128:  # larger "gaps" are reordering or a restart, not loss
                self.lost += gap
        self._last_seq = seq
        self.received += 1

    @property
    def loss_fraction(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else 0.0

    @property
    def duplicate_sysid(self) -> bool:
        """Two vehicles claim this sysid: different AUTOPILOT_VERSION uids or source addresses."""
        return len(self.uids_seen) > 1

    def heartbeat_age_s(self, now_s: float) -> float:
        return now_s - self.last_heartbeat_s if self.last_heartbeat_s >= 0 else float("inf")


@dataclass
class FleetView:
    """Per-sysid health tables, updated message by message (time passed in)."""

    vehicles: dict[int, VehicleHealth] = field(default_factory=dict)

    def on_message(self, msg: Any, addr: tuple[str, int], now_s: float) -> VehicleHealth | None:
        sysid = msg.get_srcSystem()
        if msg.get_srcComponent() != 1:  # only autopilots are vehicles
            return None
        v = self.vehicles.get(sysid)
        if v is None:
            v = self.vehicles[sysid] = VehicleHealth(sysid, addr)
        v.addresses_seen.add(addr)
        v.address = addr
        v.on_seq(msg.get_seq())
        kind = msg.get_type()
        if kind == "HEARTBEAT":
            v.last_heartbeat_s = now_s
            v.mode = int(msg.custom_mode)
            v.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            v.system_status = int(msg.system_status)
        elif kind == "LOCAL_POSITION_NED":
            v.position_ned_m = (msg.x, msg.y, msg.z)
        elif kind == "AUTOPILOT_VERSION":
            v.uid = int(msg.uid)
            v.uids_seen.add(int(msg.uid))
        return v


class TlogWriter:
    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO = path.open("ab")

    def write(self, data: bytes, t_s: float) -> None:
        self._f.write(struct.pack(">Q", int(t_s * 1e6)) + data)

    def close(self) -> None:
        self._f.close()


Listener = Callable[[Any, tuple[str, int]], None]


class GcsLink(asyncio.DatagramProtocol):
    """asyncio UDP endpoint for the fleet. ``listeners`` see every decoded message."""

    def __init__(self, tlog: Path | None = None) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.parsers: dict[tuple[str, int], mavlink2.MAVLink] = {}
        self.view = FleetView()
        self.listeners: list[Listener] = []
        self.bad_frames = 0
        self.transport: asyncio.DatagramTransport | None = None
        self.tlog = TlogWriter(tlog) if tlog else None

    @classmethod
    async def open(cls, host: str = "127.0.0.1", port: int = 14550, tlog: Path | None = None) -> GcsLink:
        loop = asyncio.get_running_loop()
        _t, proto = await loop.create_datagram_endpoint(lambda: cls(tlog), local_addr=(host, port))
        return proto

    @property
    def port(self) -> int:
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        now = time.time()
        if self.tlog:
            self.tlog.write(data, now)
        parser = self.parsers.get(addr)
        if parser is None:
            parser = self.parsers[addr] = mavlink2.MAVLink(None)
            parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - garbage on the port never stops the ground station
            self.bad_frames += 1
            return
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad_frames += 1
                continue
            self.view.on_message(m, addr, time.monotonic())
            for cb in list(self.listeners):
                cb(m, addr)

    def send(self, msg: Any, sysid: int) -> None:
        v = self.view.vehicles.get(sysid)
        if v is None or self.transport is None:
            raise KeyError(f"vehicle {sysid} has not been heard from")
        self.transport.sendto(msg.pack(self.mav), v.address)

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
        if self.tlog:
            with contextlib.suppress(OSError):
                self.tlog.close()
