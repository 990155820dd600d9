"""Pure parts of the vehicle: param codec, mode/command state machine, routing, telemetry, config.

No sockets, no sleeps: VehicleCore is driven with a fake clock.
"""

from __future__ import annotations

import ast
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m

from agent.mavio import odometry_to_state
from vehicle_sim import telemetry as tm
from vehicle_sim.autopilot import VehicleCore
from vehicle_sim.config import ConfigError, VehicleConfig, WindProfile, config_from_mapping, parse_wind
from vehicle_sim.links import LinkUrlError, parse_datagram, parse_url
from vehicle_sim.modes import Mode
from vehicle_sim.params import (
    INT32,
    REAL32,
    ParamServer,
    decode_int32_bytewise,
    encode_int32_bytewise,
    vehicle_param_specs,
)
from vehicle_sim.router import Route, Router

GCS, ONBOARD = 0, 1
PEER = ("127.0.0.1", 14550)


def wire(msg: m.MAVLink_message, sysid: int = 255, compid: int = 190) -> m.MAVLink_message:
    mav = m.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return m.MAVLink(None).parse_buffer(msg.pack(mav))[0]


# --- param codec ----------------------------------------------------------------------------------
_SNAN = (0x7F800001, 0x7FBFFFFF)


def _is_snan_pattern(v: int) -> bool:
    u = v & 0xFFFFFFFF
    return _SNAN[0] <= (u & 0x7FFFFFFF) <= _SNAN[1]


@given(st.integers(-(2**31), 2**31 - 1).filter(lambda v: not _is_snan_pattern(v)))
def test_int32_bytewise_round_trip(v):
    f = encode_int32_bytewise(v)
    assert decode_int32_bytewise(f) == v
    # ... and through a real PARAM_VALUE frame
    msg = wire(m.MAVLink_param_value_message(b"X", f, INT32, 1, 0))
    assert decode_int32_bytewise(msg.param_value) == v


def test_int32_bytewise_is_not_a_float_cast():
    assert encode_int32_bytewise(1) != 1.0
    assert struct.pack("<f", encode_int32_bytewise(42)) == struct.pack("<i", 42)


def _server() -> ParamServer:
    return ParamServer(vehicle_param_specs(1000.0), {"HF_SYSID": 7})


def _set(name: str, value: float, ptype: int) -> m.MAVLink_message:
    v = encode_int32_bytewise(int(value)) if ptype == INT32 else value
    return wire(m.MAVLink_param_set_message(7, 1, name.encode(), v, ptype))


def test_param_list_read_and_set():
    s = _server()
    replies = s.handle(wire(m.MAVLink_param_request_list_message(7, 1)))
    assert len(replies) == len(s.specs) and all(r.msg.param_count == len(s.specs) for r in replies)
    assert [r.msg.param_index for r in replies] == list(range(len(s.specs)))
    (r,) = s.handle(wire(m.MAVLink_param_request_read_message(7, 1, b"HF_SYSID", -1)))
    assert r.msg.param_type == INT32 and decode_int32_bytewise(r.msg.param_value) == 7
    (r,) = s.handle(wire(m.MAVLink_param_request_read_message(7, 1, b"", 1)))
    assert r.msg.param_id == "HF_SP_TIMEOUT"
    (r,) = s.handle(_set("HF_FS_ACTION", 1, INT32))
    assert r.broadcast and decode_int32_bytewise(r.msg.param_value) == 1 and s["HF_FS_ACTION"] == 1
    (r,) = s.handle(_set("HF_SP_TIMEOUT", 0.8, REAL32))
    assert abs(r.msg.param_value - 0.8) < 1e-6


