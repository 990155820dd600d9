"""Mode and arming state machine, setpoint stream and failsafe (pure: simulated time passed in).

Actuator setpoints (SET_ACTUATOR_CONTROL_TARGET, group_mlx 0) carry ``controls[0:4]`` =
``[T / 30 N, M_phi / 5 N m, M_theta / 5 N m, T_T / 5 N]``, i.e. u divided by
:meth:`heliform_core.params.ActuatorLimits.full_scale`; ``controls[4:8]`` are ignored. A setpoint with a
non-finite or out-of-range (|c| > 1) entry among the first four is dropped and counted, never applied.
Negative thrust is clipped to 0 by the saturation.

Setpoints are recorded in any mode but applied only in OFFBOARD_FORMATION, entered by DO_SET_MODE
custom mode 2 while armed, airborne and while a stream flows (a valid setpoint within the last
HF_SP_TIMEOUT seconds of simulated time). When the stream stops for longer than HF_SP_TIMEOUT the vehicle
goes to FAILSAFE_HOLD (HF_FS_ACTION = 0: the built-in controller holds the control point where it is,
zero velocity, current yaw) or LAND (HF_FS_ACTION = 1), with a STATUSTEXT (WARNING). Leaving the
failsafe takes a new DO_SET_MODE(2) once setpoints flow again.

All methods return ``MAV_RESULT`` codes; :meth:`FlightManager.update` returns (severity, text) events.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from .modes import Mode
from .sim import PACK_4D, Reference, Simulator

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
DENIED = mavlink2.MAV_RESULT_DENIED
TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED

#: MAV_CMD_COMPONENT_ARM_DISARM param2 that forces a disarm in flight (PX4/ArduPilot convention).
FORCE_DISARM_MAGIC = 21196.0
#: How long the vehicle must rest on the ground in LAND before it disarms [s].
LANDED_DISARM_DELAY_S = 0.5
#: Takeoff is complete within this distance [m] and vertical speed [m/s] of the target.
TAKEOFF_TOLERANCE_M = 0.15
TAKEOFF_SPEED_TOLERANCE_MPS = 0.2

Event = tuple[int, str]


class FlightManager:
    """Owns the mode; drives the simulator's input source accordingly.

    Parameters
    ----------
    sim:
        The simulator it commands.
    full_scale:
        Full-scale values (4,) of the setpoint normalisation.
    settings:
        Callable-free mapping of the live settings read on every use: ``sp_timeout_s``,
        ``fs_action``, ``takeoff_alt_m``, ``takeoff_speed_mps``, ``land_speed_mps``.
    """

    def __init__(self, sim: Simulator, full_scale: np.ndarray, settings: dict[str, float]) -> None:
        self.sim = sim
        self.full_scale = np.asarray(full_scale, dtype=np.float64)
        self._fs = tuple(float(v) for v in self.full_scale)  # plain floats: numpy scalars are slow here
        self.settings = settings
        self.mode = Mode.STANDBY
        self.last_setpoint_s: float | None = None
        self.last_setpoint_u = np.zeros(4)
        self.setpoints_accepted = 0
        self.setpoints_dropped = 0
        self._landed_since: float | None = None
        self._flown = False
        self._crashes_seen = sim.crashes
        self._takeoff_target_z = math.nan

    # --- helpers ----------------------------------------------------------------------------------
    @property
    def armed(self) -> bool:
        return self.mode.armed

    @property
    def airborne(self) -> bool:
        return not self.sim.landed

    def stream_flowing(self, now_s: float) -> bool:
        """A valid setpoint arrived within the last HF_SP_TIMEOUT seconds."""
        return (
            self.last_setpoint_s is not None and now_s - self.last_setpoint_s <= self.settings["sp_timeout_s"]
        )

    def start_in_flight(self, velocity_mps: tuple[float, float, float]) -> None:
        """Boot airborne: armed, HOLD cruising at ``velocity_mps`` from the current control point."""
        self.mode = Mode.ARMED_IDLE
        self._flown = True
        self.sim.set_builtin(self.sim.hold_reference(velocity_mps))

    def _hold_here(self) -> None:
        self.sim.set_builtin(self.sim.hold_reference())

    # --- commands ---------------------------------------------------------------------------------
    def arm(self) -> int:
        if self.armed:
            return ACCEPTED
        if not self.sim.landed:
            return DENIED
        self.mode = Mode.ARMED_IDLE
        self._flown = False
        self.sim.set_off()  # rotor idle: no thrust until a takeoff or setpoints
        return ACCEPTED

    def disarm(self, force: bool = False) -> int:
        if not self.armed:
            return ACCEPTED
        if self.airborne and not force:
            return DENIED
        self.mode = Mode.LANDED if (self._flown and not self.airborne) else Mode.STANDBY
        self.sim.set_off()
        return ACCEPTED

    def takeoff(self, altitude_above_home_m: float | None) -> int:
        """Climb to a hover with the centre of mass ``altitude_above_home_m`` [m] above home (ground)."""
        if not self.armed:
            return DENIED
        if self.mode not in (Mode.ARMED_IDLE, Mode.TAKEOFF):
            return TEMPORARILY_REJECTED
        alt = self.settings["takeoff_alt_m"] if altitude_above_home_m is None else altitude_above_home_m
        if not (math.isfinite(alt) and 0.5 <= alt <= 500.0):
            return DENIED
        z_target = -alt - self.sim.controller.d_m  # control point above the CoM
        self._takeoff_target_z = z_target
        self.sim.set_builtin(self.sim.vertical_reference(z_target, self.settings["takeoff_speed_mps"]))
        self.mode = Mode.TAKEOFF
        self._flown = True
        return ACCEPTED

    def land(self) -> int:
        if not self.armed:
            return DENIED
        if self.mode == Mode.LAND:
            return ACCEPTED
        if not self.airborne:
            return self.disarm()
        self.sim.set_builtin(self.sim.vertical_reference(math.nan, self.settings["land_speed_mps"]))
        self.mode = Mode.LAND
        self._landed_since = None
        return ACCEPTED

    def set_mode(self, custom_mode: int, now_s: float) -> int:
        """DO_SET_MODE with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: switch to ``custom_mode``."""
        try:
            target = Mode(custom_mode)
        except ValueError:
            return DENIED
        if target == self.mode:
            return ACCEPTED
        if target == Mode.ARMED_IDLE:
            if not self.armed:
                return DENIED
            if self.airborne:
                self._hold_here()
            else:
                self.sim.set_off()
            self.mode = Mode.ARMED_IDLE
            return ACCEPTED
        if target == Mode.OFFBOARD_FORMATION:
            if not self.armed or not self.airborne:
                return DENIED
            if not self.stream_flowing(now_s):
                return TEMPORARILY_REJECTED
            self.mode = Mode.OFFBOARD_FORMATION
            self.sim.set_external(self.last_setpoint_u)
            return ACCEPTED
        if target == Mode.TAKEOFF:
            return self.takeoff(None)
        if target == Mode.LAND:
            return self.land()
        return DENIED  # STANDBY/LANDED: disarm instead; FAILSAFE_HOLD: entered only by the failsafe

    def setpoint(self, group_mlx: int, controls: Sequence[float], now_s: float) -> bool:
        """A SET_ACTUATOR_CONTROL_TARGET that arrived at simulated time ``now_s`` (applied from then on,
        see :meth:`Simulator.set_external`); returns whether it was valid (and recorded)."""
        if group_mlx != 0 or len(controls) < 4:
            self.setpoints_dropped += 1
            return False
        c0, c1, c2, c3 = controls[0], controls[1], controls[2], controls[3]
        if not (-1.0 <= c0 <= 1.0 and -1.0 <= c1 <= 1.0 and -1.0 <= c2 <= 1.0 and -1.0 <= c3 <= 1.0):
            self.setpoints_dropped += 1  # out of range or NaN
            return False
        fs = self._fs
        u = (c0 * fs[0], c1 * fs[1], c2 * fs[2], c3 * fs[3])
        PACK_4D.pack_into(self.last_setpoint_u.data, 0, *u)
        self.last_setpoint_s = now_s
        self.setpoints_accepted += 1
        if self.mode == Mode.OFFBOARD_FORMATION:
            self.sim.set_external(u, now_s)
        return True

    # --- time -------------------------------------------------------------------------------------
    def update(self, now_s: float) -> list[Event]:
        """Mode transitions that depend on time and state; call after each physics batch."""
        events: list[Event] = []
        if self.sim.crashes != self._crashes_seen:
            self._crashes_seen = self.sim.crashes
            self.mode = Mode.STANDBY
            events.append((mavlink2.MAV_SEVERITY_CRITICAL, "Crash: vehicle reset to the ground, disarmed"))
            return events
        if self.mode == Mode.OFFBOARD_FORMATION and not self.stream_flowing(now_s):
            timeout = self.settings["sp_timeout_s"]
            if int(self.settings["fs_action"]) == 1:
                self.land()
                events.append(
                    (mavlink2.MAV_SEVERITY_WARNING, f"Setpoints lost >{timeout:.2f}s: failsafe LAND")
                )
            else:
                self._hold_here()
                self.mode = Mode.FAILSAFE_HOLD
                events.append(
                    (mavlink2.MAV_SEVERITY_WARNING, f"Setpoints lost >{timeout:.2f}s: FAILSAFE_HOLD")
                )
        elif self.mode == Mode.TAKEOFF:
            p, v = self.sim.control_point()
            if (
                abs(p[2] - self._takeoff_target_z) < TAKEOFF_TOLERANCE_M
                and abs(v[2]) < TAKEOFF_SPEED_TOLERANCE_MPS
            ):
                ref = self.sim.ref
                self.sim.set_builtin(
                    Reference(
                        (ref.p0_m[0], ref.p0_m[1], self._takeoff_target_z),
                        (0.0, 0.0, 0.0),
                        now_s,
                        ref.yaw_rad,
                    )
                )
                self.mode = Mode.ARMED_IDLE
                events.append((mavlink2.MAV_SEVERITY_INFO, "Takeoff complete: holding"))
        elif self.mode == Mode.LAND:
            if self.sim.landed:
                if self._landed_since is None:
                    self._landed_since = now_s
                elif now_s - self._landed_since >= LANDED_DISARM_DELAY_S:
                    self.mode = Mode.LANDED
                    self.sim.set_off()
                    events.append((mavlink2.MAV_SEVERITY_INFO, "Landed: disarmed"))
            else:
                self._landed_since = None
        elif self.mode in (Mode.ARMED_IDLE, Mode.FAILSAFE_HOLD) and self.sim.landed and self.sim.source != 0:
            # Pushed onto the ground while holding in the air: rest there with the rotor idle.
            self.sim.set_off()
            self.mode = Mode.ARMED_IDLE
        return events
