"""Formation mission files: model, loader, validation, MAVLink item encoding, in-process scenario.

``heliform mission check FILE [--simulate]`` is the command line (:mod:`mission.cli`); the library:

* :func:`load_file` / :func:`loads` -> :class:`Mission` (raise :class:`MissionError`, nothing else);
* :func:`advise` -> advice on a valid mission (:class:`Problem` findings that do not make it invalid);
* :func:`dump` -> mission-file text; :func:`encode` / :func:`decode` <-> MISSION_ITEM_INT items;
* :func:`to_scenario` -> :class:`heliform_core.scenario.Scenario` for the in-process simulator.
"""

from __future__ import annotations

from .advice import advise
from .dump import dump
from .items import MissionItem, decode, encode
from .load import load_file, loads, parse
from .model import (
    FleetMember,
    FormationSpec,
    Mission,
    MissionError,
    PathSpec,
    Problem,
    SimulationSpec,
    TimelineEntry,
)
from .scenario import to_scenario
from .validate import check, validate

__all__ = [
    "FleetMember",
    "FormationSpec",
    "Mission",
    "MissionError",
    "MissionItem",
    "PathSpec",
    "Problem",
    "SimulationSpec",
    "TimelineEntry",
    "advise",
    "check",
    "decode",
    "dump",
    "encode",
    "load_file",
    "loads",
    "parse",
    "to_scenario",
    "validate",
]