@pytest.mark.parametrize(
    ("name", "value", "ptype", "why"),
    [
        ("HF_FS_ACTION", 1.0, REAL32, "wrong type"),
        ("HF_SP_TIMEOUT", 1, INT32, "wrong type"),
        ("HF_SYSID", 9, INT32, "read-only"),
        ("HF_SP_TIMEOUT", 100.0, REAL32, "outside"),
        ("HF_SP_TIMEOUT", math.nan, REAL32, "not finite"),
        ("HF_FS_ACTION", 5, INT32, "outside"),
    ],
)
def test_param_set_refused_keeps_value(name, value, ptype, why):
    s = _server()
    before = s[name]
    value_msg, text = s.handle(_set(name, value, ptype))
    assert value_msg.msg.get_type() == "PARAM_VALUE" and not value_msg.broadcast
    assert text.msg.get_type() == "STATUSTEXT" and why in text.msg.text
    assert s[name] == before


def test_param_set_unknown_is_ignored_with_statustext():
    s = _server()
    (r,) = s.handle(_set("NO_SUCH", 1.0, REAL32))
    assert r.msg.get_type() == "STATUSTEXT" and "unknown" in r.msg.text
    assert s.handle(wire(m.MAVLink_param_request_read_message(7, 1, b"NO_SUCH", -1))) == []
    assert s.handle(wire(m.MAVLink_param_request_read_message(7, 1, b"", 999))) == []


# --- core with a fake clock -----------------------------------------------------------------------
class FakeVehicle:
    """VehicleCore with a fake clock: ``run(seconds)`` ticks it at 250 Hz of simulated = wall time."""

    def __init__(self, **cfg) -> None:
        self.core = VehicleCore(
            VehicleConfig(sysid=cfg.pop("sysid", 3), **cfg), uid=1234, link_roles=("gcs", "onboard")
        )
        self.now = 0.0
        self.sent: list = []

    def run(self, seconds: float, setpoint: list[float] | None = None) -> list:
        out = []
        for _ in range(round(seconds * 250)):
            self.now += 0.004
            if setpoint is not None:
                self.send(
                    m.MAVLink_set_actuator_control_target_message(0, 0, 3, 1, setpoint + [0.0] * 4), ONBOARD
                )
            out += self.core.tick(self.now, self.now)
        self.sent += out
        return out

    def send(self, msg: m.MAVLink_message, link: int = GCS, sysid: int = 255, compid: int = 190) -> list:
        return self.core.handle(link, PEER, wire(msg, sysid, compid), self.now)

    def command(self, cmd: int, *p: float) -> int:
        p = list(p) + [0.0] * (7 - len(p))
        outs = self.send(m.MAVLink_command_long_message(3, 1, cmd, 0, *p))
        acks = [o.msg for o in outs if o.msg is not None and o.msg.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == cmd and outs[0].link == GCS and outs[0].peer == PEER
        return acks[0].result


HOVER = [(9.81 * 1.36) / 30.0, 0.0, -0.1 * 9.81 * 1.36 / 5.0, 0.0]


def test_arm_takeoff_hold_land_sequence():
    v = FakeVehicle()
    assert v.core.mode == Mode.STANDBY
    assert v.command(m.MAV_CMD_NAV_TAKEOFF) == m.MAV_RESULT_DENIED  # not armed
    assert v.command(m.MAV_CMD_DO_SET_MODE, 1, 2) == m.MAV_RESULT_DENIED  # offboard while disarmed
    assert v.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    assert v.core.mode == Mode.ARMED_IDLE
    assert v.command(m.MAV_CMD_DO_SET_MODE, 1, 2) == m.MAV_RESULT_DENIED  # offboard on the ground
    assert v.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, 3.0) == m.MAV_RESULT_ACCEPTED
    assert v.core.mode == Mode.TAKEOFF
    v.run(8.0)
    assert v.core.mode == Mode.ARMED_IDLE and abs(v.core.sim.x[2] + 3.0) < 0.2
    assert v.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0) == m.MAV_RESULT_DENIED  # in the air
    assert v.command(m.MAV_CMD_NAV_LAND) == m.MAV_RESULT_ACCEPTED
    v.run(10.0)
    assert v.core.mode == Mode.LANDED and v.core.sim.landed
    texts = [o.msg.text for o in v.sent if o.msg is not None and o.msg.get_type() == "STATUSTEXT"]
    assert any("Takeoff complete" in t for t in texts) and any("Landed" in t for t in texts)


