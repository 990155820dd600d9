"""The ground station's crash watch (gcs.crashes): a real vehicle process flipped by its setpoints is
reported once — by the watch, in the status table and JSON, and as a web-view event — and a crash whose
STATUSTEXT was lost still shows by its heartbeat."""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as m

from gcs.crashes import SAME_CRASH_S, CrashWatch
from gcs.link import FleetView
from gcs.status import render_table, snapshot
from gcs.webview import WebModel

SYS = 12
HOVER = [(9.81 * 1.36) / 30.0, 0.0, -0.1 * 9.81 * 1.36 / 5.0, 0.0, 0, 0, 0, 0]
FLIP = [HOVER[0], 1.0, 0.0, 0.0, 0, 0, 0, 0]  # full roll moment: past 80° within a second


def _wire(msg: m.MAVLink_message, sysid: int = SYS, compid: int = 1) -> m.MAVLink_message:
    mav = m.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    (out,) = m.MAVLink(None).parse_buffer(bytes(msg.pack(mav)))
    return out


def _hb(mode: int, armed: bool, sysid: int = SYS) -> m.MAVLink_message:
    base = m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return _wire(m.MAVLink_heartbeat_message(m.MAV_TYPE_HELICOPTER, 0, base, mode, 4, 3), sysid)


def test_a_flipped_vehicle_is_reported_once(vehicle_factory) -> None:
    veh = vehicle_factory(SYS, "--init-pos=0,0,-10")
    gcs, ob = veh.gcs, veh.onboard
    watch = CrashWatch(frozenset({SYS}))
    reported: list[int] = []
    t0 = time.monotonic()
    view, web = FleetView(), WebModel()

    def stream(controls: list[float], seconds: float, until=lambda: False) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not until():
            ob.send(m.MAVLink_set_actuator_control_target_message(0, 0, SYS, 1, controls))
            ob.collect(0.005)
            for msg in gcs.collect(0.005):
                if (s := watch.on_message(msg, time.monotonic() - t0)) is not None:
                    reported.append(s)
                view.on_message(msg, ("127.0.0.1", 1), time.monotonic())

    def row(now_s: float) -> dict:
        snap = snapshot(view, None, now_s, port=1, fleet="f", listened_s=1.0, datagrams=0, bad_frames=0)
        (r,) = snap["vehicles"]
        return {**r, "table": render_table(snap)}

    gcs.wait("HEARTBEAT", lambda h: h.get_srcSystem() == SYS and h.base_mode & m.MAV_MODE_FLAG_SAFETY_ARMED)
    stream(HOVER, 0.3)
    ob.send(m.MAVLink_command_long_message(SYS, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0))
    stream(HOVER, 1.5)  # in OFFBOARD, level: no crash
    assert reported == []
    now = time.monotonic()
    assert web.update(view, None, now) == [] and row(now)["crashes"] == 0
    assert "CRASHED" not in row(now)["table"]
    stream(FLIP, 10.0, until=lambda: bool(reported))
    assert reported == [SYS]
    stream(HOVER, SAME_CRASH_S + 1.5)  # its STANDBY heartbeats after the STATUSTEXT: the same crash
    assert reported == [SYS] and len(watch.crashes[SYS]) == 1
    now = time.monotonic()
    r = row(now)
    assert r["crashes"] == 1 and SAME_CRASH_S < r["last_crash_age_s"] < 10.0
    assert "CRASHED, " in r["table"] and r["mode_name"] == "STANDBY"
    (event,) = [e for e in web.update(view, None, now) if e.kind == "crash"]
    assert event.sysid == SYS and web.update(view, None, now + 1) == []
    assert "Crash" in veh.log_text()


def test_a_crash_shows_by_its_heartbeat_when_the_statustext_is_lost() -> None:
    watch = CrashWatch(frozenset({SYS, 3}))
    assert watch.on_message(_hb(2, True), 1.0) is None  # flying OFFBOARD
    assert watch.on_message(_hb(3, True, sysid=3), 1.0) is None
    assert watch.on_message(_hb(0, False), 4.0) == SYS  # armed, then disarmed in STANDBY: it crashed
    assert watch.on_message(_hb(0, False), 5.0) is None  # still down: no new crash
    assert watch.on_message(_hb(4, False, sysid=3), 6.0) is None  # landed and disarmed: LANDED, no crash
    text = m.MAVLink_statustext_message(
        m.MAV_SEVERITY_CRITICAL, b"Crash: vehicle reset to the ground, disarmed"
    )
    assert watch.on_message(_wire(text, 3), 6.5) == 3 and watch.on_message(_wire(text, 3), 7.0) is None
    assert watch.on_message(_wire(text, 99), 7.0) is None  # not a member
    assert watch.on_message(_wire(text, SYS, compid=191), 9.0) is None  # not its autopilot
    assert watch.crashes == {SYS: [4.0], 3: [6.5]}
