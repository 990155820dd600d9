"""The vehicle's MAVLink autopilot (pure): messages in -> messages out, time passed in.

:class:`VehicleCore` ties together the simulator, the mode machine, parameters, the mission server,
routing and the telemetry streams. It knows links only by index and role (``"gcs"``/``"onboard"``) and
peers only as opaque hashable addresses; the runner owns the sockets and the clock. Two clocks are
passed in: the wall clock (heartbeat, housekeeping streams, mission-protocol retries) and the simulated
time the physics should reach (state streams, setpoint timeout); see :mod:`vehicle_sim.telemetry`.

Commands (COMMAND_LONG and COMMAND_INT alike; each gets a COMMAND_ACK to the sender):

* MAV_CMD_COMPONENT_ARM_DISARM: arm on the ground from STANDBY/LANDED (else DENIED in the air);
  disarm on the ground, or in flight with param2 = 21196 (force: motors off).
* MAV_CMD_NAV_TAKEOFF: param7 = target altitude [m] *above home* in COMMAND_LONG (what MAVSDK sends,
  ArduPilot's reading); in COMMAND_INT the frame decides (MAV_FRAME_GLOBAL/_INT: AMSL, else above
  home). NaN or 0 -> HF_TKO_ALT. Armed on the ground or in HOLD, else DENIED/TEMPORARILY_REJECTED.
* MAV_CMD_NAV_LAND: descend at HF_LAND_SPEED, disarm on touchdown (mode LANDED).
* MAV_CMD_DO_SET_MODE: param1 must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED; param2 = custom mode
  (:mod:`vehicle_sim.modes`).
* MAV_CMD_REQUEST_MESSAGE (param1 = id), MAV_CMD_SET_MESSAGE_INTERVAL (param1 = id, param2 = interval
  [us], 0 default, -1 off; per link; HEARTBEAT too, whose mode changes are told at once wherever it
  is on), MAV_CMD_GET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
  MAV_CMD_REQUEST_PROTOCOL_VERSION (deprecated; the same PROTOCOL_VERSION as REQUEST_MESSAGE of id 300).
* Anything else: MAV_RESULT_UNSUPPORTED. A message id the vehicle cannot send: DENIED.

:meth:`VehicleCore.fast_tick` does the ordinary OFFBOARD_FORMATION wake-up (one setpoint in, physics,
ODOMETRY out) in one compiled call, exactly as :meth:`VehicleCore.handle` and :meth:`VehicleCore.tick`
would; it refuses, changing nothing, whatever it does not cover, and those stay the reference.
"""

from __future__ import annotations

import heapq
import logging
import math
from collections.abc import Hashable, Sequence
from dataclasses import replace
from typing import NamedTuple, TypeAlias

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from heliform_core.mavfast import ActuatorTarget, Payload
from heliform_core.mavjit import CRC_TABLE
from heliform_core.params import DEFAULT_LIMITS, NOMINAL, HelicopterParams
from heliform_core.trim import trim

from . import ftp
from . import kernels as K
from . import telemetry as tm
from .config import VehicleConfig
from .flight import FlightManager
from .mission_server import MissionServer
from .modes import Mode
from .params import ParamServer, vehicle_param_specs
from .router import Router
from .sim import Simulator

log = logging.getLogger(__name__)

COMP_ID = mavlink2.MAV_COMP_ID_AUTOPILOT1
ACK_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED

#: Messages MAV_CMD_REQUEST_MESSAGE can produce (besides the streams).
_REQUESTABLE_EXTRA = {
    mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    tm.PROTOCOL_VERSION.msg_id,
}

_MISSION_MSGS = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_REQUEST_LIST",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
        "MISSION_CLEAR_ALL",
        "MISSION_WRITE_PARTIAL_LIST",
        "MISSION_SET_CURRENT",
    }
)
_PARAM_MSGS = frozenset({"PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"})
#: Link-local protocols that are never forwarded.
_NO_FORWARD = frozenset({"TIMESYNC", "BAD_DATA"})
_ODOMETRY_ID = mavlink2.MAVLINK_MSG_ID_ODOMETRY
_HEARTBEAT_ID = mavlink2.MAVLINK_MSG_ID_HEARTBEAT

