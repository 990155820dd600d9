"""State -> MAVLink messages (pure), and the per-link stream schedule.

Units on the wire follow the MAVLink definitions; inside, everything is SI. Timestamps
(``time_boot_ms``, ``time_usec``, TIMESYNC ``tc1``) are *simulated* time since boot.

* Positions and velocities are those of the centre of mass in the local NED frame whose origin is
  (home_lat, home_lon, home_alt) at ground level; GLOBAL_POSITION_INT uses a flat-earth projection.
* ODOMETRY (the agent's full state): frame_id MAV_FRAME_LOCAL_NED, child_frame_id MAV_FRAME_BODY_FRD,
  position [m; NED], q = [w, x, y, z] (body FRD -> NED), **velocity in the body FRD frame** as the
  MAVLink definition of ODOMETRY requires (v_ned = R(q) v_body; the agent's
  ``agent.mavio.odometry_to_state`` undoes it), body rates [rad/s].
  Covariances are unknown (first element NaN).
* ACTUATOR_OUTPUT_STATUS: ``actuator[0:4]`` = the input actually applied after saturation, SI units
  [T N, M_phi N m, M_theta N m, T_T N]; ``active`` = 0b1111.
"""

from __future__ import annotations

import heapq
import math
import struct
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from heliform_core.attitude import euler_to_quaternion, ned_to_body
from heliform_core.mavfast import CRC_LEN, HEADER_LEN, IFLAG_SIGNED, MessageCodec, Payload, sign
from heliform_core.mavjit import CRC_TABLE

from . import geo
from .kernels import odometry_frame
from .modes import Mode, base_mode, landed_state, system_status

SENSORS = (
    mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink2.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink2.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | mavlink2.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | mavlink2.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | mavlink2.MAV_SYS_STATUS_AHRS
    | mavlink2.MAV_SYS_STATUS_SENSOR_BATTERY
    | mavlink2.MAV_SYS_STATUS_PREARM_CHECK
)

HEALTH = SENSORS | mavlink2.MAV_SYS_STATUS_GEOFENCE
"""SYS_STATUS health: every sensor healthy, and the geofence too, which is not present and so never
breached. ArduPilot reports a subsystem that has not failed as healthy, and MAVProxy announces "fence
breach" on a vehicle whose fence health bit is clear."""

CAPABILITIES = (
    mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink2.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink2.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | getattr(mavlink2, "MAV_PROTOCOL_CAPABILITY_SET_ACTUATOR_TARGET", 0)
)

#: heliform version 0.1.0 as AUTOPILOT_VERSION flight_sw_version (major.minor.patch.type, type 0 = dev).
FLIGHT_SW_VERSION = (0 << 24) | (1 << 16) | (0 << 8) | 0

_NAN_COV = [math.nan] + [0.0] * 20


