"""The ground station's MAVLink link: one UDP port for the whole fleet, vehicles told apart by sysid.

Pure bookkeeping (:class:`FleetView`: per-vehicle health from what was received, and when to ask each
vehicle for its AUTOPILOT_VERSION) is apart from the asyncio datagram edge (:class:`GcsLink`).
Every frame received and sent can be logged to a ``.tlog`` (each frame preceded by its 8-byte big-endian
receive or send time in µs since the Unix epoch, as pymavlink's ``mavlogdump.py`` reads; as MAVProxy's,
both directions: the GCS's own frames carry its sysid 255, a forwarded tool's its own).

Link health per vehicle (system id, autopilot component 1):

* heartbeat age: seconds since the last HEARTBEAT;
* loss: frames missing from the MAVLink sequence numbers (``lost / (received + lost)``);
* duplicate sysid: two vehicles claim one system id. The GCS sends MAV_CMD_REQUEST_MESSAGE
  (AUTOPILOT_VERSION) to every new vehicle, every :data:`VERSION_RETRY_S` until it answers and every
  :data:`VERSION_REFRESH_S` afterwards, to every source address the sysid was heard from. Two different
  ``uid`` values within :data:`DUPLICATE_WINDOW_S`, or two source addresses heard within that window,
  flag the sysid (:attr:`VehicleHealth.duplicate_sysid`). A restarted vehicle (new uid, new port)
  stops being flagged once its old identity has been silent for the window.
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

from heliform_core import signing
from heliform_core.mavframes import parse_datagram

from .crashes import CrashWatch

log = logging.getLogger("heliform.gcs")

GCS_SYSID = 255
GCS_COMPID = mavlink2.MAV_COMP_ID_MISSIONPLANNER
AUTOPILOT_COMPID = mavlink2.MAV_COMP_ID_AUTOPILOT1

VERSION_RETRY_S = 1.0
"""Re-request AUTOPILOT_VERSION this often [s] until the vehicle has answered."""
VERSION_REFRESH_S = 5.0
"""Re-request AUTOPILOT_VERSION this often [s] afterwards (a second vehicle may appear any time)."""
DUPLICATE_WINDOW_S = 15.0
"""Two uids or two source addresses heard within this window [s] flag a duplicate sysid."""
HEARTBEAT_PERIOD_S = 1.0
"""The GCS's own HEARTBEAT period [s]."""

Address = tuple[str, int]


@dataclass
class VehicleHealth:
    """What the GCS knows of one vehicle (sysid) from its messages. Times are monotonic seconds."""

    sysid: int
    address: Address
    """Source address of the newest frame."""
    last_heartbeat_s: float = -1.0
    mode: int | None = None
    """HEARTBEAT custom_mode (:mod:`vehicle_sim.modes`)."""
    armed: bool = False
    system_status: int | None = None
    position_ned_m: tuple[float, float, float] | None = None
    """LOCAL_POSITION_NED x, y, z [m; local NED, z down]."""
    uid: int | None = None
    """The newest AUTOPILOT_VERSION uid."""
    uids_seen: set[int] = field(default_factory=set)
    addresses_seen: set[Address] = field(default_factory=set)
    uid_heard_s: dict[int, float] = field(default_factory=dict)
    address_heard_s: dict[Address, float] = field(default_factory=dict)
    version_requested_s: float = -1.0e9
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

    def duplicate_reason(self, now_s: float) -> str | None:
        """Why two vehicles seem to claim this sysid (None: no sign of it)."""
        uids = sorted(u for u, t in self.uid_heard_s.items() if now_s - t <= DUPLICATE_WINDOW_S)
        if len(uids) > 1:
            return "AUTOPILOT_VERSION uids " + ", ".join(f"{u:#018x}" for u in uids)
        addrs = sorted(a for a, t in self.address_heard_s.items() if now_s - t <= DUPLICATE_WINDOW_S)
        if len(addrs) > 1:
            return "source addresses " + ", ".join(f"{h}:{p}" for h, p in addrs)
        return None

    @property
    def duplicate_sysid(self) -> bool:
        """Two vehicles claim this sysid: different AUTOPILOT_VERSION uids or source addresses."""
        return self.duplicate_reason(time.monotonic()) is not None

    def recent_addresses(self, now_s: float) -> list[Address]:
        """Every source address heard within the duplicate window, newest first."""
        return [
            a
            for a, t in sorted(self.address_heard_s.items(), key=lambda kv: -kv[1])
            if now_s - t <= DUPLICATE_WINDOW_S
        ] or [self.address]

    def heartbeat_age_s(self, now_s: float) -> float:
        return now_s - self.last_heartbeat_s if self.last_heartbeat_s >= 0 else float("inf")


