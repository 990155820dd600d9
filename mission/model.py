"""The formation mission as plain data: what a mission file says, in the file's units.

Everything here is a frozen dataclass holding exactly what the human wrote (after defaults are filled
in), so that ``file -> Mission -> items -> Mission -> file`` is an identity. Units are the file's:
lengths in m, times in s, speeds in m/s, **angles in degrees** (``*_deg``); the conversion to the
controller's radians happens only in :func:`mission.scenario.to_formation`.

Frame: the project's single inertial frame {0} (the paper's): x forward/north, y right/east,
**z down** (a helicopter 5 m above the origin has z = -5). Helicopters are named by their MAVLink
system id (1..254); formations and the timeline refer to sysids.

The *mission proper* (fleet, topology, formations, timeline, path, control) is what would fly on real
helicopters and what the MAVLink item encoding (:mod:`mission.items`) carries. ``simulation`` holds the
conditions of an in-process or SITL run (wind, mass scale, command times) and is never uploaded.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

FORMAT_VERSION = 1
SCHEMES = ("leader", "l-alpha", "l-l")
#: Slot parameter keys per scheme, in the order of :attr:`SlotSpec.params` (leader: offset_m is 3 values).
SLOT_KEYS: dict[str, tuple[str, ...]] = {
    "leader": ("offset_m", "psi_deg"),
    "l-alpha": ("l_m", "alpha_deg", "z_m", "psi_deg"),
    "l-l": ("l1_m", "l2_m", "beta_deg", "psi_deg"),
}
GAIN_PRESETS = ("rate", "paper")
#: ``control.lalpha_frame``: the frame of every l-alpha link's outputs (heliform_core.io.LALPHA_FRAMES).
LALPHA_FRAMES = ("body", "heading")
DEFAULT_MIN_SEPARATION_M = 2.5
DEFAULT_BLEND_S = 2.0
MAX_NAME_BYTES = 32


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a mission file: where (file, line, key path), what (rule) and why."""

    path: str
    """Key path in the file, e.g. ``formations.cube.slots[3]``."""
    rule: str
    message: str
    line: int | None = None
    """1-based line in the file (None when unknown, e.g. a mission built in Python)."""
    file: str | None = None
    helicopter: int | None = None
    """The sysid concerned, when one is."""

    def __str__(self) -> str:
        where = self.file or "<mission>"
        if self.line is not None:
            where += f":{self.line}"
        heli = f" (helicopter {self.helicopter})" if self.helicopter is not None else ""
        path = f" {self.path}{heli}:" if self.path else ""
        return f"{where}:{path} {self.message} [rule: {self.rule}]"


