"""The neighbour-state record agents exchange, its binary codec, a newest-sample table, extrapolation.

Wire format, version 1 (little-endian, 164 bytes; ``struct`` format ``<2sBBHHIq18d``):

====== ======= ==========================================================================
offset type    field
====== ======= ==========================================================================
0      2s      magic ``b"HF"``
2      u8      version (1)
3      u8      flags (bit 0: the sender is in failsafe; bit 1: it rejoins after a restart; others 0)
4      u16     sysid of the sender (MAVLink system id)
6      u16     put lag [µs]: from the stamp to the sender's put, saturated at 65535; 0: not given.
               Set on the 10 Hz slow copies only, the transport-latency probes (:func:`stamp_of`)
8      u32     sequence number (increments per record, wraps)
12     i64     fleet timestamp [ns]: sender's clock at the instant the state describes
20     18 f64  control-point position [m; {0}], velocity [m/s; {0}], acceleration [m/s^2; {0}],
               Euler angles phi, theta, psi [rad], body rates [rad/s; {B}],
               body angular acceleration [rad/s^2; {B}]
====== ======= ==========================================================================

A record that has the wrong length, magic or version, or any non-finite value, is refused with
:class:`NeighbourDecodeError`; never partially used.

Delay compensation (:func:`extrapolate`) moves a record from its timestamp to the follower's control
instant with the record's own rates and accelerations. It assumes the stamp and the instant are on one
clock: an offset ε between them becomes a position error of about ``v ε`` (1 mm at 1 m/s per ms of
offset), the same order as the delay it removes. The agents stamp on the fleet clock they agree on
(:mod:`heliform_core.clocksync`) and convert their leaders' stamps to their own before extrapolating.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np

MAGIC = b"HF"
VERSION = 1
_FMT = struct.Struct("<2sBBHHIq18d")
RECORD_SIZE = _FMT.size
FLAG_FAILSAFE = 0x01
#: The sender is rejoining the mission after its agent restarted: it blends from where it is into its slot
#: and manoeuvres, a follower tracking it would copy that (down a chain, amplified).
FLAG_REJOINING = 0x02
#: Flags under which followers do not follow the sender: they fly around it as around a lost leader.
FLAG_AWAY = FLAG_FAILSAFE | FLAG_REJOINING
#: Never extrapolate further than this [s]: older records are stale, not predictable.
MAX_EXTRAPOLATION_S = 0.5


class NeighbourDecodeError(ValueError):
    """A neighbour-state payload that must not be used; ``reason`` is a short machine-readable tag."""

    def __init__(self, reason: str, message: str) -> None:
        self.reason = reason
        super().__init__(message)


@dataclass(frozen=True)
class NeighbourState:
    """One helicopter's state as its followers need it (see the module doc for units and frames)."""

    sysid: int
    seq: int
    stamp_ns: int
    state: tuple[float, ...]
    """The 18 floats of :func:`heliform_core.model.kinematics`."""
    flags: int = 0

    def vector(self) -> np.ndarray:
        return np.array(self.state, dtype=np.float64)


def _all_finite(vals: tuple[float, ...] | list[float]) -> bool:
    total = sum(vals)
    # One sum instead of 18 isfinite calls (every record, 100 Hz per leader); exact: a finite sum means
    # every value is finite, and a non-finite one (an overflow, or an inf/NaN) is checked value by value.
    return total - total == 0.0 or all(math.isfinite(v) for v in vals)


def encode(rec: NeighbourState) -> bytes:
    if len(rec.state) != 18:
        raise ValueError(f"a neighbour state has 18 values, got {len(rec.state)}")
    if not _all_finite(rec.state):
        raise ValueError("refusing to encode a non-finite neighbour state")
    return _FMT.pack(MAGIC, VERSION, rec.flags, rec.sysid, 0, rec.seq & 0xFFFFFFFF, rec.stamp_ns, *rec.state)


def decode(payload: bytes | bytearray | memoryview) -> NeighbourState:
    data = bytes(payload)
    if len(data) != RECORD_SIZE:
        raise NeighbourDecodeError("length", f"neighbour record is {len(data)} bytes, expected {RECORD_SIZE}")
    magic, version, flags, sysid, _res, seq, stamp_ns, *vals = _FMT.unpack(data)
    if magic != MAGIC:
        raise NeighbourDecodeError("magic", f"bad magic {magic!r} (expected {MAGIC!r})")
    if version != VERSION:
        raise NeighbourDecodeError("version", f"unsupported neighbour record version {version}")
    if not _all_finite(vals):
        raise NeighbourDecodeError("non-finite", f"record from sysid {sysid} holds non-finite values")
    return NeighbourState(sysid=sysid, seq=seq, stamp_ns=stamp_ns, state=tuple(vals), flags=flags)


_HEAD = struct.Struct("<2sBBHHIq")


_PUT_LAG = struct.Struct("<H")
_PUT_LAG_MAX_US = 0xFFFF


