"""Hand-made MAVLink 2 frames for the hot paths (pure): byte-identical to pymavlink's, several times cheaper.

pymavlink builds a message object, a header object and several intermediate buffers per frame; in a
vehicle that streams ODOMETRY at 100 Hz and reads setpoints at 100 Hz that is most of its CPU time.

* :class:`MessageCodec` takes one message type's layout from pymavlink's generated class (payload
  ``struct`` format in wire order, id, CRC extra) and frames a payload directly: the MAVLink 2 header,
  the payload with MAVLink 2's trailing-zero truncation (at least one byte is kept, as pymavlink does),
  CRC-16/MCRF4XX over header, payload and CRC extra, and — when the packer signs — the 13-byte signature,
  advancing the same signing timestamp that pymavlink's own packing uses. :class:`Payload` is a message
  packed to its payload bytes once and framed per link (each link has its own sequence numbers).
* :func:`decode_actuator_target` parses one datagram holding exactly one unsigned MAVLink 2
  SET_ACTUATOR_CONTROL_TARGET frame the way pymavlink's ``decode`` does (CRC with the CRC extra, declared
  length equal to the datagram's, short payloads zero-padded, long ones cut); anything else is left to
  pymavlink (it returns None), a corrupt one raises :class:`FrameError`.

``tests/test_mavfast.py`` checks every byte against pymavlink (property tests over field values,
sequence numbers, truncated payloads and signing).
"""

from __future__ import annotations

import hashlib
import struct
from typing import Any, NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

try:  # pymavlink's own dependency for its CRC (native code)
    from fastcrc import crc16 as _fastcrc16

    _mcrf4xx: Any = _fastcrc16.mcrf4xx
except ImportError:  # pragma: no cover - fastcrc comes with pymavlink
    _mcrf4xx = None

MAGIC_V2 = 0xFD
HEADER_LEN = 10
CRC_LEN = 2
SIGNATURE_LEN = 13
IFLAG_SIGNED = 0x01

_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, id lo16, id hi8
_CRC = struct.Struct("<H")
_SIGN_TS = struct.Struct("<BQ")  # link id + 48-bit timestamp (the first 7 bytes are sent)


def crc_table() -> tuple[int, ...]:
    """The 256-entry lookup table of CRC-16/MCRF4XX (reflected polynomial 0x8408)."""
    table = []
    for i in range(256):
        c = i
        for _ in range(8):
            c = (c >> 1) ^ 0x8408 if c & 1 else c >> 1
        table.append(c)
    return tuple(table)


_TABLE = crc_table()


def crc_x25_python(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's "x25" checksum) of ``data`` continuing from ``crc``, table-driven."""
    t = _TABLE
    for b in data:
        crc = (crc >> 8) ^ t[(crc ^ b) & 0xFF]
    return crc


def crc_x25(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX of ``data`` continuing from ``crc`` (native when fastcrc is there)."""
    if _mcrf4xx is not None:
        return int(_mcrf4xx(data, crc))
    return crc_x25_python(data, crc)


class FrameError(ValueError):
    """A datagram that is a frame of a fast-decoded message but fails its CRC."""


def sign(frame: bytes, signing: Any) -> bytes:
    """``frame`` (header with the signed flag, payload, CRC) with its signature, as pymavlink signs.

    ``signing`` is a pymavlink ``MAVLinkSigning`` (key, link id, timestamp); its timestamp advances by
    one, so hand-signed and pymavlink-signed frames of one packer share one timestamp sequence.
    """
    buf = frame + _SIGN_TS.pack(signing.link_id, signing.timestamp)[:7]
    sig = hashlib.sha256(signing.secret_key + buf).digest()[:6]
    signing.timestamp += 1
    return buf + sig


class MessageCodec:
    """Wire layout of one MAVLink message type, taken from pymavlink's generated class (or given, for a
    message the installed dialect lacks: :meth:`of_layout`)."""

    def __init__(self, msg_class: type[mavlink2.MAVLink_message]) -> None:
        self._set(int(msg_class.id), str(msg_class.msgname), int(msg_class.crc_extra), msg_class.unpacker)

    @classmethod
    def of_layout(cls, msg_id: int, name: str, crc_extra: int, payload: struct.Struct) -> MessageCodec:
        """A message given by its id, name, CRC extra and payload layout in wire order."""
        codec = cls.__new__(cls)
        codec._set(msg_id, name, crc_extra, payload)
        return codec

    def _set(self, msg_id: int, name: str, crc_extra: int, payload: struct.Struct) -> None:
        self.msg_id = msg_id
        self.name = name
        self.crc_extra = crc_extra
        self.payload = payload
        """Payload layout in wire order (little-endian ``struct.Struct``)."""
        self.size = self.payload.size
        self._extra = bytes((self.crc_extra,))
        self._id_lo = self.msg_id & 0xFFFF
        self._id_hi = self.msg_id >> 16

    def frame(self, payload: bytes, seq: int, sysid: int, compid: int, signing: Any = None) -> bytes:
        """The MAVLink 2 frame of ``payload`` (full length, wire order) as pymavlink packs it.

        ``seq`` 0..255; ``signing`` a pymavlink ``MAVLinkSigning`` or None; the frame is signed when
        ``signing.sign_outgoing`` is set (as in pymavlink, the flag decides, not the key).
        """
        body = payload.rstrip(b"\x00") or payload[:1]
        signed = signing is not None and signing.sign_outgoing
        head = _HEADER.pack(
            MAGIC_V2,
            len(body),
            IFLAG_SIGNED if signed else 0,
            0,
            seq,
            sysid,
            compid,
            self._id_lo,
            self._id_hi,
        )
        frame = head + body
        frame += _CRC.pack(crc_x25(self._extra, crc_x25(frame[1:])))
        return sign(frame, signing) if signed else frame

    def pack(self, *values: Any) -> Payload:
        """A :class:`Payload` of ``values`` in wire order (arrays flattened)."""
        return Payload(self, self.payload.pack(*values))

    def unpack(self, payload: bytes) -> tuple[Any, ...]:
        """Field values in wire order of a (possibly truncated or longer) received payload."""
        n = len(payload)
        if n < self.size:
            payload = payload + bytes(self.size - n)
        elif n > self.size:
            payload = payload[: self.size]
        return self.payload.unpack(payload)

    def __repr__(self) -> str:
        return f"MessageCodec({self.name})"


class Payload(NamedTuple):
    """A message packed to its payload bytes (full length, wire order); framed per link."""

    codec: MessageCodec
    data: bytes

    def get_type(self) -> str:
        return self.codec.name

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's spelling
        return self.codec.msg_id

    def frame(self, seq: int, sysid: int, compid: int, signing: Any = None) -> bytes:
        """This payload's frame (see :meth:`MessageCodec.frame`)."""
        return self.codec.frame(self.data, seq, sysid, compid, signing)

    def to_message(self, sysid: int = 0, compid: int = 0, seq: int = 0) -> mavlink2.MAVLink_message:
        """The pymavlink message a receiver decodes from this payload's frame."""
        frame = self.codec.frame(self.data, seq, sysid, compid)
        return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid).decode(bytearray(frame))