@dataclass(frozen=True)
class GeoOrigin:
    """Geodetic position of the local NED origin (ground level)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


# --- small conversions ----------------------------------------------------------------------------
def wrap_pi(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _clamp_int(v: float, lo: int, hi: int) -> int:
    if not math.isfinite(v):
        return 0
    return max(lo, min(hi, round(v)))


def _ms(t_s: float) -> int:
    return int(t_s * 1000.0) & 0xFFFFFFFF


def _us(t_s: float) -> int:
    return int(t_s * 1e6)


# --- messages -------------------------------------------------------------------------------------
def heartbeat(mode: Mode) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_HELICOPTER,
        mavlink2.MAV_AUTOPILOT_GENERIC,
        base_mode(mode),
        int(mode),
        system_status(mode),
        3,
    )


def attitude_values(t_s: float, s: list[float]) -> tuple[float, ...]:
    """ATTITUDE fields (wire order = constructor order) of the state ``s`` (12 floats)."""
    return (_ms(t_s), s[6], s[7], wrap_pi(s[8]), s[9], s[10], s[11])


def attitude(t_s: float, x: np.ndarray) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_attitude_message(*attitude_values(t_s, x.tolist()))


def attitude_quaternion_values(t_s: float, s: list[float]) -> tuple[float, ...]:
    """ATTITUDE_QUATERNION fields in wire order (``repr_offset_q`` flattened, zero)."""
    w, qx, qy, qz = euler_to_quaternion(s[6], s[7], s[8])
    return (_ms(t_s), w, qx, qy, qz, s[9], s[10], s[11], 0.0, 0.0, 0.0, 0.0)


def attitude_quaternion(t_s: float, x: np.ndarray) -> mavlink2.MAVLink_message:
    v = attitude_quaternion_values(t_s, x.tolist())
    return mavlink2.MAVLink_attitude_quaternion_message(*v[:8], list(v[8:]))


def local_position_ned_values(t_s: float, s: list[float]) -> tuple[float, ...]:
    """LOCAL_POSITION_NED fields (wire order = constructor order)."""
    return (_ms(t_s), s[0], s[1], s[2], s[3], s[4], s[5])


def local_position_ned(t_s: float, x: np.ndarray) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_local_position_ned_message(*local_position_ned_values(t_s, x.tolist()))


def global_position_int_values(t_s: float, s: list[float], origin: GeoOrigin) -> tuple[int, ...]:
    """GLOBAL_POSITION_INT fields (wire order = constructor order)."""
    lat, lon, alt = geo.ned_to_geodetic(s[0], s[1], s[2], origin.lat_deg, origin.lon_deg, origin.alt_m)
    hdg = _clamp_int(math.degrees(s[8] % (2 * math.pi)) * 100.0, 0, 35999)
    return (
        _ms(t_s),
        _clamp_int(lat * 1e7, -(2**31), 2**31 - 1),
        _clamp_int(lon * 1e7, -(2**31), 2**31 - 1),
        _clamp_int(alt * 1000.0, -(2**31), 2**31 - 1),
        _clamp_int(-s[2] * 1000.0, -(2**31), 2**31 - 1),
        _clamp_int(s[3] * 100.0, -32768, 32767),
        _clamp_int(s[4] * 100.0, -32768, 32767),
        _clamp_int(s[5] * 100.0, -32768, 32767),
        hdg,
    )


def global_position_int(t_s: float, x: np.ndarray, origin: GeoOrigin) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_global_position_int_message(*global_position_int_values(t_s, x.tolist(), origin))


def odometry_values(t_s: float, s: list[float]) -> tuple[float, ...]:
    """The varying ODOMETRY fields in wire order: time_usec, x, y, z, q[4], v_body[3], rates[3]."""
    phi, theta, psi = s[6], s[7], s[8]
    vbx, vby, vbz = ned_to_body(phi, theta, psi, s[3], s[4], s[5])
    w, qx, qy, qz = euler_to_quaternion(phi, theta, psi)
    return (_us(t_s), s[0], s[1], s[2], w, qx, qy, qz, vbx, vby, vbz, s[9], s[10], s[11])


def odometry(t_s: float, x: np.ndarray) -> mavlink2.MAVLink_message:
    v = odometry_values(t_s, x.tolist())
    return mavlink2.MAVLink_odometry_message(
        v[0], mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, v[1], v[2], v[3], list(v[4:8]),
        *v[8:14], _NAN_COV, _NAN_COV, 0, mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
    )  # fmt: skip


# --- the same, packed by hand (heliform_core.mavfast; byte-identical, tested) ------------------------
_ATTITUDE = MessageCodec(mavlink2.MAVLink_attitude_message)
_ATTITUDE_QUATERNION = MessageCodec(mavlink2.MAVLink_attitude_quaternion_message)
_LOCAL_POSITION_NED = MessageCodec(mavlink2.MAVLink_local_position_ned_message)
_GLOBAL_POSITION_INT = MessageCodec(mavlink2.MAVLink_global_position_int_message)
ODOMETRY = MessageCodec(mavlink2.MAVLink_odometry_message)
#: ODOMETRY's payload: the varying head, then covariances and flags that never change.
_ODOMETRY_HEAD = struct.Struct("<Q13f")
_ODOMETRY_TAIL = struct.pack(
    "<42fBBBBb", *_NAN_COV, *_NAN_COV, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, 0,
    mavlink2.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
)  # fmt: skip
assert _ODOMETRY_HEAD.size + len(_ODOMETRY_TAIL) == ODOMETRY.size


def attitude_payload(t_s: float, s: list[float]) -> Payload:
    return _ATTITUDE.pack(*attitude_values(t_s, s))


def attitude_quaternion_payload(t_s: float, s: list[float]) -> Payload:
    return _ATTITUDE_QUATERNION.pack(*attitude_quaternion_values(t_s, s))


def local_position_ned_payload(t_s: float, s: list[float]) -> Payload:
    return _LOCAL_POSITION_NED.pack(*local_position_ned_values(t_s, s))


def global_position_int_payload(t_s: float, s: list[float], origin: GeoOrigin) -> Payload:
    return _GLOBAL_POSITION_INT.pack(*global_position_int_values(t_s, s, origin))


def odometry_payload(t_s: float, s: list[float]) -> Payload:
    """ODOMETRY of the state ``s`` (12 floats, e.g. ``x.tolist()``), as :func:`odometry` but packed."""
    return Payload(ODOMETRY, _ODOMETRY_HEAD.pack(*odometry_values(t_s, s)) + _ODOMETRY_TAIL)


#: A whole ODOMETRY frame with the constant payload tail in place (the kernel fills in the rest).
ODOMETRY_TEMPLATE = np.frombuffer(
    bytes(HEADER_LEN + _ODOMETRY_HEAD.size) + _ODOMETRY_TAIL + bytes(CRC_LEN), dtype=np.uint8
).copy()
#: Where the kernel frames (copied out at once; one vehicle loop per process, no threads share it).
_ODOMETRY_SCRATCH = np.zeros_like(ODOMETRY_TEMPLATE)


class OdometryFrame(NamedTuple):
    """ODOMETRY of a state snapshot, framed per link in one compiled call (the 100 Hz stream).

    The same bytes as framing :func:`odometry_payload` of the same state (``tests/test_mavfast.py``);
    links frame it like a :class:`~heliform_core.mavfast.Payload`.
    """

    t_s: float
    """Simulated time [s]."""
    x: np.ndarray
    """The 12-state (a copy)."""

    def get_type(self) -> str:
        return ODOMETRY.name

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's spelling
        return ODOMETRY.msg_id

    def frame(self, seq: int, sysid: int, compid: int, signing: Any = None) -> bytes:
        """The frame with this sequence number and source, signed if ``signing.sign_outgoing``."""
        signed = signing is not None and signing.sign_outgoing
        out = _ODOMETRY_SCRATCH
        n = odometry_frame(
            self.x, self.t_s, ODOMETRY_TEMPLATE, out, seq, sysid, compid,
            IFLAG_SIGNED if signed else 0, ODOMETRY.msg_id, ODOMETRY.crc_extra, CRC_TABLE,
        )  # fmt: skip
        data = out[:n].tobytes()
        return sign(data, signing) if signed else data

    def to_message(self, sysid: int = 0, compid: int = 0, seq: int = 0) -> mavlink2.MAVLink_message:
        """The pymavlink message a receiver decodes from this frame."""
        return mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid).decode(
            bytearray(self.frame(seq, sysid, compid))
        )


def odometry_frame_of(t_s: float, x: np.ndarray) -> OdometryFrame:
    """:class:`OdometryFrame` of the state ``x`` (12,) at ``t_s`` [s] (copies ``x``)."""
    return OdometryFrame(t_s, x.copy())


def actuator_output_status(t_s: float, u: np.ndarray) -> mavlink2.MAVLink_message:
    act = [float(u[0]), float(u[1]), float(u[2]), float(u[3])] + [0.0] * 28
    return mavlink2.MAVLink_actuator_output_status_message(_us(t_s), 0b1111, act)


def sys_status(load_permille: int, errors_comm: int, dropped_setpoints: int) -> mavlink2.MAVLink_message:
    """SYS_STATUS: every simulated sensor present, enabled and healthy (:data:`HEALTH`); errors_comm = bad
    frames received, errors_count1 = setpoints dropped as invalid."""
    return mavlink2.MAVLink_sys_status_message(
        SENSORS,
        SENSORS,
        HEALTH,
        max(0, min(1000, load_permille)),
        16800,
        -1,
        100,
        0,
        errors_comm & 0xFFFF,
        dropped_setpoints & 0xFFFF,
        0,
        0,
        0,
    )


def extended_sys_state(mode: Mode, landed: bool) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_extended_sys_state_message(
        mavlink2.MAV_VTOL_STATE_UNDEFINED, landed_state(mode, landed)
    )


def home_position(
    t_s: float, home_ned_m: tuple[float, float, float], origin: GeoOrigin
) -> mavlink2.MAVLink_message:
    lat, lon, alt = geo.ned_to_geodetic(*home_ned_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
    msg = mavlink2.MAVLink_home_position_message(
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt * 1000.0),
        home_ned_m[0],
        home_ned_m[1],
        home_ned_m[2],
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
    )
    msg.time_usec = _us(t_s)
    return msg


def autopilot_version(uid: int) -> mavlink2.MAVLink_message:
    uid2 = list(uid.to_bytes(8, "little")) + [0] * 10
    return mavlink2.MAVLink_autopilot_version_message(
        CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, uid, uid2
    )


#: PROTOCOL_VERSION (id 300, common.xml since 2017), which the installed pymavlink's dialects lack: its
#: fields in wire order and CRC extra (217, computed from the definition by the generator's rule).
PROTOCOL_VERSION = MessageCodec.of_layout(300, "PROTOCOL_VERSION", 217, struct.Struct("<HHH8s8s"))
#: MAVLink 2 only (version x100: 200), as the vehicle speaks nothing else (README).
MAVLINK_VERSION_X100 = 200


def protocol_version() -> Payload:
    """PROTOCOL_VERSION: version, min and max 2.0, no spec or library hash (zeros: unknown). The
    version handshake of QGroundControl and the MAVLink guide: a node must answer a request for it."""
    v = MAVLINK_VERSION_X100
    return PROTOCOL_VERSION.pack(v, v, v, bytes(8), bytes(8))


def statustext(severity: int, text: str) -> list[mavlink2.MAVLink_message]:
    """STATUSTEXT message(s): one if it fits in 50 bytes, else chunks sharing an id."""
    data = text.encode("ascii", "replace")
    if len(data) <= 50:
        return [mavlink2.MAVLink_statustext_message(severity, data)]
    chunk_id = (hash(text) & 0xFFFE) + 1
    return [
        mavlink2.MAVLink_statustext_message(severity, data[i : i + 50], chunk_id, n)
        for n, i in enumerate(range(0, len(data), 50))
    ]


# --- schedule -------------------------------------------------------------------------------------
SIM, WALL = "sim", "wall"

#: Which clock each stream runs on: state at simulated-time rates (so a controller sees its rate at
#: any --speed); housekeeping on the wall clock (so GCS link timeouts keep working).
STREAM_CLOCK = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: WALL,  # (first: of several due at once, it leaves first)
    mavlink2.MAVLINK_MSG_ID_SYS_STATUS: WALL,
    mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: WALL,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: WALL,
    mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT: WALL,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: SIM,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: SIM,
    mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: SIM,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: SIM,
    mavlink2.MAVLINK_MSG_ID_ODOMETRY: SIM,
    mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: SIM,
}

#: Default rates [Hz] per link role (0: off until SET_MESSAGE_INTERVAL). ODOMETRY on onboard is HF_ODOM_HZ.
DEFAULT_RATES_HZ = {
    "gcs": {
        mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
        mavlink2.MAVLINK_MSG_ID_ATTITUDE: 10.0,
        mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 5.0,
        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 10.0,
        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
        mavlink2.MAVLINK_MSG_ID_ODOMETRY: 0.0,
        mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 2.0,
    },
    "onboard": {
        mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
        mavlink2.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
        mavlink2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
        mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
        mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
        mavlink2.MAVLINK_MSG_ID_ATTITUDE: 0.0,
        mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0.0,
        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.0,
        mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 1.0,
        mavlink2.MAVLINK_MSG_ID_ODOMETRY: 100.0,
        mavlink2.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS: 2.0,
    },
}


_ODOMETRY_ID = mavlink2.MAVLINK_MSG_ID_ODOMETRY
GRID_EPS_S = 1e-9
"""How much earlier than its grid instant a stream is due [s]: k·interval is not exact in binary (3 × 0.1
is 0.30000000000000004), and a wake-up at 0.3 must find every stream of that instant due at once."""


def grid_after(now_s: float, interval_s: float) -> float:
    """The first instant of the grid ``k · interval_s`` after ``now_s`` (less :data:`GRID_EPS_S`).

    Streams are due on grids anchored at 0 of their clock, not one interval after they last went out,
    so that the 10, 5, 2 and 1 Hz streams of both links fall due on the same wake-ups, after a stall or a
    rate change too: each instant at which something besides ODOMETRY is due is a wake-up the vehicle's
    compiled steady loop hands back to Python (docs/scale.md counts them). A late wake-up skips the
    instants it missed: no burst after a stall.
    """
    return (math.floor(now_s / interval_s + 1e-6) + 1) * interval_s - GRID_EPS_S


#: Position of each stream in :data:`STREAM_CLOCK` (several ids due at once come out in this order).
_STREAM_ORDER = {mid: k for k, mid in enumerate(STREAM_CLOCK)}


class StreamSchedule:
    """Which streamed messages are due on one link; intervals per message id.

    ``set_interval(id, interval_s)``: > 0 sets it, 0 restores the default, < 0 disables.
    The enabled streams wait in one heap per clock (next time, order, id), so a wake-up costs what is
    due (ODOMETRY on most), not a pass over every stream.
    """

    def __init__(self, defaults_hz: dict[int, float]) -> None:
        self.defaults_hz = dict(defaults_hz)
        self.interval_s: dict[int, float] = {}
        self._next: dict[int, float] = {}
        self._heaps: dict[str, list[tuple[float, int, int]]] = {SIM: [], WALL: []}
        self._sim_heap = self._heaps[SIM]
        self._wall_heap = self._heaps[WALL]
        self.fastest_s = {SIM: math.inf, WALL: math.inf}
        self.changes = 0
        for mid in STREAM_CLOCK:
            self.set_interval(mid, 0.0)

    def set_default_rate(self, msg_id: int, rate_hz: float) -> None:
        """Change a default (e.g. HF_ODOM_HZ) and apply it if the stream is at its default."""
        at_default = self.interval_s.get(msg_id) == self._default_interval(msg_id)
        self.defaults_hz[msg_id] = rate_hz
        if at_default:
            self.set_interval(msg_id, 0.0)

    def _default_interval(self, msg_id: int) -> float:
        hz = self.defaults_hz.get(msg_id, 0.0)
        return 1.0 / hz if hz > 0 else -1.0

    def set_interval(self, msg_id: int, interval_s: float) -> None:
        if msg_id not in STREAM_CLOCK:
            raise KeyError(msg_id)
        self.interval_s[msg_id] = self._default_interval(msg_id) if interval_s == 0 else interval_s
        self._next[msg_id] = -math.inf
        fastest = {SIM: math.inf, WALL: math.inf}
        for heap in self._heaps.values():
            heap.clear()
        for mid, iv in self.interval_s.items():
            if iv > 0:
                clock = STREAM_CLOCK[mid]
                heapq.heappush(self._heaps[clock], (self._next[mid], _STREAM_ORDER[mid], mid))
                fastest[clock] = min(fastest[clock], iv)
        self.fastest_s = fastest
        """Shortest enabled interval [s] per clock (``SIM``, ``WALL``; inf: none)."""
        self.changes += 1

    def due(self, wall_s: float, sim_s: float) -> list[int]:
        """Ids due now; each is rescheduled one interval later (no bursts after a stall)."""
        sim_heap, wall_heap = self._sim_heap, self._wall_heap
        sim_due = sim_heap and sim_heap[0][0] <= sim_s
        if not sim_due and not (wall_heap and wall_heap[0][0] <= wall_s):
            return []
        out: list[int] = []
        for heap, now in ((sim_heap, sim_s), (wall_heap, wall_s)):
            if not heap or heap[0][0] > now:
                continue
            ready = [heapq.heappop(heap)]
            while heap and heap[0][0] <= now:
                ready.append(heapq.heappop(heap))
            interval, nexts = self.interval_s, self._next
            for nxt, order, mid in ready:
                iv = interval[mid]
                if mid == _ODOMETRY_ID:  # (as the fast paths reschedule it, every wake-up)
                    nxt = now + iv if now - nxt > iv else nxt + iv
                else:
                    nxt = grid_after(now, iv)
                nexts[mid] = nxt
                heapq.heappush(heap, (nxt, order, mid))
                out.append(mid)
        if len(out) > 1:
            out.sort(key=_STREAM_ORDER.__getitem__)
        return out
