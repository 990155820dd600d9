"""The numba kernels the vehicle runs per wake-up: a batch of RK4 steps with ground contact, and ODOMETRY.

Calling ``rk4_step`` once per physics step from Python costs more in call overhead than in
arithmetic; this kernel runs a whole batch (e.g. 10 steps at 1 kHz for a 100 Hz wake-up) in one call,
including the built-in stabilising controller (paper Eq. 74 on the tracker outputs, every step), a
flat ground at ``z = ground_z`` [m; NED] that the centre of mass cannot go below, and a change of the
external input at a given step (a setpoint that arrived between two wake-ups takes effect there).
The integration is :func:`heliform_core.fastio.rk4_inplace` (the same RK4 as
:func:`heliform_core.model.rk4_step`, without its allocations). :func:`odometry_frame` turns the
state into the 100 Hz ODOMETRY frame in one compiled call (quaternion, body velocity, float32 payload,
header and CRC), byte-identical to pymavlink's. :func:`offboard_wake` is a whole ordinary wake-up in
OFFBOARD_FORMATION: it decodes and validates the received setpoint frame (or refuses it, changing
nothing), applies it from its arrival step, runs :func:`advance` and frames ODOMETRY.
"""

from __future__ import annotations

import math

import numpy as np

from heliform_core import attitude
from heliform_core.fastio import rk4_inplace
from heliform_core.io import tracker_io
from heliform_core.jit import njit
from heliform_core.mavfast import CRC_LEN, HEADER_LEN
from heliform_core.mavjit import checked_frame, finish_frame
from heliform_core.model import saturate
from heliform_core.smc import smc_law

# The telemetry's own formulas, compiled (not copied): the frame matches odometry_values bit for bit.
_ned_to_body = njit(attitude.ned_to_body)
_euler_to_quaternion = njit(attitude.euler_to_quaternion)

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


#: Layout of the packed context array of :func:`advance` (one float64 array keeps numba's per-call
#: argument dispatch cheap): plant and controller parameters, wind, saturation, reference, gains.
N_P = 15
CTX_P_PLANT = 0
CTX_P_CTRL = CTX_P_PLANT + N_P
CTX_WIND = CTX_P_CTRL + N_P
CTX_LO = CTX_WIND + 3
CTX_HI = CTX_LO + 4
CTX_REF = CTX_HI + 4
CTX_GAINS = CTX_REF + REF_SIZE
CTX_MASK = CTX_GAINS + 12
CTX_GROUND_Z = CTX_MASK + 4
#: A pending external input: from step ``ctx[CTX_SWITCH_STEP]`` of the batch on (< 0: none), ``u_ext``
#: becomes ``ctx[CTX_U_NEXT:CTX_U_NEXT + 4]`` (a setpoint that arrived between two wake-ups).
CTX_SWITCH_STEP = CTX_GROUND_Z + 1
CTX_U_NEXT = CTX_SWITCH_STEP + 1
#: A wind that changes (``ctx[CTX_WIND_PROFILE]`` 1.0; 0: ``ctx[CTX_WIND]`` is the wind): :func:`advance`
#: sets ``ctx[CTX_WIND]`` at each physics step from the :class:`vehicle_sim.config.WindProfile` packed
#: here (:func:`wind_at`), so that a windy flight's wake-ups need no Python to move the wind on: base (3),
#: ramp rate (3), ramp start and stop, knot time 0, the number of knots, then up to
#: :data:`MAX_WIND_KNOTS` knots ``(t_s, vx, vy, vz)``.
MAX_WIND_KNOTS = 16
CTX_WIND_PROFILE = CTX_U_NEXT + 4
CTX_WIND_BASE = CTX_WIND_PROFILE + 1
CTX_WIND_RAMP = CTX_WIND_BASE + 3
CTX_WIND_RAMP_START = CTX_WIND_RAMP + 3
CTX_WIND_RAMP_STOP = CTX_WIND_RAMP_START + 1
CTX_WIND_KNOTS_T0 = CTX_WIND_RAMP_STOP + 1
CTX_WIND_NKNOTS = CTX_WIND_KNOTS_T0 + 1
CTX_WIND_KNOTS = CTX_WIND_NKNOTS + 1
CTX_SIZE = CTX_WIND_KNOTS + 4 * MAX_WIND_KNOTS


