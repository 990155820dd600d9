"""The state streams framed in compiled code, for the vehicle's steady loop (pure).

ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED, GLOBAL_POSITION_INT and ACTUATOR_OUTPUT_STATUS
run on simulated time (:data:`vehicle_sim.telemetry.STREAM_CLOCK`): at their defaults, ten of the
sixteen wake-ups a second that a flying vehicle's compiled loop (:mod:`vehicle_sim.steady`) handed back
to Python were for them. :func:`stream_frame` frames each from the state as
:mod:`vehicle_sim.telemetry`'s ``*_payload`` functions pack it and a link frames it, the same bytes
(``tests/test_vehicle_streamjit.py``), so the loop sends them itself instead of returning to Python
for them.

Kinds are :data:`KINDS`' indices; :data:`KIND_OF` maps a message id to its kind.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from heliform_core.jit import njit
from heliform_core.mavfast import CRC_LEN, HEADER_LEN
from heliform_core.mavjit import finish_frame

from .geo import EARTH_RADIUS_M
from .kernels import _euler_to_quaternion

KINDS = (
    mavlink2.MAVLink_attitude_message,
    mavlink2.MAVLink_attitude_quaternion_message,
    mavlink2.MAVLink_local_position_ned_message,
    mavlink2.MAVLink_global_position_int_message,
    mavlink2.MAVLink_actuator_output_status_message,
)
K_ATTITUDE, K_ATTITUDE_QUATERNION, K_LOCAL_POSITION_NED, K_GLOBAL_POSITION_INT = range(4)
K_ACTUATOR_OUTPUT_STATUS = 4
KIND_OF = {cls.id: k for k, cls in enumerate(KINDS)}
#: Room for the longest frame (ACTUATOR_OUTPUT_STATUS: 140-byte payload), unsigned.
FRAME_BYTES = HEADER_LEN + max(cls.unpacker.size for cls in KINDS) + CRC_LEN

# Wire constants as compile-time constants of the kernel (pymavlink's, above).
_ATT_ID, _ATT_EXTRA = KINDS[0].id, KINDS[0].crc_extra
_AQ_ID, _AQ_EXTRA = KINDS[1].id, KINDS[1].crc_extra
_LPN_ID, _LPN_EXTRA = KINDS[2].id, KINDS[2].crc_extra
_GPI_ID, _GPI_EXTRA = KINDS[3].id, KINDS[3].crc_extra
_AOS_ID, _AOS_EXTRA = KINDS[4].id, KINDS[4].crc_extra
_TWO_PI = 2.0 * math.pi


@njit
def _put_u32(out: np.ndarray, off: int, v: np.int64) -> None:
    for i in range(4):
        out[off + i] = (v >> (8 * i)) & 0xFF


@njit
def _put_f32(out: np.ndarray, off: int, v: float, scratch: np.ndarray) -> None:
    """``v`` rounded to float32 (as ``struct.pack("<f")``), little-endian at ``out[off]``."""
    scratch[0] = v
    b = scratch.view(np.uint8)
    for i in range(4):
        out[off + i] = b[i]


@njit
def _clamp_int(v: float, lo: int, hi: int) -> np.int64:
    """:func:`vehicle_sim.telemetry._clamp_int`: non-finite 0, else ``round`` (half to even) clamped."""
    if not math.isfinite(v):
        return np.int64(0)
    if v > hi:
        return np.int64(hi)
    if v < lo:
        return np.int64(lo)
    return np.int64(round(v))


@njit
def stream_frame(
    kind: int,
    x: np.ndarray,
    u: np.ndarray,
    t_s: float,
    lat0_deg: float,
    lon0_deg: float,
    alt0_m: float,
    out: np.ndarray,
    seq: int,
    sysid: int,
    compid: int,
    crc_table: np.ndarray,
) -> int:
    """The unsigned frame of stream ``kind`` of state ``x`` (12,) and applied input ``u`` (4,) at ``t_s``
    [s, simulated] into ``out`` (:data:`FRAME_BYTES`); returns its length. GLOBAL_POSITION_INT is placed
    from the local NED origin (``lat0_deg``, ``lon0_deg``, ``alt0_m``) as :mod:`vehicle_sim.geo` does."""
    f = np.empty(1, np.float32)
    p = HEADER_LEN
    ms = np.int64(t_s * 1000.0) & 0xFFFFFFFF  # telemetry._ms
    if kind == K_ATTITUDE:
        _put_u32(out, p, ms)
        yaw = (x[8] + math.pi) % _TWO_PI - math.pi  # telemetry.wrap_pi
        vals = (x[6], x[7], yaw, x[9], x[10], x[11])
        for i in range(6):
            _put_f32(out, p + 4 + 4 * i, vals[i], f)
        return finish_frame(out, 28, _ATT_ID, _ATT_EXTRA, seq, sysid, compid, 0, crc_table)
    if kind == K_ATTITUDE_QUATERNION:
        _put_u32(out, p, ms)
        w, qx, qy, qz = _euler_to_quaternion(x[6], x[7], x[8])
        vals8 = (w, qx, qy, qz, x[9], x[10], x[11], 0.0, 0.0, 0.0, 0.0)
        for i in range(11):
            _put_f32(out, p + 4 + 4 * i, vals8[i], f)
        return finish_frame(out, 48, _AQ_ID, _AQ_EXTRA, seq, sysid, compid, 0, crc_table)
    if kind == K_LOCAL_POSITION_NED:
        _put_u32(out, p, ms)
        for i in range(6):
            _put_f32(out, p + 4 + 4 * i, x[i], f)
        return finish_frame(out, 28, _LPN_ID, _LPN_EXTRA, seq, sysid, compid, 0, crc_table)
    if kind == K_GLOBAL_POSITION_INT:
        # geo.ned_to_geodetic and telemetry.global_position_int_values, the same operations.
        lat = lat0_deg + math.degrees(x[0] / EARTH_RADIUS_M)
        lon = lon0_deg + math.degrees(x[1] / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
        alt = alt0_m - x[2]
        _put_u32(out, p, ms)
        big = 2**31
        _put_u32(out, p + 4, _clamp_int(lat * 1e7, -big, big - 1))
        _put_u32(out, p + 8, _clamp_int(lon * 1e7, -big, big - 1))
        _put_u32(out, p + 12, _clamp_int(alt * 1000.0, -big, big - 1))
        _put_u32(out, p + 16, _clamp_int(-x[2] * 1000.0, -big, big - 1))
        for i in range(3):
            v = _clamp_int(x[3 + i] * 100.0, -32768, 32767)
            out[p + 20 + 2 * i] = v & 0xFF
            out[p + 21 + 2 * i] = (v >> 8) & 0xFF
        hdg = _clamp_int(math.degrees(x[8] % _TWO_PI) * 100.0, 0, 35999)
        out[p + 26] = hdg & 0xFF
        out[p + 27] = (hdg >> 8) & 0xFF
        return finish_frame(out, 28, _GPI_ID, _GPI_EXTRA, seq, sysid, compid, 0, crc_table)
    if kind == K_ACTUATOR_OUTPUT_STATUS:
        usec = np.int64(t_s * 1e6)  # telemetry._us
        _put_u32(out, p, usec & 0xFFFFFFFF)
        _put_u32(out, p + 4, (usec >> 32) & 0xFFFFFFFF)
        _put_u32(out, p + 8, np.int64(0b1111))
        for i in range(32):
            _put_f32(out, p + 12 + 4 * i, u[i] if i < 4 else 0.0, f)
        return finish_frame(out, 140, _AOS_ID, _AOS_EXTRA, seq, sysid, compid, 0, crc_table)
    return 0
