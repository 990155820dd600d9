"""The agent's real-time loop: MAVLink to its vehicle, Zenoh to its neighbours, the law in between.

One thread runs everything, waking once per control tick to drain the vehicle socket and the leaders'
record rings (:mod:`agent.zenoh_link`), run the law and publish; Zenoh callbacks only queue bytes.
Fleet timestamps are on the fleet clock (:mod:`agent.clock`: the lead's wall clock as estimated over
Zenoh, scaled to simulated time at ``--speed``), the loop's schedule on ``time.monotonic``: a tick every
``Tc / speed`` wall seconds, each a control step of ``Tc`` simulated seconds. Durations of the physics
(ODOMETRY ages, the setpoints' replay) are simulated seconds (:meth:`AgentClock.sim_s`); link
housekeeping (heartbeats, parameter polls, the mission download, status, OFFBOARD retries) runs on the
wall clock.
"""

from __future__ import annotations

import gc
import json
import logging
import math
import os
import resource
import select
import socket
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from heliform_core import fleet_commands as fc
from heliform_core import jsondoc, signing
from heliform_core.mavframes import parse_datagram
from heliform_core.mesh import output_names
from heliform_core.mission_client import MissionDownload
from heliform_core.mission_item import MissionItem
from heliform_core.neighbour import FLAG_FAILSAFE, NeighbourState, NeighbourTable, encode, stamp_of
from heliform_core.params import NOMINAL
from heliform_core.simtime import check_speed
from heliform_core.windest import TAU_S as WIND_TAU_S
from heliform_core.windest import WindEstimator

from .clock import CMSG_SPACE, SO_TIMESTAMPNS, AgentClock, enable_rx_timestamps
from .control import FormationController, Plan, direct_followers_of, direct_leaders_of, leaders_of
from .mavio import BadOdometry, Triage, odometry_to_state, param_int, setpoint_frame, triage
from .phases import PhaseClock
from .predict import SETPOINT_LATENCY_S, OdometryAge, hold_lead_s, replayed_between, replayed_state
from .streams import StreamWatch
from .zenoh_link import NeighbourLink, ZenohConfig

log = logging.getLogger("heliform.agent")
_STILL_AIR = np.zeros(3)
_TIMESPEC = struct.Struct("@qq")  # SO_TIMESTAMPNS's payload (as agent.clock reads it)

MODE_ARMED_IDLE = 1
MODE_OFFBOARD = 2
MODE_FAILSAFE = 3
MODE_TAKEOFF = 5
SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
#: ODOMETRY older than this is not controlled on [s].
STATE_MAX_AGE_S = 0.1
#: A typical age of an ODOMETRY when it is read (sampled at the vehicle's 100 Hz, read at our tick: half a
#: period on average) [s]: the loop model's assumption and the warm-up's horizon; the runner measures it
#: (:meth:`Agent._odometry_age_s`).
ODOMETRY_AGE_S = 0.005
#: Low-pass time constant of the leaders' acceleration feed-forward (FormationController.feedforward_tau_s;
#: keeps lossy, jittery links from shaking the tail of a chain, benchmarks/bench_robustness.py) [s].
FEEDFORWARD_TAU_S = 0.1
#: Ticks after the mission start at which the process's objects are frozen out of the garbage collector
#: (``gc.freeze``): by then the flight's compiled kernels are loaded.
FREEZE_AFTER_TICKS = 100
#: Interval between OFFBOARD_FORMATION requests after the vehicle answered one without granting it, until
#: it reports the mode [simulated s].
OFFBOARD_RETRY_S = 1.0
#: Interval between OFFBOARD_FORMATION requests while the last one is unanswered [simulated s]: the request
#: or its COMMAND_ACK was lost, and if only the ACK was, the vehicle is applying setpoints that the
#: prediction does not replay until it learns the mode (up to the next 1 Hz HEARTBEAT otherwise); over a
#: lossy link with 20 ms of delay that loop swung the tail of a line by metres (heliform.loopsim).
OFFBOARD_UNANSWERED_S = 0.1
#: A HEARTBEAT or COMMAND_ACK that tells the vehicle's mode and whose MAVLink sequence number precedes the
#: one the held mode came from is a reordered, older frame if it comes within this much of it (over a
#: jittery link the last 1 Hz HEARTBEAT before a grant can arrive after the grant's ACK) [simulated s].
#: Short enough that the vehicle's 8-bit sequence does not wrap meanwhile (~105 frames a second).
MODE_REORDER_S = 0.2
#: A fleet command refused for the same reason is logged at most this often [s] (the GCS asks again every
#: 0.3 s while it waits; the repeats show whether, e.g., the clock exchange makes progress).
REFUSAL_LOG_S = 3.0
#: A start applied this late after its instant [simulated s] (every copy lost until then) is a late join:
#: the rejoin blend from where the helicopter is, not a jump to where its slot has moved by then.
LATE_START_S = 0.5
#: Re-sends of an unanswered mission-download request at the full 0.5 s wait (quicker ones first, as the
#: link's round trip allows: heliform_core.mission_client) before the download is abandoned and started
#: again from the first item at the next ``HF_MIS_ID`` poll. Over a link losing 30 % each way (an exchange
#: lost half the time; tests/test_core_mission_client.py) a 25-item download with fixed 0.5 s waits failed
#: 154 times in 400 with 5 re-sends, 5 times with 10, never with 15; with the link's own waits 38 times
#: with 5 and never with 10 or 15, in half the time (median 7.4 s against 14.9 s). The patience costs
#: nothing on a good link.
DOWNLOAD_RETRIES = 15


def offboard_wanted(mode: int | None, granted_before: bool) -> bool:
    """Should an agent whose setpoints flow ask its vehicle (in ``mode``) for OFFBOARD_FORMATION?

    FAILSAFE_HOLD is entered only when our stream stopped (this agent stalled, or the link did): the
    stream flows again, so the vehicle is asked back, as often as it takes. HOLD or TAKEOFF only before
    the first grant: HOLD after one is an operator's choice and is left alone."""
    return mode == MODE_FAILSAFE or (not granted_before and mode in (MODE_ARMED_IDLE, MODE_TAKEOFF))


