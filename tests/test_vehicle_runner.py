"""The vehicle's real-time loop with real UDP sockets on 127.0.0.1, driven by hand (no process)."""

from __future__ import annotations

import select
import socket
import time
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import common as m

from vehicle_sim.config import VehicleConfig
from vehicle_sim.modes import Mode
from vehicle_sim.runner import SimClock, VehicleRunner

SYS = 7


@pytest.fixture
def runner() -> Iterator[tuple[VehicleRunner, socket.socket]]:
    agent = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    agent.bind(("127.0.0.1", 0))
    cfg = VehicleConfig(
        sysid=SYS, gcs="udpout:127.0.0.1:9", onboard="udpin:127.0.0.1:0", init_pos=(0.0, 0.0, -10.0)
    )
    r = VehicleRunner(cfg, uid=1)
    try:
        yield r, agent
    finally:
        r.close()
        agent.close()


def _send_and_wait(r: VehicleRunner, agent: socket.socket, msg: m.MAVLink_message) -> None:
    mav = m.MAVLink(None, srcSystem=SYS, srcComponent=191)
    agent.sendto(bytes(msg.pack(mav)), r.links[1].sock.getsockname())
    if not select.select([r.links[1].sock], [], [], 5.0)[0]:
        raise AssertionError("datagram not delivered within 5 s")


def _setpoint(c0: float) -> m.MAVLink_message:
    return m.MAVLink_set_actuator_control_target_message(0, 0, SYS, 1, [c0, 0.0, -0.09, 0.07, 0, 0, 0, 0])


def test_datagrams_carry_the_kernel_receive_time(runner) -> None:
    r, agent = runner
    if not r.links[1].stamped:
        pytest.skip("no SO_TIMESTAMPNS on this platform")
    t0 = time.time_ns()
    _send_and_wait(r, agent, _setpoint(0.44))
    t1 = time.time_ns()
    assert r.links[1].recv_one(0.0)
    assert t0 - 1_000_000 <= r.links[1].rx_realtime_ns <= t1 + 1_000_000


def test_a_setpoint_read_late_takes_effect_at_its_arrival(runner) -> None:
    r, agent = runner
    if not r.links[1].stamped:
        pytest.skip("no SO_TIMESTAMPNS on this platform")
    core = r.core
    start = time.monotonic()
    clock = SimClock(1.0, start, core.sim.t_s)
    for _ in range(3):  # a stream, then OFFBOARD_FORMATION
        _send_and_wait(r, agent, _setpoint(0.44))
        r._receive_all(time.monotonic(), clock)
    _send_and_wait(
        r, agent, m.MAVLink_command_long_message(SYS, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0)
    )
    r._receive_all(time.monotonic(), clock)
    assert core.mode == Mode.OFFBOARD_FORMATION
    before = clock.target(time.monotonic())
    _send_and_wait(r, agent, _setpoint(0.46))
    after = clock.target(time.monotonic())
    late = time.monotonic() + 0.5  # the loop reads it half a second later
    r._receive_all(late, clock)
    arrival = core.flight.last_setpoint_s
    assert before - 1e-3 <= arrival <= after + 1e-3 < clock.target(late) - 0.4
    core.tick(late, clock.target(late))
    assert core.sim.u[0] == pytest.approx(0.46 * 30.0)


def _recv_all(sock: socket.socket) -> list[m.MAVLink_message]:
    parser = m.MAVLink(None)
    out = []
    while select.select([sock], [], [], 0.2)[0]:
        out += parser.parse_buffer(sock.recv(65536)) or []
    return out


