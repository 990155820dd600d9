"""The agent's vehicle-link fast path: setpoints byte-identical to pymavlink, ODOMETRY triaged without it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from agent.mavio import DECODED, BadOdometry, Triage, odometry_to_state, setpoint, setpoint_frame, triage
from heliform_core import signing
from heliform_core.attitude import euler_to_quaternion
from heliform_core.model import rotation
from heliform_core.params import ActuatorLimits

ANY = st.floats(width=64)
KEY = bytes(range(32))


def _mav(sysid: int, compid: int, key: bytes | None = None) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        signing.apply(mav, key, link_id=3, now_unix_s=1.8e9)
    return mav


@settings(max_examples=300)
@given(
    u=st.lists(ANY, min_size=4, max_size=4),
    time_usec=st.integers(0, 2**64 - 1),
    target=st.integers(0, 255),
    signed=st.booleans(),
    limits=st.sampled_from([ActuatorLimits(), ActuatorLimits(thrust_max_n=25.0, m_phi_max_nm=3.0)]),
)
def test_setpoint_frame_is_the_pymavlink_setpoint(
    u: list[float], time_usec: int, target: int, signed: bool, limits: ActuatorLimits
) -> None:
    key = KEY if signed else None
    ours, theirs = _mav(7, 191, key), _mav(7, 191, key)
    uu = np.array(u)
    expected = setpoint(uu, time_usec, target, limits).pack(theirs)
    ref_controls = [float(np.clip(uu[i] / limits.full_scale()[i], -1.0, 1.0)) for i in range(4)]
    assert setpoint(uu, time_usec, target, limits).controls[:4] == pytest.approx(ref_controls, nan_ok=True)
    assert setpoint_frame(ours, uu, time_usec, target, limits) == expected


def _odometry(x: np.ndarray, child: int = mavlink2.MAV_FRAME_BODY_FRD) -> mavlink2.MAVLink_message:
    phi, theta, psi = (float(v) for v in x[6:9])
    v = x[3:6] if child == mavlink2.MAV_FRAME_LOCAL_NED else rotation(phi, theta, psi).T @ x[3:6]
    q = list(euler_to_quaternion(phi, theta, psi))
    return mavlink2.MAVLink_odometry_message(
        123, mavlink2.MAV_FRAME_LOCAL_NED, child, *map(float, x[0:3]), q,
        *map(float, v), *map(float, x[9:12]), [math.nan] * 21, [math.nan] * 21, 0, 1, 100,
    )  # fmt: skip


@settings(max_examples=200)
@given(
    x=st.lists(st.floats(-50, 50), min_size=12, max_size=12),
    child=st.sampled_from([mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_FRAME_LOCAL_NED]),
    signed=st.booleans(),
)
def test_triaged_odometry_is_the_decoded_one(x: list[float], child: int, signed: bool) -> None:
    xs = np.array(x)
    xs[6:9] = np.clip(xs[6:9], -1.4, 1.4)  # away from the Euler singularity
    key = KEY if signed else None
    data = _odometry(xs, child).pack(_mav(5, 1, key))
    kind, state = triage(_mav(5, 191, key), data, 5)
    assert kind is Triage.ODOMETRY and state is not None
    reference = odometry_to_state(mavlink2.MAVLink(None).decode(bytearray(data)))
    np.testing.assert_allclose(state, reference, rtol=1e-12, atol=1e-12)
    assert np.all(np.abs(state - xs) <= 2e-4 * (1 + np.abs(xs)))  # float32 on the wire


def test_triage_drops_refuses_and_defers() -> None:
    x = np.zeros(12)
    x[2] = -10.0
    own, other = _mav(5, 1), _mav(6, 1)
    rx = _mav(5, 191)
    assert triage(rx, _odometry(x).pack(other), 5)[0] is Triage.DROP  # another vehicle's
    status = mavlink2.MAVLink_sys_status_message(1, 1, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(own)
    assert triage(rx, status, 5)[0] is Triage.DROP  # not used by the agent
    heartbeat = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 1, 3, 3).pack(own)
    assert triage(rx, heartbeat, 5)[0] is Triage.DECODE
    assert triage(rx, heartbeat + heartbeat, 5)[0] is Triage.DECODE  # two frames: the robust parser's job
    nan = _odometry(x)
    nan.vx = math.inf
    assert triage(rx, nan.pack(own), 5)[0] is Triage.BAD_ODOMETRY
    zero_q = _odometry(x)
    zero_q.q = [0.0, 0.0, 0.0, 0.0]
    assert triage(rx, zero_q.pack(own), 5)[0] is Triage.BAD_ODOMETRY
    with pytest.raises(BadOdometry, match="quaternion"):
        odometry_to_state(zero_q)
    # With a key: an unsigned ODOMETRY is refused (a bad frame), a signed one used.
    srx = _mav(5, 191, KEY)
    assert triage(srx, _odometry(x).pack(own), 5)[0] is Triage.BAD
    assert triage(srx, _odometry(x).pack(_mav(5, 1, KEY)), 5)[0] is Triage.ODOMETRY
    assert srx.signing.reject_count == 1 and srx.signing.goodsig_count == 1


def test_decoded_covers_what_the_agent_handles() -> None:
    for name in (
        "HEARTBEAT",
        "PARAM_VALUE",
        "COMMAND_INT",
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ACK",
    ):
        assert getattr(mavlink2, f"MAVLINK_MSG_ID_{name}") in DECODED
    assert mavlink2.MAVLINK_MSG_ID_ODOMETRY not in DECODED
