"""How an agent learns its vehicle's mode over a lossy, jittery link: a reordered HEARTBEAT does not undo
the COMMAND_ACK of a grant, an unanswered OFFBOARD request is asked again within a tenth of a second, and
the vehicle tells every mode change at once (without which a lost ACK swung the tail of a line by metres)."""

from __future__ import annotations

import math
import socket
from collections.abc import Iterator

import pytest
from conftest import free_port, wait_until
from pymavlink.dialects.v20 import common as mavlink2

from agent.runner import (
    MODE_REORDER_S,
    OFFBOARD_RETRY_S,
    OFFBOARD_UNANSWERED_S,
    Agent,
    AgentConfig,
    offboard_ask_due,
    seq_newer,
)
from agent.zenoh_link import ZenohConfig
from heliform import loopsim
from heliform_core.impair import Impairment
from mission.load import load_file
from vehicle_sim.autopilot import VehicleCore
from vehicle_sim.config import VehicleConfig
from vehicle_sim.modes import Mode

HOLD, OFFBOARD, FAILSAFE = 1, 2, 3


def test_sequence_numbers_wrap() -> None:
    assert seq_newer(11, 10) and seq_newer(0, 255) and seq_newer(100, 250)
    assert not seq_newer(10, 11) and not seq_newer(10, 10) and not seq_newer(255, 0)


def test_an_unanswered_request_is_asked_again_sooner_than_a_refused_one() -> None:
    assert offboard_ask_due(5.0, -math.inf, answered=True)  # never asked
    assert not offboard_ask_due(5.0 + OFFBOARD_UNANSWERED_S * 0.9, 5.0, answered=False)
    assert offboard_ask_due(5.0 + OFFBOARD_UNANSWERED_S, 5.0, answered=False)
    assert not offboard_ask_due(5.0 + OFFBOARD_RETRY_S * 0.9, 5.0, answered=True)  # refused: wait
    assert offboard_ask_due(5.0 + OFFBOARD_RETRY_S, 5.0, answered=True)
    assert not offboard_ask_due(1e9, 5.0, answered=False, retry_s=math.inf, unanswered_s=math.inf)


@pytest.fixture
def agent_and_vehicle() -> Iterator[tuple[Agent, socket.socket]]:
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    agent: Agent | None = None
    try:
        vehicle.bind(("127.0.0.1", 0))
        port = vehicle.getsockname()[1]
        zenoh = ZenohConfig(listen=(f"tcp/127.0.0.1:{free_port()}",), gossip=False)
        agent = Agent(
            AgentConfig(sysid=4, vehicle=f"udpout:127.0.0.1:{port}", zenoh=zenoh), lambda items: None
        )
        yield agent, vehicle
    finally:
        vehicle.close()
        if agent is not None:
            agent.close()


def _tell(agent: Agent, vehicle: socket.socket, msg: mavlink2.MAVLink_message, seq: int, now: float) -> None:
    """Send ``msg`` as vehicle 4's autopilot with sequence number ``seq`` and let the agent read it."""
    mav = mavlink2.MAVLink(None, srcSystem=4, srcComponent=1)
    mav.seq = seq
    vehicle.sendto(msg.pack(mav), agent.sock.getsockname())
    seen = agent.stats.stale_mode
    before = (agent.vehicle_mode, agent._mode_seq)

    def read() -> bool:
        agent._read(now)
        return (agent.vehicle_mode, agent._mode_seq) != before or agent.stats.stale_mode != seen

    wait_until(read, 5.0, f"the agent reading {msg.get_type()} seq {seq}")


def _heartbeat(mode: int) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_HELICOPTER, mavlink2.MAV_AUTOPILOT_GENERIC, 1, mode, mavlink2.MAV_STATE_ACTIVE, 3
    )


