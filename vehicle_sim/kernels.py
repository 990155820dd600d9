"""The one numba kernel the vehicle runs per wake-up: a batch of RK4 steps with ground contact.

Calling ``rk4_step`` once per physics step from Python costs more in call overhead than in
arithmetic; this kernel runs a whole batch (e.g. 4 steps at 1 kHz for a 250 Hz wake-up) in one call,
including the built-in stabilising controller (paper Eq. 74 on the tracker outputs, every step) and a
flat ground at ``z = ground_z`` [m; NED] that the centre of mass cannot go below.
"""

from __future__ import annotations

import math

import numpy as np

from heliform_core.io import tracker_io
from heliform_core.jit import njit
from heliform_core.model import rk4_step, saturate
from heliform_core.smc import smc_law

#: Input sources of :func:`advance`.
SOURCE_OFF, SOURCE_EXTERNAL, SOURCE_BUILTIN = 0, 1, 2

#: Layout of the packed built-in reference (9,): control-point position at t_ref [m; NED] (0:3),
#: velocity [m/s; NED] (3:6), t_ref [s] (6), z at which the vertical ramp stops (NaN: never) (7), yaw (8).
REF_SIZE = 9


@njit
def reference_at(ref: np.ndarray, t: float) -> np.ndarray:
    """(3, 4) tracker reference [y_d; y_dot_d; y_ddot_d] of a constant-velocity ramp at time t."""
    out = np.zeros((3, 4))
    tau = t - ref[6]
    for i in range(3):
        out[0, i] = ref[i] + ref[3 + i] * tau
        out[1, i] = ref[3 + i]
    z_stop = ref[7]
    vz = ref[5]
    if not math.isnan(z_stop) and vz != 0.0:
        tau_stop = (z_stop - ref[2]) / vz
        if tau >= tau_stop:
            out[0, 2] = z_stop
            out[1, 2] = 0.0
    out[0, 3] = ref[8]
    return out


@njit
def advance(
    x: np.ndarray,
    u: np.ndarray,
    u_ext: np.ndarray,
    n_steps: int,
    h: float,
    t0: float,
    P_plant: np.ndarray,
    P_ctrl: np.ndarray,
    wind: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    source: int,
    ref: np.ndarray,
    gains: np.ndarray,
    mask: np.ndarray,
    ground_z: float,
) -> int:
    """Advance ``x`` (12,) in place by ``n_steps`` RK4 steps of ``h`` [s] starting at time ``t0``.

    ``u`` (4,) receives the input actually applied (after saturation). ``source`` selects it: motors
    off (zero), ``u_ext`` saturated, or the built-in controller tracking ``ref``. Returns 1 if the
    vehicle rests on the ground after the last step, else 0.
    """
    zero_wind = np.zeros(3)
    landed = 0
    for k in range(n_steps):
        if source == SOURCE_OFF:
            for i in range(4):
                u[i] = 0.0
        elif source == SOURCE_EXTERNAL:
            us = saturate(u_ext, lo, hi)
            for i in range(4):
                u[i] = us[i]
        else:
            r = reference_at(ref, t0 + k * h)
            y, yd, f, b = tracker_io(x, P_ctrl, zero_wind)
            uc, _s, _e = smc_law(y, yd, f, b, r, gains, mask)
            us = saturate(uc, lo, hi)
            for i in range(4):
                u[i] = us[i]
        xn = rk4_step(x, u, h, P_plant, wind)
        for i in range(12):
            x[i] = xn[i]
        if x[2] >= ground_z and x[5] >= 0.0:
            # Resting on the ground: level, no motion, yaw kept.
            x[2] = ground_z
            x[3] = 0.0
            x[4] = 0.0
            x[5] = 0.0
            x[6] = 0.0
            x[7] = 0.0
            x[9] = 0.0
            x[10] = 0.0
            x[11] = 0.0
            landed = 1
        else:
            landed = 0
    return landed
