"""heliform_core.mavfast against pymavlink: the same bytes out, the same messages in (property tests)."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m
from pymavlink.generator.mavcrc import x25crc_slow

from heliform_core import mavfast
from heliform_core.mavfast import (
    ACTUATOR_TARGET,
    ActuatorTarget,
    FrameError,
    MessageCodec,
    Payload,
    crc_x25,
    crc_x25_python,
    decode_actuator_target,
)
from heliform_core.mavframes import parse_datagram
from vehicle_sim import telemetry as tm

KEY = bytes(range(32))
ids = st.integers(0, 255)
f32 = st.floats(width=32, allow_nan=False)
#: Values that are often exactly zero, so that MAVLink 2 truncates payloads' trailing zeros.
often_zero = st.one_of(st.just(0.0), st.just(-0.0), f32)


def _packer(
    sysid: int, compid: int, seq: int, signed: bool = False, ts: int = 0, link_id: int = 0
) -> m.MAVLink:
    mav = m.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    if signed:
        mav.signing.secret_key = KEY
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = ts
        mav.signing.link_id = link_id
    return mav


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300), st.integers(0, 0xFFFF))
def test_crc_matches_pymavlinks_reference(data: bytes, start: int) -> None:
    ref = x25crc_slow()
    ref.crc = start
    ref.accumulate(data)
    assert crc_x25(data, start) == crc_x25_python(data, start) == ref.crc


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.lists(often_zero, min_size=6, max_size=6),
    ids,
    ids,
    ids,
    st.booleans(),
    st.integers(0, 2**48 - 2),
    ids,
)
def test_framing_is_byte_identical_to_pymavlink(
    t_ms: int, v: list[float], seq: int, sysid: int, compid: int, signed: bool, ts: int, link_id: int
) -> None:
    """ATTITUDE: trailing zeros truncated (all-zero payloads keep one byte), any seq/ids, signed or not."""
    msg = m.MAVLink_attitude_message(t_ms, *v)
    ref = _packer(sysid, compid, seq, signed, ts, link_id)
    expected = bytes(msg.pack(ref))
    mine = _packer(sysid, compid, seq, signed, ts, link_id)
    codec = MessageCodec(m.MAVLink_attitude_message)
    got = codec.frame(codec.pack(t_ms, *v).data, seq, sysid, compid, mine.signing if signed else None)
    assert got == expected
    assert mine.signing.timestamp == ref.signing.timestamp  # one shared timestamp sequence


def test_all_zero_payload_keeps_one_byte() -> None:
    codec = MessageCodec(m.MAVLink_attitude_message)
    frame = codec.frame(bytes(codec.size), 0, 1, 1)
    assert frame[1] == 1 and frame == bytes(
        m.MAVLink_attitude_message(0, 0, 0, 0, 0, 0, 0).pack(_packer(1, 1, 0))
    )


states = st.lists(st.floats(-50, 50), min_size=12, max_size=12).map(np.array)


@settings(max_examples=300, deadline=None)
@given(states, st.floats(0, 1e5), ids, st.booleans())
def test_state_streams_are_byte_identical(x: np.ndarray, t_s: float, seq: int, signed: bool) -> None:
    """Every hand-packed state stream equals the pymavlink message of the same state."""
    origin = tm.GeoOrigin(47.4, 8.5, 480.0)
    s = x.tolist()
    pairs = [
        (tm.odometry_payload(t_s, s), tm.odometry(t_s, x)),
        (tm.attitude_payload(t_s, s), tm.attitude(t_s, x)),
        (tm.attitude_quaternion_payload(t_s, s), tm.attitude_quaternion(t_s, x)),
        (tm.local_position_ned_payload(t_s, s), tm.local_position_ned(t_s, x)),
        (tm.global_position_int_payload(t_s, s, origin), tm.global_position_int(t_s, x, origin)),
    ]
    for fast, msg in pairs:
        ref, mine = _packer(7, 1, seq, signed, 1000), _packer(7, 1, seq, signed, 1000)
        assert fast.get_type() == msg.get_type() and fast.get_msgId() == msg.get_msgId()
        assert fast.codec.frame(fast.data, seq, 7, 1, mine.signing if signed else None) == bytes(
            msg.pack(ref)
        )


wide_states = st.lists(
    st.one_of(st.floats(-50, 50), st.floats(-1e6, 1e6), st.just(0.0), st.just(-0.0)), min_size=12, max_size=12
).map(np.array)


@settings(max_examples=400, deadline=None)
@given(wide_states, st.floats(0, 1e6), ids, ids, ids, st.booleans())
def test_compiled_odometry_frame_is_byte_identical(
    x: np.ndarray, t_s: float, seq: int, sysid: int, compid: int, signed: bool
) -> None:
    """The compiled ODOMETRY framer (state -> frame in one kernel call) equals pymavlink's packing."""
    ref, mine = _packer(sysid, compid, seq, signed, 77, 1), _packer(sysid, compid, seq, signed, 77, 1)
    frame = tm.odometry_frame_of(t_s, x)
    assert frame.get_type() == "ODOMETRY" and frame.get_msgId() == m.MAVLINK_MSG_ID_ODOMETRY
    assert frame.frame(seq, sysid, compid, mine.signing if signed else None) == bytes(
        tm.odometry(t_s, x).pack(ref)
    )
    assert not signed or mine.signing.timestamp == ref.signing.timestamp == 78


