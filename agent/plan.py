"""The agent's :class:`~agent.control.Plan` from the formation mission stored on its vehicle.

Mission items (MAV_CMD_USER_* / MAV_CMD_WAYPOINT_USER_*, encoding in :mod:`mission.items`) are decoded
into a :class:`mission.model.Mission`; formations, timeline, gains and the virtual-leader path follow
the same mapping as the in-process simulator (:func:`mission.scenario.to_scenario`), so SITL and
``heliform sim`` fly the same thing.
"""

from __future__ import annotations

from collections.abc import Sequence

from heliform_core.mission_item import MissionItem
from mission import items as mitems
from mission.model import Mission
from mission.scenario import to_formation, to_scenario

from .control import Plan, TimelineEntry


def plan_from_mission(mission: Mission) -> Plan:
    sc = to_scenario(mission)
    formations = {f.name: to_formation(f, mission.min_separation_m) for f in mission.formations}
    timeline = tuple(TimelineEntry(e.formation, e.at_s, e.transition_s) for e in mission.timeline)
    schemes = {s.scheme for f in formations.values() for s in f.slots}
    gains = {k: g for k, g in sc.gains.items() if k in schemes}
    return Plan(
        formations=formations,
        initial=mission.initial_formation,
        path=sc.path,
        gains=gains,
        rate_hz=mission.control.rate_hz,
        timeline=timeline,
        lalpha_frame=mission.control.lalpha_frame,
    )


def plan_from_items(items: Sequence[MissionItem]) -> Plan:
    mission = mitems.decode(list(items))
    return plan_from_mission(mission)
