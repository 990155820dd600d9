"""Client side of the MAVLink mission protocol (download and upload), sans-IO.

Each transfer is a small state machine: ``start(now_s)`` and ``handle(msg, now_s)`` return the messages
to send; ``poll(now_s)`` re-sends an unanswered request and gives up after ``retries`` re-sends at
``timeout_s``. The wait before a re-send follows the link (RFC 6298's estimator over the exchanges that
were answered at the first try, Karn's rule): on a fast link a lost request is sent again after a tenth of
a second, not half a second, doubling on each further loss up to ``timeout_s``; those quick re-sends do not
count against ``retries``, so a silent vehicle is given up on no sooner than with a fixed wait.
``done`` / ``error`` tell how it ended. Items are :class:`~heliform_core.mission_item.MissionItem`
(MISSION_ITEM_INT's fields), so the same code serves the onboard agent and the ground station.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from .mission_item import MissionItem

#: The granularity of the callers' clocks [s] (an agent reads its link at its 100 Hz tick): the re-send
#: wait is never closer than this to the smoothed round trip.
_CLOCK_GRANULARITY_S = 0.01

MISSION_RESULT_NAMES = {
    v: k for k, v in vars(mavlink2).items() if k.startswith("MAV_MISSION_") and isinstance(v, int) and v < 32
}


@dataclass
class _Transfer:
    target_system: int
    target_component: int = 1
    mission_type: int = 0
    timeout_s: float = 0.5
    """The longest wait for an answer before a re-send [s] (the backoff's ceiling)."""
    retries: int = 5
    """Re-sends at ``timeout_s`` before the transfer fails."""
    min_timeout_s: float = 0.05
    """The shortest wait before a re-send [s], however fast the link."""
    done: bool = False
    error: str | None = None
    _last: mavlink2.MAVLink_message | None = field(default=None, repr=False)
    _sent_at: float = 0.0
    _tries: int = 0
    _backoff: int = 0
    """Re-sends of the current request so far (each doubles the wait)."""
    _srtt_s: float | None = None
    _rttvar_s: float = 0.0

    @property
    def finished(self) -> bool:
        return self.done or self.error is not None

    def _send(self, msg: mavlink2.MAVLink_message, now_s: float) -> list[Any]:
        """A new request (the answer to the last one came, if there was one)."""
        if self._last is not None and self._backoff == 0:
            self._sample_rtt(now_s - self._sent_at)  # the last request's round trip (sent once: Karn)
        self._last = msg
        self._sent_at = now_s
        self._tries = 0
        self._backoff = 0
        return [msg]

    def _sample_rtt(self, rtt_s: float) -> None:
        if self._srtt_s is None:
            self._srtt_s, self._rttvar_s = rtt_s, rtt_s / 2
        else:
            self._rttvar_s = 0.75 * self._rttvar_s + 0.25 * abs(self._srtt_s - rtt_s)
            self._srtt_s = 0.875 * self._srtt_s + 0.125 * rtt_s

    def wait_s(self) -> float:
        """How long the current request may go unanswered before it is sent again [s]."""
        if self._srtt_s is None:
            return self.timeout_s
        rto = self._srtt_s + max(_CLOCK_GRANULARITY_S, 4 * self._rttvar_s)
        return min(self.timeout_s, max(self.min_timeout_s, rto) * 2**self._backoff)

    def _mine(self, msg: Any) -> bool:
        src = msg.get_srcSystem() if hasattr(msg, "get_srcSystem") else self.target_system
        return src == self.target_system and getattr(msg, "mission_type", 0) == self.mission_type

    def poll(self, now_s: float) -> list[Any]:
        """Re-send the last request when its wait (:meth:`wait_s`) is over; fail after ``retries`` re-sends
        at ``timeout_s``."""
        if self.finished or self._last is None:
            return []
        wait_s = self.wait_s()
        if now_s - self._sent_at < wait_s:
            return []
        if wait_s >= self.timeout_s:
            if self._tries >= self.retries:
                self.error = f"timed out after {self.retries} retries waiting for sysid {self.target_system}"
                return []
            self._tries += 1
        self._backoff += 1
        self._sent_at = now_s
        return [self._last]


@dataclass
class MissionDownload(_Transfer):
    """MISSION_REQUEST_LIST -> COUNT -> REQUEST_INT/ITEM_INT ... -> ACK."""

    items: list[MissionItem] = field(default_factory=list)
    count: int | None = None
    opaque_id: int = 0

    def start(self, now_s: float) -> list[Any]:
        req = mavlink2.MAVLink_mission_request_list_message(
            self.target_system, self.target_component, self.mission_type
        )
        return self._send(req, now_s)

    def _request(self, seq: int, now_s: float) -> list[Any]:
        msg = mavlink2.MAVLink_mission_request_int_message(
            self.target_system, self.target_component, seq, self.mission_type
        )
        return self._send(msg, now_s)

    def _ack(self, result: int) -> mavlink2.MAVLink_message:
        return mavlink2.MAVLink_mission_ack_message(
            self.target_system, self.target_component, result, self.mission_type
        )

    def handle(self, msg: Any, now_s: float) -> list[Any]:
        if self.finished or not self._mine(msg):
            return []
        kind = msg.get_type()
        if kind == "MISSION_COUNT" and self.count is None:
            self.count = int(msg.count)
            self.opaque_id = int(getattr(msg, "opaque_id", 0))
            if self.count == 0:
                self.done = True
                self._last = None
                return [self._ack(mavlink2.MAV_MISSION_ACCEPTED)]
            return self._request(0, now_s)
        if kind == "MISSION_ITEM_INT" and self.count is not None:
            if msg.seq != len(self.items):
                return self._request(len(self.items), now_s)  # out of order: ask again for the one we need
            self.items.append(MissionItem.from_msg(msg))
            if len(self.items) == self.count:
                self.done = True
                self._last = None
                return [self._ack(mavlink2.MAV_MISSION_ACCEPTED)]
            return self._request(len(self.items), now_s)
        if kind == "MISSION_ACK" and msg.type != mavlink2.MAV_MISSION_ACCEPTED:
            self.error = f"vehicle refused the download: {MISSION_RESULT_NAMES.get(msg.type, msg.type)}"
        return []


@dataclass
class MissionUpload(_Transfer):
    """MISSION_COUNT -> (REQUEST_INT -> ITEM_INT)* -> ACK. The vehicle drives the item order."""

    items: list[MissionItem] = field(default_factory=list)
    result: int | None = None

    def start(self, now_s: float) -> list[Any]:
        if not self.items:
            raise ValueError("an empty upload is not a mission: clear the vehicle's mission instead")
        for i, it in enumerate(self.items):
            if it.seq != i:
                raise ValueError(f"item {i} has seq {it.seq}: sequence numbers must be 0..n-1")
        msg = mavlink2.MAVLink_mission_count_message(
            self.target_system, self.target_component, len(self.items), self.mission_type
        )
        return self._send(msg, now_s)

    def handle(self, msg: Any, now_s: float) -> list[Any]:
        if self.finished or not self._mine(msg):
            return []
        kind = msg.get_type()
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(msg.seq)
            if not 0 <= seq < len(self.items):
                self.error = f"vehicle asked for item {seq} of {len(self.items)}"
                return []
            # Re-sent on our timeout too, so a silent vehicle ends the transfer with an error.
            return self._send(self.items[seq].to_msg(self.target_system, self.target_component), now_s)
        if kind == "MISSION_ACK":
            self.result = int(msg.type)
            self._last = None
            if msg.type == mavlink2.MAV_MISSION_ACCEPTED:
                self.done = True
            else:
                self.error = f"vehicle refused the upload: {MISSION_RESULT_NAMES.get(msg.type, msg.type)}"
        return []