def test_compiled_odometry_frame_snapshots_the_state() -> None:
    x = np.linspace(-1.0, 1.0, 12)
    frame = tm.odometry_frame_of(2.5, x)
    before = frame.frame(9, 3, 1)
    x[:] = 7.0  # the simulator moves on; the frame keeps the state it was built from
    ref = tm.odometry_payload(2.5, np.linspace(-1.0, 1.0, 12).tolist())
    assert frame.frame(9, 3, 1) == before == ref.frame(9, 3, 1)
    msg = frame.to_message(sysid=3, compid=1)
    assert msg.get_type() == "ODOMETRY" and msg.time_usec == 2_500_000


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=1, max_size=255), ids, ids, ids, st.integers(0, 2**24 - 1), ids, st.booleans())
def test_compiled_framing_matches_mavfast(
    payload: bytes, seq: int, sysid: int, compid: int, msg_id: int, crc_extra: int, flag: bool
) -> None:
    """heliform_core.mavjit.finish_frame: MAVLink 2 header, trailing-zero truncation and CRC."""
    from heliform_core.mavjit import CRC_TABLE, finish_frame

    out = np.zeros(len(payload) + 12, dtype=np.uint8)
    out[10 : 10 + len(payload)] = np.frombuffer(payload, dtype=np.uint8)
    n = finish_frame(out, len(payload), msg_id, crc_extra, seq, sysid, compid, int(flag), CRC_TABLE)
    body = payload.rstrip(b"\x00") or payload[:1]
    ids_ = (seq, sysid, compid, msg_id & 0xFFFF, msg_id >> 16)
    head = struct.pack("<BBBBBBBHB", 0xFD, len(body), int(flag), 0, *ids_)
    crc = crc_x25(bytes((crc_extra,)), crc_x25(head[1:] + body))
    assert out[:n].tobytes() == head + body + struct.pack("<H", crc)


@settings(max_examples=300, deadline=None)
@given(st.lists(f32, min_size=8, max_size=8), st.integers(0, 60), st.integers(0, 255), st.integers(0, 4))
def test_compiled_frame_check_agrees_with_pymavlink(
    controls: list[float], pos: int, value: int, how: int
) -> None:
    """heliform_core.mavjit.checked_frame (the vehicle's compiled setpoint and TIMESYNC checks) accepts a
    datagram exactly when pymavlink decodes one frame of that message from it, with the same length."""
    from heliform_core.mavjit import CRC_TABLE, checked_frame

    msg = m.MAVLink_set_actuator_control_target_message(5, 0, 1, 1, controls)
    data = bytearray(msg.pack(_packer(2, 191, 9)))
    if how == 0 and pos < len(data):
        data[pos] = value  # any byte: magic, flags, ids, payload or CRC
    elif how == 1:
        data = data[: pos % len(data)]
    elif how == 2:
        data += bytes([value]) * (1 + pos % 5)
    elif how == 3:
        data = data + data  # two frames in one datagram
    rx = np.frombuffer(bytes(data), dtype=np.uint8).copy()
    extra = ACTUATOR_TARGET.crc_extra
    plen = checked_frame(rx, len(data), m.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET, extra, CRC_TABLE)
    msgs, bad = _pymavlink_decode(bytes(data))
    one = bad == 0 and len(msgs) == 1 and msgs[0].get_type() == "SET_ACTUATOR_CONTROL_TARGET"
    unsigned = len(data) > 2 and data[2] == 0
    assert (plen >= 0) == (one and unsigned and len(data) == data[1] + 12)
    if plen >= 0:
        assert plen == data[1]
    # Another message's id or CRC extra is refused.
    setpoint_id = m.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET
    assert checked_frame(rx, len(data), m.MAVLINK_MSG_ID_TIMESYNC, extra, CRC_TABLE) == -1
    assert checked_frame(rx, len(data), setpoint_id, extra ^ 1, CRC_TABLE) == -1


def test_payload_decodes_to_the_pymavlink_message() -> None:
    x = np.linspace(-1.0, 1.0, 12)
    msg = tm.odometry_payload(2.5, x.tolist()).to_message(sysid=3, compid=1)
    ref = tm.odometry(2.5, x)
    assert msg.get_type() == "ODOMETRY" and msg.get_srcSystem() == 3
    assert msg.time_usec == ref.time_usec and msg.quality == 100 and math.isnan(msg.pose_covariance[0])
    assert msg.q == pytest.approx(ref.q, abs=1e-6) and msg.vx == pytest.approx(ref.vx, abs=1e-6)


