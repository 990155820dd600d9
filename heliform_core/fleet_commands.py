"""Fleet commands from the ground station to the onboard agents, as MAVLink COMMAND_INT (sans-IO).

The GCS addresses each agent as component 191 (MAV_COMP_ID_ONBOARD_COMPUTER) of its helicopter's
system; the vehicle routes the command to its onboard link. Command id 31014 (MAV_CMD_USER_5):

======  ==============================================================================
field   meaning
======  ==============================================================================
param1  action: 1 = start the mission, 2 = change formation
param2  formation index (the mission's formations in file order; action 2)
param3  transition duration [s] (action 2; NaN: the mission's default)
x, y    fleet-clock instant the action takes effect: x = whole seconds since the Unix
        epoch, y = nanoseconds (0..999,999,999). Every agent gets the same instant, so a
        fleet-wide start or change happens together, whatever each command's delay.
======  ==============================================================================

The agent's COMMAND_ACK says why it refused in ``result_param2`` (:data:`REFUSALS`): 1 = no mission
loaded, 2 = its fleet clock is not synced (a start's instant is on that clock), 3 = the mission has not
started (a formation change), 4 = no such formation, 5 = not a valid fleet command, 6 = the instant is
more than :data:`INSTANT_WINDOW_S` off the agent's fleet clock, ahead or behind: the sender maps the
wall clock at another ``--speed`` than the fleet's. 4 to 6 come with MAV_RESULT_DENIED (asking again
changes nothing), 1 to 3 with TEMPORARILY_REJECTED.

Hold and land are the autopilot's business: the GCS sends DO_SET_MODE / NAV_LAND to component 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

HELIFORM_CMD = 31014
AGENT_COMPONENT = 191
ACTION_START = 1
ACTION_FORMATION = 2
ACTIONS = {ACTION_START: "start", ACTION_FORMATION: "formation"}

REFUSED_NO_MISSION = 1
REFUSED_CLOCK = 2
REFUSED_NOT_STARTED = 3
REFUSED_NO_FORMATION = 4
REFUSED_INVALID = 5
REFUSED_INSTANT = 6
INSTANT_WINDOW_S = 3600.0
"""How far [simulated s] a fleet command's instant may lie from the agent's fleet clock, ahead or behind.
Far wider than any lead, readiness hold or late copy, and far narrower than what a ground station at a
wrong ``--speed`` sends: fleet time is ``epoch + (wall - epoch) * speed`` from 2026-01-01
(:mod:`heliform_core.simtime`), so a speed off by 0.001 moves the instant by hours already."""
REFUSALS = {
    REFUSED_NO_MISSION: "no mission loaded",
    REFUSED_CLOCK: "fleet clock not synced",
    REFUSED_NOT_STARTED: "mission not started",
    REFUSED_NO_FORMATION: "no such formation",
    REFUSED_INVALID: "not a valid fleet command",
    REFUSED_INSTANT: (
        "instant more than 1 h off the fleet clock: the sender's --speed or clock is not the fleet's"
    ),
}
"""Why an agent refused a fleet command: COMMAND_ACK ``result_param2`` -> text."""


class FleetCommandError(ValueError):
    """A COMMAND_INT that claims to be a heliform fleet command but is not a valid one."""


@dataclass(frozen=True)
class FleetCommand:
    action: int
    at_ns: int
    formation_index: int = 0
    duration_s: float = math.nan

    def to_msg(self, target_system: int) -> mavlink2.MAVLink_message:
        sec, ns = divmod(self.at_ns, 1_000_000_000)
        return mavlink2.MAVLink_command_int_message(
            target_system,
            AGENT_COMPONENT,
            mavlink2.MAV_FRAME_MISSION,
            HELIFORM_CMD,
            0,
            0,
            float(self.action),
            float(self.formation_index),
            float(self.duration_s),
            math.nan,
            int(sec),
            int(ns),
            0.0,
        )


def from_msg(msg: mavlink2.MAVLink_message) -> FleetCommand:
    """Decode a COMMAND_INT carrying a fleet command (raises :class:`FleetCommandError`)."""
    if msg.get_type() != "COMMAND_INT" or msg.command != HELIFORM_CMD:
        raise FleetCommandError("not a heliform fleet command")
    if not math.isfinite(msg.param1) or int(msg.param1) not in ACTIONS:
        raise FleetCommandError(f"unknown fleet-command action {msg.param1!r}")
    if not 0 <= msg.y < 1_000_000_000 or msg.x < 0:
        raise FleetCommandError(f"bad effective time x={msg.x}, y={msg.y}")
    idx = msg.param2
    if int(msg.param1) == ACTION_FORMATION and not (math.isfinite(idx) and idx >= 0 and idx == int(idx)):
        raise FleetCommandError(f"bad formation index {idx!r}")
    dur = msg.param3
    if math.isfinite(dur) and dur < 0:
        raise FleetCommandError(f"negative transition duration {dur!r}")
    return FleetCommand(
        action=int(msg.param1),
        at_ns=int(msg.x) * 1_000_000_000 + int(msg.y),
        formation_index=int(idx) if math.isfinite(idx) else 0,
        duration_s=float(dur),
    )
