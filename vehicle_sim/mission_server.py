"""The MAVLink mission protocol, vehicle side (pure: message in -> messages out, time passed in).

Supports mission_type MISSION only; for FENCE and RALLY a download reports count 0, an upload is
answered MAV_MISSION_UNSUPPORTED and a clear is accepted (nothing stored). Behaviour:

* Upload (MISSION_COUNT -> MISSION_REQUEST_INT ... -> MISSION_ACK) is **atomic**: items collect in a
  buffer and replace the stored mission only when the last one arrived; a cancelled or timed-out
  upload leaves the previous mission. ``count == 0`` clears the mission (ACCEPTED).
* Items are requested in order. An item with the wrong sequence number is ignored and the expected one
  re-requested. Without an answer the request is repeated every :data:`RETRY_TIMEOUT_S`; after
  :data:`MAX_RETRIES` repeats the upload ends with MAV_MISSION_OPERATION_CANCELLED.
* Both MISSION_ITEM_INT and the legacy MISSION_ITEM are accepted (legacy x/y are converted to the INT
  encoding: degE7 for global frames, x1e4 for local frames, rounded for MAV_FRAME_MISSION; NaN -> 0).
  An item in an unknown frame, a global position beyond ±90°/±180° or a legacy x/y beyond int32 once
  scaled ends the upload with that MISSION_ACK error (:func:`heliform_core.mission_item.item_problem`);
  the previous mission stays. Any command id is stored (e.g. MAV_CMD_USER_1..5,
  MAV_CMD_WAYPOINT_USER_1..5) and NaN params are kept: their meaning belongs to the agent.
* Download (MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT or legacy MISSION_REQUEST ->
  MISSION_ITEM_INT or MISSION_ITEM; the client ends with MISSION_ACK) serves a snapshot taken at the
  request, so an upload finishing meanwhile cannot mix two missions.
* The last item again from the client whose upload just completed is answered with MISSION_ACK
  ACCEPTED again: our ACK was lost, and the client re-sends its last item until it hears one (without
  the answer it times out and reports a failed upload of a mission the vehicle stored).
* A new upload from the partner of a running one restarts it; from anyone else it is DENIED while
  the upload runs (a clear too). Downloads do not block uploads.
* MISSION_WRITE_PARTIAL_LIST is refused with MAV_MISSION_UNSUPPORTED.
* :attr:`MissionServer.mission_id` is a CRC-32 of the stored items (31 bits); MISSION_CURRENT carries
  it in ``mission_id`` and MISSION_ACK/MISSION_COUNT in ``opaque_id`` where the installed pymavlink
  knows those fields (2.4.50 does not: then the HF_MIS_ID parameter is the way to see a change).
"""

from __future__ import annotations

import logging
import zlib
from typing import Any, TypeAlias

from pymavlink.dialects.v20 import common as mavlink2

from heliform_core.mission_item import MissionItem, item_problem

log = logging.getLogger(__name__)

RETRY_TIMEOUT_S = 0.25
#: Re-requests of an unanswered upload item before the upload is cancelled: 2.5 s of patience, so that
#: a link losing 30 % each way (an exchange lost half the time) loses ~0.1 % of items' exchanges for good,
#: where 5 lost ~2 % (a 25-item upload then failed about one time in three).
MAX_RETRIES = 10
DOWNLOAD_IDLE_TIMEOUT_S = 3.0
MAX_ITEMS = 1000

MISSION = mavlink2.MAV_MISSION_TYPE_MISSION
FENCE = mavlink2.MAV_MISSION_TYPE_FENCE
RALLY = mavlink2.MAV_MISSION_TYPE_RALLY
ALL = mavlink2.MAV_MISSION_TYPE_ALL


def mission_id_of(items: tuple[MissionItem, ...]) -> int:
    """A 31-bit id of a mission (CRC-32 of its canonical bytes; 0 for the empty mission)."""
    if not items:
        return 0
    crc = 0
    for it in items:
        crc = zlib.crc32(it.packed(), crc)
    return (crc & 0x7FFFFFFF) or 1


def _with_optional(
    cls: type[mavlink2.MAVLink_message], args: tuple, **optional: int
) -> mavlink2.MAVLink_message:
    """Build ``cls(*args)`` and set the extension fields this pymavlink version knows."""
    msg = cls(*args)
    for k, v in optional.items():
        if k in msg.fieldnames:
            setattr(msg, k, v)
    return msg


Origin: TypeAlias = Any
"""Who sent a message: opaque to the server, which only compares and hashes it (the caller's link and
address)."""

Out = tuple[Origin, mavlink2.MAVLink_message]