def offboard_ask_due(
    now_s: float,
    asked_at_s: float,
    answered: bool,
    retry_s: float = OFFBOARD_RETRY_S,
    unanswered_s: float = OFFBOARD_UNANSWERED_S,
) -> bool:
    """Whether to ask for OFFBOARD_FORMATION again at ``now_s``, the last request sent at ``asked_at_s``
    and ``answered`` (its COMMAND_ACK received, either way) or not: ``unanswered_s`` after an unanswered
    one (it or its ACK was lost), ``retry_s`` after a refusal [s, one clock]; never asked
    (``asked_at_s`` -inf): at once."""
    wait_s = retry_s if answered else min(retry_s, unanswered_s)
    return asked_at_s == -math.inf or now_s >= asked_at_s + wait_s


def seq_newer(seq: int, than: int) -> bool:
    """Whether MAVLink sequence number ``seq`` comes after ``than`` (8 bits, wrapping; half the circle
    ahead counts as after)."""
    return 0 < (seq - than) & 0xFF < 128


def record_for_followers(rec: NeighbourState, mode: int | None) -> NeighbourState:
    """Our record as followers may use it while the vehicle, in ``mode`` (not OFFBOARD_FORMATION), flies
    on its own controller and ignores our commands.

    The law's record takes its accelerations (linear and angular) from our command and the nominal model:
    true only while the vehicle applies that command. Before the first OFFBOARD grant (HOLD, TAKEOFF) the
    vehicle cruises on its built-in controller, so the record says so: no acceleration. Left in, a
    follower fed those commanded accelerations forward and extrapolated with them, its own record passed
    its command on, and down a chain they grew into free fall (a 16-helicopter fleet's third follower in a
    row commanded zero thrust while every helicopter cruised level); at each OFFBOARD grant the vehicle
    then applied them, and deep followers crashed. In FAILSAFE_HOLD the record is also flagged, so that
    followers fly around us until the vehicle grants OFFBOARD again.
    """
    s = rec.state
    state = s[0:6] + (0.0, 0.0, 0.0) + s[9:15] + (0.0, 0.0, 0.0)
    flags = rec.flags | FLAG_FAILSAFE if mode == MODE_FAILSAFE else rec.flags
    return NeighbourState(rec.sysid, rec.seq, rec.stamp_ns, state, flags)


@dataclass(frozen=True)
class AgentConfig:
    sysid: int
    fleet: str = "default"
    vehicle: str = ""
    """pymavlink-style URL of the vehicle's onboard link; default ``udpout:127.0.0.1:<14540+sysid>``."""
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    stats_file: Path | None = None
    auto_offboard: bool = True
    """Ask the vehicle for OFFBOARD_FORMATION once the mission starts and setpoints flow."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key of the vehicle link (None: unsigned)."""
    clock_offset_ns: int = 0
    """Fault injection: every clock reading of this agent is shifted by this much [ns]."""
    clock_sync: bool = True
    """Agree on the fleet clock with the peers (off: the local clock is taken as the fleet's)."""
    speed: float = 1.0
    """Simulated seconds per wall second: the fleet's (and the vehicle's) ``--speed``."""
    wind_tau_s: float = WIND_TAU_S
    """Time constant of the wind estimate the law's model flies in (:mod:`heliform_core.windest`) [simulated
    s]; 0: none, the paper's still-air model."""

    def __post_init__(self) -> None:
        check_speed(self.speed, "AgentConfig.speed")
        if not (math.isfinite(self.wind_tau_s) and self.wind_tau_s >= 0.0):
            raise ValueError(f"AgentConfig.wind_tau_s must be >= 0 s, got {self.wind_tau_s!r}")

    def vehicle_address(self) -> tuple[str, int, bool]:
        url = self.vehicle or f"udpout:127.0.0.1:{14540 + self.sysid}"
        kind, _, rest = url.partition(":")
        host, _, port = rest.rpartition(":")
        if kind not in ("udpout", "udpin") or not host or not port.isdigit():
            raise ValueError(f"vehicle link {url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
        return host, int(port), kind == "udpin"


#: Status documents (2 Hz) over which ``late_pct`` counts the deadline misses: the last ~5 s.
RECENT_STATUSES = 11


@dataclass
class LoopStats:
    ticks: int = 0
    commands: int = 0
    misses: int = 0
    flight_ticks: int = 0
    """Ticks since the mission start command (the fleet flying), and the deadline misses among them."""
    flight_misses: int = 0
    # Bounded: the figures describe the most recent ~15 minutes at 100 Hz.
    lateness_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))
    compute_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))
    neighbour_age_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))
    latency_s: deque[float] = field(default_factory=lambda: deque(maxlen=100_000))
    bad_frames: int = 0
    bad_odometry: int = 0
    stale_mode: int = 0
    """HEARTBEATs / COMMAND_ACKs not taken for the vehicle's mode: older frames than the held mode's."""
    started_wall: float = field(default_factory=time.monotonic)
    speed: float = 1.0
    """Simulated seconds per wall second (the rates below are per simulated second)."""
    _recent: deque[tuple[int, int]] = field(default_factory=lambda: deque(maxlen=RECENT_STATUSES))

    def recent_miss_pct(self) -> float | None:
        """Deadline misses [%] among the ticks since the oldest of the last :data:`RECENT_STATUSES` calls
        (one per status document: its ``late_pct`` covers ~5 s); None before a tick between two calls."""
        self._recent.append((self.ticks, self.misses))
        ticks0, misses0 = self._recent[0]
        if self.ticks <= ticks0:
            return None
        return round(100.0 * (self.misses - misses0) / (self.ticks - ticks0), 1)

    def summary(self, rate_hz: float) -> dict[str, Any]:
        """Loop figures. Rates per *simulated* second (``achieved_rate_wall_hz`` per wall second); tick
        lateness (``jitter_*``), misses (a tick later than a whole period) and compute times are wall
        time, the scheduling the host delivered; neighbour ages and latencies are simulated time."""

        def pct(xs: deque[float], q: float) -> float:
            return float(np.percentile(xs, q)) if xs else math.nan

        elapsed = max(1e-9, time.monotonic() - self.started_wall)
        ru = resource.getrusage(resource.RUSAGE_SELF)
        return {
            "control_rate_hz": rate_hz,
            "speed": self.speed,
            "ticks": self.ticks,
            "commands": self.commands,
            "achieved_rate_hz": self.ticks / (elapsed * self.speed),
            "achieved_rate_wall_hz": self.ticks / elapsed,
            "jitter_p50_ms": pct(self.lateness_s, 50) * 1e3,
            "jitter_p99_ms": pct(self.lateness_s, 99) * 1e3,
            "deadline_misses": self.misses,
            "deadline_miss_fraction": self.misses / max(1, self.ticks),
            "flight_ticks": self.flight_ticks,
            "flight_deadline_misses": self.flight_misses,
            "flight_deadline_miss_fraction": self.flight_misses / max(1, self.flight_ticks),
            "compute_p99_ms": pct(self.compute_s, 99) * 1e3,
            "neighbour_age_p50_ms": pct(self.neighbour_age_s, 50) * 1e3,
            "neighbour_age_p99_ms": pct(self.neighbour_age_s, 99) * 1e3,
            "neighbour_latency_p50_ms": pct(self.latency_s, 50) * 1e3,
            "neighbour_latency_p99_ms": pct(self.latency_s, 99) * 1e3,
            "bad_frames": self.bad_frames,
            "bad_odometry": self.bad_odometry,
            "stale_mode": self.stale_mode,
            "cpu_s": ru.ru_utime + ru.ru_stime,
            "rss_mb": ru.ru_maxrss / 1024.0,
        }


