"""Ground-station link bookkeeping (pure, fake clock) and the datagram edges on real 127.0.0.1 UDP sockets:
link health, duplicate-sysid detection, AUTOPILOT_VERSION requests, the forwarder, status snapshots, fuzz."""

from __future__ import annotations

import asyncio
import json
import math
import os
import random
import socket
import time
from collections.abc import Callable

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from gcs.agents import AgentStatusTable
from gcs.forward import Forwarder, ForwardTable, ForwardUrlError, parse_target
from gcs.link import DUPLICATE_WINDOW_S, VERSION_REFRESH_S, FleetView, GcsLink, split_frames
from gcs.status import render_table, snapshot
from heliform_core import jsondoc

A = ("127.0.0.1", 5001)
B = ("127.0.0.1", 5002)


def _vehicle(sysid: int, seq0: int = 0) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    mav.seq = seq0
    return mav


def _decode(mav: mavlink2.MAVLink, msg: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
    data = msg.pack(mav)
    rx = mavlink2.MAVLink(None)
    (out,) = rx.parse_buffer(data)
    return out


def _hb(mode: int = 2, armed: bool = True) -> mavlink2.MAVLink_message:
    base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_HELICOPTER, mavlink2.MAV_AUTOPILOT_GENERIC, base, mode, 4, 3
    )


def _version(uid: int) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_autopilot_version_message(
        0, 0, 0, 0, 0, b"\0" * 8, b"\0" * 8, b"\0" * 8, 0, 0, uid
    )


def test_heartbeat_age_mode_armed_position_and_loss_from_sequence_gaps() -> None:
    view = FleetView()
    mav = _vehicle(3)
    mav.seq = 0  # pymavlink's pack() uses seq; only send() advances it
    view.on_message(_decode(mav, _hb(mode=2)), A, now_s=10.0)
    mav.seq = 6  # frames 1..5 lost on the way
    m = _decode(mav, mavlink2.MAVLink_local_position_ned_message(0, 1.0, 2.0, -10.0, 0, 0, 0))
    v = view.on_message(m, A, now_s=10.5)
    assert v is not None
    assert (v.mode, v.armed, v.position_ned_m) == (2, True, (1.0, 2.0, -10.0))
    assert v.heartbeat_age_s(12.0) == 2.0
    assert (v.received, v.lost) == (2, 5)
    assert math.isclose(v.loss_fraction, 5 / 7)
    # sequence wrap-around is not loss
    mav2 = _vehicle(4)
    for seq in (254, 255, 0, 1):
        mav2.seq = seq
        view.on_message(_decode(mav2, _hb()), A, now_s=1.0)
    assert view.vehicles[4].lost == 0
    # a non-autopilot component (the agent, 191) is not a vehicle
    agent = mavlink2.MAVLink(None, srcSystem=9, srcComponent=191)
    assert view.on_message(_decode(agent, _hb()), A, now_s=1.0) is None
    assert 9 not in view.vehicles


def test_two_uids_or_two_addresses_flag_a_duplicate_sysid_within_the_window() -> None:
    view = FleetView()
    a, b = _vehicle(7), _vehicle(7)
    view.on_message(_decode(a, _version(0x1111)), A, now_s=0.0)
    v = view.vehicles[7]
    assert v.duplicate_reason(0.0) is None
    view.on_message(_decode(b, _version(0x2222)), A, now_s=1.0)  # same address (behind a forwarder)
    reason = v.duplicate_reason(1.0)
    assert reason is not None and "uids" in reason and "0x0000000000002222" in reason
    # the other identity silent for longer than the window (a restart): no longer flagged
    view.on_message(_decode(b, _version(0x2222)), A, now_s=DUPLICATE_WINDOW_S + 5.0)
    assert v.duplicate_reason(DUPLICATE_WINDOW_S + 5.0) is None
    # two source addresses at once
    view2 = FleetView()
    view2.on_message(_decode(a, _hb()), A, now_s=0.0)
    view2.on_message(_decode(b, _hb()), B, now_s=0.1)
    r2 = view2.vehicles[7].duplicate_reason(0.2)
    assert r2 is not None and "5001" in r2 and "5002" in r2
    assert set(view2.vehicles[7].recent_addresses(0.2)) == {A, B}


