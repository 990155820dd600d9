"""MAVLink pieces the agent needs (pure): own state from ODOMETRY, setpoints out, int params.

SET_ACTUATOR_CONTROL_TARGET, group 0: ``controls[0:4] = u / full_scale`` with the full-scale values of
:meth:`heliform_core.params.ActuatorLimits.full_scale` (T / 30 N, M_phi / 5 N m, M_theta / 5 N m,
T_T / 5 N); the rest 0.

Both run every control tick, so they are plain float arithmetic (a numpy call per 3-vector costs more
than the math) and the setpoint is packed as :mod:`heliform_core.mavlite` packs it, byte-identical to
pymavlink (an unsigned one inline, with a single CRC call; ``tests/test_agent_mavio.py``). Likewise the
own vehicle's unsigned ODOMETRY on a link without a key is checked and decoded by :func:`triage` in one
frame, every step of the general path (frame, CRC, signing check, fields, state) inline.
"""

from __future__ import annotations

import math
import struct
from enum import IntEnum

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from heliform_core import mavfast, mavlite
from heliform_core.params import DEFAULT_LIMITS, ActuatorLimits

_FRAME_LOCAL_NED = mavlink2.MAV_FRAME_LOCAL_NED
_FRAME_BODY_FRD = mavlink2.MAV_FRAME_BODY_FRD


class BadOdometry(ValueError):
    """An ODOMETRY that cannot be turned into a state (non-finite, unknown frame)."""


def odometry_to_state(msg: mavlite.Odometry | mavlink2.MAVLink_odometry_message) -> np.ndarray:
    """The 12-state of an ODOMETRY: position NED, velocity (child frame BODY_FRD or LOCAL_NED), q, rates."""
    q0, q1, q2, q3 = msg.q
    return _state(
        msg.x, msg.y, msg.z, q0, q1, q2, q3, msg.vx, msg.vy, msg.vz,
        msg.rollspeed, msg.pitchspeed, msg.yawspeed, msg.frame_id, msg.child_frame_id,
    )  # fmt: skip


def _state(
    x: float, y: float, z: float, qw: float, qx: float, qy: float, qz: float, vx: float, vy: float,
    vz: float, p: float, q: float, r: float, frame_id: int, child_frame_id: int,
) -> np.ndarray:  # fmt: skip
    """:func:`odometry_to_state` of ODOMETRY's fields, plain float arithmetic in one frame (every tick)."""
    total = x + y + z + vx + vy + vz + p + q + r + qw + qx + qy + qz
    # One sum instead of 13 isfinite calls; exact: a finite sum means every value is finite.
    if total - total != 0.0 and not all(map(math.isfinite, (x, y, z, vx, vy, vz, p, q, r, qw, qx, qy, qz))):
        raise BadOdometry("ODOMETRY holds non-finite values")
    if frame_id != _FRAME_LOCAL_NED:
        raise BadOdometry(f"ODOMETRY frame_id {frame_id} is not MAV_FRAME_LOCAL_NED")
    # heliform_core.attitude.quaternion_to_euler, inline (the same operations, so the same numbers).
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if not (n > 0.0 and n - n == 0.0):  # a zero quaternion (or one whose norm overflows)
        raise BadOdometry(f"ODOMETRY not a rotation quaternion: {(qw, qx, qy, qz)}")
    qw, qx, qy, qz = qw / n, qx / n, qy / n, qz / n
    phi = math.atan2(2 * (qw * qx + qy * qz), 1 - 2 * (qx * qx + qy * qy))
    st_ = 2 * (qw * qy - qz * qx)
    theta = math.asin(-1.0 if st_ < -1.0 else 1.0 if st_ > 1.0 else st_)
    psi = math.atan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    if child_frame_id == _FRAME_BODY_FRD:
        # v_ned = R_0B(phi, theta, psi) v_body (Eq. 1, as heliform_core.model.rotation)
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        cp, sp = math.cos(psi), math.sin(psi)
        vx, vy, vz = (
            cp * ct * vx + (-sp * cf + cp * st * sf) * vy + (sp * sf + cp * st * cf) * vz,
            sp * ct * vx + (cp * cf + sp * st * sf) * vy + (-cp * sf + sp * st * cf) * vz,
            -st * vx + ct * sf * vy + ct * cf * vz,
        )
    elif child_frame_id != _FRAME_LOCAL_NED:
        raise BadOdometry(f"ODOMETRY child_frame_id {child_frame_id} is not BODY_FRD or LOCAL_NED")
    return np.array([x, y, z, vx, vy, vz, phi, theta, psi, p, q, r])


