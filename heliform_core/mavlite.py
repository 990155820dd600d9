"""Hand-rolled MAVLink 2 framing for a control loop's hot messages (pure; byte-identical to pymavlink).

pymavlink builds a message object for every frame: decoding one ODOMETRY costs ~20 µs and building and
packing one SET_ACTUATOR_CONTROL_TARGET ~30 µs on the reference machine, several times the control
law. Here a datagram holding exactly one MAVLink 2 frame is checked (length, CRC with the message's
CRC extra) and split into header fields and payload without any objects, the few fields a controller
reads are unpacked with one ``struct`` call, and outgoing frames are packed from a payload exactly as
pymavlink's ``MAVLink_message._pack`` does (trailing-zero truncation, header, CRC, and the MAVLink 2
signature when the packer signs: the framing of :class:`heliform_core.mavfast.MessageCodec`) —
``tests/test_core_mavlite.py`` checks both directions against pymavlink for arbitrary values, sequence
numbers and signing states. This module is the receiving side's fast path (and the per-link ``mav``
packer's); :mod:`heliform_core.mavfast` frames messages and decodes the vehicle's setpoints.

Signing on receive (:func:`accept`) is pymavlink's own check (``MAVLink.check_signature``, the same
per-stream replay timestamps and counters), so a parser may mix this fast path and ``decode``.
Anything unusual (several frames in one datagram, MAVLink 1, a bad CRC, an unknown message id) is left
to the robust parser (:mod:`heliform_core.mavframes`): :func:`single_frame` returns None for it.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

from .mavfast import HEADER_LEN, SIGNATURE_LEN, MessageCodec, crc_x25

_CRC = struct.Struct("<H")

MSG_ODOMETRY = mavlink2.MAVLINK_MSG_ID_ODOMETRY
MSG_SET_ACTUATOR_CONTROL_TARGET = mavlink2.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET

#: CRC extra per message id of the common dialect.
CRC_EXTRA: dict[int, int] = {mid: cls.crc_extra for mid, cls in mavlink2.mavlink_map.items()}
_CODECS: dict[int, MessageCodec] = {}

_ODOM_LEN = mavlink2.MAVLink_odometry_message.unpacker.size  # 233: the untruncated payload
# x, y, z [m], q[4], vx, vy, vz, rollspeed, pitchspeed, yawspeed at offset 8; frame ids at 228, 229.
_ODOM_FIELDS = struct.Struct("<8x13f168xBB")
_SACT = mavlink2.MAVLink_set_actuator_control_target_message.unpacker  # <Q8fBBB


class Frame(NamedTuple):
    """One MAVLink 2 frame's header fields and payload (as sent: trailing zeros may be truncated)."""

    msgid: int
    sysid: int
    compid: int
    seq: int
    signed: bool
    payload: bytes


def single_frame(data: bytes) -> Frame | None:
    """The frame if ``data`` is exactly one whole MAVLink 2 frame of a known message with a valid CRC
    (its signature, if any, is not checked here: see :func:`accept`); otherwise None."""
    n = len(data)
    if n < HEADER_LEN + 2 or data[0] != 0xFD:
        return None
    plen, incompat = data[1], data[2]
    signed = bool(incompat & mavlink2.MAVLINK_IFLAG_SIGNED)
    end = HEADER_LEN + plen
    if end + 2 + (SIGNATURE_LEN if signed else 0) != n:
        return None
    msgid = data[7] | data[8] << 8 | data[9] << 16
    extra = CRC_EXTRA.get(msgid)
    if extra is None:
        return None
    if crc_x25(bytes((extra,)), crc_x25(data[1:end])) != _CRC.unpack_from(data, end)[0]:
        return None
    return Frame(msgid, data[5], data[6], data[4], signed, data[HEADER_LEN:end])


def accept(mav: mavlink2.MAVLink, data: bytes, frame: Frame) -> bool:
    """Whether ``mav``'s signing set-up accepts this frame — pymavlink's ``decode`` logic and counters
    (``sig_count``, ``goodsig_count``, ``badsig_count``, ``unsigned_count``, ``reject_count``, the
    per-stream replay timestamps). Without a key every frame is accepted."""
    sg = mav.signing
    if frame.signed:
        sg.sig_count += 1
    if sg.secret_key is None:
        return True
    ok = False
    if frame.signed:
        ok = mav.check_signature(bytearray(data), frame.sysid, frame.compid)
        if ok:
            sg.goodsig_count += 1
        else:
            sg.badsig_count += 1
    if not ok and sg.allow_unsigned_callback is not None:
        ok = bool(sg.allow_unsigned_callback(mav, frame.msgid))
        if ok:
            sg.unsigned_count += 1
        else:
            sg.reject_count += 1
    return ok


class Odometry(NamedTuple):
    """The ODOMETRY fields a controller reads (MAVLink units: m, m/s, rad/s; frames as MAV_FRAME ids)."""

    x: float
    y: float
    z: float
    q: tuple[float, float, float, float]
    vx: float
    vy: float
    vz: float
    rollspeed: float
    pitchspeed: float
    yawspeed: float
    frame_id: int
    child_frame_id: int


def odometry(payload: bytes) -> Odometry:
    """An ODOMETRY payload's fields (a truncated payload is zero-extended, as MAVLink 2 defines)."""
    if len(payload) < _ODOM_LEN:
        payload = payload + bytes(_ODOM_LEN - len(payload))
    x, y, z, q0, q1, q2, q3, vx, vy, vz, p, q, r, frame, child = _ODOM_FIELDS.unpack_from(payload)
    return Odometry(x, y, z, (q0, q1, q2, q3), vx, vy, vz, p, q, r, frame, child)


def pack(mav: mavlink2.MAVLink, msgid: int, payload: bytes) -> bytes:
    """A frame from ``mav`` (its seq, source ids and signing) — what pymavlink's ``msg.pack(mav)``
    returns for a message with this packed payload, signature and signing timestamp step included."""
    codec = _CODECS.get(msgid)
    if codec is None:
        codec = _CODECS[msgid] = MessageCodec(mavlink2.mavlink_map[msgid])
    return codec.frame(payload, mav.seq, mav.srcSystem, mav.srcComponent, mav.signing)


def set_actuator_control_target(
    mav: mavlink2.MAVLink,
    time_usec: int,
    group_mlx: int,
    target_system: int,
    target_component: int,
    controls: tuple[float, float, float, float, float, float, float, float],
) -> bytes:
    """A SET_ACTUATOR_CONTROL_TARGET frame, byte for byte what pymavlink packs for these fields."""
    payload = _SACT.pack(time_usec, *controls, group_mlx, target_system, target_component)
    return pack(mav, MSG_SET_ACTUATOR_CONTROL_TARGET, payload)
