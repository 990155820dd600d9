"""The SITL loop with impaired links, in-process and fast: a tool to search for controller robustness.

What ``heliform fleet up MISSION --impair LOSS,DELAY_MS,JITTER_MS`` runs as separate processes, here as
one deterministic discrete-event simulation that flies a 35 s mission in seconds:

* **vehicles** — the real :class:`vehicle_sim.sim.Simulator` (1 kHz RK4 plant, built-in hold controller)
  and :class:`vehicle_sim.flight.FlightManager` (modes, setpoint timeout, failsafe hold), woken every
  5 ms at a random phase like ``vehicle_sim.runner``: at a wake the setpoints that have arrived are
  applied, the physics advances to the wake, and every other wake an ODOMETRY of the state leaves
  (100 Hz). A HEARTBEAT (mode) leaves once a second and at every mode change.
* **agents** — the real :class:`agent.control.FormationController` and
  :class:`heliform_core.neighbour.NeighbourTable`, ticking at the mission's rate on the fleet-clock grid
  (3 ms per mesh level, as ``agent.runner``), with the runner's own-state prediction
  (:func:`agent.predict.replayed_state`, or the earlier :func:`agent.predict.predicted_state`), its
  OFFBOARD requests, its failsafe flag and its record publishing. ODOMETRY is read at the ticks, as the
  runner drains its socket.
* **links** — :class:`heliform_core.impair.ImpairmentScheduler` per link direction, as the relays of
  :mod:`gcs.impaired` place them: the onboard link (UDP: loss, delay, jitter, order kept) each way, and
  every Zenoh record crossing two TCP hops (sender → router, router → subscriber: delay and jitter
  only, order kept per stream). The GCS link only carries fleet commands, which take effect at a fixed
  fleet instant; it is not modelled (commands are applied at their instant).

Faults: an agent can be killed and restarted (:class:`AgentOutage`): its vehicle then goes to
FAILSAFE_HOLD after the setpoint timeout and the restarted agent rejoins the mission as
``agent.runner`` does (:meth:`FormationController.rejoin`). Agents can be starved of CPU
(:class:`Starvation`: ticks lost in gaps, the vehicle holding the last setpoint meanwhile;
``benchmarks/bench_starvation.py``), and :attr:`LoopConfig.bridge_after_s` studies a vehicle that bridges
such gaps with its built-in controller.

Pure: time is simulated, randomness comes from the seed. Results: per follower the formation error at
the end, the largest error over the last second, whether it converged, crashes, failsafes and the
minimum separation.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from agent.control import FormationController, leaders_of
from agent.plan import plan_from_mission
from agent.predict import (
    OdometryAge,
    PredictOptions,
    hold_lead_s,
    predicted_state,
    replayed_between,
    replayed_state,
)
from agent.runner import (
    FEEDFORWARD_TAU_S,
    ODOMETRY_AGE_S,
    OFFBOARD_RETRY_S,
    OFFBOARD_UNANSWERED_S,
    SETPOINT_LATENCY_S,
    offboard_ask_due,
    offboard_wanted,
    record_for_followers,
)
from heliform_core.impair import Impairment, ImpairmentScheduler
from heliform_core.mesh import output_names
from heliform_core.neighbour import NeighbourTable
from heliform_core.params import DEFAULT_LIMITS, NOMINAL
from heliform_core.smc import Gains
from heliform_core.trim import trim
from heliform_core.windest import TAU_S as WIND_TAU_S
from heliform_core.windest import WindEstimator
from mission.model import Mission, SimulationSpec
from vehicle_sim.config import WindProfile
from vehicle_sim.flight import ACCEPTED as FLIGHT_ACCEPTED
from vehicle_sim.flight import FlightManager
from vehicle_sim.modes import Mode
from vehicle_sim.sim import Simulator, Source

#: Vehicle wake period [s] (vehicle_sim's default wake rate, 100 Hz) and ODOMETRY at every wake (100 Hz).
#: A setpoint takes effect at its arrival, inside the physics batch, as the vehicle's kernel receive
#: stamp places it (vehicle_sim.runner), not at the next wake.
WAKE_S = 0.01
ODOM_EVERY = 1
#: Loopback + parsing latency of one hop, besides the impairment [s] (measured transport p50 ~0.8 ms).
HOP_S = 0.0004
#: Bytes on the wire (only a bandwidth cap would care).
SETPOINT_BYTES, ODOMETRY_BYTES, RECORD_BYTES = 53, 244, 220
#: Fleet instant of simulated wall time 0 [ns] (any; the agents see wall time as fleet time).
T0_NS = 1_000_000_000_000_000_000
#: Mission start [s of simulated wall time]: the vehicles cruise in HOLD before it, as in SITL.
START_S = 1.0
#: Converged: every follower's length errors below this [m] and angle errors below CONVERGED_RAD at the
#: end, as tests/test_fleet_sitl.py and benchmarks/bench_impairment.py judge a SITL flight.
CONVERGED_M = 0.10
CONVERGED_RAD = 0.05


@dataclass(frozen=True)
class LinkImpairments:
    """Impairment per link class (each direction, each hop, draws its own)."""

    onboard: Impairment = Impairment()
    """Agent ↔ vehicle (UDP): setpoints and DO_SET_MODE up, ODOMETRY and HEARTBEAT down."""
    zenoh: Impairment = Impairment()
    """Each of the two TCP hops of a neighbour record (sender → router → subscriber); loss never applies."""

    @staticmethod
    def every(imp: Impairment, links: Sequence[str] = ("gcs", "onboard", "zenoh")) -> LinkImpairments:
        """The same impairment on each named link class (``gcs`` is accepted and has no effect here)."""
        none = Impairment()
        return LinkImpairments(
            onboard=imp if "onboard" in links else none, zenoh=imp if "zenoh" in links else none
        )


@dataclass(frozen=True)
class AgentOutage:
    """Agent ``sysid`` is killed at mission time ``kill_s`` and a new one starts at ``restart_s``."""

    sysid: int
    kill_s: float
    restart_s: float


@dataclass(frozen=True)
class Starvation:
    """Agents starved of CPU, as on an overloaded host: at each tick, with chance ``chance``, an agent
    gets its core back only ``gap_s`` later; that tick runs then and the ticks in between are missed
    (``agent.runner`` does not catch up). Meanwhile its vehicle applies the last setpoint it received."""

    chance: float
    gap_s: float
    sysids: tuple[int, ...] | None = None
    """The starved agents (None: every one)."""


@dataclass(frozen=True)
class LoopConfig:
    """One modelled flight. The agent-side defaults are ``agent.runner``'s."""

    impairments: LinkImpairments = LinkImpairments()
    seed: int = 1
    duration_s: float | None = None
    """Mission time flown [s]; None: the mission's simulation.duration_s (or 35 s)."""
    feedforward_tau_s: float = FEEDFORWARD_TAU_S
    """The controllers' leader-acceleration low-pass (:attr:`FormationController.feedforward_tau_s`) [s]."""
    predictor: str = "replay"
    """Own-state prediction: ``replay`` (:func:`agent.predict.replayed_state`, the runner's) or
    ``last-command`` (:func:`agent.predict.predicted_state`: from the ODOMETRY's arrival, last command)."""
    setpoint_latency_s: float = SETPOINT_LATENCY_S
    hold_lead: bool = True
    """The replayed prediction aims at the middle of the command's hold (agent.predict.hold_lead_s)."""
    replay_applied_only: bool = True
    """Only setpoints sent while the vehicle is in OFFBOARD_FORMATION are replayed (as agent.runner)."""
    age_known: bool = False
    """The agent knows each ODOMETRY's sampling instant (a clock estimate); else it takes the sample to be
    ``assumed_age_s`` old when read (the runner's :data:`agent.runner.ODOMETRY_AGE_S`)."""
    assumed_age_s: float = ODOMETRY_AGE_S
    age_from_stamps: bool = True
    """Without a known age: the runner's :class:`agent.predict.OdometryAge` (arrival time and the samples'
    own time stamps, older samples refused) instead of ``assumed_age_s`` from the tick that reads it."""
    offboard_retry_s: float = OFFBOARD_RETRY_S
    """The agent asks for OFFBOARD_FORMATION again after this until the vehicle reports it (inf: once)."""
    offboard_unanswered_s: float = OFFBOARD_UNANSWERED_S
    """... and after this while its last request is unanswered (the request or the ACK lost)."""
    mode_heartbeat: bool = True
    """The vehicle tells a mode change at once with a HEARTBEAT (vehicle_sim.autopilot), not only at its
    1 Hz beat."""
    flag_failsafe: bool = True
    """Records are flagged failsafe while the vehicle reports FAILSAFE_HOLD (followers fly around them)."""
    gains: dict[str, Gains] | None = None
    """Gains per scheme instead of the mission's."""
    outages: tuple[AgentOutage, ...] = ()
    tick_jitter_s: float = 0.0
    """Agents' scheduling lateness, uniform in [0, tick_jitter_s] per tick (CPU load) [s]."""
    starvation: Starvation | None = None
    """Agents' ticks lost to gaps (:class:`Starvation`)."""
    wind_tau_s: float = WIND_TAU_S
    """The agents' wind estimate's time constant (:mod:`heliform_core.windest`; as ``agent --wind-tau``)
    [s]; 0: none, the law's model in still air (the paper's)."""
    bridge_after_s: float = math.inf
    """A study of the vehicle, not what ``vehicle_sim`` does: in OFFBOARD_FORMATION, once the newest
    setpoint is this old [s], the built-in controller holds the helicopter's velocity of that moment
    until the next setpoint (inf: the last setpoint is applied until the setpoint timeout, as
    ``vehicle_sim`` and PX4 do)."""

    def __post_init__(self) -> None:
        if self.predictor not in ("replay", "last-command"):
            raise ValueError(f"predictor {self.predictor!r}: expected 'replay' or 'last-command'")