def _clip1(v: float) -> float:
    # np.clip's semantics on a scalar: NaN stays NaN, infinities go to the bounds.
    return -1.0 if v < -1.0 else 1.0 if v > 1.0 else v


def setpoint_controls(
    u: np.ndarray, limits: ActuatorLimits = DEFAULT_LIMITS
) -> tuple[float, float, float, float, float, float, float, float]:
    """SET_ACTUATOR_CONTROL_TARGET's 8 controls for input u: ``u / full_scale`` clipped to [-1, 1], then 0."""
    a, b, c, d = (float(v) for v in u[:4])
    return (
        _clip1(a / limits.thrust_max_n), _clip1(b / limits.m_phi_max_nm), _clip1(c / limits.m_theta_max_nm),
        _clip1(d / limits.tail_thrust_max_n), 0.0, 0.0, 0.0, 0.0,
    )  # fmt: skip


def setpoint(
    u: np.ndarray, time_usec: int, target_system: int, limits: ActuatorLimits = DEFAULT_LIMITS
) -> mavlink2.MAVLink_message:
    controls = list(setpoint_controls(u, limits))
    return mavlink2.MAVLink_set_actuator_control_target_message(time_usec, 0, target_system, 1, controls)


_SACT = mavlink2.MAVLink_set_actuator_control_target_message
_SACT_PAYLOAD = _SACT.unpacker  # <Q8fBBB, wire order
_SACT_EXTRA = bytes((_SACT.crc_extra,))
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_mcrf4xx = mavfast._mcrf4xx


def setpoint_frame(
    mav: mavlink2.MAVLink,
    u: np.ndarray,
    time_usec: int,
    target_system: int,
    limits: ActuatorLimits = DEFAULT_LIMITS,
) -> bytes:
    """``setpoint(u, time_usec, target_system, limits).pack(mav)``, without building the message."""
    if mav.signing.sign_outgoing or _mcrf4xx is None:
        return mavlite.set_actuator_control_target(
            mav, time_usec, 0, target_system, 1, setpoint_controls(u, limits)
        )
    # Unsigned (every tick of a fleet without keys): setpoint_controls and mavlite.pack inline, with
    # one CRC call over header, payload and CRC extra (as heliform_core.mavfast frames).
    a, b, c, d = u[:4].tolist()
    a /= limits.thrust_max_n
    b /= limits.m_phi_max_nm
    c /= limits.m_theta_max_nm
    d /= limits.tail_thrust_max_n
    payload = _SACT_PAYLOAD.pack(
        time_usec,
        -1.0 if a < -1.0 else 1.0 if a > 1.0 else a, -1.0 if b < -1.0 else 1.0 if b > 1.0 else b,
        -1.0 if c < -1.0 else 1.0 if c > 1.0 else c, -1.0 if d < -1.0 else 1.0 if d > 1.0 else d,
        0.0, 0.0, 0.0, 0.0, 0, target_system, 1,
    )  # fmt: skip
    body = payload.rstrip(b"\x00") or payload[:1]  # MAVLink 2 drops trailing zeros (keeps one byte)
    frame = _HEADER.pack(
        0xFD, len(body), 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, _SACT.id & 0xFFFF, _SACT.id >> 16
    ) + body  # fmt: skip
    return frame + _CRC.pack(_mcrf4xx(frame[1:] + _SACT_EXTRA, 0xFFFF))


def _ids(*names: str) -> frozenset[int]:
    return frozenset(getattr(mavlink2, f"MAVLINK_MSG_ID_{n}") for n in names)


