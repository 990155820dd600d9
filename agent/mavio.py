"""MAVLink pieces the agent needs (pure): own state from ODOMETRY, setpoints out, int params.

SET_ACTUATOR_CONTROL_TARGET, group 0: ``controls[0:4] = u / full_scale`` with the full-scale values of
:meth:`heliform_core.params.ActuatorLimits.full_scale` (T / 30 N, M_phi / 5 N m, M_theta / 5 N m,
T_T / 5 N); the rest 0.
"""

from __future__ import annotations

import math
import struct

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from heliform_core.attitude import quaternion_to_euler
from heliform_core.model import rotation
from heliform_core.params import DEFAULT_LIMITS, ActuatorLimits


class BadOdometry(ValueError):
    """An ODOMETRY that cannot be turned into a state (non-finite, unknown frame)."""


def odometry_to_state(msg: mavlink2.MAVLink_message) -> np.ndarray:
    """The 12-state of an ODOMETRY: position NED, velocity (child frame BODY_FRD or LOCAL_NED), q, rates."""
    vals = [msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.rollspeed, msg.pitchspeed, msg.yawspeed, *msg.q]
    if not all(math.isfinite(v) for v in vals):
        raise BadOdometry("ODOMETRY holds non-finite values")
    if msg.frame_id != mavlink2.MAV_FRAME_LOCAL_NED:
        raise BadOdometry(f"ODOMETRY frame_id {msg.frame_id} is not MAV_FRAME_LOCAL_NED")
    phi, theta, psi = quaternion_to_euler(tuple(msg.q))
    v = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
    if msg.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD:
        v = rotation(phi, theta, psi) @ v
    elif msg.child_frame_id != mavlink2.MAV_FRAME_LOCAL_NED:
        raise BadOdometry(f"ODOMETRY child_frame_id {msg.child_frame_id} is not BODY_FRD or LOCAL_NED")
    return np.array(
        [msg.x, msg.y, msg.z, v[0], v[1], v[2], phi, theta, psi, msg.rollspeed, msg.pitchspeed, msg.yawspeed]
    )


def setpoint(
    u: np.ndarray, time_usec: int, target_system: int, limits: ActuatorLimits = DEFAULT_LIMITS
) -> mavlink2.MAVLink_message:
    fs = limits.full_scale()
    controls = [float(np.clip(u[i] / fs[i], -1.0, 1.0)) for i in range(4)] + [0.0] * 4
    return mavlink2.MAVLink_set_actuator_control_target_message(time_usec, 0, target_system, 1, controls)


def param_int(value: float) -> int:
    """An int32 parameter from PARAM_VALUE's float field (bytewise encoding, as PX4/MAVSDK use)."""
    return int(struct.unpack("<i", struct.pack("<f", value))[0])
