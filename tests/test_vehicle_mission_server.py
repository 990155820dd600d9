"""MissionServer state machine without sockets: fake clock, pymavlink messages in and out."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m

from vehicle_sim.mission_server import MAX_RETRIES, RETRY_TIMEOUT_S, MissionItem, MissionServer, mission_id_of

GCS = ("gcs-link", ("127.0.0.1", 14550))
OTHER = ("gcs-link", ("127.0.0.1", 14551))


def _stamp(msg: m.MAVLink_message, sysid: int = 255, compid: int = 190) -> m.MAVLink_message:
    """Give a constructed message a source header, as if parsed off the wire."""
    mav = m.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return m.MAVLink(None).parse_buffer(msg.pack(mav))[0]


def item(
    seq: int, command: int = m.MAV_CMD_USER_1, p1: float = math.nan, mission_type: int = 0
) -> m.MAVLink_message:
    return _stamp(
        m.MAVLink_mission_item_int_message(
            1,
            1,
            seq,
            m.MAV_FRAME_MISSION,
            command,
            0,
            1,
            p1,
            2.0,
            math.nan,
            4.0,
            seq * 100,
            -seq,
            math.nan,
            mission_type,
        )
    )


def count(n: int, mission_type: int = 0) -> m.MAVLink_message:
    return _stamp(m.MAVLink_mission_count_message(1, 1, n, mission_type))


def types(outs: list) -> list[str]:
    return [msg.get_type() for _o, msg in outs]


def upload(server: MissionServer, n: int, now: float = 0.0, command: int = m.MAV_CMD_USER_1) -> list:
    outs = server.handle(count(n), GCS, now)
    for i in range(n):
        assert outs[-1][1].get_type() == "MISSION_REQUEST_INT" and outs[-1][1].seq == i
        outs = server.handle(item(i, command), GCS, now)
    return outs


def test_upload_then_download_round_trip_keeps_user_commands_and_nan():
    s = MissionServer(1)
    outs = upload(s, 3)
    assert types(outs) == ["MISSION_ACK"] and outs[0][1].type == m.MAV_MISSION_ACCEPTED
    assert outs[0][0] == GCS and outs[0][1].target_system == 255 and outs[0][1].target_component == 190
    assert len(s.items) == 3 and s.mission_id == mission_id_of(s.items) != 0
    outs = s.handle(_stamp(m.MAVLink_mission_request_list_message(1, 1, 0)), GCS, 1.0)
    assert types(outs) == ["MISSION_COUNT"] and outs[0][1].count == 3
    got = []
    for i in range(3):
        ((o, msg),) = s.handle(_stamp(m.MAVLink_mission_request_int_message(1, 1, i, 0)), GCS, 1.0)
        assert msg.get_type() == "MISSION_ITEM_INT"
        got.append(msg)
    assert [g.command for g in got] == [m.MAV_CMD_USER_1] * 3
    assert math.isnan(got[1].param1) and got[1].param2 == 2.0 and math.isnan(got[1].z) and got[2].x == 200
    assert s.handle(_stamp(m.MAVLink_mission_ack_message(1, 1, 0, 0)), GCS, 1.0) == []


@pytest.mark.parametrize("command", [*range(31000, 31005), *range(31010, 31015), 16, 65535])
def test_any_command_id_is_stored(command):
    s = MissionServer(1)
    upload(s, 1, command=command)
    assert s.items[0].command == command


def test_legacy_request_gets_legacy_item():
    s = MissionServer(1)
    upload(s, 2)
    ((_o, msg),) = s.handle(_stamp(m.MAVLink_mission_request_message(1, 1, 1, 0)), GCS, 0.0)
    assert msg.get_type() == "MISSION_ITEM" and msg.x == 100.0


def test_aborted_upload_keeps_previous_mission():
    s = MissionServer(1)
    upload(s, 2)
    old_items, old_id = s.items, s.mission_id
    s.handle(count(4), GCS, 10.0)
    s.handle(item(0, m.MAV_CMD_USER_2), GCS, 10.0)
    # The client gives up with an error ACK.
    assert (
        s.handle(_stamp(m.MAVLink_mission_ack_message(1, 1, m.MAV_MISSION_OPERATION_CANCELLED, 0)), GCS, 10.1)
        == []
    )
    assert s.items == old_items and s.mission_id == old_id and not s.busy


def test_timeout_retries_then_cancels_and_keeps_previous_mission():
    s = MissionServer(1)
    upload(s, 1)
    old = s.items
    s.handle(count(3), GCS, 0.0)
    s.handle(item(0), GCS, 0.0)
    now = 0.0
    requests = 0
    assert s.tick(now + RETRY_TIMEOUT_S * 0.5) == []
    for _ in range(MAX_RETRIES):
        now += RETRY_TIMEOUT_S
        ((o, msg),) = s.tick(now)
        assert o == GCS and msg.get_type() == "MISSION_REQUEST_INT" and msg.seq == 1
        requests += 1
    now += RETRY_TIMEOUT_S
    ((o, msg),) = s.tick(now)
    assert msg.get_type() == "MISSION_ACK" and msg.type == m.MAV_MISSION_OPERATION_CANCELLED
    assert requests == MAX_RETRIES and s.items == old and not s.busy


def test_out_of_sequence_item_is_rerequested_and_duplicate_ignored():
    s = MissionServer(1)
    s.handle(count(3), GCS, 0.0)
    ((o, msg),) = s.handle(item(2), GCS, 0.0)
    assert msg.get_type() == "MISSION_REQUEST_INT" and msg.seq == 0
    s.handle(item(0), GCS, 0.0)
    assert s.handle(item(0), GCS, 0.0) == []  # duplicate of an item it already has
    s.handle(item(1), GCS, 0.0)
    ((o, msg),) = s.handle(item(2), GCS, 0.0)
    assert msg.type == m.MAV_MISSION_ACCEPTED and len(s.items) == 3


def test_second_client_is_denied_while_upload_runs_partner_restarts():
    s = MissionServer(1)
    s.handle(count(2), GCS, 0.0)
    ((o, msg),) = s.handle(count(1), OTHER, 0.0)
    assert o == OTHER and msg.type == m.MAV_MISSION_DENIED
    ((o, msg),) = s.handle(count(1), GCS, 0.0)  # same partner: restart
    assert msg.get_type() == "MISSION_REQUEST_INT" and msg.seq == 0
    assert s.handle(item(0), OTHER, 0.0) == []  # items from a stranger are ignored
    ((o, msg),) = s.handle(item(0), GCS, 0.0)
    assert msg.type == m.MAV_MISSION_ACCEPTED and len(s.items) == 1


def test_partial_list_fence_rally_and_clear():
    s = MissionServer(1)
    upload(s, 2)
    ((o, msg),) = s.handle(_stamp(m.MAVLink_mission_write_partial_list_message(1, 1, 0, 1, 0)), GCS, 0.0)
    assert msg.type == m.MAV_MISSION_UNSUPPORTED and len(s.items) == 2
    ((o, msg),) = s.handle(count(2, mission_type=m.MAV_MISSION_TYPE_FENCE), GCS, 0.0)
    assert msg.type == m.MAV_MISSION_UNSUPPORTED and msg.mission_type == m.MAV_MISSION_TYPE_FENCE
    ((o, msg),) = s.handle(
        _stamp(m.MAVLink_mission_request_list_message(1, 1, m.MAV_MISSION_TYPE_RALLY)), GCS, 0.0
    )
    assert msg.get_type() == "MISSION_COUNT" and msg.count == 0
    ((o, msg),) = s.handle(_stamp(m.MAVLink_mission_clear_all_message(1, 1, 0)), GCS, 0.0)
    assert msg.type == m.MAV_MISSION_ACCEPTED and s.items == () and s.mission_id == 0


def test_download_snapshot_survives_concurrent_upload():
    s = MissionServer(1)
    upload(s, 2)
    s.handle(_stamp(m.MAVLink_mission_request_list_message(1, 1, 0)), GCS, 0.0)
    s.handle(count(1), OTHER, 0.0)
    s.handle(item(0, m.MAV_CMD_USER_5), OTHER, 0.0)
    assert len(s.items) == 1
    ((o, msg),) = s.handle(_stamp(m.MAVLink_mission_request_int_message(1, 1, 1, 0)), GCS, 0.0)
    assert msg.get_type() == "MISSION_ITEM_INT" and msg.command == m.MAV_CMD_USER_1


def test_bad_request_seq_and_zero_count():
    s = MissionServer(1)
    ((o, msg),) = s.handle(_stamp(m.MAVLink_mission_request_int_message(1, 1, 5, 0)), GCS, 0.0)
    assert msg.type == m.MAV_MISSION_INVALID_SEQUENCE
    upload(s, 1)
    ((o, msg),) = s.handle(count(0), GCS, 0.0)
    assert msg.type == m.MAV_MISSION_ACCEPTED and s.items == ()


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 65535), st.floats(allow_nan=True, width=32)), min_size=1, max_size=6)
)
def test_mission_id_changes_with_content(spec):
    items = tuple(
        MissionItem(i, 2, cmd, 0, 1, p, 0.0, 0.0, 0.0, 0, 0, 0.0) for i, (cmd, p) in enumerate(spec)
    )
    assert 0 < mission_id_of(items) < 2**31
    assert mission_id_of(items) == mission_id_of(tuple(items))
    changed = items[:-1] + (
        MissionItem(len(items) - 1, 2, (spec[-1][0] + 1) % 65536, 0, 1, 0.0, 0, 0, 0, 0, 0, 0),
    )
    assert mission_id_of(changed) != mission_id_of(items)


def test_the_last_item_again_after_the_upload_is_acknowledged_again():
    # Our MISSION_ACK lost: the client re-sends its last item until it hears one; without an answer it
    # would time out and report a failed upload of a mission the vehicle stored.
    s = MissionServer(1)
    ((_o, ack),) = upload(s, 3)
    assert ack.type == m.MAV_MISSION_ACCEPTED
    stored = (s.items, s.mission_id, s.changes)
    ((o, again),) = s.handle(item(2), GCS, 0.1)
    assert o == GCS and again.get_type() == "MISSION_ACK" and again.type == m.MAV_MISSION_ACCEPTED
    assert s.handle(item(2), GCS, 0.2)[0][1].type == m.MAV_MISSION_ACCEPTED  # as often as it comes
    assert (s.items, s.mission_id, s.changes) == stored  # nothing uploaded again
    assert s.handle(item(1), GCS, 0.3) == []  # not the last item: a stray duplicate
    assert s.handle(item(2), OTHER, 0.3) == []  # not the client that uploaded
    assert s.handle(item(2, mission_type=1), GCS, 0.3) == []  # not the mission's type
    s.handle(count(0), GCS, 0.4)  # another transfer (a clear): the old upload's duplicates are stale
    assert s.handle(item(2), GCS, 0.5) == []


def _positioned(seq: int, frame: int, x: float, y: float, legacy: bool = False) -> m.MAVLink_message:
    if legacy:
        msg = m.MAVLink_mission_item_message(1, 1, seq, frame, 16, 0, 1, 0, 0, 0, 0, x, y, 10.0, 0)
    else:
        msg = m.MAVLink_mission_item_int_message(
            1, 1, seq, frame, 16, 0, 1, 0, 0, 0, 0, int(x), int(y), 10.0, 0
        )
    return _stamp(msg)


@pytest.mark.parametrize(
    ("bad", "result"),
    [
        (_positioned(1, 200, 0, 0), m.MAV_MISSION_UNSUPPORTED_FRAME),
        (_positioned(1, 13, 0, 0), m.MAV_MISSION_UNSUPPORTED_FRAME),  # MAV_FRAME_RESERVED_13
        (_positioned(1, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 950_000_000, 0), m.MAV_MISSION_INVALID_PARAM5_X),
        (_positioned(1, m.MAV_FRAME_GLOBAL_INT, 0, -1_800_000_001), m.MAV_MISSION_INVALID_PARAM6_Y),
        (_positioned(1, m.MAV_FRAME_GLOBAL, 95.0, 0.0, legacy=True), m.MAV_MISSION_INVALID_PARAM5_X),
        (_positioned(1, m.MAV_FRAME_GLOBAL, 500.0, 0.0, legacy=True), m.MAV_MISSION_INVALID_PARAM5_X),
        (_positioned(1, m.MAV_FRAME_LOCAL_NED, 0.0, 3e5, legacy=True), m.MAV_MISSION_INVALID_PARAM6_Y),
    ],
)
def test_a_bad_item_ends_the_upload_and_keeps_the_previous_mission(
    bad: m.MAVLink_message, result: int
) -> None:
    s = MissionServer(1)
    upload(s, 2)
    old_items, old_id = s.items, s.mission_id
    s.handle(count(2), GCS, 10.0)
    s.handle(item(0), GCS, 10.0)
    ((to, ack),) = s.handle(bad, GCS, 10.0)
    assert to == GCS and ack.get_type() == "MISSION_ACK" and ack.type == result
    assert s.items == old_items and s.mission_id == old_id and not s.busy


def test_in_range_positions_and_unused_nan_legacy_positions_are_stored() -> None:
    s = MissionServer(1)
    s.handle(count(3), GCS, 0.0)
    s.handle(_positioned(0, m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 900_000_000, -1_800_000_000), GCS, 0.0)
    s.handle(_positioned(1, m.MAV_FRAME_GLOBAL, 47.5, 8.5, legacy=True), GCS, 0.0)
    ((_to, ack),) = s.handle(_positioned(2, m.MAV_FRAME_GLOBAL, math.nan, math.nan, legacy=True), GCS, 0.0)
    assert ack.type == m.MAV_MISSION_ACCEPTED
    assert [(i.x, i.y) for i in s.items] == [(900_000_000, -1_800_000_000), (475_000_000, 85_000_000), (0, 0)]