@njit
def wind_at(ctx: np.ndarray, t_s: float) -> None:
    """``ctx[CTX_WIND:CTX_WIND + 3]`` = the packed profile's wind at simulated time ``t_s`` [s]: the
    arithmetic of :meth:`vehicle_sim.config.WindProfile.at`, in its order (the same floats)."""
    rs = ctx[CTX_WIND_RAMP_START]
    tau = min(max(t_s - rs, 0.0), ctx[CTX_WIND_RAMP_STOP] - rs)
    out0 = ctx[CTX_WIND_BASE] + ctx[CTX_WIND_RAMP] * tau
    out1 = ctx[CTX_WIND_BASE + 1] + ctx[CTX_WIND_RAMP + 1] * tau
    out2 = ctx[CTX_WIND_BASE + 2] + ctx[CTX_WIND_RAMP + 2] * tau
    nk = int(ctx[CTX_WIND_NKNOTS])
    if nk > 0:
        tk = t_s - ctx[CTX_WIND_KNOTS_T0]
        k0 = CTX_WIND_KNOTS
        kl = CTX_WIND_KNOTS + 4 * (nk - 1)
        if tk <= ctx[k0]:
            s0, s1, s2 = ctx[k0 + 1], ctx[k0 + 2], ctx[k0 + 3]
        elif tk >= ctx[kl]:
            s0, s1, s2 = ctx[kl + 1], ctx[kl + 2], ctx[kl + 3]
        else:
            j = 1
            while ctx[CTX_WIND_KNOTS + 4 * j] < tk:
                j += 1
            a = CTX_WIND_KNOTS + 4 * (j - 1)
            c = a + 4
            w = (tk - ctx[a]) / (ctx[c] - ctx[a]) if ctx[c] > ctx[a] else 1.0
            s0 = ctx[a + 1] + w * (ctx[c + 1] - ctx[a + 1])
            s1 = ctx[a + 2] + w * (ctx[c + 2] - ctx[a + 2])
            s2 = ctx[a + 3] + w * (ctx[c + 3] - ctx[a + 3])
        out0 = out0 + s0
        out1 = out1 + s1
        out2 = out2 + s2
    ctx[CTX_WIND] = out0
    ctx[CTX_WIND + 1] = out1
    ctx[CTX_WIND + 2] = out2


#: Return codes of :func:`advance`.
AIRBORNE, LANDED, CRASHED = 0, 1, 2
CRASH_ANGLE_RAD = math.radians(80.0)


@njit
def advance(
    x: np.ndarray,
    u: np.ndarray,
    u_ext: np.ndarray,
    ctx: np.ndarray,
    n_steps: int,
    h: float,
    t0: float,
    source: int,
) -> int:
    """Advance ``x`` (12,) in place by ``n_steps`` RK4 steps of ``h`` [s] starting at time ``t0``.

    ``u`` (4,) receives the input actually applied (after saturation). ``source`` selects it: motors
    off (zero), ``u_ext`` saturated, or the built-in controller tracking the reference in ``ctx``.
    If ``0 <= ctx[CTX_SWITCH_STEP] < n_steps``, ``u_ext`` takes the pending input before that step. The
    wind is ``ctx[CTX_WIND]``, or with a profile packed the profile's at each step's start (:func:`wind_at`).
    Returns :data:`LANDED` if the vehicle rests on the ground after the last step, :data:`AIRBORNE`
    otherwise, or :data:`CRASHED` (state restored to the start of the batch) if the state became
    non-finite or |roll| or |pitch| exceeded 80 degrees.
    """
    P_plant = ctx[CTX_P_PLANT : CTX_P_PLANT + N_P]
    P_ctrl = ctx[CTX_P_CTRL : CTX_P_CTRL + N_P]
    moving = ctx[CTX_WIND_PROFILE] > 0.5
    step0 = round(t0 / h)  # t0 is a whole number of steps: each step's time as the simulator counts it
    wind = (ctx[CTX_WIND], ctx[CTX_WIND + 1], ctx[CTX_WIND + 2])
    lo = ctx[CTX_LO : CTX_LO + 4]
    hi = ctx[CTX_HI : CTX_HI + 4]
    ref = ctx[CTX_REF : CTX_REF + REF_SIZE]
    gains = ctx[CTX_GAINS : CTX_GAINS + 12].copy().reshape((3, 4))
    mask = ctx[CTX_MASK : CTX_MASK + 4]
    ground_z = ctx[CTX_GROUND_Z]
    switch_step = ctx[CTX_SWITCH_STEP]
    x_start = x.copy()
    zero_wind = np.zeros(3)
    work = np.empty((5, 12))
    status = AIRBORNE
    for k in range(n_steps):
        if k == switch_step:
            for i in range(4):
                u_ext[i] = ctx[CTX_U_NEXT + i]
        if source == SOURCE_OFF:
            for i in range(4):
                u[i] = 0.0
        elif source == SOURCE_EXTERNAL:
            for i in range(4):  # saturate (NaN becomes lo), as heliform_core.model.saturate
                v = u_ext[i]
                if not (v >= lo[i]):
                    v = lo[i]
                elif v > hi[i]:
                    v = hi[i]
                u[i] = v
        else:
            r = reference_at(ref, t0 + k * h)
            y, yd, f, b = tracker_io(x, P_ctrl, zero_wind)
            uc, _s, _e = smc_law(y, yd, f, b, r, gains, mask)
            us = saturate(uc, lo, hi)
            for i in range(4):
                u[i] = us[i]
        if moving:  # a changing wind, moved on every step: where a wake-up splits its batches is moot
            wind_at(ctx, (step0 + k) * h)
            wind = (ctx[CTX_WIND], ctx[CTX_WIND + 1], ctx[CTX_WIND + 2])
        rk4_inplace(x, u, h, P_plant, wind, work)  # = model.rk4_step without allocations
        ok = abs(x[6]) <= CRASH_ANGLE_RAD and abs(x[7]) <= CRASH_ANGLE_RAD
        for i in range(12):
            if not math.isfinite(x[i]):
                ok = False
        if not ok:
            for i in range(12):
                x[i] = x_start[i]
            return CRASHED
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
            status = LANDED
        else:
            status = AIRBORNE
    return status