#: What the agent decodes with pymavlink and hands to its protocol handling (``Agent._handle``), besides
#: ODOMETRY (decoded by hand). Every other message from the vehicle (SYS_STATUS, HOME_POSITION,
#: GLOBAL_POSITION_INT, ACTUATOR_OUTPUT_STATUS, the GCS's forwarded traffic, ...) is checked (CRC,
#: signature) and dropped without building a message object. A new message the agent handles goes here.
DECODED = _ids(
    "HEARTBEAT", "PARAM_VALUE", "COMMAND_INT", "COMMAND_LONG", "COMMAND_ACK", "TIMESYNC"
) | frozenset(getattr(mavlink2, n) for n in dir(mavlink2) if n.startswith("MAVLINK_MSG_ID_MISSION_"))


class Triage(IntEnum):
    """What :func:`triage` made of a datagram from the vehicle."""

    DECODE = 0
    """Not handled here: parse it with :func:`heliform_core.mavframes.parse_datagram`."""
    DROP = 1
    """A valid frame the agent does not use."""
    BAD = 2
    """A frame refused by the signing check (a bad frame)."""
    ODOMETRY = 3
    """The own vehicle's ODOMETRY; the state comes with it."""
    BAD_ODOMETRY = 4
    """The own vehicle's ODOMETRY, unusable (non-finite, unknown frame)."""


def triage(rx: mavlink2.MAVLink, data: bytes, sysid: int) -> tuple[Triage, np.ndarray | None]:
    """The fast path of the agent's vehicle link: one datagram holding one MAVLink 2 frame is checked
    (CRC, and the signature with ``rx``'s signing set-up) and, unless it is in :data:`DECODED`, used or
    dropped without pymavlink's decoder. Everything else (several frames, MAVLink 1, bad CRC) is DECODE."""
    n = len(data)
    if (
        n > _ODOM_MIN
        and data[7] == _ODOM_ID0
        and data[8] == _ODOM_ID1
        and data[9] == 0
        and data[0] == 0xFD
        and data[2] == 0
        and data[5] == sysid
        and data[1] + 12 == n
        and _mcrf4xx is not None
        and rx.signing.secret_key is None
    ):
        # The own vehicle's unsigned ODOMETRY on a link without a key (mavlite.accept passes it without
        # counting anything): checked and decoded in this one frame, the general path's every step inline.
        if _mcrf4xx(data[1 : n - 2] + _ODOM_EXTRA, 0xFFFF) != data[n - 2] | data[n - 1] << 8:
            return Triage.DECODE, None  # a bad CRC: the robust parser counts it
        if n < _ODOM_FULL:
            data = data[: n - 2] + bytes(_ODOM_FULL - n)  # truncated trailing zeros, restored
        f = _ODOM_FIELDS.unpack_from(data, mavlite.HEADER_LEN)
        try:
            return Triage.ODOMETRY, _state(*f)
        except BadOdometry:
            return Triage.BAD_ODOMETRY, None
    fr = mavlite.single_frame(data)
    if fr is None or fr.msgid in DECODED:
        return Triage.DECODE, None
    if not mavlite.accept(rx, data, fr):
        return Triage.BAD, None
    if fr.msgid != mavlite.MSG_ODOMETRY or fr.sysid != sysid:
        return Triage.DROP, None
    try:
        return Triage.ODOMETRY, odometry_to_state(mavlite.odometry(fr.payload))
    except BadOdometry:
        return Triage.BAD_ODOMETRY, None


_ODOM_ID0, _ODOM_ID1 = mavlite.MSG_ODOMETRY & 0xFF, mavlite.MSG_ODOMETRY >> 8
_ODOM_EXTRA = bytes((mavlite.CRC_EXTRA[mavlite.MSG_ODOMETRY],))
_ODOM_FIELDS = struct.Struct("<8x13f168xBB")  # as mavlite's: x .. yawspeed at 8, frame ids at 228, 229
_ODOM_FULL = mavlite.HEADER_LEN + mavlite._ODOM_LEN + 2  # header, untruncated payload, CRC
_ODOM_MIN = mavlite.HEADER_LEN + 2


def param_int(value: float) -> int:
    """An int32 parameter from PARAM_VALUE's float field (bytewise encoding, as PX4/MAVSDK use)."""
    return int(struct.unpack("<i", struct.pack("<f", value))[0])