@dataclass
class FleetView:
    """Per-sysid health tables, updated message by message (time passed in)."""

    vehicles: dict[int, VehicleHealth] = field(default_factory=dict)
    crash_watch: CrashWatch = field(default_factory=CrashWatch)
    """Every vehicle's crashes heard, at this view's times [s] (:mod:`gcs.crashes`)."""

    def on_message(self, msg: Any, addr: Address, now_s: float) -> VehicleHealth | None:
        sysid = msg.get_srcSystem()
        if msg.get_srcComponent() != AUTOPILOT_COMPID:  # only autopilots are vehicles
            return None
        v = self.vehicles.get(sysid)
        if v is None:
            v = self.vehicles[sysid] = VehicleHealth(sysid, addr)
            log.info("vehicle %d heard from %s:%d", sysid, *addr)
        if addr not in v.addresses_seen:
            v.addresses_seen.add(addr)
            if len(v.addresses_seen) > 1:
                log.warning("sysid %d now also heard from %s:%d", sysid, *addr)
        v.address_heard_s[addr] = now_s
        v.address = addr
        v.on_seq(msg.get_seq())
        kind = msg.get_type()
        if kind in ("HEARTBEAT", "STATUSTEXT"):  # what tells a crash (shown in the tables)
            self.crash_watch.on_message(msg, now_s)
        if kind == "HEARTBEAT":
            v.last_heartbeat_s = now_s
            v.mode = int(msg.custom_mode)
            v.armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            v.system_status = int(msg.system_status)
        elif kind == "LOCAL_POSITION_NED":
            v.position_ned_m = (float(msg.x), float(msg.y), float(msg.z))
        elif kind == "AUTOPILOT_VERSION":
            uid = int(msg.uid)
            if uid not in v.uids_seen and v.uids_seen:
                log.warning("sysid %d: a second AUTOPILOT_VERSION uid %#x", sysid, uid)
            v.uid = uid
            v.uids_seen.add(uid)
            v.uid_heard_s[uid] = now_s
        return v

    def version_requests_due(self, now_s: float) -> list[VehicleHealth]:
        """Vehicles to ask for AUTOPILOT_VERSION now (marks them as asked)."""
        due = []
        for v in self.vehicles.values():
            period = VERSION_RETRY_S if v.uid is None else VERSION_REFRESH_S
            if now_s - v.version_requested_s >= period:
                v.version_requested_s = now_s
                due.append(v)
        return due


def version_request(sysid: int) -> mavlink2.MAVLink_message:
    """MAV_CMD_REQUEST_MESSAGE(AUTOPILOT_VERSION) to ``sysid``'s autopilot."""
    return mavlink2.MAVLink_command_long_message(
        sysid,
        AUTOPILOT_COMPID,
        mavlink2.MAV_CMD_REQUEST_MESSAGE,
        0,
        float(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
        0,
        0,
        0,
        0,
        0,
        0,
    )


def gcs_heartbeat() -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3
    )


def split_frames(data: bytes) -> tuple[list[bytes], int]:
    """Cut a datagram into its MAVLink 1/2 frames by their headers (CRC not checked); also returns the
    number of bytes that were not part of a frame."""
    frames: list[bytes] = []
    i = 0
    junk = 0
    n = len(data)
    while i < n:
        b = data[i]
        if b == 0xFD and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif b == 0xFE and i + 6 <= n:
            size = 8 + data[i + 1]
        else:
            i += 1
            junk += 1
            continue
        if i + size > n:
            junk += n - i
            break
        frames.append(data[i : i + size])
        i += size
    return frames, junk