#: Named agent variants: the agent before this work, each robustness change alone, the shipped one
#: (LoopConfig's defaults), and it without one of its parts (``robust-stamps``: the ODOMETRY taken as 5 ms
#: old when read; ``no-hold-lead``: commands aimed at their start) or with a known ODOMETRY age.
VARIANTS: dict[str, dict[str, Any]] = {
    "before": {
        "feedforward_tau_s": 0.0,
        "predictor": "last-command",
        "offboard_retry_s": math.inf,
        "offboard_unanswered_s": math.inf,
        "mode_heartbeat": False,
        "flag_failsafe": False,
        "wind_tau_s": 0.0,
    },
    "retry": {"feedforward_tau_s": 0.0, "predictor": "last-command", "wind_tau_s": 0.0},
    "retry+filter": {"predictor": "last-command", "wind_tau_s": 0.0},
    "retry+replay": {"feedforward_tau_s": 0.0, "wind_tau_s": 0.0},
    "robust": {},
    "still-air": {"wind_tau_s": 0.0},
    "robust-stamps": {"age_from_stamps": False},
    "robust+age": {"age_known": True},
    "no-hold-lead": {"hold_lead": False},
    "replay-all": {"replay_applied_only": False},
    "slow-mode": {"offboard_unanswered_s": math.inf, "mode_heartbeat": False},
}


