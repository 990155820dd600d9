"""MAVLink conformance of a running vehicle process, with pymavlink clients over UDP on 127.0.0.1."""

from __future__ import annotations

import math
import struct
import time

import pytest
from conftest import MavClient
from pymavlink.dialects.v20 import common as m
from pymavlink.generator.mavcrc import x25crc

from vehicle_sim.mission_server import MAX_RETRIES
from vehicle_sim.params import INT32, REAL32, decode_int32_bytewise, encode_int32_bytewise

SYS = 42


@pytest.fixture
def v(shared_vehicle):
    shared_vehicle.gcs.drain()
    shared_vehicle.onboard.drain()
    return shared_vehicle


def _from_vehicle(msg) -> bool:
    return msg.get_srcSystem() == SYS and msg.get_srcComponent() == 1


def test_heartbeat_identity_and_rate(v):
    hbs = [h for h in v.gcs.collect(2.2, "HEARTBEAT") if _from_vehicle(h)]
    assert 2 <= len(hbs) <= 3
    hb = hbs[-1]
    assert hb.type == m.MAV_TYPE_HELICOPTER and hb.autopilot == m.MAV_AUTOPILOT_GENERIC
    assert (
        hb.base_mode & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED
    )
    assert hb.custom_mode == 0 and hb.system_status == m.MAV_STATE_STANDBY
    assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing


def test_default_gcs_streams(v):
    msgs = v.gcs.collect(2.1)
    kinds = {x.get_type() for x in msgs}
    for t in (
        "ATTITUDE",
        "ATTITUDE_QUATERNION",
        "LOCAL_POSITION_NED",
        "GLOBAL_POSITION_INT",
        "SYS_STATUS",
        "EXTENDED_SYS_STATE",
        "HOME_POSITION",
        "ACTUATOR_OUTPUT_STATUS",
        "MISSION_CURRENT",
    ):
        assert t in kinds, t
    assert "ODOMETRY" not in kinds
    n_att = sum(x.get_type() == "ATTITUDE" for x in msgs)
    assert 15 <= n_att <= 24  # 10 Hz
    sys_status = next(x for x in msgs if x.get_type() == "SYS_STATUS")
    for bit in (
        m.MAV_SYS_STATUS_SENSOR_3D_GYRO,
        m.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
        m.MAV_SYS_STATUS_SENSOR_3D_MAG,
        m.MAV_SYS_STATUS_SENSOR_GPS,
        m.MAV_SYS_STATUS_PREARM_CHECK,
    ):
        assert sys_status.onboard_control_sensors_present & bit
        assert sys_status.onboard_control_sensors_enabled & bit
        assert sys_status.onboard_control_sensors_health & bit
    # No geofence: not present, and healthy (never breached), as ArduPilot reports it (MAVProxy announces
    # "fence breach" for a clear health bit).
    assert not sys_status.onboard_control_sensors_present & m.MAV_SYS_STATUS_GEOFENCE
    assert sys_status.onboard_control_sensors_health & m.MAV_SYS_STATUS_GEOFENCE
    ext = next(x for x in msgs if x.get_type() == "EXTENDED_SYS_STATE")
    assert ext.landed_state == m.MAV_LANDED_STATE_ON_GROUND
    home = next(x for x in msgs if x.get_type() == "HOME_POSITION")
    assert abs(home.latitude / 1e7 - 47.397742) < 1e-6 and home.altitude == 488000
    gpi = next(x for x in msgs if x.get_type() == "GLOBAL_POSITION_INT")
    assert gpi.relative_alt == 0 and abs(gpi.lon / 1e7 - 8.545594) < 1e-6