# --- SET_ACTUATOR_CONTROL_TARGET ------------------------------------------------------------------
ACTUATOR_TARGET = MessageCodec(mavlink2.MAVLink_set_actuator_control_target_message)
_ACT_ID = bytes(
    (ACTUATOR_TARGET.msg_id & 0xFF, (ACTUATOR_TARGET.msg_id >> 8) & 0xFF, ACTUATOR_TARGET.msg_id >> 16)
)


_ACT_EXTRA = ACTUATOR_TARGET._extra
_ACT_FRAME_LEN = ACTUATOR_TARGET.size + HEADER_LEN + CRC_LEN
_act_unpack_from = ACTUATOR_TARGET.payload.unpack_from
_new_tuple = tuple.__new__


class ActuatorTarget(NamedTuple):
    """One decoded SET_ACTUATOR_CONTROL_TARGET (an unsigned MAVLink 2 frame)."""

    src_system: int
    src_component: int
    seq: int
    time_usec: int
    controls: tuple[float, ...]
    """The 8 normalised controls."""
    group_mlx: int
    target_system: int
    target_component: int
    frame: bytes
    """The frame as received (forwarded unchanged)."""


def decode_actuator_target(data: bytes) -> ActuatorTarget | None:
    """Decode a datagram that is exactly one unsigned MAVLink 2 SET_ACTUATOR_CONTROL_TARGET frame.

    Returns None for any other datagram (another message, MAVLink 1, signed or flagged frames, several
    frames, a length that disagrees with the header), which the caller leaves to pymavlink. Raises
    :class:`FrameError` for such a frame with a bad CRC (pymavlink refuses it the same way).
    """
    n = len(data)
    if n < HEADER_LEN + CRC_LEN or data[0] != MAGIC_V2 or data[2] != 0 or data[7:10] != _ACT_ID:
        return None
    if n != data[1] + HEADER_LEN + CRC_LEN:
        return None
    checked = data[1 : n - 2] + _ACT_EXTRA  # header after the magic byte, payload, CRC extra: one pass
    crc = _mcrf4xx(checked, 0xFFFF) if _mcrf4xx is not None else crc_x25_python(checked)
    if crc != data[n - 2] | (data[n - 1] << 8):
        raise FrameError(f"SET_ACTUATOR_CONTROL_TARGET: bad CRC {data[n - 2] | (data[n - 1] << 8):#06x}")
    if n == _ACT_FRAME_LEN:  # the usual, untruncated payload
        v = _act_unpack_from(data, HEADER_LEN)
    else:
        v = ACTUATOR_TARGET.unpack(data[HEADER_LEN : n - 2])
    # tuple.__new__ directly: what the NamedTuple's generated __new__ does, without its Python frame
    return _new_tuple(ActuatorTarget, (data[5], data[6], data[4], v[0], v[1:9], v[9], v[10], v[11], data))