PlanSource = Callable[[list[MissionItem]], Plan]


class Agent:
    """One helicopter's agent. ``plan_source`` turns the vehicle's mission items into a :class:`Plan`."""

    def __init__(self, cfg: AgentConfig, plan_source: PlanSource) -> None:
        self.cfg = cfg
        self.plan_source = plan_source
        host, port, listen = cfg.vehicle_address()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if listen:
            self.sock.bind((host, port))
            self.peer: tuple[str, int] | None = None
        else:
            self.sock.bind(("127.0.0.1" if host.startswith("127.") else "0.0.0.0", 0))
            self.peer = (host, port)
        self.sock.setblocking(False)
        # Room for a burst (a vehicle catching up after a stall) between two 10 ms ticks.
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        enable_rx_timestamps(self.sock)  # TIMESYNC replies' arrival, not the tick that reads them
        self._poll = select.poll()
        self._poll.register(self.sock.fileno(), select.POLLIN)
        self.mav = mavlink2.MAVLink(None, srcSystem=cfg.sysid, srcComponent=fc.AGENT_COMPONENT)
        self.rx = mavlink2.MAVLink(None)
        self.rx.robust_parsing = True
        if cfg.signing_key is not None:
            signing.apply(self.mav, cfg.signing_key, link_id=3)
            signing.apply(self.rx, cfg.signing_key, link_id=3)
        self.table = NeighbourTable()
        self.streams = StreamWatch()
        """Leaders whose full-rate stream fell silent while their slow copies come (agent.streams)."""
        self._refusals_logged: dict[int, float] = {}
        """Per refusal reason, when it may be logged again [monotonic s]."""
        self.clock = AgentClock(cfg.sysid, cfg.clock_offset_ns, cfg.clock_sync, speed=cfg.speed)
        self.link = NeighbourLink(
            cfg.zenoh, cfg.fleet, cfg.sysid, [], local_ns=self.clock.local_ns, rings=True
        )
        self.stats = LoopStats(speed=cfg.speed)
        self.phases = PhaseClock()
        self._timed = False
        """Whether the phase clock times this tick."""
        self._direct_leaders: set[int] = set()
        self._flown_leaders: tuple[int, ...] = ()
        self._status_neighbours: set[int] = set()
        self._status_flying: bool | None = False  # the link starts out hearing the whole fleet
        self.controller: FormationController | None = None
        self.mission_id: int | None = None
        self.download: MissionDownload | None = None
        self._pending_mission_id: int | None = None
        self.vehicle_mode: int | None = None
        self.state: np.ndarray | None = None
        self.state_at = -math.inf
        self.odometry = OdometryAge()
        """The held ODOMETRY's sampling and arrival (on the loop's simulated scale, :meth:`AgentClock.sim_s`):
        its age from its own time stamps."""
        self._rx_kernel_ns: int | None = None
        self.last_error: np.ndarray | None = None
        self.status = "waiting for the vehicle"
        self._offboard_requested = False
        """True once the vehicle reports OFFBOARD_FORMATION after our request (asked again until then)."""
        self._offboard_asked_at = -math.inf
        """When the last OFFBOARD_FORMATION request was sent [simulated s]."""
        self._offboard_answered = True
        """Whether the vehicle has acknowledged the last request (either way)."""
        self._mode_seq: int | None = None
        self._mode_at = -math.inf
        """Sequence number and arrival [monotonic s] of the frame :attr:`vehicle_mode` comes from."""
        self._pending: list[fc.FleetCommand] = []
        self.peer_status: dict[int, dict[str, Any]] = {}
        self.rejoined = False
        self._last_u: np.ndarray | None = None
        self.wind = WindEstimator(NOMINAL.packed(), cfg.wind_tau_s) if cfg.wind_tau_s > 0.0 else None
        """The wind estimate the law flies in (None: still air, ``--wind-tau 0``)."""
        self._sent: deque[tuple[float, np.ndarray]] = deque(maxlen=16)
        """(loop time [simulated s], u) of the recent setpoints: what the vehicle applies while we predict."""
        self.series: deque[tuple[float, ...]] = deque(maxlen=36_000)
        """(mission time [s], output errors...) at 10 Hz: the formation errors over the flight."""
        self._next_series_s = -math.inf
        self._next_hb = 0.0
        self._next_param = 0.0
        self._next_status = 0.0
        self.running = True
        self._freeze_at_tick = -1

    # --- I/O edges -----------------------------------------------------------------------------
    def send(self, msg: mavlink2.MAVLink_message) -> None:
        if self.peer is not None:
            self.send_frame(msg.pack(self.mav))

    def send_frame(self, frame: bytes) -> None:
        """Send a frame built from ``self.mav`` (its sequence number), and advance that number: pymavlink's
        ``pack`` does not, and a receiver counts our losses by it."""
        self.mav.seq = (self.mav.seq + 1) & 0xFF
        if self.peer is None:
            return
        try:
            self.sock.sendto(frame, self.peer)
        except OSError as exc:  # the vehicle may not be up yet
            log.debug("send failed: %s", exc)

    def _read(self, now: float) -> None:
        # Usually one ODOMETRY waits per tick: it is received at once, and a poll after each datagram
        # tells whether another waits (two system calls, and no exception for the empty socket but on
        # the ticks that find none). The receive is clock.recv_stamped inline.
        poll, recvmsg, rx, sysid = self._poll.poll, self.sock.recvmsg, self.rx, self.cfg.sysid
        while True:
            try:
                data, anc, _flags, addr = recvmsg(65535, CMSG_SPACE)
            except OSError:  # empty (BlockingIOError), or a socket error: the next tick tries again
                return
            kernel_ns = None
            for level, kind_, cdata in anc:
                if level == socket.SOL_SOCKET and kind_ == SO_TIMESTAMPNS and len(cdata) >= 16:
                    sec, nsec = _TIMESPEC.unpack_from(cdata)  # clock.kernel_stamp, inline
                    kernel_ns = sec * 1_000_000_000 + nsec
            if self.peer is None:
                self.peer = addr
            self._rx_kernel_ns = kernel_ns
            kind, state = triage(rx, data, sysid)  # ODOMETRY without pymavlink objects
            if kind is Triage.ODOMETRY:
                # time_usec: the payload's first field (clock.odometry_time_usec, inline)
                self._take_odometry(state, int.from_bytes(data[10:18], "little"), kernel_ns)  # type: ignore[arg-type]
            elif kind is Triage.DECODE:
                msgs, bad = parse_datagram(self.rx, data)  # never raises
                self.stats.bad_frames += bad
                for m in msgs:
                    if m.get_srcSystem() == self.cfg.sysid or m.get_type() == "COMMAND_INT":
                        self._handle(m, now)  # own vehicle's messages, and commands routed to us
            elif kind is Triage.BAD:
                self.stats.bad_frames += 1
            elif kind is Triage.BAD_ODOMETRY:
                self.stats.bad_odometry += 1
            if not poll(0):
                return

    def _take_odometry(self, state: np.ndarray, time_usec: int, kernel_ns: int | None) -> None:
        """Hold a decoded ODOMETRY unless it is older than the held one (reordered or duplicated)."""
        wall_ns = time.time_ns()
        rx_ns = kernel_ns if kernel_ns is not None else wall_ns
        clock = self.clock
        # Arrival and sampling both on the simulated scale (the vehicle's clock runs at the simulation's
        # rate), so that their difference is a steady offset plus the trip at any --speed.
        arrival = (time.monotonic() - (wall_ns - rx_ns) * 1e-9) * clock.speed  # clock.sim_s, inline
        rx_sim_s = clock.time.from_wall_ns(rx_ns) * 1e-9
        if not self.odometry.offer(time_usec, arrival, rx_sim_s - time_usec * 1e-6):
            return  # counted by OdometryAge (stats "stale_odometry")
        self.state = state
        self.state_at = arrival
        wind = self.wind
        if wind is not None:  # our commands moved it only while the vehicle flies our setpoints
            t_s = time_usec * 1e-6
            dt = wind.gap_s(t_s)
            predicted = None
            if dt is not None and self.vehicle_mode == MODE_OFFBOARD and wind.previous is not None:
                predicted = replayed_between(
                    wind.previous[0], dt, self._sent, self.odometry.sampled_at_s(), SETPOINT_LATENCY_S,
                    wind.wind_mps,
                )  # fmt: skip
            wind.offer(state, t_s, predicted)
        if clock.sync:  # by TIMESYNC: reported (status clock.vehicle), not predicted with (agent.clock)
            clock.odometry_age(time_usec)

    # --- protocol -------------------------------------------------------------------------------
    def _handle(self, m: mavlink2.MAVLink_message, now: float) -> None:
        kind = m.get_type()
        if kind == "COMMAND_INT":
            log.debug("COMMAND_INT %s from %s/%s", m.command, m.get_srcSystem(), m.get_srcComponent())
        if kind == "ODOMETRY":
            try:
                self._take_odometry(odometry_to_state(m), int(m.time_usec), self._rx_kernel_ns)
            except BadOdometry:
                self.stats.bad_odometry += 1
        elif kind == "TIMESYNC":
            self.clock.on_timesync(m.tc1, m.ts1, self.clock.rx_local_ns(self._rx_kernel_ns))
        elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            self._mode_from(m, int(m.custom_mode), now)
        elif kind == "COMMAND_ACK" and m.command == SET_MODE and m.get_srcComponent() == 1:
            self._offboard_answered = True
            if m.result == mavlink2.MAV_RESULT_ACCEPTED:
                self._mode_from(m, MODE_OFFBOARD, now)  # the only mode we ask for; heartbeats come at 1 Hz
        elif kind == "PARAM_VALUE" and m.param_id == "HF_MIS_ID":
            mid = param_int(m.param_value)
            if mid != self.mission_id and self.download is None:
                log.info("vehicle mission id %s -> %s: downloading", self.mission_id, mid)
                self.download = MissionDownload(target_system=self.cfg.sysid, retries=DOWNLOAD_RETRIES)
                self._pending_mission_id = mid
                for out in self.download.start(now):
                    self.send(out)
        elif kind.startswith("MISSION_") and self.download is not None:
            for out in self.download.handle(m, now):
                self.send(out)
            self._finish_download()
        elif (
            kind == "COMMAND_INT"
            and m.command == fc.HELIFORM_CMD
            and m.target_system == self.cfg.sysid
            and m.target_component == fc.AGENT_COMPONENT
        ):
            self._on_fleet_command(m)

    def _mode_from(self, m: mavlink2.MAVLink_message, mode: int, now: float) -> None:
        """Take the vehicle's ``mode`` from frame ``m`` (received at ``now``, monotonic s) unless it is an
        older frame than the one the held mode came from (:data:`MODE_REORDER_S`)."""
        seq = m.get_seq()
        recent = (now - self._mode_at) * self.clock.speed < MODE_REORDER_S
        if self._mode_seq is not None and recent and not seq_newer(seq, self._mode_seq):
            self.stats.stale_mode += 1
            return
        self._mode_seq, self._mode_at = seq, now
        self._set_vehicle_mode(mode)

    def _finish_download(self) -> None:
        d = self.download
        if d is None or not d.finished:
            return
        self.download = None
        if d.error:
            log.warning("mission download failed: %s", d.error)
            return
        self.mission_id = self._pending_mission_id
        if not d.items:
            self.controller = None
            self.status = "no mission on the vehicle"
            return
        try:
            plan = self.plan_source(d.items)
            ctl = FormationController(self.cfg.sysid, plan, feedforward_tau_s=FEEDFORWARD_TAU_S)
            if self.wind is not None:
                ctl.wind_mps = self.wind.wind_mps  # the estimate, updated in place as ODOMETRY comes
        except (ValueError, KeyError) as exc:
            log.error("mission %s unusable: %s", self.mission_id, exc)
            self.status = f"mission unusable: {exc}"
            return
        if self.controller is not None and self.controller.t0_ns is not None:
            ctl.start(self.controller.t0_ns)  # a new mission mid-flight keeps the fleet's clock
        self.controller = ctl
        self._load_kernels(ctl)
        self._direct_leaders = direct_leaders_of(plan, self.cfg.sysid)
        self._follow(ctl)
        # In flight, the status of the mesh neighbours is enough: the lead's anchor reaches every
        # follower through its ancestors, and a lead hears its followers' echo of it.
        self._status_neighbours = leaders_of(plan, self.cfg.sysid) | direct_followers_of(plan, self.cfg.sysid)
        self._status_flying = None  # choose the status subscriptions again
        self.status = "mission loaded"
        log.info("mission %s loaded: formations %s", self.mission_id, list(plan.formations))

    def _load_kernels(self, ctl: FormationController) -> None:
        """Call the law's and the own-state replay's compiled kernels once now, the mission loaded and the
        fleet not flying: their first call in a process costs 0.1-0.5 s of CPU (numba's start-up and cache
        load; more on a loaded machine). Left to the flight, they fell on the first step after the start
        and on the first replay after the OFFBOARD grant, where a loaded 16-helicopter fleet's agents
        stalled for 0.1-0.47 s while their vehicles held the last command (tests/test_agent_warm.py)."""
        try:
            step = ctl.warm_up()
        except ValueError as exc:  # a geometry the law cannot fly: the flight reports it, not this
            log.debug("kernel warm-up step failed: %s", exc)
            return
        u = step.u if step.u is not None else np.zeros(4)
        replayed_state(np.zeros(12), ODOMETRY_AGE_S, [(0.0, u)], 0.01, SETPOINT_LATENCY_S, lead_s=0.005)
        if self.wind is not None:
            warm = WindEstimator(self.wind.P, self.wind.tau_s)  # (its own arrays: the estimate untouched)
            warm.offer(np.zeros(12), 0.0, None)
            x = replayed_between(np.zeros(12), 0.01, [(0.0, u)], 0.01, SETPOINT_LATENCY_S, warm.wind_mps)
            warm.offer(np.zeros(12), 0.01, x)

    def _follow(self, ctl: FormationController) -> None:
        """Full-rate records of the direct leaders and of whoever the law flies on now (a leader-loss
        fallback's ancestor), the slow stream of the other ancestors."""
        self._flown_leaders = ctl.leaders
        full = self._direct_leaders | set(self._flown_leaders)
        self.link.follow(sorted(full), sorted(leaders_of(ctl.plan, self.cfg.sysid) - full))
        self.streams.following(self.link.rings, self.clock.local_ns())

    def _on_fleet_command(self, m: mavlink2.MAVLink_message) -> None:
        try:
            cmd = fc.from_msg(m)
        except fc.FleetCommandError as exc:
            log.warning("refused fleet command from %s: %s", m.get_srcSystem(), exc)
            self._ack(m, mavlink2.MAV_RESULT_DENIED, fc.REFUSED_INVALID)
            return
        refusal = self._refusal(cmd)
        if refusal is not None:
            result, reason = refusal
            self._ack(m, result, reason)
            now = time.monotonic()
            if now >= self._refusals_logged.get(reason, -math.inf):  # at most every REFUSAL_LOG_S per reason
                self._refusals_logged[reason] = now + REFUSAL_LOG_S
                detail = ""
                if reason == fc.REFUSED_CLOCK:
                    detail = f" ({self.clock.unsynced_reason()})"
                elif reason == fc.REFUSED_INSTANT:
                    detail = (
                        f" (at {(cmd.at_ns - self.clock.now_ns()) * 1e-9:+.0f} s on this agent's fleet clock)"
                    )
                log.info("refused a %s command: %s%s", fc.ACTIONS[cmd.action], fc.REFUSALS[reason], detail)
            return
        self._refusals_logged.clear()
        # A newer start replaces a pending one (the GCS's readiness hold gives way to the real instant; a
        # `heliform gcs start` sent again moves it).
        same = (
            (lambda c: c.action == fc.ACTION_START) if cmd.action == fc.ACTION_START else (lambda c: c == cmd)
        )
        self._pending = [c for c in self._pending if not same(c)] + [cmd]
        self._ack(m, mavlink2.MAV_RESULT_ACCEPTED)

    def _refusal(self, cmd: fc.FleetCommand) -> tuple[int, int] | None:
        """(MAV_RESULT, reason of :data:`~heliform_core.fleet_commands.REFUSALS`) if this agent cannot take
        ``cmd`` now, else None."""
        if self.controller is None:
            return mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, fc.REFUSED_NO_MISSION
        if cmd.action == fc.ACTION_FORMATION:
            if cmd.formation_index >= len(self.controller.plan.formations):
                return mavlink2.MAV_RESULT_DENIED, fc.REFUSED_NO_FORMATION
            if self.controller.t0_ns is None:
                return mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, fc.REFUSED_NOT_STARTED
        if cmd.action == fc.ACTION_START and not self.clock.ready:
            return mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, fc.REFUSED_CLOCK  # its instant is on that clock
        # An instant far off our (synced) clock is a sender at another --speed: taken, it would pend for
        # months, or land as a step (a formation change's transition long over; a start, a year into the
        # mission). Checked last: before the sync a host clock may be off by more than the window itself.
        if abs(cmd.at_ns - self.clock.now_ns()) * 1e-9 > fc.INSTANT_WINDOW_S:
            return mavlink2.MAV_RESULT_DENIED, fc.REFUSED_INSTANT
        return None

    def _ack(self, m: mavlink2.MAVLink_message, result: int, reason: int = 0) -> None:
        self.send(
            mavlink2.MAVLink_command_ack_message(
                m.command, result, 0, reason, m.get_srcSystem(), m.get_srcComponent()
            )
        )

    def _apply_pending(self, t_ns: int) -> None:
        ctl = self.controller
        if ctl is None or not self._pending:
            return
        due = [c for c in self._pending if c.at_ns <= t_ns]
        self._pending = [c for c in self._pending if c.at_ns > t_ns]
        for c in due:
            if c.action == fc.ACTION_START and ctl.t0_ns is None:
                late_s = (t_ns - c.at_ns) * 1e-9
                if late_s > LATE_START_S:
                    # Its copies were lost until after the instant: join the fleet flying since then with
                    # the rejoin blend, not with a jump to where the slot is by now.
                    formation = self._fleet_formation(c.at_ns, t_ns)
                    ctl.rejoin(c.at_ns, formation, t_ns)
                    self.rejoined = True
                    log.warning(
                        "start received %.1f s after its instant: joining in formation %s", late_s, formation
                    )
                else:
                    ctl.start(c.at_ns)
                self.clock.note("start", c.at_ns)
                self._offboard_requested = False
                self.phases.reset(skip_ticks=100)  # steady flight: the first ticks load compiled kernels
                self._freeze_at_tick = self.stats.ticks + FREEZE_AFTER_TICKS
                log.info("mission started at fleet time %d", c.at_ns)
            elif c.action == fc.ACTION_FORMATION:
                name = list(ctl.plan.formations)[c.formation_index]
                dur = c.duration_s if math.isfinite(c.duration_s) else 5.0
                ctl.switch(name, c.at_ns, dur)
                self.clock.note(name, c.at_ns)
                log.info("formation change to %s over %.1f s", name, dur)

    # --- the loop -------------------------------------------------------------------------------
    def _periodic(self, now: float) -> None:
        if now >= self._next_hb:
            self._next_hb = now + 1.0
            self.send(
                mavlink2.MAVLink_heartbeat_message(
                    mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                    mavlink2.MAV_AUTOPILOT_INVALID,
                    0,
                    0,
                    mavlink2.MAV_STATE_ACTIVE,
                    3,
                )
            )
        if now >= self._next_param:
            self._next_param = now + 1.0
            self.send(mavlink2.MAVLink_param_request_read_message(self.cfg.sysid, 1, b"HF_MIS_ID", -1))
        if self.download is not None:
            for out in self.download.poll(now):
                self.send(out)
            self._finish_download()
        link, clock, table = self.link, self.clock, self.table
        clock.poll(link, self.controller, self.send)
        if link.rings:
            # The followed leaders' full-rate streams, every sample in arrival order, read now (the
            # link's module doc): the table decodes, checks and counts each as it did from the inbox.
            now_ns = clock.local_ns()
            for lead, sub in link.rings.items():
                recv = sub.try_recv
                while (sample := recv()) is not None:
                    table.receive(sample.payload.to_bytes(), now_ns, expect_sysid=lead)
            if link.probes:  # their slow-stream copies, stamped on arrival: the transport latency
                streams = self.streams
                while link.probes:
                    payload, rx_ns = link.probes.popleft()
                    stamped = stamp_of(payload)
                    if stamped is not None:
                        sysid, stamp, put_lag = stamped
                        streams.probed(sysid, rx_ns)
                        stamp += clock.corrections.get(sysid, 0) + put_lag  # (when it was put)
                        self.stats.latency_s.append((clock.to_fleet(rx_ns) - stamp) * 1e-9)
                for lead in streams.due(now_ns, table.arrived_at_ns):
                    log.warning(
                        "leader %d: its full-rate records stopped while its slow copies still arrive; "
                        "subscribing again",
                        lead,
                    )
                    link.refresh(lead)
        while link.inbox:
            payload, rx_ns, key_sysid = link.inbox.popleft()
            rec = table.receive(payload, rx_ns, expect_sysid=key_sysid)
            if rec is not None:
                put_lag = stamped[2] if (stamped := stamp_of(payload)) is not None else 0
                stamp = rec.stamp_ns + clock.corrections.get(rec.sysid, 0) + put_lag
                self.stats.latency_s.append((clock.to_fleet(rx_ns) - stamp) * 1e-9)
        while self.link.status_inbox:
            key, raw = self.link.status_inbox.popleft()
            try:
                sysid = int(key.split("/")[2])
                doc = json.loads(raw)
            except (IndexError, ValueError):
                continue
            if sysid != self.cfg.sysid and isinstance(doc, dict):
                self.peer_status[sysid] = doc
        if self.controller is not None and self.controller.t0_ns is None:
            self._maybe_rejoin()  # (nothing to do for a flying agent: every tick, a call less)
        flying = self.controller is not None and self.controller.t0_ns is not None
        if flying is not self._status_flying:
            self._status_flying = flying
            self.link.watch_status(sorted(self._status_neighbours) if flying else None)
        if now >= self._next_status:
            self._next_status = now + 0.5
            self.link.publish_status(self.status_doc())

    def _maybe_rejoin(self) -> None:
        """A (re)started agent whose fleet is already flying adopts the fleet's start and formation; so
        does one whose pending start lies after the fleet's (it holds the ground station's readiness
        offer, the real instant's every copy lost)."""
        ctl = self.controller
        if ctl is None or ctl.t0_ns is not None:
            return
        if not self.clock.ready:  # the peers' start instant is on the fleet clock
            return
        flying = [d for d in self.peer_status.values() if d.get("started") and d.get("t0_ns")]
        if not flying or ctl.slot.scheme == "leader" and not any(d.get("path_offset") for d in flying):
            return
        doc = max(flying, key=lambda d: d.get("formation_since_ns") or 0)
        if doc.get("mission_id") != self.mission_id or doc.get("formation") not in ctl.plan.formations:
            return
        starts = [c.at_ns for c in self._pending if c.action == fc.ACTION_START]
        if starts and min(starts) <= int(doc["t0_ns"]):
            return  # its own start is the fleet's (or earlier): applied at its instant
        self._pending = [c for c in self._pending if c.action != fc.ACTION_START]
        ctl.rejoin(int(doc["t0_ns"]), str(doc["formation"]), self.clock.now_ns())
        offsets = [d["path_offset"] for d in flying if d.get("path_offset")]
        if ctl.slot.scheme == "leader" and offsets:
            ctl.set_path_offset(np.array(offsets[0], dtype=float))
        self.rejoined = True
        self._offboard_requested = False
        log.info("rejoined the fleet's mission (start %d, formation %s)", doc["t0_ns"], doc["formation"])

    def _fleet_formation(self, t0_ns: int, t_ns: int) -> str:
        """The formation a fleet started at ``t0_ns`` flies at ``t_ns``: as its flying members say, else
        as the mission's timeline has it by then."""
        ctl = self.controller
        assert ctl is not None
        flying = [
            d
            for d in self.peer_status.values()
            if d.get("started") and d.get("formation") in ctl.plan.formations
        ]
        if flying:
            return str(max(flying, key=lambda d: d.get("formation_since_ns") or 0)["formation"])
        t_s, name = (t_ns - t0_ns) * 1e-9, ctl.formation
        for e in ctl.plan.timeline:
            if e.t_s is not None and e.t_s <= t_s:
                name = e.formation
        return name

    def status_doc(self) -> dict[str, Any]:
        ctl = self.controller
        doc: dict[str, Any] = {
            "sysid": self.cfg.sysid,
            "status": self.status,
            "vehicle_mode": self.vehicle_mode,
            "mission_id": self.mission_id,
            "formation": ctl.formation if ctl else None,
            "started": bool(ctl and ctl.t0_ns is not None),
            "t0_ns": ctl.t0_ns if ctl else None,
            "rejoined": self.rejoined,
            "clock": self.clock.status(),
            # Late ticks over the last ~5 s: a starved agent (a busy host, hypervisor steal) shows in the
            # ground station's table before its formation breaks up.
            "late_pct": self.stats.recent_miss_pct(),
            # The wind the law's model flies in [m/s; {0}] (None: still air, estimate off).
            "wind_mps": [round(float(w), 2) for w in self.wind.wind_mps] if self.wind is not None else None,
        }
        if ctl is not None:
            doc["role"] = ctl.slot.scheme
            doc["leaders"] = list(ctl.leaders)
            doc["lost_leaders"] = list(ctl.lost)
            # The virtual-leader anchor, echoed by everyone so that a restarted lead can recover it.
            own = ctl.path_offset
            peers = [d.get("path_offset") for d in self.peer_status.values() if d.get("path_offset")]
            doc["path_offset"] = own.tolist() if own is not None else (peers[0] if peers else None)
            if self.last_error is not None:
                doc["error"] = dict(zip(output_names(ctl.slot), map(float, self.last_error), strict=True))
        return doc

    def _control(self, now: float) -> None:
        """One control step; ``now`` is the tick's monotonic wall reading [s]."""
        ctl = self.controller
        clock = self.clock
        t_ns = clock.now_ns()
        if self._pending:
            self._apply_pending(t_ns)
        sim_now = now * clock.speed  # clock.sim_s, inline
        if ctl is None or self.state is None or sim_now - self.state_at > STATE_MAX_AGE_S:
            return
        t0 = time.perf_counter()
        neighbours = clock.convert(self.table.newest) if clock.corrections else self.table.newest
        step = ctl.step(t_ns, self._predicted_state(sim_now), neighbours)
        self.stats.compute_s.append(time.perf_counter() - t0)
        if self._timed:
            self.phases.mark("law")
        self.status = step.status
        leaders = ctl.leaders
        if leaders != self._flown_leaders:  # a fallback began or ended, or the formation changed
            log.info(
                "flying on leader(s) %s at mission time %.2f s%s",
                ", ".join(map(str, leaders)) or "(virtual leader)",
                ctl.mission_time_s(t_ns),
                f" (around lost {', '.join(map(str, ctl.lost))})" if ctl.lost else "",
            )
            self._follow(ctl)
        if step.u is None or step.record is None:
            return
        for lead in leaders:
            rec = neighbours.get(lead)
            if rec is not None:
                self.stats.neighbour_age_s.append((t_ns - rec.stamp_ns) * 1e-9)
        self.last_error = step.error
        self._last_u = step.u
        t_mission = (t_ns - ctl.t0_ns) * 1e-9 if ctl.t0_ns is not None else math.nan  # ctl.mission_time_s
        if step.error is not None and t_mission >= self._next_series_s:
            self._next_series_s = math.floor(t_mission * 10.0 + 1.0) / 10.0
            self.series.append((round(t_mission, 3), *(float(v) for v in step.error)))
        self.send_frame(setpoint_frame(self.mav, step.u, t_ns // 1000, self.cfg.sysid))
        if self.vehicle_mode == MODE_OFFBOARD:
            self._sent.append((sim_now, step.u))
        rec = step.record
        if self.vehicle_mode != MODE_OFFBOARD:
            rec = record_for_followers(rec, self.vehicle_mode)
        link = self.link
        if link.slow_due:  # a transport-latency probe: it says how long after its stamp it left
            link.publish(encode(rec), clock.now_ns() - rec.stamp_ns)
        else:
            link.publish(encode(rec))
        self.stats.commands += 1
        if self.cfg.auto_offboard and self.stats.commands > 20:
            mode = self.vehicle_mode
            if mode == MODE_OFFBOARD:
                self._offboard_requested = True
            elif offboard_wanted(mode, self._offboard_requested) and offboard_ask_due(
                sim_now, self._offboard_asked_at, self._offboard_answered
            ):
                # Asked again until the vehicle reports the mode: on a lossy link one request may be lost.
                self._request_offboard()
                self._offboard_asked_at = sim_now
                self._offboard_answered = False

    def _set_vehicle_mode(self, mode: int) -> None:
        """The vehicle's mode. Outside OFFBOARD_FORMATION the vehicle flies on its own controller and
        ignores our setpoints, so none of them is replayed by the prediction: at the switch the law sees
        the helicopter as it is, not as commands that were never applied would have moved it."""
        if mode != MODE_OFFBOARD:
            self._sent.clear()
        if mode != self.vehicle_mode:
            log.info("vehicle mode %s -> %s", self.vehicle_mode, mode)
        self.vehicle_mode = mode

    def _predicted_state(self, now: float) -> np.ndarray:
        """Own state moved from its ODOMETRY's sampling to the instant our setpoint will be applied, with the
        setpoints sent meanwhile and the nominal model (a Smith predictor): the loop's delay compensated.
        ``now`` on the loop's simulated scale [s]."""
        assert self.state is not None
        ctl = self.controller
        return replayed_state(
            self.state,
            self.odometry.age_s(now),  # self._odometry_age_s, inline
            self._sent,
            now,
            SETPOINT_LATENCY_S,
            lead_s=hold_lead_s(1.0 / ctl.plan.rate_hz) if ctl is not None else 0.0,
            wind_mps=ctl.wind_mps if ctl is not None else _STILL_AIR,
        )

    def _odometry_age_s(self, now: float) -> float:
        """Age of the held ODOMETRY at ``now`` [s] from its own time stamps (``agent.predict.OdometryAge``:
        since it arrived, plus the quickest trip and the delay it met beyond that); no clock agreement."""
        return self.odometry.age_s(now)

    def _request_offboard(self) -> None:
        self.send(
            mavlink2.MAVLink_command_long_message(
                self.cfg.sysid,
                1,
                mavlink2.MAV_CMD_DO_SET_MODE,
                0,
                float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                float(MODE_OFFBOARD),
                0,
                0,
                0,
                0,
                0,
            )
        )

    def _aligned(self, mono: float, period: float) -> float:
        """The first monotonic instant [s] after ``mono`` on this agent's slot of the fleet-clock tick grid.

        Every agent ticks on multiples of the control period ``period`` [simulated s] of the fleet clock, a
        lead at the grid and each follower 3 ms of wall time per mesh level later (the leader's compute and
        transport take wall time, whatever the speed), so a leader's record is fresh when its follower
        uses it.
        """
        speed = self.clock.speed
        depth = self.controller.depth if self.controller is not None else 0
        phase = (3e-3 * speed * depth) % period
        fleet_s = self.clock.now_ns() * 1e-9 + (mono - time.monotonic()) * speed  # fleet time at mono
        k = math.ceil((fleet_s - phase) / period)
        return mono + (k * period + phase - fleet_s) / speed

    def run(self, duration_s: float | None = None) -> None:
        """Tick until stopped, or for ``duration_s`` simulated seconds."""
        speed = self.clock.speed
        rate = self.controller.plan.rate_hz if self.controller else 100.0
        period = 1.0 / rate  # control period [simulated s]
        wall_period = period / speed
        start = time.monotonic()
        self.stats.started_wall = start
        next_tick = self._aligned(start, period)
        try:
            while self.running:
                now = time.monotonic()
                if duration_s is not None and (now - start) * speed > duration_s:
                    break
                if now >= next_tick:
                    late = now - next_tick
                    stats = self.stats
                    stats.ticks += 1
                    stats.lateness_s.append(late)
                    flying = self._status_flying is True  # (as of the previous tick)
                    stats.flight_ticks += flying
                    if late > wall_period:
                        stats.misses += 1
                        stats.flight_misses += flying
                        next_tick = now  # do not try to catch up missed ticks
                    # Marks only on the timed ticks (one in ten): a call less each otherwise.
                    timed = self._timed = self.phases.begin()
                    self._read(now)
                    if timed:
                        self.phases.mark("read")
                    self._periodic(now)
                    if timed:
                        self.phases.mark("periodic")
                    self._control(now)
                    if self._timed:  # (a mission start resets the phase clock mid-tick)
                        self.phases.mark("send")
                    if self.controller is not None and self.controller.plan.rate_hz != rate:
                        rate = self.controller.plan.rate_hz
                        period = 1.0 / rate
                        wall_period = period / speed
                    next_tick += wall_period
                    if self.stats.ticks == self._freeze_at_tick:
                        # What the process holds once flying (numba's and LLVM's objects of the loaded
                        # kernels, their garbage too) leaves the collector's generations: a collection
                        # then walks only what the ticks allocate, and never frees LLVM modules in flight.
                        gc.freeze()
                    if self.controller is not None and self.stats.ticks % 100 == 0:
                        next_tick = self._aligned(next_tick - wall_period / 2, period)
                # One wake-up per tick: the socket is drained at the tick (waking on every datagram
                # costs more CPU than it buys on a VM, and the law only runs at the ticks anyway).
                time.sleep(max(0.0, min(next_tick - time.monotonic(), wall_period)))
        finally:
            self.close(rate)

    def close(self, rate_hz: float = 100.0) -> None:
        if self.cfg.stats_file is not None:
            doc = self.stats.summary(rate_hz)
            doc.update(self.status_doc())
            doc["pid"] = os.getpid()
            doc["dropped_neighbour_records"] = dict(self.table.dropped)
            doc["neighbour_records"] = {str(k): v for k, v in sorted(self.table.accepted_from.items())}
            doc["neighbour_restarts"] = {str(k): v for k, v in sorted(self.table.restarts.items())}
            doc["resubscriptions"] = self.streams.refreshes
            doc["stale_odometry"] = self.odometry.refused  # not newer than the held one: not used
            doc["tick_cpu_us"] = self.phases.summary()
            if self.controller is not None:
                names = ("t", *output_names(self.controller.slot))
                doc["series"] = {n: [row[i] for row in self.series] for i, n in enumerate(names)}
            self.cfg.stats_file.parent.mkdir(parents=True, exist_ok=True)
            self.cfg.stats_file.write_text(jsondoc.dumps(doc, indent=1))  # nothing measured: null
        try:
            self.link.close()
        finally:
            self.sock.close()