def with_put_lag(payload: bytes, lag_ns: int) -> bytes:
    """A copy of an encoded record carrying ``lag_ns`` (stamp to put) in its put-lag field: the sender's
    own compute between the state's instant and the put, which a receiver takes off its measured age to
    get the transport's share (publish to receive)."""
    lag_us = min(max(lag_ns // 1000, 0), _PUT_LAG_MAX_US)
    return payload[:6] + _PUT_LAG.pack(lag_us) + payload[8:]


def stamp_of(payload: bytes) -> tuple[int, int, int] | None:
    """(sysid, fleet timestamp [ns], put lag [ns]; 0 if not given) of a record payload without decoding
    its state (None if it is not a record of this version): for statistics on copies of records that
    are decoded elsewhere."""
    if len(payload) != RECORD_SIZE:
        return None
    magic, version, _flags, sysid, lag_us, _seq, stamp_ns = _HEAD.unpack_from(payload)
    if magic != MAGIC or version != VERSION:
        return None
    return sysid, stamp_ns, lag_us * 1000


def _seq_newer(a: int, b: int) -> bool:
    """True if sequence number a is newer than b (32-bit serial-number arithmetic)."""
    return a != b and ((a - b) & 0xFFFFFFFF) < 0x80000000


@dataclass
class NeighbourTable:
    """Newest sample per sender; out-of-order, undecodable and non-finite records are counted, not kept."""

    newest: dict[int, NeighbourState] = field(default_factory=dict)
    received_at_ns: dict[int, int] = field(default_factory=dict)
    arrived_at_ns: dict[int, int] = field(default_factory=dict)
    """Per expected sender (``receive``'s ``expect_sysid``), when its last payload arrived, used or not."""
    accepted: int = 0
    accepted_from: dict[int, int] = field(default_factory=dict)
    """Records accepted per sender (a follower that never hears a leader shows it here as no entry)."""
    dropped: dict[str, int] = field(default_factory=dict)
    restarts: dict[int, int] = field(default_factory=dict)
    """Per sender, records taken with a later stamp but an older sequence number: the sender restarted."""

    def _drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def receive(
        self, payload: bytes | bytearray | memoryview, now_ns: int, expect_sysid: int | None = None
    ) -> NeighbourState | None:
        """Decode and offer a payload; returns the record if it became the newest of its sender.

        ``expect_sysid``: the sender the transport says it came from (its key); a record claiming another
        sysid is a forgery or a mix-up and is dropped ("sysid-mismatch").
        """
        if expect_sysid is not None:
            self.arrived_at_ns[expect_sysid] = now_ns
        try:
            rec = decode(payload)
        except NeighbourDecodeError as exc:
            self._drop(exc.reason)
            return None
        if expect_sysid is not None and rec.sysid != expect_sysid:
            self._drop("sysid-mismatch")
            return None
        return rec if self.offer(rec, now_ns) else None

    def offer(self, rec: NeighbourState, now_ns: int) -> bool:
        """Keep ``rec`` if it is newer than the sender's held record: a later stamp (a restarted sender
        numbers its records from 0 again, and its stamps go on from the old ones), or the same stamp with a
        newer sequence number. An older stamp is a reordered or duplicated record ("out-of-order"), also
        with a newer sequence number: a sender's fleet clock stepping back is waited out, not followed."""
        old = self.newest.get(rec.sysid)
        if old is not None and not (
            rec.stamp_ns > old.stamp_ns or (rec.stamp_ns == old.stamp_ns and _seq_newer(rec.seq, old.seq))
        ):
            self._drop("out-of-order")
            return False
        if old is not None and not _seq_newer(rec.seq, old.seq):
            self.restarts[rec.sysid] = self.restarts.get(rec.sysid, 0) + 1
        self.newest[rec.sysid] = rec
        self.received_at_ns[rec.sysid] = now_ns
        self.accepted += 1
        self.accepted_from[rec.sysid] = self.accepted_from.get(rec.sysid, 0) + 1
        return True

    def get(self, sysid: int) -> NeighbourState | None:
        return self.newest.get(sysid)

    def age_s(self, sysid: int, now_ns: int) -> float:
        """Age of the newest sample's timestamp at ``now_ns`` [s] (inf if none)."""
        rec = self.newest.get(sysid)
        return math.inf if rec is None else (now_ns - rec.stamp_ns) * 1e-9


def extrapolate(rec: NeighbourState, t_ns: int, max_s: float = MAX_EXTRAPOLATION_S) -> np.ndarray:
    """The record's state vector moved from its timestamp to ``t_ns`` (constant accelerations).

    The horizon is clipped to ``[0, max_s]``: a record from the future (clock offset) is used as is.
    Plain float arithmetic on the record's tuple: it runs every control tick, and a numpy operation on
    a 3-vector costs more than its arithmetic.
    """
    return extrapolate_state(rec.state, rec.stamp_ns, t_ns, max_s)


def extrapolate_state(
    s: tuple[float, ...], stamp_ns: int, t_ns: int, max_s: float = MAX_EXTRAPOLATION_S
) -> np.ndarray:
    """:func:`extrapolate` of a record's 18 state values ``s`` stamped ``stamp_ns`` (no record needed)."""
    tau = min(max(0.0, (t_ns - stamp_ns) * 1e-9), max_s)
    # The arithmetic is the compiled kernel the agents' law step uses, imported here so that decoding
    # records (a ground station's work) does not load numba.
    from .lawstep import extrapolated

    return extrapolated(tuple(s), tau)