#: Payload bytes of ODOMETRY's varying head (time_usec, x, y, z, q[4], v_body[3], rates[3]).
ODOMETRY_HEAD_LEN = 8 + 13 * 4


@njit
def odometry_frame(
    x: np.ndarray,
    t_s: float,
    template: np.ndarray,
    out: np.ndarray,
    seq: int,
    sysid: int,
    compid: int,
    incompat_flags: int,
    msg_id: int,
    crc_extra: int,
    crc_table: np.ndarray,
) -> int:
    """The MAVLink 2 ODOMETRY frame of state ``x`` (12,) at ``t_s`` [s] into ``out``; returns its length.

    The same fields as :func:`vehicle_sim.telemetry.odometry_values` (body-frame velocity, quaternion
    [w, x, y, z]), rounded to float32 as ``struct.pack`` does. ``template`` (uint8) is a whole frame
    whose payload holds the constant tail (covariances, frame ids, estimator, quality); ``out`` the
    same size. Framing as :func:`heliform_core.mavjit.finish_frame`.
    """
    phi, theta, psi = x[6], x[7], x[8]
    vbx, vby, vbz = _ned_to_body(phi, theta, psi, x[3], x[4], x[5])
    qw, qx, qy, qz = _euler_to_quaternion(phi, theta, psi)
    head = np.empty(ODOMETRY_HEAD_LEN // 4, np.uint32)
    usec = np.int64(t_s * 1e6)  # int() truncation, as telemetry._us
    head[0] = np.uint32(usec & 0xFFFFFFFF)
    head[1] = np.uint32((usec >> 32) & 0xFFFFFFFF)
    f = head[2:].view(np.float32)
    vals = (x[0], x[1], x[2], qw, qx, qy, qz, vbx, vby, vbz, x[9], x[10], x[11])
    for i in range(13):
        f[i] = vals[i]
    n = template.shape[0]
    for i in range(n):
        out[i] = template[i]
    hb = head.view(np.uint8)
    for i in range(ODOMETRY_HEAD_LEN):
        out[HEADER_LEN + i] = hb[i]
    return finish_frame(
        out, n - HEADER_LEN - CRC_LEN, msg_id, crc_extra, seq, sysid, compid, incompat_flags, crc_table
    )


#: SET_ACTUATOR_CONTROL_TARGET's and ODOMETRY's wire constants for :func:`offboard_wake` (compile-time
#: constants in the kernel; pymavlink's, checked in tests/test_vehicle_fastpath.py).
SETPOINT_MSG_ID = 139
SETPOINT_CRC_EXTRA = 168
SETPOINT_PAYLOAD_LEN = 43  # time_usec (8), controls[8] (float32), group_mlx, target_system, target_component
ODOMETRY_MSG_ID = 331
ODOMETRY_CRC_EXTRA = 91
#: What :func:`offboard_wake` returns as its first value besides a frame length (>= 0).
WAKE_REFUSED = -1
"""The datagram is not an ordinary setpoint for us: nothing was changed, the general path takes it."""
WAKE_GENERAL = -2
"""Physics ran, but the rest of the wake-up needs the general path (a crash, or the setpoint stream lost)."""


@njit
def offboard_wake(
    rx: np.ndarray,
    nrx: int,
    x: np.ndarray,
    u: np.ndarray,
    u_ext: np.ndarray,
    ctx: np.ndarray,
    sp_u: np.ndarray,
    full_scale: np.ndarray,
    n_steps: int,
    h: float,
    steps: int,
    physics_hz: float,
    t_arrival: float,
    last_sp_s: float,
    sp_timeout_s: float,
    odom_next_s: float,
    template: np.ndarray,
    out: np.ndarray,
    seq: int,
    sysid: int,
    compid: int,
    crc_table: np.ndarray,
) -> tuple[int, int, int]:
    """An ordinary wake-up in OFFBOARD_FORMATION in one call: setpoint, physics, ODOMETRY.

    ``rx[:nrx]`` (uint8; ``nrx`` 0: nothing received) must be one unsigned MAVLink 2
    SET_ACTUATOR_CONTROL_TARGET frame with a good CRC, group 0, addressed to (``sysid``, ``compid``),
    not from ourselves, with controls 0-3 in [-1, 1]; anything else returns :data:`WAKE_REFUSED`
    before any state changed. A setpoint is scaled by ``full_scale`` (4,) into ``sp_u`` and applied
    from the physics step of its arrival ``t_arrival`` [s; simulated, not before ``steps * h``], as
    :meth:`vehicle_sim.sim.Simulator.set_external` does with the external input already applied
    (at once, at a step inside this batch, or from the next batch: ``u_ext`` is set after this one,
    where the general path keeps it pending until then, the same physics). Then :func:`advance` runs
    ``n_steps`` steps of ``h`` [s] from step ``steps`` with the external input. If the batch ends
    more than ``sp_timeout_s`` after the last setpoint (``last_sp_s``, or this one) or crashed, the
    first value is :data:`WAKE_GENERAL`; else the ODOMETRY frame (as :func:`odometry_frame`) is
    written to ``out`` if ``odom_next_s`` has come, and the first value is its length (0: not due).

    Returns (that value, the status of :func:`advance` or -1 if no step ran, the setpoint's sender
    ``src_system * 256 + src_component`` or -1 if none was applied).
    """
    sender = -1
    switch = -1
    if nrx > 0:
        plen = checked_frame(rx, nrx, SETPOINT_MSG_ID, SETPOINT_CRC_EXTRA, crc_table)
        if plen < 0:
            return WAKE_REFUSED, -1, -1
        pay = np.zeros(SETPOINT_PAYLOAD_LEN + 1, np.uint8)  # truncated payloads are zero-padded
        for i in range(min(plen, SETPOINT_PAYLOAD_LEN)):
            pay[i] = rx[HEADER_LEN + i]
        if pay[40] != 0 or pay[41] != sysid or pay[42] != compid:
            return WAKE_REFUSED, -1, -1
        if rx[5] == sysid and rx[6] == compid:
            return WAKE_REFUSED, -1, -1
        c = pay[8:40].view(np.float32)
        u_new = np.empty(4)
        for i in range(4):
            ci = float(c[i])
            if not (-1.0 <= ci <= 1.0):  # out of range or NaN: dropped and counted by the general path
                return WAKE_REFUSED, -1, -1
            u_new[i] = ci * full_scale[i]
        for i in range(4):
            sp_u[i] = u_new[i]
            ctx[CTX_U_NEXT + i] = u_new[i]
        last_sp_s = t_arrival
        sender = int(rx[5]) * 256 + int(rx[6])
        step = int(math.floor(t_arrival * physics_hz + 1e-9))
        switch = step - steps if step > steps else 0
        ctx[CTX_SWITCH_STEP] = float(switch)
    status = -1
    if n_steps > 0:
        status = advance(x, u, u_ext, ctx, n_steps, h, steps * h, SOURCE_EXTERNAL)
    if switch >= 0:
        if switch >= n_steps:  # arrived in the batch's last step: applies from the next batch
            for i in range(4):
                u_ext[i] = ctx[CTX_U_NEXT + i]
        ctx[CTX_SWITCH_STEP] = -1.0
    t_end = (steps + n_steps) * h
    if status == CRASHED or t_end - last_sp_s > sp_timeout_s:
        return WAKE_GENERAL, status, sender
    if not (odom_next_s <= t_end):
        return 0, status, sender
    n = odometry_frame(
        x, t_end, template, out, seq, sysid, compid, 0, ODOMETRY_MSG_ID, ODOMETRY_CRC_EXTRA, crc_table
    )
    return n, status, sender