def test_system_status_follows_the_arming_not_the_ground():
    """MAV_STATE per mode: STANDBY only disarmed, ACTIVE whenever armed (idle on the ground too), CRITICAL
    in the failsafe."""
    expected = {
        Mode.STANDBY: m.MAV_STATE_STANDBY,
        Mode.LANDED: m.MAV_STATE_STANDBY,
        Mode.ARMED_IDLE: m.MAV_STATE_ACTIVE,
        Mode.TAKEOFF: m.MAV_STATE_ACTIVE,
        Mode.OFFBOARD_FORMATION: m.MAV_STATE_ACTIVE,
        Mode.LAND: m.MAV_STATE_ACTIVE,
        Mode.FAILSAFE_HOLD: m.MAV_STATE_CRITICAL,
    }
    assert {mode: tm.heartbeat(mode).system_status for mode in Mode} == expected


def test_offboard_requires_stream_and_times_out_to_failsafe_hold():
    v = FakeVehicle(init_pos=(0.0, 0.0, -10.0))
    assert v.core.mode == Mode.ARMED_IDLE and not v.core.sim.landed
    assert v.command(m.MAV_CMD_DO_SET_MODE, 1, 2) == m.MAV_RESULT_TEMPORARILY_REJECTED  # no stream yet
    assert v.command(m.MAV_CMD_DO_SET_MODE, 0, 2) == m.MAV_RESULT_DENIED  # custom-mode flag missing
    v.run(0.1, HOVER)
    assert v.command(m.MAV_CMD_DO_SET_MODE, 1, 2) == m.MAV_RESULT_ACCEPTED
    v.run(0.3, HOVER)
    assert v.core.mode == Mode.OFFBOARD_FORMATION
    np.testing.assert_allclose(v.core.sim.u, np.array(HOVER) * [30, 5, 5, 5], rtol=1e-6)
    # Invalid setpoints are dropped, counted and never applied.
    for bad in ([math.nan, 0, 0, 0], [1.5, 0, 0, 0], [0.2, 0, -1.01, 0]):
        v.send(m.MAVLink_set_actuator_control_target_message(0, 0, 3, 1, bad + [0.0] * 4), ONBOARD)
    assert v.core.flight.setpoints_dropped == 3
    np.testing.assert_allclose(v.core.sim.u, np.array(HOVER) * [30, 5, 5, 5], rtol=1e-6)
    out = v.run(0.6)  # stream stops
    assert v.core.mode == Mode.FAILSAFE_HOLD
    warn = [o.msg for o in out if o.msg is not None and o.msg.get_type() == "STATUSTEXT"]
    assert warn and warn[0].severity == m.MAV_SEVERITY_WARNING and "FAILSAFE_HOLD" in warn[0].text
    assert {o.link for o in out if o.msg is not None and o.msg.get_type() == "STATUSTEXT"} == {GCS, ONBOARD}
    p_hold = v.core.sim.ref.p0_m
    v.run(3.0)
    p, _ = v.core.sim.control_point()
    assert np.linalg.norm(p - np.array(p_hold)) < 0.5
    hb = tm.heartbeat(v.core.mode)
    assert hb.custom_mode == 3 and hb.system_status == m.MAV_STATE_CRITICAL
    # Back to offboard only with a new command once setpoints flow.
    v.run(0.1, HOVER)
    assert v.core.mode == Mode.FAILSAFE_HOLD
    assert v.command(m.MAV_CMD_DO_SET_MODE, 1, 2) == m.MAV_RESULT_ACCEPTED


def test_failsafe_action_land():
    v = FakeVehicle(init_pos=(0.0, 0.0, -3.0), fs_action=1)
    v.run(0.1, HOVER)
    assert v.command(m.MAV_CMD_DO_SET_MODE, 1, 2) == m.MAV_RESULT_ACCEPTED
    v.run(0.7)
    assert v.core.mode == Mode.LAND


