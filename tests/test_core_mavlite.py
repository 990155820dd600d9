"""The hand-rolled MAVLink 2 fast path is pymavlink, byte for byte: packing, splitting, signing checks."""

from __future__ import annotations

import math
import struct

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from heliform_core import mavlite, signing

F32 = st.floats(width=32)  # any float32 value, NaN and infinities included
KEY = st.binary(min_size=32, max_size=32)
NOW_S = 1.8e9  # a signing clock well after 2015


def _mav(
    sysid: int, compid: int, seq: int, key: bytes | None, link_id: int = 0, stamp: int = 0
) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    if key is not None:
        signing.apply(mav, key, link_id=link_id, now_unix_s=NOW_S)
        mav.signing.timestamp += stamp
    return mav


@settings(max_examples=300)
@given(
    time_usec=st.integers(0, 2**64 - 1),
    controls=st.lists(F32, min_size=8, max_size=8),
    group=st.integers(0, 255),
    target=st.tuples(st.integers(0, 255), st.integers(0, 255)),
    source=st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)),
    key=st.none() | KEY,
    link_id=st.integers(0, 255),
    stamp=st.integers(0, 2**20),
)
def test_set_actuator_control_target_is_pymavlink_byte_for_byte(
    time_usec: int,
    controls: list[float],
    group: int,
    target: tuple[int, int],
    source: tuple[int, int, int],
    key: bytes | None,
    link_id: int,
    stamp: int,
) -> None:
    ours, theirs = (_mav(*source, key, link_id, stamp) for _ in range(2))
    for _ in range(2):  # twice: the signing timestamp advances alike
        expected = mavlink2.MAVLink_set_actuator_control_target_message(
            time_usec, group, target[0], target[1], controls
        ).pack(theirs)
        got = mavlite.set_actuator_control_target(
            ours, time_usec, group, target[0], target[1], tuple(controls)
        )  # type: ignore[arg-type]
        assert got == expected
        assert ours.signing.timestamp == theirs.signing.timestamp


@settings(max_examples=300)
@given(
    ints=st.tuples(st.integers(0, 2**64 - 1), st.integers(0, 255), st.integers(0, 255)),
    floats=st.lists(F32, min_size=13, max_size=13),
    zeros=st.integers(0, 13),
    cov=st.lists(F32, min_size=42, max_size=42) | st.just([0.0] * 42),
    tail=st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(-128, 127)),
    source=st.tuples(st.integers(1, 255), st.integers(0, 255), st.integers(0, 255)),
    key=st.none() | KEY,
)
def test_odometry_split_and_fields_match_pymavlink_decode(
    ints: tuple[int, int, int],
    floats: list[float],
    zeros: int,
    cov: list[float],
    tail: tuple[int, int, int],
    source: tuple[int, int, int],
    key: bytes | None,
) -> None:
    floats = floats[: 13 - zeros] + [0.0] * zeros  # trailing zeros: MAVLink 2 truncates the payload
    t, frame_id, child = ints
    x, y, z, q0, q1, q2, q3, vx, vy, vz, p, q, r = floats
    msg = mavlink2.MAVLink_odometry_message(
        t, frame_id, child, x, y, z, [q0, q1, q2, q3], vx, vy, vz, p, q, r, cov[:21], cov[21:], *tail
    )
    data = msg.pack(_mav(*source, key))
    fr = mavlite.single_frame(data)
    assert fr is not None
    assert (fr.msgid, fr.sysid, fr.compid, fr.seq, fr.signed) == (
        mavlink2.MAVLINK_MSG_ID_ODOMETRY,
        source[0],
        source[1],
        source[2],
        key is not None,
    )
    ref = mavlink2.MAVLink(None).decode(bytearray(data))  # no key: signatures are not checked
    got = mavlite.odometry(fr.payload)
    for name in ("x", "y", "z", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed"):
        assert struct.pack("<f", getattr(got, name)) == struct.pack("<f", getattr(ref, name)), name
    assert struct.pack("<4f", *got.q) == struct.pack("<4f", *ref.q)
    assert (got.frame_id, got.child_frame_id) == (ref.frame_id, ref.child_frame_id)


def _heartbeat(mav: mavlink2.MAVLink) -> bytes:
    return mavlink2.MAVLink_heartbeat_message(2, 3, 0, 1, 3, 3).pack(mav)


def test_single_frame_leaves_anything_unusual_to_the_robust_parser() -> None:
    good = _heartbeat(_mav(4, 1, 0, None))
    assert mavlite.single_frame(good) is not None
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    v1 = mavlink2.MAVLink_heartbeat_message(2, 3, 0, 1, 3, 3).pack(_mav(4, 1, 0, None), force_mavlink1=True)
    unknown = bytearray(good)
    unknown[7:10] = (0xEE, 0xEE, 0x00)  # message id 61166: not in the dialect
    for data in (b"", good[:5], good[:-1], good + b"\x00", good + good, bytes(bad_crc), v1, bytes(unknown)):
        assert mavlite.single_frame(data) is None


@settings(max_examples=50, deadline=None)
@given(key=KEY, link_id=st.integers(0, 255))
def test_accept_refuses_and_counts_exactly_like_pymavlink_decode(key: bytes, link_id: int) -> None:
    signed = _mav(4, 1, 0, key, link_id)
    forged = _mav(4, 1, 0, bytes(b ^ 0xFF for b in key), link_id)
    plain = _mav(4, 1, 0, None)
    odom = mavlink2.MAVLink_odometry_message(
        1, 1, 12, 0, 0, -10, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [math.nan] * 21, [math.nan] * 21
    )
    frames = [odom.pack(signed), odom.pack(signed), _heartbeat(plain), odom.pack(plain), odom.pack(forged)]
    frames.insert(2, frames[0])  # a replay
    ours, theirs = (_mav(9, 1, 0, key) for _ in range(2))
    verdicts_ours, verdicts_theirs = [], []
    for data in frames:
        fr = mavlite.single_frame(data)
        assert fr is not None
        verdicts_ours.append(mavlite.accept(ours, data, fr))
        try:
            theirs.decode(bytearray(data))
            verdicts_theirs.append(True)
        except mavlink2.MAVError:
            verdicts_theirs.append(False)
    assert verdicts_ours == verdicts_theirs == [True, True, False, True, False, False]
    counters = ("sig_count", "goodsig_count", "badsig_count", "unsigned_count", "reject_count", "timestamp")
    for c in counters:
        assert getattr(ours.signing, c) == getattr(theirs.signing, c), c
    assert ours.signing.stream_timestamps == theirs.signing.stream_timestamps


def test_accept_without_a_key_takes_everything() -> None:
    rx = mavlink2.MAVLink(None)
    data = _heartbeat(_mav(4, 1, 0, bytes(range(32))))
    fr = mavlite.single_frame(data)
    assert fr is not None and mavlite.accept(rx, data, fr) and rx.signing.sig_count == 1