class MissionError(ValueError):
    """A mission file (or item list) is not a valid mission. ``problems`` lists every finding."""

    def __init__(self, problems: list[Problem] | tuple[Problem, ...]) -> None:
        self.problems = tuple(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


class UnknownFormation(KeyError):
    """A formation name that the mission (or the fleet's missions) does not have; the message lists those
    it does, sorted."""

    def __init__(self, name: str, known: Iterable[str]) -> None:
        self.name = name
        self.known = tuple(sorted(set(known)))
        super().__init__(name)

    def __str__(self) -> str:  # KeyError's would quote the name alone
        return f"unknown formation {self.name!r}; known: {', '.join(self.known) or '(none)'}"


@dataclass(frozen=True)
class FleetMember:
    """One helicopter of the fleet."""

    sysid: int
    """MAVLink system id, 1..254."""
    start_m: tuple[float, float, float]
    """Position of the centre of mass at mission start [m; {0}, z down]."""
    psi_deg: float = 0.0
    """Yaw at mission start [deg]."""
    name: str | None = None
    """Optional human name (at most 32 UTF-8 bytes, printable, no surrounding spaces)."""


@dataclass(frozen=True)
class TopologyEntry:
    """Who follows whom: the mesh every formation of the mission shares (paper: changes keep it)."""

    sysid: int
    scheme: str
    """``leader`` (tracks the virtual leader), ``l-alpha`` (one leader) or ``l-l`` (two leaders)."""
    leaders: tuple[int, ...] = ()


@dataclass(frozen=True)
class SlotSpec:
    """One helicopter's parameters in one formation, in file units.

    ``params`` by scheme: leader ``(dx_m, dy_m, dz_m, psi_deg)`` offset from the virtual leader in its
    heading frame and yaw relative to its heading; l-alpha ``(l_m, alpha_deg, z_m, psi_deg)``; l-l
    ``(l1_m, l2_m, beta_deg, psi_deg)``. For followers ``psi_deg`` is the helicopter's own yaw.
    ``scheme`` and ``leaders`` are copied from the mission topology.
    """

    sysid: int
    scheme: str
    leaders: tuple[int, ...]
    params: tuple[float, float, float, float]


@dataclass(frozen=True)
class FormationSpec:
    name: str
    slots: tuple[SlotSpec, ...]
    min_separation_m: float | None = None
    """Override of the mission's minimum separation for this formation [m]."""

    def slot(self, sysid: int) -> SlotSpec:
        for s in self.slots:
            if s.sysid == sysid:
                return s
        raise KeyError(sysid)


@dataclass(frozen=True)
class TimelineEntry:
    """Switch to ``formation`` at ``at_s`` or when the ground station sends command ``on_command``."""

    formation: str
    transition_s: float = 0.0
    """Duration of the smooth (quintic) change of the slot parameters [s]; 0 steps them."""
    at_s: float | None = None
    """Mission time of the switch [s] (exactly one of at_s / on_command)."""
    on_command: str | None = None
    """Label of the ground-station command that triggers the switch."""


@dataclass(frozen=True)
class Waypoint:
    to_m: tuple[float, float, float]
    """Virtual-leader position at the end of the leg [m; {0}]."""
    speed_mps: float
    """Speed along the leg ending here [m/s]."""


@dataclass(frozen=True)
class PathSpec:
    """The virtual leader's path: a straight line (``velocity_mps``) or waypoint legs (``waypoints``)."""

    start_m: tuple[float, float, float] | None = None
    """Virtual-leader start [m; {0}]; None: derived from the first leader's start (see to_scenario)."""
    psi_deg: float = 0.0
    """Virtual-leader yaw [deg] (constant)."""
    velocity_mps: tuple[float, float, float] | None = (1.0, 0.0, 0.0)
    waypoints: tuple[Waypoint, ...] = ()
    blend_s: float = DEFAULT_BLEND_S
    """Waypoint paths: duration of the quintic velocity blend at each corner and at the end [s]."""


@dataclass(frozen=True)
class GainsSpec:
    """Explicit sliding-mode gains for one scheme (controller units: rad for angle outputs)."""

    scheme: str
    lam: tuple[float, float, float, float]
    k: tuple[float, float, float, float]
    delta: tuple[float, float, float, float]


@dataclass(frozen=True)
class ControlSpec:
    rate_hz: float = 100.0
    """Control rate of every agent [Hz]."""
    gains_preset: str = "rate"
    """``rate``: k scaled so that Tc k / delta = 0.5 at ``rate_hz``; ``paper``: k = 100 (needs >= 637 Hz)."""
    gains: tuple[GainsSpec, ...] = ()
    """Per-scheme overrides of the preset."""
    lalpha_frame: str = "body"
    """Frame in which every l-alpha follower's l, alpha and z are measured: ``body``, the leader's body
    frame (the paper's), or ``heading``, the leader's heading (yaw alone), in which a leader's pitch and roll
    do not move its followers' slots (deep l-alpha columns fly much faster manoeuvres; heliform_core.io)."""


@dataclass(frozen=True)
class WindKnot:
    t_s: float
    velocity_mps: tuple[float, float, float]


@dataclass(frozen=True)
class VehicleCondition:
    """Per-helicopter simulation conditions."""

    sysid: int
    mass_scale: float | None = None
    wind_gain: float = 1.0


@dataclass(frozen=True)
class CommandTime:
    """When the simulated ground station sends a timeline command."""

    command: str
    t_s: float


@dataclass(frozen=True)
class SimulationSpec:
    """Conditions of a simulated run: not part of the mission proper, never encoded into items."""

    duration_s: float | None = None
    """None: path end + 5 s (waypoints) or last transition end + 10 s (straight)."""
    wind: tuple[WindKnot, ...] = ()
    """Piecewise-linear wind [m/s; {0}], held outside the knots; empty: calm."""
    mass_scale: float = 1.0
    """Plant mass/inertia scale of every helicopter (the controllers keep the nominal model)."""
    vehicles: tuple[VehicleCondition, ...] = ()
    commands: tuple[CommandTime, ...] = ()
    delay_ticks: int = 0
    """Transport delay of neighbour states [control ticks]."""
    substeps: int = 1
    """RK4 physics steps per control period."""


@dataclass(frozen=True)
class Mission:
    fleet: tuple[FleetMember, ...]
    topology: tuple[TopologyEntry, ...]
    formations: tuple[FormationSpec, ...]
    initial_formation: str
    path: PathSpec
    timeline: tuple[TimelineEntry, ...] = ()
    control: ControlSpec = field(default_factory=ControlSpec)
    min_separation_m: float = DEFAULT_MIN_SEPARATION_M
    name: str | None = None
    format_version: int = FORMAT_VERSION
    simulation: SimulationSpec | None = None

    def formation(self, name: str) -> FormationSpec:
        """The formation called ``name``; raises :class:`UnknownFormation` (a KeyError) naming the others."""
        for f in self.formations:
            if f.name == name:
                return f
        raise UnknownFormation(name, (f.name for f in self.formations))

    def proper(self) -> Mission:
        """The mission without its simulation section (what the item encoding carries)."""
        from dataclasses import replace

        return replace(self, simulation=None)