@dataclass
class HeliResult:
    sysid: int
    scheme: str
    final_error: dict[str, float]
    max_error_last_s: dict[str, float]
    crashed: bool
    failsafes: int
    mode: str
    """The vehicle's mode at the end (OFFBOARD_FORMATION unless something went wrong)."""
    converged: bool
    bridges: int = 0
    """Stale setpoints its vehicle bridged (:attr:`LoopConfig.bridge_after_s`)."""
    commands: int = 0
    """Setpoints its (last) agent sent: its control ticks that ran."""


@dataclass
class LoopResult:
    helicopters: dict[int, HeliResult]
    min_separation_m: float
    converged: bool
    series: dict[int, list[tuple[float, ...]]]

    def worst(self) -> tuple[float, float]:
        """(largest |length error| [m], largest |angle error| [rad]) at the end over the followers."""
        m = rad = 0.0
        for h in self.helicopters.values():
            if h.scheme == "leader":
                continue
            for name, v in h.final_error.items():
                v = abs(v) if math.isfinite(v) else math.inf
                if _is_angle(name):
                    rad = max(rad, v)
                else:
                    m = max(m, v)
        return m, rad


def _is_angle(name: str) -> bool:
    return name.startswith(("alpha", "psi", "beta"))


class _Inbox:
    """Packets in flight to one receiver: a heap of (release time, order, payload)."""

    def __init__(self) -> None:
        self.heap: list[tuple[float, int, Any]] = []
        self._n = 0

    def put(self, t: float, payload: Any) -> None:
        self._n += 1
        heapq.heappush(self.heap, (t, self._n, payload))

    def take(self, now: float) -> list[Any]:
        out = []
        while self.heap and self.heap[0][0] <= now:
            out.append(heapq.heappop(self.heap)[2])
        return out