def test_airborne_start_cruises_at_initial_velocity_despite_mass_scale_and_wind():
    v = FakeVehicle(
        init_pos=(0.0, 0.0, -20.0), init_vel=(3.0, 0.0, 0.0), mass_scale=1.2, wind=WindProfile((0, -5, 0))
    )
    x0 = v.core.sim.x.copy()
    v.run(5.0)
    x = v.core.sim.x
    assert abs(x[0] - x0[0] - 15.0) < 0.5 and abs(x[2] + 20.0) < 0.5 and abs(x[3] - 3.0) < 0.1


def test_a_fleet_epoch_starts_late_vehicles_where_cruising_took_them():
    # Two vehicles 5 m apart given one epoch; the second's physics begins 4 s later than the first's, at
    # half speed: it begins 1 m/s * 4 s * 0.5 = 2 m along, as far as the first has cruised by then.
    a = FakeVehicle(
        sysid=1, init_pos=(0.0, 0.0, -10.0), init_vel=(1.0, 0.0, 0.0), init_epoch=1000.0, speed=0.5
    )
    b = FakeVehicle(
        sysid=2, init_pos=(-5.0, 0.0, -10.0), init_vel=(1.0, 0.0, 0.0), init_epoch=1000.0, speed=0.5
    )
    a.core.begin_at(1000.0)
    b.core.begin_at(1004.0)
    assert a.core.sim.x[0] == 0.0 and b.core.sim.x[0] == -3.0 and b.core.start_offset_m == (2.0, 0.0, 0.0)
    a.run(2.0)  # 2 simulated s: the first is where the second began, 5 m ahead
    assert abs(a.core.sim.x[0] - 2.0) < 0.1
    b.run(3.0)  # and the second cruises on from there, not back to its init_pos
    assert abs(b.core.sim.x[0] - 0.0) < 0.1 and abs(b.core.sim.x[2] + 10.0) < 0.1
    # Without an epoch, or on the ground, the vehicle begins where it is told.
    c = FakeVehicle(init_pos=(-5.0, 0.0, -10.0), init_vel=(1.0, 0.0, 0.0))
    c.core.begin_at(1e9)
    assert c.core.sim.x[0] == -5.0


def test_unsupported_and_request_message_and_intervals():
    v = FakeVehicle()
    assert v.command(m.MAV_CMD_DO_FLIGHTTERMINATION, 1) == m.MAV_RESULT_UNSUPPORTED
    assert v.command(m.MAV_CMD_REQUEST_MESSAGE, 9999) == m.MAV_RESULT_DENIED
    outs = v.send(m.MAVLink_command_long_message(3, 1, m.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0))
    assert [o.msg.get_type() for o in outs] == ["COMMAND_ACK", "AUTOPILOT_VERSION"]
    assert outs[1].msg.uid == 1234
    assert (
        v.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ODOMETRY, 20000) == m.MAV_RESULT_ACCEPTED
    )
    out = v.run(1.0)
    odo = [o for o in out if o.msg is not None and o.msg.get_type() == "ODOMETRY"]
    assert {o.link for o in odo} == {GCS, ONBOARD}
    assert 48 <= sum(o.link == GCS for o in odo) <= 52 and 98 <= sum(o.link == ONBOARD for o in odo) <= 102
    for undefined in (-5, -0.5):  # MAVLink defines -1 (off), 0 (default) and intervals: nothing else
        assert (
            v.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ODOMETRY, undefined)
            == m.MAV_RESULT_DENIED
        )
    out = v.run(0.2)
    assert 9 <= sum(o.link == GCS and o.msg.get_type() == "ODOMETRY" for o in out if o.msg is not None) <= 11
    assert v.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, m.MAVLINK_MSG_ID_ODOMETRY, -1) == m.MAV_RESULT_ACCEPTED
    out = v.run(0.5)
    assert not any(o.msg is not None and o.msg.get_type() == "ODOMETRY" and o.link == GCS for o in out)


