"""In-process simulation of a whole formation mesh (or many independent meshes at once, for sweeps).

One numba kernel runs the control loop: every control tick each helicopter, in topological order,
evaluates its input-output description against its leaders' latest neighbour-state vectors, applies
Eq. (74), saturates, and publishes its own neighbour state (from its *applied* input and the *nominal*
model, as an onboard agent would); then every plant is integrated ``substeps`` RK4 steps with the
inputs held. The leaders' records a follower sees can be delayed by whole ticks to study transport
delay.
"""

from __future__ import annotations

import math

import numpy as np

from .io import lalpha_io, lalpha_leader, ll_io, tracker_io
from .jit import njit
from .model import kinematics, rk4_step, saturate
from .smc import smc_law

SCHEME_LEADER = 0
SCHEME_LALPHA = 1
SCHEME_LL = 2
SCHEME_CODES = {"leader": SCHEME_LEADER, "l-alpha": SCHEME_LALPHA, "l-l": SCHEME_LL}


@njit
def smooth_blend(y0: float, y1: float, t: float, t0: float, dur: float) -> tuple[float, float, float]:
    """Quintic (minimum-jerk) blend from y0 at t0 to y1 at t0 + dur: value, rate, acceleration."""
    if dur <= 0.0:
        return (y1, 0.0, 0.0) if t >= t0 else (y0, 0.0, 0.0)
    s = (t - t0) / dur
    if s <= 0.0:
        return y0, 0.0, 0.0
    if s >= 1.0:
        return y1, 0.0, 0.0
    dy = y1 - y0
    p = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
    dp = 30.0 * s * s * (1.0 - s) * (1.0 - s) / dur
    ddp = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (dur * dur)
    return y0 + dy * p, dy * dp, dy * ddp


@njit
def follower_ref(
    t: float, i: int, tr_t0: np.ndarray, tr_dur: np.ndarray, tr_from: np.ndarray, tr_to: np.ndarray
) -> np.ndarray:
    """Desired [y; y_dot; y_ddot] (3, 4) of follower i at time t from its transition table."""
    ref = np.zeros((3, 4))
    m_act = 0
    for m in range(tr_t0.shape[1]):
        if t >= tr_t0[i, m]:
            m_act = m
    for j in range(4):
        v, dv, ddv = smooth_blend(
            tr_from[i, m_act, j], tr_to[i, m_act, j], t, tr_t0[i, m_act], tr_dur[i, m_act]
        )
        ref[0, j] = v
        ref[1, j] = dv
        ref[2, j] = ddv
    return ref


@njit
def simulate_kernel(
    X0: np.ndarray,
    U0: np.ndarray,
    Ptrue: np.ndarray,
    Pnom: np.ndarray,
    scheme: np.ndarray,
    leaders: np.ndarray,
    order: np.ndarray,
    gains: np.ndarray,
    amask: np.ndarray,
    vl_ref: np.ndarray,
    lead_offset: np.ndarray,
    tr_t0: np.ndarray,
    tr_dur: np.ndarray,
    tr_from: np.ndarray,
    tr_to: np.ndarray,
    wind: np.ndarray,
    wind_gain: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    dt: float,
    substeps: int,
    log_every: int,
    delay_ticks: int,
    pairs: np.ndarray,
    lalpha_frame: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run ``vl_ref.shape[0]`` control ticks. See :func:`run` for the meaning of the arrays;
    ``lalpha_frame`` is the frame of every l-alpha follower's outputs (:data:`heliform_core.io.LALPHA_BODY`
    or ``LALPHA_HEADING``).

    Returns ``(X_log, U_log, Y_log, E_log, sat_ticks, max_thrust_after_1s, min_sep)``.
    """
    n = X0.shape[0]
    n_ticks = vl_ref.shape[0]
    n_log = (n_ticks + log_every - 1) // log_every + 1
    X = X0.copy()
    X_log = np.zeros((n_log, n, 12))
    U_log = np.zeros((n_log, n, 4))
    Y_log = np.zeros((n_log, n, 4))
    E_log = np.zeros((n_log, n, 4))
    sat_ticks = np.zeros(n, dtype=np.int64)
    max_thrust = np.zeros(n)
    min_sep = np.full(pairs.shape[0], np.inf)
    zero3 = np.zeros(3)
    depth = delay_ticks + 1
    hist = np.zeros((depth, n, 18))
    for i in range(n):
        rec = kinematics(X[i], U0[i], Pnom, zero3)
        for k in range(depth):
            hist[k, i] = rec
    U = U0.copy()
    h = dt / substeps
    li = 0
    for k in range(n_ticks + 1):
        t = k * dt
        cur = k % depth
        old = (k + 1) % depth  # the slot written delay_ticks ticks ago
        for oi in range(n):
            i = order[oi]
            sc = scheme[i]
            if sc == SCHEME_LEADER:
                kk = min(k, n_ticks - 1)
                ref = vl_ref[kk].copy()
                for j in range(4):
                    ref[0, j] += lead_offset[i, j]
                y, yd, f, b = tracker_io(X[i], Pnom, zero3)
            else:
                ref = follower_ref(t, i, tr_t0, tr_dur, tr_from, tr_to)
                src = cur if delay_ticks == 0 else old
                if sc == SCHEME_LALPHA:
                    lead = lalpha_leader(hist[src, leaders[i, 0]], lalpha_frame)
                    y, yd, f, b = lalpha_io(X[i], lead, Pnom, zero3)
                else:
                    y, yd, f, b = ll_io(X[i], hist[src, leaders[i, 0]], hist[src, leaders[i, 1]], Pnom, zero3)
            u, _s, e = smc_law(y, yd, f, b, ref, gains[i], amask[i])
            ua = saturate(u, lo, hi)
            for j in range(4):
                if ua[j] != u[j]:
                    sat_ticks[i] += 1
                    break
            if t >= 1.0 and ua[0] > max_thrust[i]:
                max_thrust[i] = ua[0]
            U[i] = ua
            hist[cur, i] = kinematics(X[i], ua, Pnom, zero3)
            if k % log_every == 0:
                X_log[li, i] = X[i]
                U_log[li, i] = ua
                Y_log[li, i] = y
                E_log[li, i] = e
        if k % log_every == 0:
            li += 1
        for pi in range(pairs.shape[0]):
            a = pairs[pi, 0]
            c = pairs[pi, 1]
            dx = X[a, 0] - X[c, 0]
            dy = X[a, 1] - X[c, 1]
            dz = X[a, 2] - X[c, 2]
            dd = math.sqrt(dx * dx + dy * dy + dz * dz)
            if dd < min_sep[pi]:
                min_sep[pi] = dd
        if k == n_ticks:
            break
        kk = k
        for i in range(n):
            w = wind[kk] * wind_gain[i]
            xi = X[i]
            for _ in range(substeps):
                xi = rk4_step(xi, U[i], h, Ptrue[i], w)
            X[i] = xi
    return X_log[:li], U_log[:li], Y_log[:li], E_log[:li], sat_ticks, max_thrust, min_sep