def test_autopilot_version_is_requested_from_new_vehicles_then_periodically() -> None:
    view = FleetView()
    mav = _vehicle(5)
    view.on_message(_decode(mav, _hb()), A, now_s=0.0)
    assert [v.sysid for v in view.version_requests_due(0.0)] == [5]
    assert view.version_requests_due(0.5) == []
    assert [v.sysid for v in view.version_requests_due(1.0)] == [5]  # no answer yet: retry after 1 s
    view.on_message(_decode(mav, _version(42)), A, now_s=1.1)
    assert view.version_requests_due(2.5) == []
    assert [v.sysid for v in view.version_requests_due(1.0 + VERSION_REFRESH_S)] == [5]


def test_split_frames_cuts_datagrams_at_frame_boundaries_and_counts_junk() -> None:
    mav = _vehicle(1)
    f1, f2 = _hb().pack(mav), _version(3).pack(mav)
    frames, junk = split_frames(b"\x00\x01" + f1 + f2 + f1[:5])
    assert frames == [f1, f2]
    assert junk == 7


def test_forward_table_routes_by_target_system_and_broadcasts_the_rest() -> None:
    t = ForwardTable()
    t.on_vehicle_datagram(_hb().pack(_vehicle(1)), A, 0.0)
    t.on_vehicle_datagram(_hb().pack(_vehicle(2)), B, 0.0)
    assert t.addresses_for(1, 1.0) == [A]
    assert t.addresses_for(2, 1.0) == [B]
    assert t.addresses_for(None, 1.0) == [A, B]
    assert t.addresses_for(0, 1.0) == [A, B]
    assert t.addresses_for(99, 1.0) == []
    assert parse_target("udpout:127.0.0.1:14551") == ("127.0.0.1", 14551)
    assert parse_target("127.0.0.1:14551") == ("127.0.0.1", 14551)
    for bad, says in (
        ("tcp:127.0.0.1:9", "'tcp' is not a target scheme"),
        ("udpin:127.0.0.1:14570", "'udpin' is not a target scheme"),
        ("udpout:127.0.0.1:0", "expected udpout:HOST:PORT"),
        ("udpout:127.0.0.1", "expected udpout:HOST:PORT"),
    ):
        with pytest.raises(ForwardUrlError, match=says):
            parse_target(bad)


def test_status_snapshot_keys_and_unknown_roles_without_zenoh() -> None:
    view = FleetView()
    mav = _vehicle(2)
    view.on_message(_decode(mav, _hb(mode=2)), A, now_s=0.0)
    snap = snapshot(view, None, 1.0, port=14550, fleet="sitl", listened_s=2.0, datagrams=1, bad_frames=0)
    json.dumps(snap)  # JSON-serialisable, no inf/NaN
    row = snap["vehicles"][0]
    assert row["mode_name"] == "OFFBOARD_FORMATION" and row["role"] is None and row["errors"] is None
    assert set(row) >= {"sysid", "armed", "position_ned_m", "heartbeat_age_s", "loss_percent", "uid"}
    assert "OFFBOARD_FORMATION" in render_table(snap) and " ? " in render_table(snap)
    assert row["sim_speed"] is None and "speed" not in render_table(snap)  # not read: unknown
    kw: dict = dict(port=1, fleet="sitl", listened_s=2.0, datagrams=1, bad_frames=0)
    for speed, shown in ((1.0, False), (0.25, True)):  # the usual speed unsaid, any other in its line
        snap_v = snapshot(view, None, 1.0, **kw, speeds={2: speed})
        assert snap_v["vehicles"][0]["sim_speed"] == speed
        assert ("speed 0.25" in render_table(snap_v)) is shown
    agents = AgentStatusTable()
    doc = {"sysid": 2, "role": "l-alpha", "formation": "trail", "started": True, "error": {"l12": 0.5}}
    agents.on_sample("heliform/sitl/2/status", json.dumps(doc).encode(), 0.9)
    snap2 = snapshot(view, agents, 1.0, port=1, fleet="sitl", listened_s=2.0, datagrams=1, bad_frames=0)
    assert snap2["vehicles"][0]["role"] == "l-alpha" and snap2["vehicles"][0]["errors"] == {"l12": 0.5}
    assert agents.formation_problems([2], 0.1, 0.05, 1.0) == {2: "errors l12=+0.500"}
    assert agents.formation_problems([2], 1.0, 0.05, 1.0) == {}
    assert agents.formation_problems([2], 1.0, 0.05, 10.0)[2].startswith("agent status")
    # An error the agent could not compute comes as null (its status documents are strict JSON): a
    # problem that names it, and strict JSON again in the snapshot (gcs status --json).
    nan_doc = jsondoc.dumps({**doc, "error": {"l12": float("nan")}}).encode()
    assert b"null" in nan_doc and b"NaN" not in nan_doc
    agents.on_sample("heliform/sitl/2/status", nan_doc, 1.0)
    assert agents.formation_problems([2], 1.0, 0.05, 1.0) == {2: "errors l12=+nan"}
    snap3 = snapshot(view, agents, 1.0, port=1, fleet="sitl", listened_s=2.0, datagrams=1, bad_frames=0)
    assert '"l12": null' in jsondoc.dumps(snap3) and "l12=+nan" in render_table(snap3)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(min_size=0, max_size=300), max_size=8))