#: What :meth:`VehicleCore.fast_tick` returns besides a frame length: take the general path
#: (:meth:`VehicleCore.handle` for the datagram, then :meth:`VehicleCore.tick`).
FAST_REFUSED = K.WAKE_REFUSED
"""Nothing changed; the datagram (if any) is still to be handled."""
FAST_GENERAL = K.WAKE_GENERAL
"""The datagram was applied and physics ran; :meth:`VehicleCore.tick` does the rest (runs no steps)."""


#: What the vehicle sends: pymavlink messages and the hand-framed state streams.
Message: TypeAlias = mavlink2.MAVLink_message | Payload | tm.OdometryFrame


class Outgoing(NamedTuple):
    """Something to send: ``msg`` packed by the link, or ``raw`` bytes forwarded unchanged.

    ``msg`` is a pymavlink message, a :class:`heliform_core.mavfast.Payload` (the state streams, packed
    by hand) or a :class:`vehicle_sim.telemetry.OdometryFrame` (framed by a compiled kernel). ``peer``
    None means every peer of the link (streams); otherwise the peer that asked.
    (A NamedTuple, not a frozen dataclass: several are made per wake-up and it is 2-3x cheaper.)
    """

    link: int
    msg: Message | None = None
    peer: Hashable | None = None
    raw: bytes | None = None


#: ``_new_tuple(Outgoing, (link, msg, peer, raw))`` is what ``Outgoing(...)`` does, without the Python
#: frame of the NamedTuple's generated ``__new__`` (the streams make one or more per wake-up).
_new_tuple = tuple.__new__


def initial_state(cfg: VehicleConfig) -> np.ndarray:
    """The 12-state at boot: trimmed flight at init_vel if airborne, else at rest on the ground."""
    x = np.zeros(12)
    if cfg.airborne_start:
        plant = plant_params(cfg)
        x, _u = trim(plant, velocity_mps=cfg.init_vel, yaw_rad=cfg.init_yaw, wind_mps=cfg.wind.at(0.0))
    else:
        x[8] = cfg.init_yaw
        if any(v != 0.0 for v in cfg.init_vel):
            log.warning("init_vel ignored: the vehicle starts on the ground")
    x[0:3] = cfg.init_pos
    if not cfg.airborne_start:
        x[2] = 0.0
    return x


def plant_params(cfg: VehicleConfig) -> HelicopterParams:
    """The simulated helicopter: nominal, mass-scaled, optional drag area."""
    p = NOMINAL.scaled(cfg.mass_scale)
    if cfg.drag_area is not None:
        p = replace(p, drag_area_m2=cfg.drag_area)
    return p