def test_commands_for_other_systems_are_forwarded_not_answered():
    v = FakeVehicle()
    v.send(m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), ONBOARD, sysid=9, compid=1)  # system 9 on onboard
    outs = v.send(
        m.MAVLink_command_long_message(9, 1, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    )
    assert len(outs) == 1 and outs[0].raw is not None and outs[0].link == ONBOARD
    assert v.core.mode == Mode.STANDBY
    outs = v.send(
        m.MAVLink_command_long_message(0, 0, m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    )
    assert any(
        o.msg is not None and o.msg.result == m.MAV_RESULT_ACCEPTED for o in outs
    )  # broadcast accepted


def test_router_rules():
    r = Router(3, 1, 2)
    hb = wire(m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 3, 191)
    assert r.route(hb, ONBOARD).forward == (GCS,)  # broadcast from the agent reaches the GCS
    to_agent = wire(m.MAVLink_command_long_message(3, 191, 31010, 0, 0, 0, 0, 0, 0, 0, 0))
    route = r.route(to_agent, GCS)
    assert not route.local and route.forward == (ONBOARD,)
    to_us = wire(m.MAVLink_command_long_message(3, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0))
    assert r.route(to_us, GCS).local and r.route(to_us, GCS).forward == ()
    own = wire(m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 3, 1)
    assert r.route(own, GCS) == r.route(own, ONBOARD) and not r.route(own, GCS).local


def test_router_sends_targeted_messages_to_the_peers_their_target_was_heard_from():
    r = Router(3, 1, 2)
    a, b = ("127.0.0.1", 14550), ("127.0.0.1", 40000)
    r.route(wire(m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 255, 190), GCS, a)
    r.route(wire(m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 250, 190), GCS, b)
    r.route(wire(m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 250, 1), GCS, a)
    ack = wire(m.MAVLink_command_ack_message(31010, 0, 0, 0, 250, 190), 3, 191)
    assert r.route(ack, ONBOARD, ("127.0.0.1", 5)) == Route(False, (GCS,), ((b,),))
    to_system = wire(m.MAVLink_command_ack_message(31010, 0, 0, 0, 250, 0), 3, 191)
    assert r.route(to_system, ONBOARD).peers == ((a, b),)  # every component of 250 there, sorted
    hb = wire(m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3), 3, 191)
    assert r.route(hb, ONBOARD).peers == ()  # a broadcast: the link's usual targets
    # A target known only by its link (the setpoint fast path records no peer): the link's targets.
    r._seen[(7, 191)] = ONBOARD
    assert r.route(wire(m.MAVLink_command_long_message(7, 191, 1, 0, 0, 0, 0, 0, 0, 0, 0)), GCS, a).peers == (
        None,
    )


# --- telemetry ------------------------------------------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(
    st.floats(-1.2, 1.2),
    st.floats(-1.2, 1.2),
    st.floats(-3.1, 3.1),
    st.lists(st.floats(-20, 20), min_size=6, max_size=6),
    st.lists(st.floats(-2, 2), min_size=3, max_size=3),
)
def test_odometry_round_trip(phi, theta, psi, posvel, rates):
    x = np.array([*posvel, phi, theta, psi, *rates])
    msg = wire(tm.odometry(1.5, x), 3, 1)
    assert msg.frame_id == m.MAV_FRAME_LOCAL_NED and msg.child_frame_id == m.MAV_FRAME_BODY_FRD
    assert abs(np.linalg.norm(msg.q) - 1.0) < 1e-6
    np.testing.assert_allclose(odometry_to_state(msg), x, atol=2e-5)  # the agent's decoder


def test_global_position_and_actuator_output():
    origin = tm.GeoOrigin(47.0, 8.0, 500.0)
    x = np.zeros(12)
    x[0], x[1], x[2] = 111.32, 0.0, -10.0
    g = tm.global_position_int(0.0, x, origin)
    assert abs(g.lat / 1e7 - 47.001) < 1e-5 and g.alt == 510000 and g.relative_alt == 10000
    a = wire(tm.actuator_output_status(0.0, np.array([13.3, -0.1, -1.33, 0.36])), 3, 1)
    assert a.active == 0b1111 and abs(a.actuator[0] - 13.3) < 1e-5 and abs(a.actuator[2] + 1.33) < 1e-6


def test_long_statustext_is_chunked():
    msgs = tm.statustext(m.MAV_SEVERITY_INFO, "x" * 120)
    assert len(msgs) == 3 and len({s.id for s in msgs}) == 1 and [s.chunk_seq for s in msgs] == [0, 1, 2]