def test_offboard_wakeups_take_the_fast_path_and_unusual_datagrams_still_get_answers(runner) -> None:
    r, agent = runner
    core = r.core
    start = time.monotonic()
    clock = SimClock(1.0, start, core.sim.t_s)
    for _ in range(3):
        _send_and_wait(r, agent, _setpoint(0.44))
        r._wake(time.monotonic(), clock, clock.target(time.monotonic()))
    _send_and_wait(
        r, agent, m.MAVLink_command_long_message(SYS, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0)
    )
    now = time.monotonic()
    r._wake(now, clock, clock.target(now))
    assert core.mode == Mode.OFFBOARD_FORMATION and core.fast_ok
    _recv_all(agent)
    accepted = core.flight.setpoints_accepted
    fast_ticks = 0
    real_fast_tick = core.fast_tick

    def counting_fast_tick(*args):
        nonlocal fast_ticks
        fast_ticks += 1
        return real_fast_tick(*args)

    core.fast_tick = counting_fast_tick  # type: ignore[method-assign]
    for _ in range(20):
        _send_and_wait(r, agent, _setpoint(0.45))
        now += 0.011  # a wake-up period later
        r._wake(now, clock, clock.target(now))
    got = _recv_all(agent)
    odometry = [msg for msg in got if msg.get_type() == "ODOMETRY"]
    assert fast_ticks >= 15 and core.flight.setpoints_accepted == accepted + 20
    assert len(odometry) >= 15 and core.sim.u[0] == pytest.approx(0.45 * 30.0)
    seqs = [msg.get_seq() for msg in got]
    assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:], strict=False))  # one sequence on the link
    # A command while the fast path serves: read by it, handled by the general path, answered.
    _send_and_wait(
        r, agent, m.MAVLink_command_long_message(SYS, 1, m.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)
    )
    now += 0.011  # a wake-up period later
    r._wake(now, clock, clock.target(now))
    acks = [msg for msg in _recv_all(agent) if msg.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [m.MAV_RESULT_ACCEPTED]
    # A new peer's first setpoint: the general path learns the peer, streams then go to both.
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        other.bind(("127.0.0.1", 0))
        _send_and_wait(r, other, _setpoint(0.47))
        now += 0.011  # a wake-up period later
        r._wake(now, clock, clock.target(now))
        assert other.getsockname() in r.links[1]._peers
        assert core.flight.last_setpoint_u[0] == pytest.approx(0.47 * 30.0)
        for _ in range(3):
            now += 0.011
            r._wake(now, clock, clock.target(now))
        assert core.sim.u[0] == pytest.approx(0.47 * 30.0)
        assert any(msg.get_type() == "ODOMETRY" for msg in _recv_all(other))
    finally:
        other.close()


def test_the_gcs_link_sends_consecutive_stream_frames_in_one_datagram_in_sequence_order() -> None:
    from vehicle_sim import telemetry as tm
    from vehicle_sim.autopilot import Outgoing
    from vehicle_sim.runner import GCS_DATAGRAM_BYTES

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(2.0)
    cfg = VehicleConfig(
        sysid=SYS, gcs=f"udpout:127.0.0.1:{gcs.getsockname()[1]}", onboard="udpin:127.0.0.1:0"
    )
    r = VehicleRunner(cfg, uid=1)
    try:
        x = [0.1 * (i + 1) for i in range(12)]  # (no zero field: whole 28-byte payloads)
        att, lpn = tm.attitude_payload(1.0, x), tm.local_position_ned_payload(1.0, x)
        seq0 = r.links[0].packer.seq
        reply = Outgoing(0, m.MAVLink_command_ack_message(176, 0), gcs.getsockname())  # to one peer
        r._send([Outgoing(0, att), Outgoing(0, lpn), reply, Outgoing(0, att)], 0.0)
        datagrams = [gcs.recv(65536) for _ in range(3)]
        parsed = [m.MAVLink(None).parse_buffer(d) for d in datagrams]
        assert [[p.get_type() for p in ps] for ps in parsed] == [
            ["ATTITUDE", "LOCAL_POSITION_NED"],
            ["COMMAND_ACK"],
            ["ATTITUDE"],
        ]
        assert [p.get_seq() for ps in parsed for p in ps] == [(seq0 + i) & 0xFF for i in range(4)]
        # A long batch is cut at whole frames, every datagram at most GCS_DATAGRAM_BYTES.
        r._send([Outgoing(0, att)] * 60, 0.0)
        sizes = []
        frames = 0
        while frames < 60:
            d = gcs.recv(65536)
            sizes.append(len(d))
            frames += len(m.MAVLink(None).parse_buffer(d))
        assert frames == 60 and len(sizes) > 1 and max(sizes) <= GCS_DATAGRAM_BYTES
        assert r.messages_out == 64
    finally:
        r.close()
        gcs.close()
