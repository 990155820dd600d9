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
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from heliform_core.model import control_point
from heliform_core.params import ActuatorLimits, HelicopterParams
from heliform_core.smc import ANGLE_MASK, PRESET_100HZ

from . import kernels as K
from .config import WindProfile
from .kernels import CRASHED, LANDED, SOURCE_BUILTIN, SOURCE_EXTERNAL, SOURCE_OFF, advance

log = logging.getLogger(__name__)

GROUND_Z_M = 0.0
#: Four float64 written into numpy memory in one call (numpy's own assignment costs far more here).
PACK_4D = struct.Struct("=4d")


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
        self.physics_hz = float(physics_hz)
        self.h_s = 1.0 / self.physics_hz
        self.steps = 0
        self.t_s = 0.0
        """Simulated time [s] (``steps * h_s``; an attribute, read several times per wake-up)."""
        self.x = np.array(x0, dtype=np.float64).copy()
        self.u = np.zeros(4)
        self.u_ext = np.zeros(4)
        self.source = Source.OFF
        self._source = int(Source.OFF)  # what the kernel gets (an IntEnum would be a new numba signature)
        self.ref = Reference((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
        ctx = np.zeros(K.CTX_SIZE)
        ctx[K.CTX_P_PLANT : K.CTX_P_PLANT + K.N_P] = plant.packed()
        ctx[K.CTX_P_CTRL : K.CTX_P_CTRL + K.N_P] = controller.packed()
        ctx[K.CTX_LO : K.CTX_LO + 4] = limits.lower()
        ctx[K.CTX_HI : K.CTX_HI + 4] = limits.upper()
        ctx[K.CTX_GAINS : K.CTX_GAINS + 12] = PRESET_100HZ["leader"].packed().ravel()
        ctx[K.CTX_MASK : K.CTX_MASK + 4] = ANGLE_MASK["leader"]
        ctx[K.CTX_GROUND_Z] = GROUND_Z_M
        ctx[K.CTX_SWITCH_STEP] = -1.0
        self._ctx = ctx
        self._pending_step = -1  # absolute physics step at which the pending external input applies
        self._P_ctrl = controller.packed()
        self.wind_profile = wind
        self.landed = bool(self.x[2] >= GROUND_Z_M - 1e-9)
        if self.landed:
            self.x[2] = GROUND_Z_M
        self.crashes = 0
        self.controller_faults = 0

    # --- inputs -----------------------------------------------------------------------------------
    def set_off(self) -> None:
        """Motors off (disarmed): zero input."""
        self._cancel_pending()
        self.source, self._source = Source.OFF, SOURCE_OFF

    def set_external(self, u_si: Sequence[float] | np.ndarray, from_s: float | None = None) -> None:
        """Apply ``u_si`` = [T N, M_phi N m, M_theta N m, T_T N] (saturated) until changed.

        ``from_s``: the simulated time [s] it takes effect, at the last physics step boundary at or
        before it; None or a time already simulated: now. With the external input already applied, a
        later time is kept pending and takes effect inside the next :meth:`step` batch that reaches it.
        """
        if from_s is not None and self._source == SOURCE_EXTERNAL:
            step = int(math.floor(from_s * self.physics_hz + 1e-9))
            if step > self.steps:
                if self._pending_step >= 0:  # two within one wake-up: the first applies until this one
                    self.advance_to(from_s)
                PACK_4D.pack_into(self._ctx.data, K.CTX_U_NEXT * 8, *u_si)
                self._pending_step = step
                return
        self._cancel_pending()
        PACK_4D.pack_into(self.u_ext.data, 0, *u_si)
        self.source, self._source = Source.EXTERNAL, SOURCE_EXTERNAL

    @property
    def wind_profile(self) -> WindProfile:
        return self._wind_profile

    @wind_profile.setter
    def wind_profile(self, wind: WindProfile) -> None:
        """The wind from now on (a new knot time 0 too: ``HF_WIND_T0``). A changing one of up to
        :data:`~vehicle_sim.kernels.MAX_WIND_KNOTS` knots is packed for the physics kernel, which moves it
        on itself (windy wake-ups stay on the fast path); one of more knots is set from Python each batch."""
        self._wind_profile = wind
        ctx = self._ctx
        ctx[K.CTX_WIND : K.CTX_WIND + 3] = wind.at(self.t_s)
        packed = not wind.constant and len(wind.knots) <= K.MAX_WIND_KNOTS
        ctx[K.CTX_WIND_PROFILE] = 1.0 if packed else 0.0
        ctx[K.CTX_WIND_BASE : K.CTX_WIND_BASE + 3] = wind.base_mps
        ctx[K.CTX_WIND_RAMP : K.CTX_WIND_RAMP + 3] = wind.ramp_mps_per_s
        ctx[K.CTX_WIND_RAMP_START] = wind.ramp_start_s
        ctx[K.CTX_WIND_RAMP_STOP] = wind.ramp_stop_s
        ctx[K.CTX_WIND_KNOTS_T0] = wind.knots_t0_s
        knots = wind.knots if packed else ()
        ctx[K.CTX_WIND_NKNOTS] = len(knots)
        for i, k in enumerate(knots):
            ctx[K.CTX_WIND_KNOTS + 4 * i : K.CTX_WIND_KNOTS + 4 * i + 4] = k
        self._wind_steady = wind.constant or packed

    @property
    def external_steady(self) -> bool:
        """The external input applies, none is pending and the kernel moves the wind on by itself (constant,
        or packed): the state in which :func:`vehicle_sim.kernels.offboard_wake` may stand in for
        :meth:`set_external` and :meth:`step`."""
        return self._source == SOURCE_EXTERNAL and self._pending_step < 0 and self._wind_steady

    def _cancel_pending(self) -> None:
        if self._pending_step >= 0:
            self._pending_step = -1
            self._ctx[K.CTX_SWITCH_STEP] = -1.0

    def set_builtin(self, ref: Reference) -> None:
        """Let the built-in controller track ``ref``."""
        self._cancel_pending()
        self.ref = ref
        self._ctx[K.CTX_REF : K.CTX_REF + K.REF_SIZE] = ref.packed()
        self.source, self._source = Source.BUILTIN, SOURCE_BUILTIN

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
    def warm_up(self) -> None:
        """Compile (or load from the numba cache) the physics kernel without changing the state."""
        ctx = self._ctx.copy()
        ctx[K.CTX_REF : K.CTX_REF + K.REF_SIZE] = self.hold_reference().packed()
        advance(
            self.x.copy(), self.u.copy(), self.u_ext.copy(), ctx, 1, self.h_s, self.t_s, int(Source.BUILTIN)
        )

    def advance_to(self, t_target_s: float) -> int:
        """Run whole physics steps up to ``t_target_s`` [s]; returns the number of steps run."""
        n = int(math.floor(t_target_s * self.physics_hz + 1e-9)) - self.steps
        if n <= 0:
            return 0
        return self.step(n)

    def step(self, n: int) -> int:
        """Run ``n`` physics steps."""
        if self._source == SOURCE_OFF and self.landed:
            self.u[:] = 0.0
            self.steps += n
            self.t_s = self.steps * self.h_s
            return n
        if not self._wind_steady:  # (a packed profile the kernel moves on itself, at every step)
            self._ctx[K.CTX_WIND : K.CTX_WIND + 3] = self._wind_profile.at(self.t_s)
        pending = self._pending_step >= 0
        if pending:
            self._ctx[K.CTX_SWITCH_STEP] = float(self._pending_step - self.steps)
        try:
            status = advance(self.x, self.u, self.u_ext, self._ctx, n, self.h_s, self.t_s, self._source)
        except (ValueError, ZeroDivisionError) as exc:  # singular input matrix: keep the state, count it
            self.controller_faults += 1
            log.error("built-in controller fault: %s", exc)
            status = LANDED if self.landed else K.AIRBORNE
        self.steps += n
        self.t_s = self.steps * self.h_s
        if pending and self._pending_step < self.steps:  # it took effect inside this batch
            self._cancel_pending()
        if status == CRASHED:
            self._crash()
        else:
            self.landed = status == LANDED
        return n

    def _crash(self) -> None:
        self.crashes += 1
        log.error("vehicle crashed (state %s): reset to the ground, motors off", np.array2string(self.x))
        x, y, yaw = self.x[0], self.x[1], self.x[8]
        self.x[:] = 0.0
        self.x[0], self.x[1], self.x[8] = x, y, yaw
        self.x[2] = GROUND_Z_M
        self.u[:] = 0.0
        self.landed = True
        self._cancel_pending()
        self.source, self._source = Source.OFF, SOURCE_OFF