# --- config, URLs, parsing ------------------------------------------------------------------------
def test_config_unknown_key_is_named():
    with pytest.raises(ConfigError, match="bogus_key"):
        config_from_mapping({"sysid": 1, "bogus_key": 3})
    with pytest.raises(ConfigError, match="wind.gust"):
        parse_wind({"base": [0, 0, 0], "gust": 1})
    with pytest.raises(ConfigError, match="physics_hz"):
        config_from_mapping({"physics_hz": 100})


def test_wind_ramp():
    w = parse_wind({"base": "0,-10,0", "ramp": [1, 0, 0], "ramp_start_s": 2, "ramp_stop_s": 4})
    assert (
        w.at(0.0) == (0.0, -10.0, 0.0) and w.at(3.0) == (1.0, -10.0, 0.0) and w.at(10.0) == (2.0, -10.0, 0.0)
    )


def test_parse_url():
    assert parse_url("udpin:127.0.0.1:0").port == 0
    assert parse_url("udpout:localhost:14550").mode == "udpout"
    assert parse_url("udpin://0.0.0.0:14540").host == "0.0.0.0"
    for bad in ("tcp:1.2.3.4:5", "udpout:127.0.0.1:0", "udpin:nohost", "udpin:1.2.3.4:port"):
        with pytest.raises(LinkUrlError):
            parse_url(bad)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300), st.integers(0, 300))
def test_parse_datagram_never_raises_and_keeps_good_frames(junk, cut):
    mav = m.MAVLink(None)
    mav.robust_parsing = True
    good = m.MAVLink_heartbeat_message(4, 0, 0, 0, 0, 3).pack(m.MAVLink(None, 9, 1))
    msgs, _bad = parse_datagram(mav, junk)
    msgs, _bad = parse_datagram(mav, good[: cut % (len(good) + 1)])  # truncated frame
    msgs, _bad = parse_datagram(mav, good)
    assert [x.get_type() for x in msgs] == ["HEARTBEAT"]


def test_pure_modules_do_not_import_io():
    """The sans-IO core must not touch sockets, asyncio, zenoh or mavutil."""
    pure = [
        "autopilot",
        "flight",
        "mission_server",
        "params",
        "router",
        "sim",
        "telemetry",
        "modes",
        "kernels",
        "config",
        "geo",
        "ftp",
    ]
    pkg = Path(__file__).resolve().parents[1] / "vehicle_sim"
    for name in pure:
        tree = ast.parse((pkg / f"{name}.py").read_text())
        for node in ast.walk(tree):
            mods = []
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                mods = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            for mod in mods:
                assert not mod.startswith(("socket", "asyncio", "zenoh", "pymavlink.mavutil", "selectors")), (
                    name,
                    mod,
                )


def test_command_int_takeoff_frames():
    v = FakeVehicle()
    assert v.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m.MAV_RESULT_ACCEPTED
    outs = v.send(
        m.MAVLink_command_int_message(
            3, 1, m.MAV_FRAME_GLOBAL, m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, math.nan, 0, 0, 488.0 + 2.0
        )
    )
    assert outs[0].msg.result == m.MAV_RESULT_ACCEPTED
    assert abs(v.core.flight._takeoff_target_z - (-2.0 - 1.0)) < 1e-9  # CoM 2 m up, control point d above
    v.run(6.0)
    assert v.core.mode == Mode.ARMED_IDLE and abs(v.core.sim.x[2] + 2.0) < 0.2


# --- physics batches and setpoints between wake-ups ------------------------------------------------
def _hover_sim():
    from heliform_core.params import DEFAULT_LIMITS, NOMINAL
    from heliform_core.trim import trim
    from vehicle_sim.sim import Simulator

    x0, u0 = trim(NOMINAL, velocity_mps=(1.0, 0.0, 0.0))
    x0[2] = -10.0
    sim = Simulator(NOMINAL, NOMINAL, DEFAULT_LIMITS, WindProfile((0.0, -3.0, 0.0)), 1000.0, x0)
    sim.set_external(u0)
    return sim, u0


