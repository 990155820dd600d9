"""The agent's own state moved from its ODOMETRY sample to the instant its command takes effect (pure).

The ODOMETRY an agent holds at a control tick describes the helicopter some time ago, and the setpoint it
computes acts some time later; the law sees the state it should see only if the loop's delay is
predicted away. :func:`predicted_state` integrates the nominal model with the last command over that
horizon.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from heliform_core.model import rk4_step
from heliform_core.params import NOMINAL

#: Typical time from our setpoint to its use by the vehicle (it wakes every 5 ms) [s].
SETPOINT_LATENCY_S = 0.0025
#: Never predict further than this [s]: an older state is not controlled on.
MAX_HORIZON_S = 0.1
_P_NOMINAL = NOMINAL.packed()
_ZERO_WIND = np.zeros(3)


@dataclass(frozen=True)
class PredictOptions:
    use_sample_age: bool = False
    """Predict from the ODOMETRY's sampling instant (its age known, e.g. from TIMESYNC) instead of from its
    arrival (the transport delay then goes uncompensated)."""
    setpoint_latency_s: float = SETPOINT_LATENCY_S
    """Expected time from the command's computation to its application by the vehicle [s]."""


def predicted_state(
    state: np.ndarray,
    last_u: np.ndarray | None,
    since_arrival_s: float,
    sample_age_s: float,
    opts: PredictOptions = PredictOptions(),
) -> np.ndarray:
    """``state`` (12,) moved over the loop's delay with ``last_u`` and the nominal model.

    ``since_arrival_s``: time since the ODOMETRY arrived [s]; ``sample_age_s``: time since the vehicle
    sampled it [s] (used only with ``opts.use_sample_age``; NaN or inf when unknown falls back to arrival).
    """
    age = sample_age_s if opts.use_sample_age and np.isfinite(sample_age_s) else since_arrival_s
    horizon = min(age + opts.setpoint_latency_s, MAX_HORIZON_S)
    if last_u is None or horizon <= 0.0:
        return state
    return np.asarray(rk4_step(state, last_u, horizon, _P_NOMINAL, _ZERO_WIND))


def replayed_state(
    state: np.ndarray,
    sample_age_s: float,
    sent: Sequence[tuple[float, np.ndarray]],
    now_s: float,
    latency_s: float,
    max_step_s: float = 0.01,
) -> np.ndarray:
    """``state`` (12,), sampled ``sample_age_s`` ago, moved to ``now_s + latency_s`` with the commands the
    vehicle applied meanwhile: each ``(t_sent_s, u)`` of ``sent`` (oldest first, same clock as ``now_s``)
    from ``t_sent_s + latency_s`` on. A Smith predictor: the law acts on the state its command will meet.
    """
    t = now_s - sample_age_s
    t_end = min(now_s + latency_s, t + MAX_HORIZON_S)
    if not sent or t_end <= t:
        return state
    x = np.asarray(state, dtype=float)
    # The command in force at t: the newest sent at or before t - latency (else the oldest known).
    k = 0
    while k + 1 < len(sent) and sent[k + 1][0] + latency_s <= t:
        k += 1
    while t < t_end - 1e-9:
        t_next = sent[k + 1][0] + latency_s if k + 1 < len(sent) else t_end
        t_next = min(max(t_next, t), t_end)
        while t < t_next - 1e-9:
            h = min(max_step_s, t_next - t)
            x = np.asarray(rk4_step(x, sent[k][1], h, _P_NOMINAL, _ZERO_WIND))
            t += h
        if k + 1 < len(sent):
            k += 1
        t = t_next
    return x