# --- SET_ACTUATOR_CONTROL_TARGET -------------------------------------------------------------------
def _fields(msg: m.MAVLink_message) -> tuple:
    return (
        msg.get_srcSystem(),
        msg.get_srcComponent(),
        msg.get_seq(),
        msg.time_usec,
        tuple(msg.controls),
        msg.group_mlx,
        msg.target_system,
        msg.target_component,
    )


def _fast_fields(sp: ActuatorTarget) -> tuple:
    return tuple(sp[:8])


def _pymavlink_decode(data: bytes) -> tuple[list[m.MAVLink_message], int]:
    mav = m.MAVLink(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    return parse_datagram(mav, data)


def _with_payload(frame: bytes, payload: bytes) -> bytes:
    """``frame`` re-made around ``payload`` (any length) with a valid header length and CRC."""
    head = bytearray(frame[:10])
    head[1] = len(payload)
    body = bytes(head) + payload
    return body + struct.pack("<H", crc_x25(bytes([ACTUATOR_TARGET.crc_extra]), crc_x25(body[1:])))


@settings(max_examples=300, deadline=None)
@given(
    st.integers(0, 2**64 - 1),
    st.lists(often_zero, min_size=8, max_size=8),
    ids,
    ids,
    ids,
    ids,
    ids,
    ids,
)
def test_setpoint_decode_matches_pymavlink(
    t_us: int, controls: list[float], group: int, ts: int, tc: int, seq: int, sysid: int, compid: int
) -> None:
    msg = m.MAVLink_set_actuator_control_target_message(t_us, group, ts, tc, controls)
    data = bytes(msg.pack(_packer(sysid, compid, seq)))
    sp = decode_actuator_target(data)
    (ref,), bad = _pymavlink_decode(data)
    assert sp is not None and bad == 0
    assert _fast_fields(sp) == _fields(ref) and sp.frame == data
    # A longer payload (a newer dialect's extension) is cut like pymavlink cuts it.
    longer = _with_payload(data, data[10:-2] + bytes(43 - len(data[10:-2])) + b"\x07\x08")
    (ref_long,), _ = _pymavlink_decode(longer)
    sp_long = decode_actuator_target(longer)
    assert sp_long is not None and _fast_fields(sp_long) == _fields(ref_long)


@settings(max_examples=500, deadline=None)
@given(st.lists(f32, min_size=8, max_size=8), st.integers(0, 60), st.integers(0, 255), st.integers(0, 3))
def test_damaged_setpoints_get_the_same_verdict_as_pymavlink(
    controls: list[float], pos: int, value: int, how: int
) -> None:
    """A corrupted byte, a cut or an extended datagram: refused, left to pymavlink, or decoded the same."""
    data = bytearray(
        m.MAVLink_set_actuator_control_target_message(5, 0, 1, 1, controls).pack(_packer(2, 191, 9))
    )
    if how == 0 and pos < len(data):
        data[pos] = value
    elif how == 1:
        data = data[: pos % len(data)]
    elif how == 2:
        data += bytes([value]) * (pos % 5)
    elif how == 3:
        data[1] = value  # the declared length
    raw = bytes(data)
    msgs, bad = _pymavlink_decode(raw)
    try:
        sp = decode_actuator_target(raw)
    except FrameError:
        assert msgs == [] and bad == 1
        return
    if sp is not None:
        assert bad == 0 and len(msgs) == 1 and _fast_fields(sp) == _fields(msgs[0])


def test_other_datagrams_are_left_to_pymavlink() -> None:
    mav = _packer(2, 191, 0)
    sp = bytes(m.MAVLink_set_actuator_control_target_message(5, 0, 1, 1, [0.5] * 8).pack(mav))
    hb = bytes(m.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3).pack(mav))
    assert decode_actuator_target(hb) is None
    assert decode_actuator_target(sp + hb) is None  # two frames in one datagram
    assert decode_actuator_target(b"") is None
    signed = bytes(
        m.MAVLink_set_actuator_control_target_message(5, 0, 1, 1, [0.5] * 8).pack(_packer(2, 191, 0, True))
    )
    assert decode_actuator_target(signed) is None
    bad_crc = sp[:-1] + bytes([sp[-1] ^ 0xFF])
    with pytest.raises(FrameError):
        decode_actuator_target(bad_crc)


def test_table_crc_is_used_without_fastcrc(monkeypatch: pytest.MonkeyPatch) -> None:
    data = b"heliform"
    fast = crc_x25(data)
    monkeypatch.setattr(mavfast, "_mcrf4xx", None)
    assert crc_x25(data) == fast


def test_payload_is_framed_per_link_with_its_own_sequence() -> None:
    p = tm.odometry_payload(1.0, [0.0] * 12)
    assert isinstance(p, Payload)
    a, b = p.codec.frame(p.data, 1, 5, 1), p.codec.frame(p.data, 2, 5, 1)
    assert a[4] == 1 and b[4] == 2 and a[10:-2] == b[10:-2]