def test_a_heartbeat_older_than_the_grant_does_not_undo_it(agent_and_vehicle) -> None:
    agent, vehicle = agent_and_vehicle
    ack = mavlink2.MAVLink_command_ack_message(mavlink2.MAV_CMD_DO_SET_MODE, mavlink2.MAV_RESULT_ACCEPTED)
    _tell(agent, vehicle, _heartbeat(HOLD), 10, now=100.0)
    assert agent.vehicle_mode == HOLD
    _tell(agent, vehicle, ack, 12, now=100.02)
    assert agent.vehicle_mode == OFFBOARD and agent._offboard_answered
    _tell(agent, vehicle, _heartbeat(HOLD), 11, now=100.03)  # sent before the ACK, arrived after it
    assert agent.vehicle_mode == OFFBOARD and agent.stats.stale_mode == 1
    _tell(agent, vehicle, _heartbeat(OFFBOARD), 13, now=100.05)
    assert agent.vehicle_mode == OFFBOARD and agent._mode_seq == 13
    # Past the reorder window the 8-bit sequence may have wrapped: a frame is taken as it comes.
    _tell(agent, vehicle, _heartbeat(FAILSAFE), 5, now=100.05 + MODE_REORDER_S + 0.01)
    assert agent.vehicle_mode == FAILSAFE and agent.stats.stale_mode == 1


def test_the_vehicle_tells_a_mode_change_at_once() -> None:
    core = VehicleCore(
        VehicleConfig(sysid=3, init_pos=(0.0, 0.0, -10.0)), uid=1, link_roles=("gcs", "onboard")
    )

    def heartbeats(out) -> list[int]:
        return [o.msg.custom_mode for o in out if o.msg is not None and o.msg.get_type() == "HEARTBEAT"]

    t = 0.0
    assert heartbeats(core.tick(t, t)) == [Mode.ARMED_IDLE] * 2  # the 1 Hz beat, on both links
    hover = [(9.81 * 1.36) / 30.0, 0.0, -0.1 * 9.81 * 1.36 / 5.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    mav = mavlink2.MAVLink(None, srcSystem=4, srcComponent=191)
    wire = mavlink2.MAVLink(None)

    def send(msg: mavlink2.MAVLink_message) -> list:
        return core.handle(1, ("127.0.0.1", 1), wire.parse_buffer(msg.pack(mav))[0], t)

    between = []
    for _ in range(10):
        t += 0.01
        send(mavlink2.MAVLink_set_actuator_control_target_message(0, 0, 3, 1, hover))
        between += core.tick(t, t)
    assert heartbeats(between) == []  # no change, no beat before the second is up
    acks = send(
        mavlink2.MAVLink_command_long_message(3, 1, mavlink2.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0)
    )
    assert [o.msg.result for o in acks if o.msg.get_type() == "COMMAND_ACK"] == [mavlink2.MAV_RESULT_ACCEPTED]
    t += 0.01
    assert heartbeats(core.tick(t, t)) == [Mode.OFFBOARD_FORMATION] * 2  # at once, not at t = 1 s
    t += 0.01
    assert heartbeats(core.tick(t, t)) == []


def _worst_error(variant: str, seed: int, ack_lost: bool, monkeypatch: pytest.MonkeyPatch) -> float:
    send = loopsim._Link.send

    def lossy(self, now: float, nbytes: int) -> list[float]:  # every COMMAND_ACK (13 bytes) lost
        out = send(self, now, nbytes)
        return [] if ack_lost and nbytes == 13 else out

    monkeypatch.setattr(loopsim._Link, "send", lossy)
    imp = loopsim.LinkImpairments.every(Impairment(loss=0.05, delay_s=0.020, jitter_s=0.005))
    cfg = loopsim.LoopConfig(impairments=imp, seed=seed, duration_s=6.0, **loopsim.VARIANTS[variant])
    r = loopsim.run(load_file("examples/line-4.yaml"), cfg)
    return max(max(abs(v) for v in row[1:]) for s, rows in r.series.items() if s != 1 for row in rows)


def test_lost_grant_acks_no_longer_swing_the_tail(monkeypatch: pytest.MonkeyPatch) -> None:
    # The loop model with every COMMAND_ACK lost, 5 % loss and 20 +- 5 ms on every link: learning the
    # grant from the 1 Hz HEARTBEAT only, the tail swung 0.21-0.70 m over seeds 1-4 (1.2-2 m before the
    # model sanitized the records of an agent not yet granted OFFBOARD, as agent.runner does); told at
    # once, 0.06-0.09 m.
    before = _worst_error("slow-mode", 1, True, monkeypatch)
    now = _worst_error("robust", 1, True, monkeypatch)
    assert before > 0.2 and now < 0.12 and before > 2.5 * now, (before, now)