def test_onboard_odometry_at_100hz_and_replies_on_the_asking_link(v):
    v.onboard.send(
        m.MAVLink_heartbeat_message(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    )
    v.onboard.wait("ODOMETRY")
    odo = v.onboard.collect(1.0, "ODOMETRY")
    # The rate is checked on the samples' own (simulated) time stamps: how many arrive in one wall second
    # depends on the machine's load, the spacing of their time_usec does not.
    assert len(odo) >= 30
    o = odo[-1]
    assert o.frame_id == m.MAV_FRAME_LOCAL_NED and o.child_frame_id == m.MAV_FRAME_BODY_FRD
    assert abs(o.q[0] - 1.0) < 1e-6 and o.z == 0.0
    steps_us = sorted(b.time_usec - a.time_usec for a, b in zip(odo, odo[1:], strict=False))
    assert 9000 <= steps_us[len(steps_us) // 2] <= 11000  # median: one sample per 10 ms of flight
    assert steps_us[0] > 0
    v.gcs.drain()
    v.onboard.send(m.MAVLink_param_request_read_message(SYS, 1, b"HF_ODOM_HZ", -1))
    pv = v.onboard.wait("PARAM_VALUE", lambda x: x.param_id == "HF_ODOM_HZ")
    assert pv.param_value == 100.0
    assert not any(x.get_type() == "PARAM_VALUE" for x in v.gcs.collect(0.3))


def test_each_link_numbers_its_frames_consecutively(v):
    """Sequence numbers per link (a GCS counts lost frames by them), wrapping at 256."""
    msgs = [x for x in v.gcs.collect(1.5) if _from_vehicle(x)]
    assert len(msgs) > 40
    gaps = {(b.get_seq() - a.get_seq()) & 0xFF for a, b in zip(msgs, msgs[1:], strict=False)}
    assert gaps == {1}, gaps


@pytest.mark.parametrize(
    ("opcode", "answer", "error"),
    [
        (4, 129, 10),  # OpenFileRO (MAVProxy's @PARAM/param.pck): NAK FileNotFound
        (3, 129, 10),  # ListDirectory: NAK FileNotFound
        (15, 129, 4),  # BurstReadFile: NAK InvalidSession
        (99, 129, 7),  # not an FTP opcode: NAK UnknownCommand
        (2, 128, None),  # ResetSessions: ACK
    ],
)
def test_ftp_requests_are_answered_by_a_vehicle_without_files(v, opcode, answer, error):
    """MAVLink FTP: every request is answered at once, so that a ground station falls back to the
    parameter and mission protocols without waiting out its FTP retries."""
    path = b"@PARAM/param.pck"
    head = struct.pack("<HBBBBBBI", 7, 3, opcode, len(path), 0, 0, 0, 0)
    v.gcs.send(m.MAVLink_file_transfer_protocol_message(0, SYS, 1, list((head + path).ljust(251, b"\0"))))
    r = v.gcs.wait("FILE_TRANSFER_PROTOCOL", lambda x: _from_vehicle(x))
    seq, session, op, size, req_opcode = struct.unpack_from("<HBBBB", bytes(r.payload))
    assert (r.target_system, r.target_component) == (v.gcs.mav.srcSystem, v.gcs.mav.srcComponent)
    assert (seq, session, op, req_opcode) == (8, 3, answer, opcode)
    assert size == (0 if error is None else 1)
    if error is not None:
        assert r.payload[12] == error


def test_timesync(v):
    v.gcs.send(m.MAVLink_timesync_message(0, 123456789))
    ts = v.gcs.wait("TIMESYNC", lambda x: x.ts1 == 123456789)
    assert ts.tc1 > 0


def test_autopilot_version_by_request_message_and_capabilities(v):
    assert (
        v.gcs.command(SYS, m.MAV_CMD_REQUEST_MESSAGE, m.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        == m.MAV_RESULT_ACCEPTED
    )
    av = v.gcs.wait("AUTOPILOT_VERSION")
    for cap in (
        m.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        m.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    ):
        assert av.capabilities & cap
    assert av.uid != 0
    assert v.gcs.command(SYS, m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == m.MAV_RESULT_ACCEPTED
    assert v.gcs.wait("AUTOPILOT_VERSION").uid == av.uid
    assert v.gcs.command(SYS, m.MAV_CMD_REQUEST_MESSAGE, 12345) == m.MAV_RESULT_DENIED


def _protocol_version_after(client: MavClient, request: m.MAVLink_message) -> tuple[int, tuple[int, ...]]:
    """Send ``request``; its COMMAND_ACK result and the PROTOCOL_VERSION fields that came back, read from
    the raw frames (pymavlink's dialects here lack message 300: its CRC is checked by the generator's
    rule, CRC extra 217)."""
    client.send(request)
    ack, fields = None, None
    deadline = time.monotonic() + 3.0
    while time.monotonic() < deadline and (ack is None or fields is None):
        try:
            data, _ = client.sock.recvfrom(65536)
        except TimeoutError:
            continue
        if data[0] == 0xFD and int.from_bytes(data[7:10], "little") == 300:
            n = data[1]
            crc = x25crc(data[1 : 10 + n])
            crc.accumulate([217])
            assert crc.crc == int.from_bytes(data[10 + n : 12 + n], "little")
            assert (data[5], data[6]) == (SYS, 1)
            fields = struct.unpack("<HHH8s8s", data[10 : 10 + n].ljust(22, b"\0"))
            continue
        for msg in client.mav.parse_buffer(data) or []:
            if msg.get_type() == "COMMAND_ACK" and msg.command == request.command:
                ack = msg.result
    assert ack is not None and fields is not None, (ack, fields)
    return ack, fields


def test_protocol_version_by_request_message_and_by_its_own_command(v):
    for request in (
        m.MAVLink_command_long_message(SYS, 1, m.MAV_CMD_REQUEST_MESSAGE, 0, 300, 0, 0, 0, 0, 0, 0),
        m.MAVLink_command_long_message(SYS, 1, m.MAV_CMD_REQUEST_PROTOCOL_VERSION, 0, 1, 0, 0, 0, 0, 0, 0),
    ):
        ack, (version, lowest, highest, _spec, _lib) = _protocol_version_after(v.gcs, request)
        assert ack == m.MAV_RESULT_ACCEPTED
        assert (version, lowest, highest) == (200, 200, 200)  # MAVLink 2, and only that


def test_set_and_get_message_interval(v):
    lp = m.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert v.gcs.command(SYS, m.MAV_CMD_SET_MESSAGE_INTERVAL, lp, 200000) == m.MAV_RESULT_ACCEPTED
    v.gcs.drain()
    assert 8 <= len(v.gcs.collect(2.0, "LOCAL_POSITION_NED")) <= 12
    assert v.gcs.command(SYS, m.MAV_CMD_GET_MESSAGE_INTERVAL, lp) == m.MAV_RESULT_ACCEPTED
    assert v.gcs.wait("MESSAGE_INTERVAL", lambda x: x.message_id == lp).interval_us == 200000
    assert v.gcs.command(SYS, m.MAV_CMD_SET_MESSAGE_INTERVAL, lp, -1) == m.MAV_RESULT_ACCEPTED
    v.gcs.drain()
    assert v.gcs.collect(0.5, "LOCAL_POSITION_NED") == []
    assert v.gcs.command(SYS, m.MAV_CMD_SET_MESSAGE_INTERVAL, lp, 0) == m.MAV_RESULT_ACCEPTED  # default again
    assert v.gcs.command(SYS, m.MAV_CMD_SET_MESSAGE_INTERVAL, 4242, 1000) == m.MAV_RESULT_DENIED


def test_heartbeat_is_re_rated_per_link(v):
    hb = m.MAVLINK_MSG_ID_HEARTBEAT
    v.onboard.send(  # (the onboard link sends to a companion it has heard)
        m.MAVLink_heartbeat_message(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    )
    try:
        assert v.gcs.command(SYS, m.MAV_CMD_SET_MESSAGE_INTERVAL, hb, 200000) == m.MAV_RESULT_ACCEPTED
        v.gcs.drain()
        assert 8 <= len([h for h in v.gcs.collect(2.0, "HEARTBEAT") if _from_vehicle(h)]) <= 12
        v.onboard.drain()
        assert 1 <= len([h for h in v.onboard.collect(2.0, "HEARTBEAT") if _from_vehicle(h)]) <= 3  # its 1 Hz
        assert v.gcs.command(SYS, m.MAV_CMD_GET_MESSAGE_INTERVAL, hb) == m.MAV_RESULT_ACCEPTED
        assert v.gcs.wait("MESSAGE_INTERVAL", lambda x: x.message_id == hb).interval_us == 200000
        assert v.gcs.command(SYS, m.MAV_CMD_SET_MESSAGE_INTERVAL, hb, -1) == m.MAV_RESULT_ACCEPTED
        v.gcs.drain()
        assert [h for h in v.gcs.collect(1.5, "HEARTBEAT") if _from_vehicle(h)] == []
    finally:
        assert v.gcs.command(SYS, m.MAV_CMD_SET_MESSAGE_INTERVAL, hb, 0) == m.MAV_RESULT_ACCEPTED
    v.gcs.drain()
    assert 1 <= len([h for h in v.gcs.collect(2.0, "HEARTBEAT") if _from_vehicle(h)]) <= 3  # 1 Hz again


def test_unsupported_commands_long_and_int(v):
    assert v.gcs.command(SYS, m.MAV_CMD_DO_SET_SERVO, 1, 1500) == m.MAV_RESULT_UNSUPPORTED
    v.gcs.send(m.MAVLink_command_int_message(SYS, 1, 0, m.MAV_CMD_DO_REPOSITION, 0, 0, 0, 0, 0, 0, 1, 2, 3))
    ack = v.gcs.wait("COMMAND_ACK", lambda a: a.command == m.MAV_CMD_DO_REPOSITION)
    assert ack.result == m.MAV_RESULT_UNSUPPORTED and ack.target_system == 255 and ack.target_component == 190


def test_wrong_state_commands_and_arm_disarm_on_ground(v):
    assert v.gcs.command(SYS, m.MAV_CMD_NAV_TAKEOFF) == m.MAV_RESULT_DENIED
    assert v.gcs.command(SYS, m.MAV_CMD_NAV_LAND) == m.MAV_RESULT_DENIED
    assert v.gcs.command(SYS, m.MAV_CMD_DO_SET_MODE, 1, 2) == m.MAV_RESULT_DENIED
    assert v.gcs.command(SYS, m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    hb = v.gcs.wait("HEARTBEAT", lambda h: _from_vehicle(h) and h.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
    # Armed with the rotor idle on the ground: "motors engaged", as PX4 and ArduPilot say it.
    assert hb.custom_mode == 1 and hb.system_status == m.MAV_STATE_ACTIVE
    assert v.gcs.command(SYS, m.MAV_CMD_DO_SET_MODE, 1, 2) == m.MAV_RESULT_DENIED  # offboard on the ground
    assert v.gcs.command(SYS, m.MAV_CMD_DO_SET_MODE, 1, 3) == m.MAV_RESULT_DENIED  # failsafe not selectable
    assert v.gcs.command(SYS, m.MAV_CMD_COMPONENT_ARM_DISARM, 0) == m.MAV_RESULT_ACCEPTED
    disarmed = v.gcs.wait(
        "HEARTBEAT", lambda h: _from_vehicle(h) and not h.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED
    )
    assert disarmed.system_status == m.MAV_STATE_STANDBY


def test_commands_for_other_systems_get_no_ack(v):
    v.gcs.send(m.MAVLink_command_long_message(SYS + 1, 1, m.MAV_CMD_DO_SET_SERVO, 0, 0, 0, 0, 0, 0, 0, 0))
    acks = [a for a in v.gcs.collect(0.5, "COMMAND_ACK") if a.command == m.MAV_CMD_DO_SET_SERVO]
    assert acks == []


def test_forwarding_between_links(v):
    v.onboard.send(
        m.MAVLink_heartbeat_message(m.MAV_TYPE_ONBOARD_CONTROLLER, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    )
    hb = v.gcs.wait("HEARTBEAT", lambda h: h.get_srcSystem() == SYS and h.get_srcComponent() == 191)
    assert hb.type == m.MAV_TYPE_ONBOARD_CONTROLLER
    v.gcs.send(m.MAVLink_command_long_message(SYS, 191, m.MAV_CMD_USER_1, 0, 7, 0, 0, 0, 0, 0, 0))
    cmd = v.onboard.wait("COMMAND_LONG", lambda c: c.command == m.MAV_CMD_USER_1)
    assert cmd.param1 == 7 and cmd.get_srcSystem() == 255  # forwarded unchanged


def test_forwarded_reply_reaches_the_ground_station_that_asked(v):
    """A second tool on another port of the GCS link (the vehicle's --gcs target is the first) commands the
    agent: the agent's reply goes back to the port that tool was heard from, not to the --gcs target."""
    assert v.gcs.peer is not None  # the vehicle's end of the GCS link, learned from its streams
    other = MavClient(sysid=250, compid=190, dest=v.gcs.peer)
    try:
        other.send(m.MAVLink_command_long_message(SYS, 191, m.MAV_CMD_USER_2, 0, 5, 0, 0, 0, 0, 0, 0))
        cmd = v.onboard.wait("COMMAND_LONG", lambda c: c.command == m.MAV_CMD_USER_2)
        assert cmd.get_srcSystem() == 250
        for comp in (190, 0):  # that component, and any component of system 250
            v.onboard.send(
                m.MAVLink_command_ack_message(m.MAV_CMD_USER_2, m.MAV_RESULT_ACCEPTED, 0, 0, 250, comp)
            )
            ack = other.wait("COMMAND_ACK", lambda a: a.command == m.MAV_CMD_USER_2)
            assert ack.get_srcComponent() == 191 and ack.target_component == comp
        assert not [a for a in v.gcs.collect(0.3, "COMMAND_ACK") if a.command == m.MAV_CMD_USER_2]
        # The --gcs target's own replies still reach it.
        v.gcs.send(m.MAVLink_command_long_message(SYS, 191, m.MAV_CMD_USER_3, 0, 0, 0, 0, 0, 0, 0, 0))
        v.onboard.wait("COMMAND_LONG", lambda c: c.command == m.MAV_CMD_USER_3)
        v.onboard.send(m.MAVLink_command_ack_message(m.MAV_CMD_USER_3, m.MAV_RESULT_ACCEPTED, 0, 0, 255, 190))
        v.gcs.wait("COMMAND_ACK", lambda a: a.command == m.MAV_CMD_USER_3)
        assert not [a for a in other.collect(0.3, "COMMAND_ACK") if a.command == m.MAV_CMD_USER_3]
    finally:
        other.close()


# --- parameters -----------------------------------------------------------------------------------
def test_param_list_and_int_bytewise(v):
    v.gcs.send(m.MAVLink_param_request_list_message(SYS, 1))
    first = v.gcs.wait("PARAM_VALUE")
    got = {first.param_id: first}
    while len(got) < first.param_count:
        p = v.gcs.wait("PARAM_VALUE")
        got[p.param_id] = p
    assert got["HF_SYSID"].param_type == INT32 and decode_int32_bytewise(got["HF_SYSID"].param_value) == SYS
    assert got["HF_SP_TIMEOUT"].param_type == REAL32 and abs(got["HF_SP_TIMEOUT"].param_value - 0.5) < 1e-7
    v.gcs.send(m.MAVLink_param_set_message(SYS, 1, b"HF_FS_ACTION", encode_int32_bytewise(1), INT32))
    p = v.gcs.wait("PARAM_VALUE", lambda x: x.param_id == "HF_FS_ACTION")
    assert decode_int32_bytewise(p.param_value) == 1
    v.gcs.send(m.MAVLink_param_set_message(SYS, 1, b"HF_FS_ACTION", encode_int32_bytewise(0), INT32))
    assert (
        decode_int32_bytewise(v.gcs.wait("PARAM_VALUE", lambda x: x.param_id == "HF_FS_ACTION").param_value)
        == 0
    )


def test_param_set_errors(v):
    v.gcs.send(m.MAVLink_param_set_message(SYS, 1, b"HF_FS_ACTION", 1.0, REAL32))  # type mismatch
    p = v.gcs.wait("PARAM_VALUE", lambda x: x.param_id == "HF_FS_ACTION")
    assert decode_int32_bytewise(p.param_value) == 0
    assert "wrong type" in v.gcs.wait("STATUSTEXT").text
    v.gcs.send(m.MAVLink_param_set_message(SYS, 1, b"HF_NOPE", 1.0, REAL32))
    st = v.gcs.wait("STATUSTEXT")
    assert "unknown" in st.text and st.severity == m.MAV_SEVERITY_WARNING
    v.gcs.send(m.MAVLink_param_set_message(SYS, 1, b"HF_SYSID", encode_int32_bytewise(3), INT32))
    p = v.gcs.wait("PARAM_VALUE", lambda x: x.param_id == "HF_SYSID")
    assert decode_int32_bytewise(p.param_value) == SYS


# --- mission --------------------------------------------------------------------------------------
def _item(seq: int, cmd: int = m.MAV_CMD_USER_1) -> m.MAVLink_message:
    return m.MAVLink_mission_item_int_message(
        SYS, 1, seq, m.MAV_FRAME_MISSION, cmd, 0, 1, float(seq), math.nan, 0, 0, seq, 0, math.nan, 0
    )


def _upload(c, cmds: list[int]) -> m.MAVLink_message:
    c.send(m.MAVLink_mission_count_message(SYS, 1, len(cmds), 0))
    for i, cmd in enumerate(cmds):
        req = c.wait("MISSION_REQUEST_INT", lambda r, i=i: r.seq == i)
        assert req.target_system == 255
        c.send(_item(i, cmd))
    return c.wait("MISSION_ACK")


def _download(c) -> list[m.MAVLink_message]:
    c.send(m.MAVLink_mission_request_list_message(SYS, 1, 0))
    n = c.wait("MISSION_COUNT").count
    items = []
    for i in range(n):
        c.send(m.MAVLink_mission_request_int_message(SYS, 1, i, 0))
        items.append(c.wait("MISSION_ITEM_INT", lambda x, i=i: x.seq == i))
    c.send(m.MAVLink_mission_ack_message(SYS, 1, m.MAV_MISSION_ACCEPTED, 0))
    return items


def test_mission_upload_download_user_commands(v):
    cmds = [m.MAV_CMD_USER_1, m.MAV_CMD_WAYPOINT_USER_1, m.MAV_CMD_USER_5, m.MAV_CMD_WAYPOINT_USER_5]
    assert _upload(v.gcs, cmds).type == m.MAV_MISSION_ACCEPTED
    items = _download(v.gcs)
    assert [i.command for i in items] == cmds and math.isnan(items[2].param2) and items[3].x == 3
    cur = v.gcs.wait("MISSION_CURRENT", lambda x: x.total == 4)
    assert cur.mission_state == m.MISSION_STATE_NOT_STARTED
    v.gcs.send(m.MAVLink_param_request_read_message(SYS, 1, b"HF_MIS_ID", -1))
    mid = decode_int32_bytewise(v.gcs.wait("PARAM_VALUE", lambda x: x.param_id == "HF_MIS_ID").param_value)
    assert mid != 0
    _upload(v.gcs, [m.MAV_CMD_USER_2])
    v.gcs.send(m.MAVLink_param_request_read_message(SYS, 1, b"HF_MIS_ID", -1))
    assert (
        decode_int32_bytewise(v.gcs.wait("PARAM_VALUE", lambda x: x.param_id == "HF_MIS_ID").param_value)
        != mid
    )


def test_mission_upload_abandoned_midway_keeps_old_mission(v):
    _upload(v.gcs, [m.MAV_CMD_USER_3, m.MAV_CMD_USER_3])
    v.gcs.send(m.MAVLink_mission_count_message(SYS, 1, 3, 0))
    v.gcs.wait("MISSION_REQUEST_INT", lambda r: r.seq == 0)
    v.gcs.send(_item(0, m.MAV_CMD_USER_4))
    t0 = time.monotonic()
    repeats = []
    ack = None
    while ack is None:  # the client goes silent: the vehicle re-requests item 1, then cancels
        got = v.gcs.wait(("MISSION_REQUEST_INT", "MISSION_ACK"), timeout_s=3.0)
        if got.get_type() == "MISSION_ACK":
            ack = got
        else:
            assert got.seq == 1
            repeats.append(time.monotonic() - t0)
    assert ack.type == m.MAV_MISSION_OPERATION_CANCELLED
    assert len(repeats) == 1 + MAX_RETRIES  # the first request plus the retries
    assert 0.15 <= repeats[2] - repeats[1] <= 0.45
    assert [i.command for i in _download(v.gcs)] == [m.MAV_CMD_USER_3] * 2


def test_mission_out_of_order_partial_and_fence(v):
    v.gcs.send(m.MAVLink_mission_count_message(SYS, 1, 2, 0))
    v.gcs.wait("MISSION_REQUEST_INT", lambda r: r.seq == 0)
    v.gcs.send(_item(1))
    v.gcs.wait("MISSION_REQUEST_INT", lambda r: r.seq == 0)  # re-requested
    v.gcs.send(_item(0))
    v.gcs.wait("MISSION_REQUEST_INT", lambda r: r.seq == 1)
    v.gcs.send(_item(1))
    assert v.gcs.wait("MISSION_ACK").type == m.MAV_MISSION_ACCEPTED
    v.gcs.send(m.MAVLink_mission_write_partial_list_message(SYS, 1, 0, 1, 0))
    assert v.gcs.wait("MISSION_ACK").type == m.MAV_MISSION_UNSUPPORTED
    v.gcs.send(m.MAVLink_mission_request_list_message(SYS, 1, m.MAV_MISSION_TYPE_FENCE))
    assert v.gcs.wait("MISSION_COUNT").count == 0
    v.gcs.send(m.MAVLink_mission_count_message(SYS, 1, 1, m.MAV_MISSION_TYPE_RALLY))
    assert v.gcs.wait("MISSION_ACK").type == m.MAV_MISSION_UNSUPPORTED
    v.gcs.send(m.MAVLink_mission_clear_all_message(SYS, 1, 0))
    assert v.gcs.wait("MISSION_ACK").type == m.MAV_MISSION_ACCEPTED
    assert _download(v.gcs) == []


def test_legacy_mission_item_and_request(v):
    v.gcs.send(m.MAVLink_mission_count_message(SYS, 1, 1, 0))
    v.gcs.wait("MISSION_REQUEST_INT")
    v.gcs.send(
        m.MAVLink_mission_item_message(SYS, 1, 0, m.MAV_FRAME_MISSION, 31011, 0, 1, 1, 2, 3, 4, 5, 6, 7, 0)
    )
    assert v.gcs.wait("MISSION_ACK").type == m.MAV_MISSION_ACCEPTED
    v.gcs.send(m.MAVLink_mission_request_message(SYS, 1, 0, 0))
    it = v.gcs.wait("MISSION_ITEM")
    assert it.command == 31011 and (it.x, it.y, it.z) == (5.0, 6.0, 7.0)


# --- offboard and failsafe over UDP ---------------------------------------------------------------
HOVER = [(9.81 * 1.36) / 30.0, 0.0, -0.1 * 9.81 * 1.36 / 5.0, 0.0, 0, 0, 0, 0]


def test_setpoint_timeout_puts_vehicle_in_failsafe_hold(vehicle_factory):
    veh = vehicle_factory(11, "--init-pos=0,0,-10", "--sp-timeout", "0.3")
    gcs, ob = veh.gcs, veh.onboard

    def stream(seconds: float) -> list[m.MAVLink_message]:
        """Send setpoints at ~100 Hz for ``seconds``; returns what the GCS received meanwhile."""
        seen = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ob.send(m.MAVLink_set_actuator_control_target_message(0, 0, 11, 1, HOVER))
            ob.collect(0.005)
            seen += gcs.collect(0.005)
        return seen

    hb = gcs.wait("HEARTBEAT", lambda h: h.get_srcSystem() == 11)
    assert hb.custom_mode == 1 and hb.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED  # started in flight, HOLD
    assert gcs.command(11, m.MAV_CMD_DO_SET_MODE, 1, 2) == m.MAV_RESULT_TEMPORARILY_REJECTED
    stream(0.2)
    ob.send(m.MAVLink_command_long_message(11, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0))
    assert (
        ob.wait("COMMAND_ACK", lambda a: a.command == m.MAV_CMD_DO_SET_MODE).result == m.MAV_RESULT_ACCEPTED
    )
    seen = stream(1.5)
    assert any(x.get_type() == "HEARTBEAT" and x.custom_mode == 2 for x in seen)
    aos = [x for x in seen if x.get_type() == "ACTUATOR_OUTPUT_STATUS"][-1]
    assert abs(aos.actuator[0] - 9.81 * 1.36) < 1e-3
    assert not any(x.get_type() == "STATUSTEXT" for x in seen)
    # The stream stops.
    st = gcs.wait("STATUSTEXT", lambda s: "FAILSAFE" in s.text, timeout_s=3)
    assert st.severity == m.MAV_SEVERITY_WARNING
    hb = gcs.wait("HEARTBEAT", lambda h: h.get_srcSystem() == 11, timeout_s=2)
    assert hb.custom_mode == 3 and hb.system_status == m.MAV_STATE_CRITICAL
    lp = gcs.wait("LOCAL_POSITION_NED")
    assert abs(lp.z + 10.0) < 1.0
    # Recover: setpoints again, then DO_SET_MODE(2).
    stream(0.1)
    ob.send(m.MAVLink_command_long_message(11, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0))
    assert (
        ob.wait("COMMAND_ACK", lambda a: a.command == m.MAV_CMD_DO_SET_MODE).result == m.MAV_RESULT_ACCEPTED
    )
