"""Physics and built-in stabilising controller of one helicopter (pure: simulated time only).

The plant is :func:`heliform_core.model.rk4_step` at a fixed step with the plant parameters (mass
scale and drag applied); the built-in controller (takeoff, hold, failsafe hold, land) is the tracker
sliding-mode law of paper Eq. (74) with :data:`heliform_core.smc.PRESET_100HZ` gains, run at every
physics step on the *nominal* parameters and zero wind, so it never knows the plant's mass scale,
drag or wind. Inputs are saturated to :data:`heliform_core.params.DEFAULT_LIMITS` before they are
applied. The wind is sampled once per :meth:`Simulator.advance_to` batch.

Ground: a flat plane at ``z = 0`` [m; NED] for the centre of mass; on contact with downward motion the
vehicle rests level (see :mod:`vehicle_sim.kernels`). A non-finite or tumbled state (|roll| or
|pitch| > 80 deg) is a crash: the vehicle is put back on the ground where it was, motors off.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from heliform_core.model import control_point
from heliform_core.params import ActuatorLimits, HelicopterParams
from heliform_core.smc import ANGLE_MASK, PRESET_100HZ

from .config import WindProfile
from .kernels import SOURCE_BUILTIN, SOURCE_EXTERNAL, SOURCE_OFF, advance

log = logging.getLogger(__name__)

GROUND_Z_M = 0.0
CRASH_ANGLE_RAD = math.radians(80.0)


class Source(IntEnum):
    """Where the applied input comes from."""

    OFF = SOURCE_OFF
    EXTERNAL = SOURCE_EXTERNAL
    BUILTIN = SOURCE_BUILTIN


@dataclass(frozen=True)
class Reference:
    """A constant-velocity reference for the control point, optionally stopping at a height.

    Position at time t is ``p0_m + v_mps * (t - t0_s)`` [m; NED]; if ``z_stop_m`` is finite the vertical
    motion stops there (a climb or descent to a given height).
    """

    p0_m: tuple[float, float, float]
    v_mps: tuple[float, float, float]
    t0_s: float
    yaw_rad: float
    z_stop_m: float = math.nan

    def packed(self) -> np.ndarray:
        return np.array([*self.p0_m, *self.v_mps, self.t0_s, self.z_stop_m, self.yaw_rad], dtype=np.float64)


class Simulator:
    """One helicopter: state, applied input and the built-in controller, advanced in whole steps.

    Parameters
    ----------
    plant, controller:
        True parameters of the simulated helicopter and the nominal ones the built-in controller uses.
    limits:
        Actuator saturation.
    wind:
        Wind profile over simulated time.
    physics_hz:
        Fixed step rate [Hz].
    x0:
        Initial state (12,).
    """

    def __init__(
        self,
        plant: HelicopterParams,
        controller: HelicopterParams,
        limits: ActuatorLimits,
        wind: WindProfile,
        physics_hz: float,
        x0: np.ndarray,
    ) -> None:
        self.plant = plant
        self.controller = controller
        self.limits = limits
        self.wind_profile = wind
        self.physics_hz = float(physics_hz)
        self.h_s = 1.0 / self.physics_hz
        self.steps = 0
        self.x = np.array(x0, dtype=np.float64).copy()
        self.u = np.zeros(4)
        self.u_ext = np.zeros(4)
        self.source = Source.OFF
        self.ref = Reference((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
        self._ref_packed = self.ref.packed()
        self._P_plant = plant.packed()
        self._P_ctrl = controller.packed()
        self._lo = limits.lower()
        self._hi = limits.upper()
        self._gains = PRESET_100HZ["leader"].packed()
        self._mask = ANGLE_MASK["leader"].copy()
        self._wind = np.zeros(3)
        self.landed = bool(self.x[2] >= GROUND_Z_M - 1e-9)
        if self.landed:
            self.x[2] = GROUND_Z_M
        self.crashes = 0
        self.controller_faults = 0

    # --- time -------------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """Simulated time [s]."""
        return self.steps * self.h_s

    # --- inputs -----------------------------------------------------------------------------------
    def set_off(self) -> None:
        """Motors off (disarmed): zero input."""
        self.source = Source.OFF

    def set_external(self, u_si: np.ndarray) -> None:
        """Apply ``u_si`` = [T N, M_phi N m, M_theta N m, T_T N] (saturated) until changed."""
        self.u_ext[:] = u_si
        self.source = Source.EXTERNAL

    def set_builtin(self, ref: Reference) -> None:
        """Let the built-in controller track ``ref``."""
        self.ref = ref
        self._ref_packed = ref.packed()
        self.source = Source.BUILTIN

    def control_point(self) -> tuple[np.ndarray, np.ndarray]:
        """Control-point position [m; NED] and velocity [m/s; NED] with the nominal offset d."""
        p, v = control_point(self.x, self._P_ctrl)
        return np.asarray(p), np.asarray(v)

    def hold_reference(self, velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> Reference:
        """Hold (or cruise at ``velocity_mps`` from) the current control point, current yaw."""
        p, _v = self.control_point()
        return Reference((float(p[0]), float(p[1]), float(p[2])), velocity_mps, self.t_s, float(self.x[8]))

    def vertical_reference(self, z_stop_m: float, speed_mps: float) -> Reference:
        """Climb or descend from the current control point at ``speed_mps`` to ``z_stop_m`` (NaN: forever)."""
        p, _v = self.control_point()
        if math.isnan(z_stop_m):
            vz = speed_mps
        else:
            vz = math.copysign(abs(speed_mps), z_stop_m - float(p[2]))
        return Reference(
            (float(p[0]), float(p[1]), float(p[2])), (0.0, 0.0, vz), self.t_s, float(self.x[8]), z_stop_m
        )

    def wind_now(self) -> tuple[float, float, float]:
        return self.wind_profile.at(self.t_s)

    # --- stepping ---------------------------------------------------------------------------------
    def advance_to(self, t_target_s: float) -> int:
        """Run whole physics steps up to ``t_target_s`` [s]; returns the number of steps run."""
        n = int(math.floor(t_target_s * self.physics_hz + 1e-9)) - self.steps
        if n <= 0:
            return 0
        return self.step(n)

    def step(self, n: int) -> int:
        """Run ``n`` physics steps."""
        if self.source == Source.OFF and self.landed:
            self.u[:] = 0.0
            self.steps += n
            return n
        w = self.wind_profile.at(self.t_s)
        self._wind[0], self._wind[1], self._wind[2] = w
        x_before = self.x.copy()
        try:
            landed = advance(
                self.x, self.u, self.u_ext, n, self.h_s, self.t_s, self._P_plant, self._P_ctrl, self._wind,
                self._lo, self._hi, int(self.source), self._ref_packed, self._gains, self._mask, GROUND_Z_M,
            )
        except (ValueError, ZeroDivisionError) as exc:  # singular input matrix: hold the last input
            self.controller_faults += 1
            log.error("built-in controller fault: %s", exc)
            self.x[:] = x_before
            landed = 0
        self.steps += n
        self.landed = bool(landed)
        if not np.all(np.isfinite(self.x)) or abs(self.x[6]) > CRASH_ANGLE_RAD or abs(self.x[7]) > CRASH_ANGLE_RAD:
            self._crash(x_before)
        return n

    def _crash(self, x_before: np.ndarray) -> None:
        self.crashes += 1
        ref = x_before if np.all(np.isfinite(x_before)) else np.zeros(12)
        log.error("vehicle crashed (state %s): reset to the ground, motors off", np.array2string(self.x))
        self.x[:] = 0.0
        self.x[0:2] = ref[0:2]
        self.x[8] = ref[8]
        self.x[2] = GROUND_Z_M
        self.u[:] = 0.0
        self.landed = True
        self.source = Source.OFF