def test_fuzz_datagram_received_never_raises(datagrams: list[bytes]) -> None:
    link = GcsLink(housekeeping=False)
    for d in datagrams:
        link.datagram_received(d, A)
    good = _hb().pack(_vehicle(1))
    link.datagram_received(good, A)  # a good frame after any garbage is still decoded
    assert link.view.vehicles[1].last_heartbeat_s >= 0


async def _until(cond: Callable[[], bool], timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.005)


def test_random_datagrams_at_the_gcs_port_are_counted_and_do_not_stop_it() -> None:
    rng = random.Random(1234)

    async def main() -> tuple[int, int, bool]:
        link = await GcsLink.open("127.0.0.1", 0, housekeeping=False)
        tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            n = 300
            for i in range(n):
                junk = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 280)))
                if rng.random() < 0.3:  # some look like MAVLink 2 frames
                    junk = b"\xfd" + junk
                tx.sendto(junk, ("127.0.0.1", link.port))
                if i % 20 == 19:  # let the link drain its socket (a full buffer would drop datagrams)
                    await _until(lambda i=i: link.datagrams == i + 1)
            tx.sendto(_hb().pack(_vehicle(11)), ("127.0.0.1", link.port))
            await _until(lambda: 11 in link.view.vehicles)
            return link.datagrams, link.bad_frames, 11 in link.view.vehicles
        finally:
            tx.close()
            link.close()

    datagrams, bad, heard = asyncio.run(main())
    assert heard
    assert datagrams == 301
    assert bad >= 290  # random bytes are (almost) never a valid frame with a good CRC


def test_forwarder_sends_to_listeners_and_routes_replies_back_by_sysid() -> None:
    async def main() -> None:
        loop = asyncio.get_running_loop()
        listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        listener.bind(("127.0.0.1", 0))
        listener.setblocking(False)
        v1 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        v2 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for s in (v1, v2):
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        fwd = await Forwarder.open("127.0.0.1", 0, [listener.getsockname()])
        try:
            assert fwd.port
            hb1, hb2 = _hb().pack(_vehicle(1)), _hb().pack(_vehicle(2))
            v1.sendto(hb1, ("127.0.0.1", fwd.port))
            v2.sendto(hb2, ("127.0.0.1", fwd.port))
            got = {await asyncio.wait_for(loop.sock_recv(listener, 2048), 3.0) for _ in range(2)}
            assert got == {hb1, hb2}  # unchanged bytes
            # the listener replies from its socket to where the traffic came from
            side_tr = fwd.sides[0].transport
            assert side_tr is not None
            side = side_tr.get_extra_info("sockname")
            gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            cmd = mavlink2.MAVLink_command_long_message(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs)
            listener.sendto(cmd, side)
            assert await asyncio.wait_for(loop.sock_recv(v2, 2048), 3.0) == cmd
            hb_gcs = _hb().pack(gcs)  # no target: to every vehicle
            listener.sendto(hb_gcs, side)
            assert await asyncio.wait_for(loop.sock_recv(v1, 2048), 3.0) == hb_gcs
            assert await asyncio.wait_for(loop.sock_recv(v2, 2048), 3.0) == hb_gcs
            with_nothing = os.urandom(40)
            listener.sendto(with_nothing, side)  # garbage from a listener goes nowhere
        finally:
            fwd.close()
            for s in (listener, v1, v2):
                s.close()

    asyncio.run(main())