class _Link:
    """One direction of one impaired hop."""

    def __init__(self, imp: Impairment, rng: np.random.Generator, stream: bool) -> None:
        self.sched = ImpairmentScheduler(imp, rng, stream=stream)

    def send(self, now: float, nbytes: int) -> list[float]:
        return [t + HOP_S for t in self.sched.offer(now, nbytes)]


@dataclass
class _Vehicle:
    sysid: int
    sim: Simulator
    flight: FlightManager
    phase_s: float
    up: _Inbox = field(default_factory=_Inbox)
    """Setpoints and mode requests on their way to the vehicle."""
    wakes: int = 0
    failsafes: int = 0
    crashed: bool = False
    announced: Mode | None = None
    """The mode its last HEARTBEAT told."""
    bridges: int = 0
    """Stale setpoints bridged by the built-in controller (:attr:`LoopConfig.bridge_after_s`)."""


@dataclass
class _AgentIO:
    """The runner's state around the controller (mirrors agent.runner.Agent)."""

    ctl: FormationController
    phase_s: float
    down: _Inbox = field(default_factory=_Inbox)
    """ODOMETRY and HEARTBEAT from the vehicle."""
    nbr: _Inbox = field(default_factory=_Inbox)
    """Neighbour records from the router."""
    table: NeighbourTable = field(default_factory=NeighbourTable)
    state: np.ndarray | None = None
    state_at: float = -math.inf
    state_sample_s: float = -math.inf
    odometry: OdometryAge = field(default_factory=OdometryAge)
    vehicle_mode: int | None = None
    last_u: np.ndarray | None = None
    commands: int = 0
    offboard_requested: bool = False
    offboard_asked_at: float = -math.inf
    offboard_answered: bool = True
    last_error: np.ndarray | None = None
    alive: bool = True
    sent: deque[tuple[float, np.ndarray]] = field(default_factory=lambda: deque(maxlen=16))
    commands_done: set[float] = field(default_factory=set)
    """Mission times of the fleet commands (formation changes) already applied."""
    wind: WindEstimator | None = None


def _wind(mission: Mission, sysid: int, knots_t0_s: float) -> WindProfile:
    sim = mission.simulation or SimulationSpec()
    gain = next((v.wind_gain for v in sim.vehicles if v.sysid == sysid), 1.0)
    knots = tuple((k.t_s, *(gain * c for c in k.velocity_mps)) for k in sorted(sim.wind, key=lambda w: w.t_s))
    return WindProfile(knots=knots, knots_t0_s=knots_t0_s)  # type: ignore[arg-type]