class MissionServer:
    """Stores one mission and runs upload/download transactions with one partner at a time."""

    def __init__(self, sysid: int, compid: int = 1) -> None:
        self.sysid = sysid
        self.compid = compid
        self.items: tuple[MissionItem, ...] = ()
        self.mission_id = 0
        self.current_seq = 0
        # Upload transaction (one at a time).
        self._uploading = False
        self._partner: Origin | None = None
        self._partner_ids = (0, 0)
        self._buffer: list[MissionItem] = []
        self._count = 0
        self._retries = 0
        self._last_s = 0.0
        self._completed: tuple[Origin, tuple[int, int], int] | None = None
        """(partner, its ids, item count) of the upload that completed last, until another starts."""
        # Download snapshot (one at a time; independent of uploads).
        self._down_key: tuple[Origin, tuple[int, int]] | None = None
        self._snapshot: tuple[MissionItem, ...] = ()
        self._down_last_s = 0.0
        self.changes = 0
        """Incremented whenever the stored mission changes (upload or clear)."""

    @property
    def busy(self) -> bool:
        """An upload is running."""
        return self._uploading

    @property
    def idle(self) -> bool:
        """No upload or download is running: :meth:`tick` has nothing to do until a message comes."""
        return not self._uploading and self._down_key is None

    # --- messages out -----------------------------------------------------------------------------
    def _ack(self, to: tuple[int, int], result: int, mission_type: int = MISSION) -> mavlink2.MAVLink_message:
        return _with_optional(
            mavlink2.MAVLink_mission_ack_message,
            (to[0], to[1], result, mission_type),
            opaque_id=self.mission_id,
        )

    def _request(self) -> mavlink2.MAVLink_message:
        return mavlink2.MAVLink_mission_request_int_message(
            self._partner_ids[0], self._partner_ids[1], len(self._buffer), MISSION
        )

    def mission_current(self) -> mavlink2.MAVLink_message:
        """MISSION_CURRENT for the stored mission."""
        state = mavlink2.MISSION_STATE_NOT_STARTED if self.items else mavlink2.MISSION_STATE_NO_MISSION
        return _with_optional(
            mavlink2.MAVLink_mission_current_message,
            (self.current_seq, len(self.items), state, 0),
            mission_id=self.mission_id,
        )

    # --- input ------------------------------------------------------------------------------------
    def handle(self, msg: mavlink2.MAVLink_message, origin: Origin, now_s: float) -> list[Out]:
        """Process one mission-protocol message from ``origin`` at time ``now_s`` [s]."""
        t = msg.get_type()
        ids = (msg.get_srcSystem(), msg.get_srcComponent())
        handler = {
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_CLEAR_ALL": self._on_clear,
            "MISSION_WRITE_PARTIAL_LIST": self._on_partial,
            "MISSION_SET_CURRENT": self._on_set_current,
        }.get(t)
        if handler is None:
            return []
        return handler(msg, origin, ids, now_s)

    def tick(self, now_s: float) -> list[Out]:
        """Retries and timeouts; call regularly."""
        if self._down_key is not None and now_s - self._down_last_s >= DOWNLOAD_IDLE_TIMEOUT_S:
            self._end_download()
        if self._uploading and now_s - self._last_s >= RETRY_TIMEOUT_S:
            if self._retries >= MAX_RETRIES:
                log.warning("mission upload timed out at item %d of %d", len(self._buffer), self._count)
                out = [
                    (self._partner, self._ack(self._partner_ids, mavlink2.MAV_MISSION_OPERATION_CANCELLED))
                ]
                self._reset()
                return out
            self._retries += 1
            self._last_s = now_s
            return [(self._partner, self._request())]
        return []

    def _reset(self) -> None:
        self._uploading = False
        self._partner = None
        self._buffer = []
        self._retries = 0

    def _end_download(self) -> None:
        self._down_key = None
        self._snapshot = ()

    def _is_partner(self, origin: Origin, ids: tuple[int, int]) -> bool:
        return origin == self._partner and ids == self._partner_ids

    def _on_count(
        self, msg: mavlink2.MAVLink_message, origin: Origin, ids: tuple[int, int], now_s: float
    ) -> list[Out]:
        if msg.mission_type != MISSION:
            return [(origin, self._ack(ids, mavlink2.MAV_MISSION_UNSUPPORTED, msg.mission_type))]
        if self.busy and not self._is_partner(origin, ids):
            return [(origin, self._ack(ids, mavlink2.MAV_MISSION_DENIED))]
        self._reset()
        self._completed = None  # a new transfer: the last one's duplicates are stale
        if msg.count == 0:
            self._store(())
            return [(origin, self._ack(ids, mavlink2.MAV_MISSION_ACCEPTED))]
        if msg.count > MAX_ITEMS:
            return [(origin, self._ack(ids, mavlink2.MAV_MISSION_NO_SPACE))]
        self._uploading = True
        self._partner, self._partner_ids = origin, ids
        self._count = msg.count
        self._last_s = now_s
        return [(origin, self._request())]

    def _on_item(
        self, msg: mavlink2.MAVLink_message, origin: Origin, ids: tuple[int, int], now_s: float
    ) -> list[Out]:
        if (
            not self._uploading
            and self._completed == (origin, ids, msg.seq + 1)
            and msg.mission_type == MISSION
        ):
            return [(origin, self._ack(ids, mavlink2.MAV_MISSION_ACCEPTED))]  # our ACK was lost
        if not self._uploading or not self._is_partner(origin, ids):
            return []  # late duplicate or stray item
        if msg.mission_type != MISSION:
            return []
        expected = len(self._buffer)
        if msg.seq != expected:
            if msg.seq < expected:
                return []  # duplicate of an item we already have (answer to a repeated request)
            self._last_s = now_s
            return [(origin, self._request())]  # out of sequence: ask again for the one we need
        if (problem := item_problem(msg)) is not None:
            result, why = problem
            log.warning("mission upload refused, the previous mission kept: %s", why)
            self._reset()
            return [(origin, self._ack(ids, result))]
        self._buffer.append(MissionItem.from_msg(msg))
        self._retries = 0
        self._last_s = now_s
        if len(self._buffer) < self._count:
            return [(origin, self._request())]
        self._store(tuple(self._buffer))
        self._reset()
        self._completed = (origin, ids, self._count)
        log.info("mission uploaded: %d items, id %d", len(self.items), self.mission_id)
        return [(origin, self._ack(ids, mavlink2.MAV_MISSION_ACCEPTED))]

    def _store(self, items: tuple[MissionItem, ...]) -> None:
        self._completed = None
        self.items = items
        self.mission_id = mission_id_of(items)
        self.current_seq = 0
        self.changes += 1

    def _on_request_list(
        self, msg: mavlink2.MAVLink_message, origin: Origin, ids: tuple[int, int], now_s: float
    ) -> list[Out]:
        if msg.mission_type not in (MISSION, FENCE, RALLY):
            return [(origin, self._ack(ids, mavlink2.MAV_MISSION_UNSUPPORTED, msg.mission_type))]
        items = self.items if msg.mission_type == MISSION else ()
        count = _with_optional(
            mavlink2.MAVLink_mission_count_message,
            (ids[0], ids[1], len(items), msg.mission_type),
            opaque_id=self.mission_id if msg.mission_type == MISSION else 0,
        )
        if items:
            self._down_key = (origin, ids)
            self._snapshot = items
            self._down_last_s = now_s
        return [(origin, count)]

    def _on_request(
        self, msg: mavlink2.MAVLink_message, origin: Origin, ids: tuple[int, int], now_s: float
    ) -> list[Out]:
        if msg.mission_type != MISSION:
            return [(origin, self._ack(ids, mavlink2.MAV_MISSION_UNSUPPORTED, msg.mission_type))]
        if self._down_key == (origin, ids):
            items = self._snapshot
            self._down_last_s = now_s
        else:
            items = self.items
        if not (0 <= msg.seq < len(items)):
            return [(origin, self._ack(ids, mavlink2.MAV_MISSION_INVALID_SEQUENCE))]
        item = items[msg.seq]
        if msg.get_type() == "MISSION_REQUEST":
            return [(origin, item.to_float_msg(*ids))]
        return [(origin, item.to_msg(*ids))]

    def _on_ack(
        self, msg: mavlink2.MAVLink_message, origin: Origin, ids: tuple[int, int], now_s: float
    ) -> list[Out]:
        if self._down_key == (origin, ids):
            self._end_download()
        if self._uploading and self._is_partner(origin, ids):
            log.info("mission upload cancelled by the client (ack type %d)", msg.type)
            self._reset()
        return []

    def _on_clear(
        self, msg: mavlink2.MAVLink_message, origin: Origin, ids: tuple[int, int], now_s: float
    ) -> list[Out]:
        if msg.mission_type in (MISSION, ALL):
            if self.busy and not self._is_partner(origin, ids):
                return [(origin, self._ack(ids, mavlink2.MAV_MISSION_DENIED, msg.mission_type))]
            self._reset()
            self._store(())
            return [(origin, self._ack(ids, mavlink2.MAV_MISSION_ACCEPTED, msg.mission_type))]
        if msg.mission_type in (FENCE, RALLY):
            return [(origin, self._ack(ids, mavlink2.MAV_MISSION_ACCEPTED, msg.mission_type))]
        return [(origin, self._ack(ids, mavlink2.MAV_MISSION_UNSUPPORTED, msg.mission_type))]

    def _on_partial(
        self, msg: mavlink2.MAVLink_message, origin: Origin, ids: tuple[int, int], now_s: float
    ) -> list[Out]:
        return [(origin, self._ack(ids, mavlink2.MAV_MISSION_UNSUPPORTED, msg.mission_type))]

    def _on_set_current(
        self, msg: mavlink2.MAVLink_message, origin: Origin, ids: tuple[int, int], now_s: float
    ) -> list[Out]:
        if 0 <= msg.seq < len(self.items):
            self.current_seq = msg.seq
        return [(origin, self.mission_current())]