class VehicleCore:
    """One vehicle's autopilot. ``link_roles[i]`` is ``"gcs"`` or ``"onboard"`` for link index i."""

    def __init__(self, cfg: VehicleConfig, uid: int, link_roles: Sequence[str]) -> None:
        self.cfg = cfg
        self.uid = uid
        self.sysid = cfg.sysid
        self.link_roles = tuple(link_roles)
        self.sim = Simulator(
            plant_params(cfg), NOMINAL, DEFAULT_LIMITS, cfg.wind, cfg.physics_hz, initial_state(cfg)
        )
        self.settings = {
            "sp_timeout_s": cfg.sp_timeout,
            "fs_action": cfg.fs_action,
            "takeoff_alt_m": cfg.takeoff_alt,
            "takeoff_speed_mps": 1.0,
            "land_speed_mps": 0.5,
        }
        self.flight = FlightManager(self.sim, DEFAULT_LIMITS.full_scale(), self.settings)
        if cfg.airborne_start:
            self.flight.start_in_flight(cfg.init_vel)
        self.origin = tm.GeoOrigin(cfg.home_lat, cfg.home_lon, cfg.home_alt)
        self.start_offset_m = (0.0, 0.0, 0.0)
        """How far along ``init_vel`` the physics began, by ``init_epoch`` [m; NED]."""
        self.home_ned_m = (cfg.init_pos[0], cfg.init_pos[1], 0.0)
        self.mission = MissionServer(cfg.sysid, COMP_ID)
        self._mission_changes = self.mission.changes
        self.params = ParamServer(
            vehicle_param_specs(cfg.physics_hz),
            {
                "HF_SYSID": cfg.sysid,
                "HF_SP_TIMEOUT": cfg.sp_timeout,
                "HF_ODOM_HZ": cfg.odom_hz,
                "HF_FS_ACTION": cfg.fs_action,
                "HF_TKO_ALT": cfg.takeoff_alt,
                "HF_MASS_SCALE": cfg.mass_scale,
                "HF_SIM_SPEED": cfg.speed,
                "HF_PHYS_HZ": int(cfg.physics_hz),
                "HF_WIND_T0": cfg.wind.knots_t0_s,
            },
            on_change=self._param_changed,
        )
        self.router = Router(cfg.sysid, COMP_ID, len(self.link_roles))
        self.schedules = [tm.StreamSchedule(tm.DEFAULT_RATES_HZ[role]) for role in self.link_roles]
        for role, sched in zip(self.link_roles, self.schedules, strict=True):
            if role == "onboard":
                sched.set_default_rate(mavlink2.MAVLINK_MSG_ID_ODOMETRY, cfg.odom_hz)
        self._announced_mode: Mode | None = None
        """The mode the last HEARTBEAT told."""
        self.bad_frames = 0
        self.load_permille = 0
        self.unhandled = 0
        self._onboard = self.link_roles.index("onboard") if "onboard" in self.link_roles else -1
        self.fast_ok = False
        """Whether :meth:`fast_tick` may serve the next wake-up (see :meth:`_refresh_fast`)."""
        self._fast_until_sim_s = -math.inf
        self._fast_until_wall_s = -math.inf
        self._full_scale = np.array(self.flight._fs)
        self.fast_frame = tm.ODOMETRY_TEMPLATE.copy()
        """Where :meth:`fast_tick` frames ODOMETRY (uint8)."""

    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernels of a wake-up, changing no state."""
        self.sim.warm_up()
        sim = self.sim
        K.offboard_wake(
            np.zeros(64, np.uint8), 0, sim.x.copy(), sim.u.copy(), sim.u_ext.copy(), sim._ctx.copy(),
            np.zeros(4), self._full_scale, 0, sim.h_s, sim.steps, sim.physics_hz, 0.0, 0.0, 1.0, math.inf,
            tm.ODOMETRY_TEMPLATE, self.fast_frame.copy(), 0, self.sysid, COMP_ID, CRC_TABLE,
        )  # fmt: skip
        # ODOMETRY framed outside the fast path (any wake-up before OFFBOARD): the same kernel called from
        # Python, another compiled signature. Not warmed, a fresh checkout's sixteen vehicles compiled it
        # all at once when their agents connected, and stood still for 25 s.
        tm.odometry_frame_of(sim.t_s, sim.x).frame(0, self.sysid, COMP_ID)

    def begin_at(self, wall_s: float) -> None:
        """Physics begins at wall-clock ``wall_s`` [s since the Unix epoch]: with ``init_epoch``, an
        airborne start is moved along ``init_vel`` to where cruising since the epoch has taken it."""
        cfg = self.cfg
        if cfg.init_epoch is None or not cfg.airborne_start or wall_s <= cfg.init_epoch:
            return
        dt_s = (wall_s - cfg.init_epoch) * cfg.speed
        self.start_offset_m = tuple(v * dt_s for v in cfg.init_vel)  # type: ignore[assignment]
        for i in range(3):
            self.sim.x[i] = cfg.init_pos[i] + self.start_offset_m[i]
        self.flight.start_in_flight(cfg.init_vel)

    # --- parameters -------------------------------------------------------------------------------

    def _param_changed(self, name: str, value: float | int) -> None:
        key = {
            "HF_SP_TIMEOUT": "sp_timeout_s",
            "HF_FS_ACTION": "fs_action",
            "HF_TKO_ALT": "takeoff_alt_m",
            "HF_TKO_SPEED": "takeoff_speed_mps",
            "HF_LAND_SPEED": "land_speed_mps",
        }.get(name)
        if key is not None:
            self.settings[key] = float(value)
        if name == "HF_WIND_T0":
            self.sim.wind_profile = replace(self.sim.wind_profile, knots_t0_s=float(value))
        if name == "HF_ODOM_HZ":
            for role, sched in zip(self.link_roles, self.schedules, strict=True):
                if role == "onboard":
                    sched.set_default_rate(mavlink2.MAVLINK_MSG_ID_ODOMETRY, float(value))
        log.info("param %s = %s", name, value)

    # --- building messages ------------------------------------------------------------------------
    def build(self, msg_id: int) -> Message | None:
        """The current value of message ``msg_id``, or None if this vehicle cannot send it.

        The state streams come as :class:`~heliform_core.mavfast.Payload` (packed by hand, the same
        bytes as pymavlink's), ODOMETRY as :class:`~vehicle_sim.telemetry.OdometryFrame` (framed by a
        compiled kernel, the same bytes again), the rest as pymavlink messages.
        """
        t, x = self.sim.t_s, self.sim.x
        M = mavlink2
        if msg_id == M.MAVLINK_MSG_ID_ODOMETRY:
            return tm.odometry_frame_of(t, x)
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
            return tm.attitude_payload(t, x.tolist())
        if msg_id == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            return tm.attitude_quaternion_payload(t, x.tolist())
        if msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            return tm.local_position_ned_payload(t, x.tolist())
        if msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            return tm.global_position_int_payload(t, x.tolist(), self.origin)
        if msg_id == M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS:
            return tm.actuator_output_status(t, self.sim.u)
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            return tm.sys_status(self.load_permille, self.bad_frames, self.flight.setpoints_dropped)
        if msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return tm.extended_sys_state(self.flight.mode, self.sim.landed)
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            return tm.home_position(t, self.home_ned_m, self.origin)
        if msg_id == M.MAVLINK_MSG_ID_MISSION_CURRENT:
            return self.mission.mission_current()
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return tm.heartbeat(self.flight.mode)
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return tm.autopilot_version(self.uid)
        if msg_id == tm.PROTOCOL_VERSION.msg_id:
            return tm.protocol_version()
        return None

    def _to_all(self, msgs: Sequence[mavlink2.MAVLink_message]) -> list[Outgoing]:
        return [Outgoing(i, m) for m in msgs for i in range(len(self.link_roles))]

    # --- time -------------------------------------------------------------------------------------
    def tick(self, wall_s: float, sim_target_s: float) -> list[Outgoing]:
        """Advance physics to ``sim_target_s`` and emit whatever is due at wall time ``wall_s``."""
        sim = self.sim
        sim.advance_to(sim_target_s)
        out: list[Outgoing] = []
        events = self.flight.update(sim.t_s)
        for severity, text in events:
            log.log(
                logging.WARNING if severity <= mavlink2.MAV_SEVERITY_WARNING else logging.INFO, "%s", text
            )
            out += self._to_all(tm.statustext(severity, text))
        mission_out = self.mission.tick(wall_s)
        for (link, peer), msg in mission_out:
            out.append(Outgoing(link, msg, peer))
        if self.mission.changes != self._mission_changes:
            self._note_mission_change()
        mode = self.flight.mode
        changed = mode != self._announced_mode
        if changed:
            if self._announced_mode is not None:
                log.info("mode %s -> %s", self._announced_mode.name, mode.name)
            self._announced_mode = mode
        built: dict[int, Message | None] | None = None
        t_s = sim.t_s
        for link, sched in enumerate(self.schedules):
            due = sched.due(wall_s, t_s)
            if changed and _HEARTBEAT_ID not in due and sched.interval_s[_HEARTBEAT_ID] > 0:
                # A mode change is told at once, not at the next 1 Hz beat: a companion whose COMMAND_ACK
                # was lost would otherwise not know for up to a second that we apply its setpoints (or,
                # entering FAILSAFE_HOLD, that we stopped), and its prediction would replay the wrong
                # commands.
                due = [_HEARTBEAT_ID, *due]
            if not due:  # the usual wake-up: nothing streamed is due
                continue
            if built is None:
                built = {}
            for mid in due:
                if mid not in built:
                    built[mid] = self.build(mid)
                msg = built[mid]
                if msg is not None:
                    out.append(_new_tuple(Outgoing, (link, msg, None, None)))
        self._refresh_fast()
        return out

    # --- the ordinary wake-up in OFFBOARD_FORMATION -----------------------------------------------
    def _refresh_fast(self) -> None:
        """Decide whether the coming wake-ups may take :meth:`fast_tick` (:attr:`fast_ok`).

        Called at the end of every :meth:`tick`; :meth:`handle` stops the fast path until the next
        tick (a message may change the mode, a stream or a mission transfer). The fast path needs
        OFFBOARD_FORMATION with the external input steady (:attr:`Simulator.external_steady`), no
        mission transfer and ODOMETRY streamed on the onboard link. It sends ODOMETRY itself until
        anything else is due (another stream on any link, in simulated or wall time, or the heartbeat),
        and leaves that wake-up's messages to :meth:`tick`.
        """
        self.fast_ok = False
        ob = self._onboard
        fl = self.flight
        if (
            ob < 0
            or fl.mode != Mode.OFFBOARD_FORMATION
            or fl.last_setpoint_s is None
            or not self.sim.external_steady
            or not self.mission.idle
            or not self.schedules[ob].interval_s[_ODOMETRY_ID] > 0
        ):
            return
        sim_until, wall_until = math.inf, math.inf
        for link, sched in enumerate(self.schedules):
            for nxt, _order, mid in sched._sim_heap:
                if nxt < sim_until and not (link == ob and mid == _ODOMETRY_ID):
                    sim_until = nxt
            if sched._wall_heap and sched._wall_heap[0][0] < wall_until:
                wall_until = sched._wall_heap[0][0]
        self._fast_until_sim_s = sim_until
        self._fast_until_wall_s = wall_until
        self.fast_ok = True

    def fast_tick(
        self,
        rx: np.ndarray,
        nrx: int,
        sim_arrival_s: float | None,
        wall_s: float,
        sim_target_s: float,
        seq: int,
    ) -> int:
        """What :meth:`handle` of datagram ``rx[:nrx]`` and :meth:`tick` would do, in one compiled call
        (:func:`vehicle_sim.kernels.offboard_wake`), while :attr:`fast_ok` (the caller checks).

        ``rx[:nrx]`` (uint8; ``nrx`` 0: nothing received) is the only datagram of this wake-up, from a
        known peer of the onboard link; ``sim_arrival_s`` its arrival [s; simulated] (None: unknown).
        Returns the length of the ODOMETRY frame in :attr:`fast_frame` for the onboard link's stream
        targets, framed with sequence number ``seq`` (0: none due); :data:`FAST_REFUSED` if the
        datagram is not an ordinary setpoint (nothing changed: :meth:`handle` it, then :meth:`tick`);
        :data:`FAST_GENERAL` if the setpoint was applied and physics ran but something else is due
        (another stream, the heartbeat, the setpoint timeout, a crash): :meth:`tick` sends it all
        (it runs no physics steps then).
        """
        sim = self.sim
        steps = sim.steps
        n = math.floor(sim_target_s * sim.physics_hz + 1e-9) - steps
        if n < 0:
            n = 0
        t_end = (steps + n) * sim.h_s
        ob = self._onboard
        odom_heap = self.schedules[ob]._sim_heap
        # Anything else due: ODOMETRY stays in the schedule, for tick() to send in its order.
        others = t_end >= self._fast_until_sim_s or wall_s >= self._fast_until_wall_s
        t_arrival = sim.t_s
        if sim_arrival_s is not None and sim_arrival_s > t_arrival:
            t_arrival = sim_arrival_s
        fl = self.flight
        code, status, sender = K.offboard_wake(
            rx, nrx, sim.x, sim.u, sim.u_ext, sim._ctx, fl.last_setpoint_u, self._full_scale, n, sim.h_s,
            steps, sim.physics_hz, t_arrival, -math.inf if fl.last_setpoint_s is None else fl.last_setpoint_s,
            self.settings["sp_timeout_s"],
            math.inf if others else odom_heap[0][0], tm.ODOMETRY_TEMPLATE, self.fast_frame, seq, self.sysid,
            COMP_ID, CRC_TABLE,
        )  # fmt: skip
        if code == FAST_REFUSED:
            return code
        if n:
            sim.steps = steps + n
            sim.t_s = sim.steps * sim.h_s
        if sender >= 0:  # what handle() records of a setpoint (route_ids, FlightManager.setpoint)
            self.router._seen[(sender >> 8, sender & 0xFF)] = ob
            fl.last_setpoint_s = t_arrival
            fl.setpoints_accepted += 1
        if status == K.CRASHED:
            sim._crash()
        elif status >= 0:
            sim.landed = status == K.LANDED
        if others:
            return FAST_GENERAL
        if code > 0:  # ODOMETRY framed: rescheduled as StreamSchedule.due does (it is the heap's top)
            sched = self.schedules[ob]
            nxt, order, mid = odom_heap[0]
            iv = sched.interval_s[mid]
            nxt = t_end + iv if t_end - nxt > iv else nxt + iv
            sched._next[mid] = nxt
            heapq.heapreplace(odom_heap, (nxt, order, mid))
        return code

    @property
    def stream_changes(self) -> int:
        """Grows whenever a stream's interval changes (see :meth:`fastest_stream_s`)."""
        n = 0
        for s in self.schedules:
            n += s.changes
        return n

    def fastest_stream_s(self, speed: float) -> float:
        """Shortest wall-clock interval [s] between two frames of any enabled stream (inf: none)."""
        return min(min(s.fastest_s[tm.SIM] / speed, s.fastest_s[tm.WALL]) for s in self.schedules)

    def _note_mission_change(self) -> None:
        if self.mission.changes != self._mission_changes:
            self._mission_changes = self.mission.changes
            self.params.set_local("HF_MIS_ID", self.mission.mission_id)

    # --- input ------------------------------------------------------------------------------------
    def handle(
        self,
        link: int,
        peer: Hashable,
        msg: mavlink2.MAVLink_message | ActuatorTarget,
        wall_s: float,
        sim_s: float | None = None,
        reply_sim_s: float | None = None,
    ) -> list[Outgoing]:
        """Route and process one received message; returns what to send.

        ``msg`` is a pymavlink message or, for setpoints the link decoded by hand, an
        :class:`~heliform_core.mavfast.ActuatorTarget` (routed and applied exactly the same way).
        ``sim_s``: the simulated time it arrived [s], if known and not yet simulated; a setpoint takes
        effect then (else at the simulated time reached so far). ``reply_sim_s``: the simulated time the
        answers go out [s] (this wake-up's), if known: a TIMESYNC's ``tc1`` is midway between the two.
        """
        self.fast_ok = False  # until the next tick() decides again
        t_sim = self.sim.t_s
        if sim_s is not None and sim_s > t_sim:
            t_sim = sim_s
        if msg.__class__ is ActuatorTarget:  # the 100 Hz setpoint: routed and applied right here
            sp: ActuatorTarget = msg
            route = self.router.route_ids(
                sp.src_system, sp.src_component, sp.target_system, sp.target_component, link
            )
            if route.local:
                self.flight.setpoint(sp.group_mlx, sp.controls, t_sim)
            return [Outgoing(i, raw=sp.frame) for i in route.forward] if route.forward else []
        t = msg.get_type()  # type: ignore[union-attr]
        if t == "BAD_DATA":
            self.bad_frames += 1
            return []
        route = self.router.route(msg, link, peer)
        out: list[Outgoing] = []
        if route.forward and t not in _NO_FORWARD:
            raw = bytes(msg.get_msgbuf())  # type: ignore[union-attr]
            for i, peers in zip(route.forward, route.peers or (None,) * len(route.forward), strict=True):
                if peers is None:  # the link's usual targets
                    out.append(Outgoing(i, raw=raw))
                else:  # the peers its target was heard from on that link
                    out += [Outgoing(i, raw=raw, peer=p) for p in peers]
        if not route.local:
            return out
        try:
            out += self._dispatch(t, link, peer, msg, wall_s, t_sim, reply_sim_s)
        except Exception:  # a malformed but CRC-valid message must not take the vehicle down
            self.unhandled += 1
            log.exception("error handling %s from %s", t, peer)
        return out

    def _dispatch(
        self,
        t: str,
        link: int,
        peer: Hashable,
        msg: mavlink2.MAVLink_message,
        wall_s: float,
        t_sim: float,
        reply_sim_s: float | None = None,
    ) -> list[Outgoing]:
        if t == "SET_ACTUATOR_CONTROL_TARGET":
            self.flight.setpoint(msg.group_mlx, msg.controls, t_sim)
            return []
        if t in _MISSION_MSGS:
            outs = self.mission.handle(msg, (link, peer), wall_s)
            self._note_mission_change()
            return [Outgoing(lk, m, pr) for (lk, pr), m in outs]
        if t in _PARAM_MSGS:
            res = []
            for r in self.params.handle(msg):
                if r.broadcast:
                    res += self._to_all([r.msg])
                else:
                    res.append(Outgoing(link, r.msg, peer))
            return res
        if t == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            return self._command(msg, msg.command, params, link, peer, None)
        if t == "COMMAND_INT":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            return self._command(msg, msg.command, params, link, peer, msg.frame)
        if t == "FILE_TRANSFER_PROTOCOL":  # no file system: answered at once (vehicle_sim.ftp)
            return [Outgoing(link, ftp.reply(msg), peer)]
        if t == "TIMESYNC":
            if msg.tc1 == 0:
                # Our clock midway between the request's arrival and the answer's departure: the asker takes
                # tc1 for the middle of its round trip, and the request waits for our next wake-up (up to a
                # period), so a stamp at either end would be off by half that wait.
                tc1_s = t_sim if reply_sim_s is None else (t_sim + reply_sim_s) * 0.5
                return [Outgoing(link, mavlink2.MAVLink_timesync_message(int(tc1_s * 1e9), msg.ts1), peer)]
            return []
        return []

    # --- commands ---------------------------------------------------------------------------------
    def _command(
        self,
        msg: mavlink2.MAVLink_message,
        command: int,
        p: tuple[float, ...],
        link: int,
        peer: Hashable,
        frame: int | None,
    ) -> list[Outgoing]:
        extra: list[mavlink2.MAVLink_message] = []
        result = self._execute(command, p, frame, link, extra)
        ack = mavlink2.MAVLink_command_ack_message(
            command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()
        )
        if result != ACK_ACCEPTED:
            log.debug("command %d %s -> result %d", command, p, result)
        return [Outgoing(link, ack, peer)] + [Outgoing(link, m, peer) for m in extra]

    def _execute(
        self,
        command: int,
        p: tuple[float, ...],
        frame: int | None,
        link: int,
        extra: list[mavlink2.MAVLink_message],
    ) -> int:
        M = mavlink2
        fl = self.flight
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            if p[0] == 1.0:
                return fl.arm()
            if p[0] == 0.0:
                return fl.disarm(force=p[1] == 21196.0)
            return M.MAV_RESULT_DENIED
        if command == M.MAV_CMD_NAV_TAKEOFF:
            alt = p[6]
            if math.isnan(alt) or alt == 0.0:
                return fl.takeoff(None)
            if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
                alt -= self.origin.alt_m
            return fl.takeoff(alt)
        if command == M.MAV_CMD_NAV_LAND:
            return fl.land()
        if command == M.MAV_CMD_DO_SET_MODE:
            if not math.isfinite(p[0]) or not (int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return M.MAV_RESULT_DENIED
            if not math.isfinite(p[1]):
                return M.MAV_RESULT_DENIED
            return fl.set_mode(int(p[1]), self.sim.t_s)
        if command == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid not in tm.STREAM_CLOCK and mid not in _REQUESTABLE_EXTRA:
                return M.MAV_RESULT_DENIED
            m = self.build(mid)
            if m is None:
                return M.MAV_RESULT_DENIED
            extra.append(m)
            return ACK_ACCEPTED
        if command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            extra.append(tm.autopilot_version(self.uid))
            return ACK_ACCEPTED
        if command == M.MAV_CMD_REQUEST_PROTOCOL_VERSION:
            extra.append(tm.protocol_version())
            return ACK_ACCEPTED
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid not in tm.STREAM_CLOCK or not math.isfinite(p[1]) or (p[1] < 0 and p[1] != -1):
                return M.MAV_RESULT_DENIED  # (-1 off, 0 default, > 0 an interval: nothing else is defined)
            interval_us = p[1]
            if interval_us > 0:
                interval_us = max(interval_us, 1e6 / self.cfg.physics_hz)
            self.schedules[link].set_interval(
                mid, interval_us / 1e6 if interval_us > 0 else (0.0 if interval_us == 0 else -1.0)
            )
            return ACK_ACCEPTED
        if command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0]) if math.isfinite(p[0]) else -1
            if mid not in tm.STREAM_CLOCK:
                return M.MAV_RESULT_DENIED
            iv = self.schedules[link].interval_s[mid]
            extra.append(M.MAVLink_message_interval_message(mid, int(iv * 1e6) if iv > 0 else -1))
            return ACK_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    @property
    def mode(self) -> Mode:
        return self.flight.mode