def test_tlog_holds_both_directions_in_order_and_mavlogdump_reads_it(tmp_path) -> None:
    from pymavlink import mavutil

    tlog = tmp_path / "gcs.tlog"

    async def main() -> None:
        loop = asyncio.get_running_loop()
        link = await GcsLink.open("127.0.0.1", 0, tlog, housekeeping=False)
        v = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        v.bind(("127.0.0.1", 0))
        v.setblocking(False)
        try:
            v.sendto(_hb().pack(_vehicle(7)), ("127.0.0.1", link.port))
            await _until(lambda: 7 in link.view.vehicles)
            link.send(mavlink2.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), 7)
            link.broadcast(mavlink2.MAVLink_mission_request_list_message(0, 0, 0))
            for _ in range(2):  # both arrive at the vehicle, as sent
                await asyncio.wait_for(loop.sock_recv(v, 2048), 3.0)
        finally:
            v.close()
            link.close()

    asyncio.run(main())
    log = mavutil.mavlink_connection(str(tlog))
    got = []
    while (m := log.recv_match()) is not None:
        got.append((m.get_srcSystem(), m.get_type()))
    log.close()
    assert got == [(7, "HEARTBEAT"), (255, "COMMAND_LONG"), (255, "MISSION_REQUEST_LIST")]


def test_an_agent_late_on_its_ticks_is_flagged_in_the_table() -> None:
    view = FleetView()
    for s in (2, 3):
        view.on_message(_decode(_vehicle(s), _hb(mode=2)), A, now_s=0.0)
    agents = AgentStatusTable()
    for s, late in ((2, 34.0), (3, 0.4)):
        doc = {"sysid": s, "role": "l-alpha", "formation": "trail", "late_pct": late, "error": {}}
        agents.on_sample(f"heliform/sitl/{s}/status", json.dumps(doc).encode(), 0.9)
    agents.on_sample("heliform/sitl/4/status", json.dumps({"sysid": 4, "late_pct": "lots"}).encode(), 0.9)
    view.on_message(_decode(_vehicle(4), _hb(mode=2)), A, now_s=0.0)
    snap = snapshot(view, agents, 1.0, port=1, fleet="sitl", listened_s=2.0, datagrams=3, bad_frames=0)
    assert [r["late_pct"] for r in snap["vehicles"]] == [34.0, 0.4, None]  # not a number: unknown
    lines = render_table(snap).splitlines()
    assert lines[2].endswith("LATE 34% of ticks") and "LATE" not in lines[3] + lines[4]


def test_an_agents_wind_estimate_shows_in_the_table_once_it_is_more_than_still_air() -> None:
    view = FleetView()
    agents = AgentStatusTable()
    winds = {2: [0.01, -7.72, 0.03], 3: [0.02, 0.0, -0.04], 4: None, 5: [1.0, "x", 0.0], 6: [1.0, 2.0]}
    for s, wind in winds.items():
        view.on_message(_decode(_vehicle(s), _hb(mode=2)), A, now_s=0.0)
        doc = {"sysid": s, "role": "l-alpha", "formation": "trail", "wind_mps": wind, "error": {}}
        agents.on_sample(f"heliform/sitl/{s}/status", json.dumps(doc).encode(), 0.9)
    snap = snapshot(view, agents, 1.0, port=1, fleet="sitl", listened_s=2.0, datagrams=3, bad_frames=0)
    # Off (null) and what is not three numbers (another process's JSON) read as unknown.
    got = [r["wind_mps"] for r in snap["vehicles"]]
    assert got == [[0.01, -7.72, 0.03], [0.02, 0.0, -0.04], None, None, None]
    lines = render_table(snap).splitlines()
    assert lines[2].endswith("wind +0.0 -7.7 +0.0 m/s")
    assert not any("wind" in line for line in lines[3:])


def test_the_late_share_counts_the_misses_of_the_last_statuses_only() -> None:
    from agent.runner import RECENT_STATUSES, LoopStats

    stats = LoopStats()
    assert stats.recent_miss_pct() is None  # no tick yet
    for _ in range(RECENT_STATUSES - 1):  # ~5 s of 50 ticks each, 10 of them late
        stats.ticks, stats.misses = stats.ticks + 50, stats.misses + 10
        late = stats.recent_miss_pct()
    assert late == 20.0
    for _ in range(RECENT_STATUSES - 1):  # then on time: the late ticks leave the window
        stats.ticks += 50
        late = stats.recent_miss_pct()
    assert late == 0.0 and stats.misses / stats.ticks == 0.1