def run(mission: Mission, cfg: LoopConfig = LoopConfig()) -> LoopResult:
    """Fly ``mission`` through the modelled SITL loop; see the module doc."""
    sim_spec = mission.simulation or SimulationSpec()
    duration = cfg.duration_s if cfg.duration_s is not None else (sim_spec.duration_s or 35.0)
    rng = np.random.default_rng(cfg.seed)
    plan = plan_from_mission(mission)
    if cfg.gains is not None:
        plan = replace(plan, gains={k: cfg.gains.get(k, g) for k, g in plan.gains.items()})
    period = 1.0 / plan.rate_hz
    imps = cfg.impairments
    v0 = tuple(plan.path.sample(np.array([0.0]))[0][1, 0:3])

    vehicles: dict[int, _Vehicle] = {}
    agents: dict[int, _AgentIO] = {}
    links_up: dict[int, _Link] = {}
    links_down: dict[int, _Link] = {}
    zen_up: dict[int, _Link] = {}
    zen_down: dict[int, _Link] = {}
    subscribers: dict[int, list[int]] = {f.sysid: [] for f in mission.fleet}

    def new_agent(sysid: int) -> _AgentIO:
        ctl = FormationController(sysid, plan, feedforward_tau_s=cfg.feedforward_tau_s)
        depth = ctl.depth
        io = _AgentIO(ctl, (3e-3 * depth) % period)
        if cfg.wind_tau_s > 0.0:  # as agent.runner: the estimate's array is the law's wind
            io.wind = WindEstimator(ctl.params.packed(), cfg.wind_tau_s)
            ctl.wind_mps = io.wind.wind_mps
        return io

    for f in mission.fleet:
        cond = next((v for v in sim_spec.vehicles if v.sysid == f.sysid), None)
        ms = cond.mass_scale if cond is not None and cond.mass_scale is not None else sim_spec.mass_scale
        plant = NOMINAL.scaled(ms)
        phase = float(rng.uniform(0.0, WAKE_S))
        wind = _wind(mission, f.sysid, START_S - phase)
        x0, _u = trim(plant, velocity_mps=v0, yaw_rad=math.radians(f.psi_deg), wind_mps=wind.at(0.0))
        x0[0:3] = f.start_m
        sim = Simulator(plant, NOMINAL, DEFAULT_LIMITS, wind, 1000.0, x0)
        settings = {
            "sp_timeout_s": 0.5,
            "fs_action": 0.0,
            "takeoff_alt_m": 10.0,
            "takeoff_speed_mps": 1.0,
            "land_speed_mps": 0.5,
        }
        flight = FlightManager(sim, DEFAULT_LIMITS.full_scale(), settings)
        flight.start_in_flight(v0)
        vehicles[f.sysid] = _Vehicle(f.sysid, sim, flight, phase)
        agents[f.sysid] = new_agent(f.sysid)
        links_up[f.sysid] = _Link(imps.onboard, rng, stream=False)
        links_down[f.sysid] = _Link(imps.onboard, rng, stream=False)
        zen_up[f.sysid] = _Link(imps.zenoh, rng, stream=True)
        zen_down[f.sysid] = _Link(imps.zenoh, rng, stream=True)
        for lead in leaders_of(plan, f.sysid):
            subscribers[lead].append(f.sysid)

    t0_ns = T0_NS + int(START_S * 1e9)
    commands = []
    cmd_t = {c.command: c.t_s for c in sim_spec.commands}
    for e in mission.timeline:
        if e.at_s is None and e.on_command in cmd_t:
            commands.append((cmd_t[e.on_command], e.formation, e.transition_s))
    commands.sort()
    outages = {o.sysid: o for o in cfg.outages}

    # Events: (time [s], order, kind, sysid). Kinds: 0 vehicle wake, 1 agent tick, 2 router arrival.
    events: list[tuple[float, int, int, int, Any]] = []
    order = 0

    def push(t: float, kind: int, sysid: int, payload: Any = None) -> None:
        nonlocal order
        order += 1
        heapq.heappush(events, (t, order, kind, sysid, payload))

    for s, v in vehicles.items():
        push(v.phase_s, 0, s)
    for s, a in agents.items():
        push(a.phase_s, 1, s)
    push(0.0, 3, 0)  # separation sampling every 10 ms
    t_end = START_S + duration
    min_sep = math.inf
    series: dict[int, list[tuple[float, ...]]] = {s: [] for s in agents}
    next_series = {s: 0.0 for s in agents}
    err_hist: dict[int, list[tuple[float, np.ndarray]]] = {s: [] for s in agents}
    ids = sorted(vehicles)

    while events:
        t, _o, kind, sysid, payload = heapq.heappop(events)
        if t > t_end:
            break
        if kind == 0:
            v = vehicles[sysid]
            for msg in v.up.take(t):
                if msg[0] == "sp":
                    v.flight.setpoint(0, msg[1], max(v.sim.t_s, msg[2] - v.phase_s))
                elif msg[0] == "mode":
                    ok = v.flight.set_mode(int(Mode.OFFBOARD_FORMATION), v.sim.t_s) == FLIGHT_ACCEPTED
                    for r in links_down[sysid].send(t, 13):  # the COMMAND_ACK tells the agent
                        agents[sysid].down.put(r, ("ack", int(Mode.OFFBOARD_FORMATION) if ok else None))
            t_sim = t - v.phase_s
            last = v.flight.last_setpoint_s
            if (
                math.isfinite(cfg.bridge_after_s)
                and v.flight.mode == Mode.OFFBOARD_FORMATION
                and last is not None
                and t_sim - last > cfg.bridge_after_s
                and v.sim.source == Source.EXTERNAL
            ):
                # The physics up to the bridge's start on the last setpoint, then its velocity held.
                v.sim.advance_to(last + cfg.bridge_after_s)
                v.sim.set_builtin(v.sim.hold_reference(tuple(v.sim.control_point()[1])))
                v.bridges += 1
            v.sim.advance_to(t_sim)
            was_fs = v.flight.mode == Mode.FAILSAFE_HOLD
            v.flight.update(v.sim.t_s)
            if v.flight.mode == Mode.FAILSAFE_HOLD and not was_fs:
                v.failsafes += 1
            if v.sim.crashes:
                v.crashed = True
            v.wakes += 1
            down = links_down[sysid]
            if v.wakes % ODOM_EVERY == 0:
                x = v.sim.x.copy()
                for r in down.send(t, ODOMETRY_BYTES):
                    agents[sysid].down.put(r, ("odom", x, t, r))
            if v.wakes % int(round(1.0 / WAKE_S)) == 1 or (
                cfg.mode_heartbeat and v.flight.mode != v.announced
            ):
                v.announced = v.flight.mode
                for r in down.send(t, 21):
                    agents[sysid].down.put(r, ("hb", int(v.flight.mode)))
            push(t + WAKE_S, 0, sysid)
        elif kind == 1:
            a = agents[sysid]
            starve = cfg.starvation
            if (
                starve is not None
                and payload is None
                and (starve.sysids is None or sysid in starve.sysids)
                and rng.random() < starve.chance
            ):
                push(t + starve.gap_s, 1, sysid, "starved")  # this tick, late; the grid goes on from it
                continue
            push(t + period, 1, sysid)
            o = outages.get(sysid)
            t_mission = t - START_S
            if o is not None and o.kill_s <= t_mission < o.restart_s:
                if a.alive:
                    a.alive = False
                continue
            if o is not None and not a.alive and t_mission >= o.restart_s:
                fresh = new_agent(sysid)
                fresh.down, fresh.nbr = a.down, a.nbr
                fresh.ctl.rejoin(t0_ns, a.ctl.formation, T0_NS + int(t * 1e9))
                agents[sysid] = a = fresh
                outages.pop(sysid)
            late = float(rng.uniform(0.0, cfg.tick_jitter_s)) if cfg.tick_jitter_s > 0 else 0.0
            now = t + late
            t_ns = T0_NS + int(now * 1e9)
            for msg in a.down.take(now):
                if msg[0] == "odom":
                    if not cfg.age_from_stamps:
                        a.state, a.state_at, a.state_sample_s = msg[1], now, msg[2]
                    elif a.odometry.offer(int(round(msg[2] * 1e6)), msg[3], msg[3] - msg[2]):
                        a.state, a.state_at, a.state_sample_s = msg[1], msg[3], msg[2]
                    else:
                        continue
                    w = a.wind
                    if w is not None:  # as agent.runner
                        dt = w.gap_s(msg[2])
                        pred = None
                        if dt is not None and a.vehicle_mode == 2 and w.previous is not None:
                            t1 = a.odometry.sampled_at_s() if cfg.age_from_stamps else now - cfg.assumed_age_s
                            pred = replayed_between(
                                w.previous[0], dt, a.sent, t1, cfg.setpoint_latency_s, w.wind_mps
                            )
                        w.offer(msg[1], msg[2], pred)
                else:
                    if msg[0] == "ack":
                        a.offboard_answered = True
                    if msg[1] is not None:
                        a.vehicle_mode = msg[1]
                        if cfg.replay_applied_only and msg[1] != 2:
                            a.sent.clear()
            for rec in a.nbr.take(now):
                a.table.offer(rec, t_ns)
            if a.ctl.t0_ns is None and t_ns >= t0_ns:
                a.ctl.start(t0_ns)  # the fleet-wide start command, effective at its instant
                a.offboard_requested = False
            for t_cmd, name, dur in commands:
                at_ns = t0_ns + int(t_cmd * 1e9)
                if at_ns <= t_ns and t_cmd not in a.commands_done:
                    a.commands_done.add(t_cmd)
                    if a.ctl.formation != name:
                        a.ctl.switch(name, at_ns, dur)
            if a.state is None or now - a.state_at > 0.1:
                continue
            if cfg.age_known:
                age = now - a.state_sample_s
            elif cfg.age_from_stamps:
                age = a.odometry.age_s(now)
            else:
                age = now - a.state_at + cfg.assumed_age_s
            if cfg.predictor == "replay":
                lead_s = hold_lead_s(period) if cfg.hold_lead else 0.0
                x = replayed_state(
                    a.state, age, a.sent, now, cfg.setpoint_latency_s, lead_s=lead_s, wind_mps=a.ctl.wind_mps
                )
            else:
                x = predicted_state(
                    a.state,
                    a.last_u,
                    now - a.state_at,
                    age,
                    PredictOptions(cfg.age_known, cfg.setpoint_latency_s),
                )
            step = a.ctl.step(t_ns, x, a.table.newest)
            if step.u is None or step.record is None:
                continue
            a.last_u = step.u
            if not cfg.replay_applied_only or a.vehicle_mode == 2:
                a.sent.append((now, step.u))
            a.last_error = step.error
            if step.error is not None:
                tm = a.ctl.mission_time_s(t_ns)
                if tm >= next_series[sysid]:
                    next_series[sysid] = math.floor(tm * 10.0 + 1.0) / 10.0
                    series[sysid].append((round(tm, 3), *(float(e) for e in step.error)))
                err_hist[sysid].append((tm, np.array(step.error)))
            fs = DEFAULT_LIMITS.full_scale()
            controls = [float(np.clip(step.u[i] / fs[i], -1.0, 1.0)) for i in range(4)]
            for r in links_up[sysid].send(now, SETPOINT_BYTES):
                vehicles[sysid].up.put(r, ("sp", controls, r))
            rec = step.record
            if a.vehicle_mode != int(Mode.OFFBOARD_FORMATION):  # as agent.runner does
                rec = record_for_followers(rec, a.vehicle_mode if cfg.flag_failsafe else None)
            for r in zen_up[sysid].send(now, RECORD_BYTES):
                push(r, 2, sysid, rec)
            a.commands += 1
            if a.commands > 20:
                if a.vehicle_mode == 2:
                    a.offboard_requested = True
                elif offboard_wanted(a.vehicle_mode, a.offboard_requested) and offboard_ask_due(
                    now,
                    a.offboard_asked_at,
                    a.offboard_answered,
                    cfg.offboard_retry_s,
                    cfg.offboard_unanswered_s,
                ):
                    a.offboard_asked_at = now
                    a.offboard_answered = False
                    for r in links_up[sysid].send(now, 40):
                        vehicles[sysid].up.put(r, ("mode",))
        elif kind == 2:
            for sub in subscribers[sysid]:
                for r in zen_down[sub].send(t, RECORD_BYTES):
                    agents[sub].nbr.put(r, payload)
        elif kind == 3:
            pos = [vehicles[s].sim.x[0:3] for s in ids if not vehicles[s].crashed]
            for i in range(len(pos)):
                for j in range(i + 1, len(pos)):
                    min_sep = min(min_sep, float(np.linalg.norm(pos[i] - pos[j])))
            push(t + 0.01, 3, 0)

    results: dict[int, HeliResult] = {}
    for s in ids:
        a, v = agents[s], vehicles[s]
        names = output_names(a.ctl.slot)
        ser = series[s]
        final = dict(zip(names, ser[-1][1:], strict=True)) if ser else {n: math.inf for n in names}
        hist = [e for tm, e in err_hist[s] if tm >= duration - 1.0]
        worst = (
            {n: float(np.max(np.abs([e[i] for e in hist]))) for i, n in enumerate(names)}
            if hist
            else {n: math.inf for n in names}
        )
        scheme = a.ctl.slot.scheme
        ok = (
            not v.crashed
            and v.flight.mode == Mode.OFFBOARD_FORMATION
            and (
                scheme == "leader"
                or all(
                    abs(val) < (CONVERGED_RAD if _is_angle(n) else CONVERGED_M) for n, val in final.items()
                )
            )
        )
        results[s] = HeliResult(
            s, scheme, final, worst, v.crashed, v.failsafes, v.flight.mode.name, ok, v.bridges, a.commands
        )
    converged = all(h.converged for h in results.values())
    return LoopResult(results, min_sep, converged, series)