def test_physics_batch_matches_reference_rk4_steps():
    """The vehicle kernel integrates exactly like heliform_core.model.rk4_step with saturation."""
    from heliform_core.model import rk4_step, saturate
    from heliform_core.params import DEFAULT_LIMITS, NOMINAL

    sim, u0 = _hover_sim()
    u = np.array(u0) * [1.05, 0.0, 1.0, 1.2] + [0.0, 0.01, 0.0, 0.0]
    sim.set_external(u)
    x = sim.x.copy()
    sim.advance_to(0.137)
    us = saturate(u, DEFAULT_LIMITS.lower(), DEFAULT_LIMITS.upper())
    for _ in range(137):
        x = rk4_step(x, us, 1e-3, NOMINAL.packed(), np.array([0.0, -3.0, 0.0]))
    np.testing.assert_allclose(sim.x, x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sim.u, us)


def test_setpoint_takes_effect_at_its_arrival_inside_one_batch():
    """A setpoint that arrived at t between two wake-ups acts from t, with one physics batch."""
    a, u0 = _hover_sim()
    b, _ = _hover_sim()
    u1 = tuple(np.array(u0) * 1.02)
    u2 = tuple(np.array(u0) * 0.98)
    for sim in (a, b):
        sim.advance_to(0.010)
    # a: the reference, stopped exactly at each arrival; b: both arrive while the loop sleeps.
    a.advance_to(0.0134)
    a.set_external(u1)
    a.advance_to(0.0171)
    a.set_external(u2)
    a.advance_to(0.020)
    b.set_external(u1, from_s=0.0134)
    assert b.steps == 10  # pending, not simulated yet
    b.set_external(u2, from_s=0.0171)
    b.advance_to(0.020)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(b.u_ext, u2)
    # An arrival already simulated applies at once; a mode change drops a pending input.
    b.set_external(u1, from_s=0.015)
    np.testing.assert_array_equal(b.u_ext, u1)
    b.set_external(u2, from_s=0.025)
    b.set_builtin(b.hold_reference())
    b.advance_to(0.030)
    np.testing.assert_array_equal(b.u_ext, u1)


def test_wake_period_follows_the_fastest_stream():
    core = VehicleCore(VehicleConfig(sysid=3), uid=1, link_roles=("gcs", "onboard"))
    assert core.fastest_stream_s(1.0) == pytest.approx(0.01)  # ODOMETRY 100 Hz on the onboard link
    assert core.fastest_stream_s(2.0) == pytest.approx(0.005)  # simulated-time streams at --speed 2
    core.handle(
        GCS,
        PEER,
        wire(
            m.MAVLink_command_long_message(3, 1, m.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 32, 2500, 0, 0, 0, 0, 0)
        ),
        0.0,
    )
    assert core.fastest_stream_s(1.0) == pytest.approx(0.0025)


def test_timesync_is_answered_with_the_time_midway_between_arrival_and_reply():
    """A request waits for the vehicle's next wake-up; the asker takes tc1 for the middle of its round
    trip, so tc1 is the middle of the vehicle's hold: arrival at 1.000 s, answered at 1.006 s -> 1.003 s."""
    v = FakeVehicle()
    v.run(0.5)
    request = wire(m.MAVLink_timesync_message(0, 777), 3, 191)
    (out,) = v.core.handle(ONBOARD, PEER, request, v.now, 1.000, 1.006)
    assert out.link == ONBOARD and out.peer == PEER
    assert out.msg.get_type() == "TIMESYNC" and out.msg.ts1 == 777
    assert out.msg.tc1 == pytest.approx(1.003e9, abs=1)  # [ns]
    # Without the reply's time (a caller that does not know it): the arrival's.
    (out,) = v.core.handle(ONBOARD, PEER, request, v.now, 1.000)
    assert out.msg.tc1 == pytest.approx(1.000e9, abs=1)
    # An answer (tc1 set) is not answered.
    answer = wire(m.MAVLink_timesync_message(5, 777), 3, 191)
    assert v.core.handle(ONBOARD, PEER, answer, v.now, 1.0, 1.0) == []