class TlogWriter:
    """Appends frames to a .tlog: 8-byte big-endian µs timestamp before each MAVLink frame (what
    pymavlink's ``mavlogdump.py`` reads). Bytes that are not part of a frame are not logged."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._f: BinaryIO = path.open("ab")
        self.frames = 0

    def write(self, data: bytes, t_s: float) -> None:
        stamp = struct.pack(">Q", int(t_s * 1e6))
        frames, _junk = split_frames(data)
        for f in frames:
            self._f.write(stamp + f)
        self.frames += len(frames)

    def flush(self) -> None:
        self._f.flush()

    def close(self) -> None:
        self._f.close()


Listener = Callable[[Any, Address], None]
RawListener = Callable[[bytes, Address], None]


class GcsLink(asyncio.DatagramProtocol):
    """asyncio UDP endpoint for the fleet. ``listeners`` see every decoded message, ``raw_listeners``
    every datagram (the forwarder). With ``housekeeping`` on, the link sends its HEARTBEAT and the
    AUTOPILOT_VERSION requests."""

    def __init__(
        self, tlog: Path | None = None, housekeeping: bool = True, signing_key: bytes | None = None
    ) -> None:
        self.mav = mavlink2.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self.signing_key = signing_key
        if signing_key is not None:
            signing.apply(self.mav, signing_key, link_id=2)
        self.parsers: dict[Address, mavlink2.MAVLink] = {}
        self.view = FleetView()
        self.listeners: list[Listener] = []
        self.raw_listeners: list[RawListener] = []
        self.bad_frames = 0
        self.datagrams = 0
        self.transport: asyncio.DatagramTransport | None = None
        self.tlog = TlogWriter(tlog) if tlog else None
        self._housekeeping = housekeeping
        self._task: asyncio.Task[None] | None = None

    @classmethod
    async def open(
        cls,
        host: str = "127.0.0.1",
        port: int = 14550,
        tlog: Path | None = None,
        housekeeping: bool = True,
        signing_key: bytes | None = None,
    ) -> GcsLink:
        loop = asyncio.get_running_loop()
        _t, proto = await loop.create_datagram_endpoint(
            lambda: cls(tlog, housekeeping, signing_key), local_addr=(host, port)
        )
        return proto

    @property
    def port(self) -> int:
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]
        if self._housekeeping:
            self._task = asyncio.get_running_loop().create_task(self._housekeep())

    def error_received(self, exc: Exception) -> None:  # ICMP port unreachable from a stopped vehicle
        log.debug("UDP error: %s", exc)

    async def _housekeep(self) -> None:
        next_hb = 0.0
        while self.transport is not None and not self.transport.is_closing():
            now = time.monotonic()
            try:
                if now >= next_hb:
                    next_hb = now + HEARTBEAT_PERIOD_S
                    self.broadcast(gcs_heartbeat())
                for v in self.view.version_requests_due(now):
                    data = version_request(v.sysid).pack(self.mav)
                    for addr in v.recent_addresses(now):
                        self.sendto(data, addr)
                if self.tlog:
                    self.tlog.flush()
            except Exception:  # a housekeeping hiccup must not end the link's housekeeping
                log.exception("GCS housekeeping")
            await asyncio.sleep(0.2)  # a periodic task's tick, not a synchronisation

    def datagram_received(self, data: bytes, addr: Address) -> None:
        self.datagrams += 1
        if self.tlog:
            self.tlog.write(data, time.time())
        for raw in list(self.raw_listeners):
            raw(data, addr)
        parser = self.parsers.get(addr)
        if parser is None:
            parser = self.parsers[addr] = mavlink2.MAVLink(None)
            parser.robust_parsing = True
            if self.signing_key is not None:
                signing.apply(parser, self.signing_key, link_id=2)
        msgs, bad = parse_datagram(parser, data)  # never raises; a datagram without a frame is bad
        self.bad_frames += bad
        now = time.monotonic()
        for m in msgs:
            self.view.on_message(m, addr, now)
            for cb in list(self.listeners):
                cb(m, addr)

    def sendto(self, data: bytes, addr: Address) -> None:
        """Send one datagram from the fleet port (and log its frames to the .tlog)."""
        if self.transport is None:
            return
        self.transport.sendto(data, addr)
        if self.tlog:
            self.tlog.write(data, time.time())

    def send(self, msg: Any, sysid: int) -> None:
        v = self.view.vehicles.get(sysid)
        if v is None or self.transport is None:
            raise KeyError(f"vehicle {sysid} has not been heard from")
        self.sendto(msg.pack(self.mav), v.address)

    def broadcast(self, msg: Any) -> None:
        """Send ``msg`` once to every source address heard from."""
        if self.transport is None:
            return
        data = msg.pack(self.mav)
        for addr in {a for v in self.view.vehicles.values() for a in v.addresses_seen}:
            self.sendto(data, addr)

    def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self.transport is not None:
            self.transport.close()
        if self.tlog:
            with contextlib.suppress(OSError, ValueError):
                self.tlog.close()
