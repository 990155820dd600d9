"""The agent's own state moved from its ODOMETRY sample to the instant its command takes effect (pure).

The ODOMETRY an agent holds at a control tick describes the helicopter some time ago, and the setpoint it
computes acts some time later; the law sees the state it should see only if the loop's delay is
predicted away. :func:`predicted_state` integrates the nominal model with the last command over that
horizon.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from heliform_core.model import rk4_step
from heliform_core.params import NOMINAL
from heliform_core.predictjit import rk4_span

#: Typical time from our setpoint to its use by the vehicle [s]: the loopback trip, as the vehicle applies
#: a setpoint at its kernel receive time (vehicle_sim.runner), not at its next wake-up.
SETPOINT_LATENCY_S = 0.0005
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
    lead_s: float = 0.0,
    wind_mps: np.ndarray = _ZERO_WIND,
) -> np.ndarray:
    """``state`` (12,), sampled ``sample_age_s`` ago, moved to ``now_s + latency_s + lead_s`` with the
    commands the vehicle applied meanwhile: each ``(t_sent_s, u)`` of ``sent`` (oldest first, same clock
    as ``now_s``) from ``t_sent_s + latency_s`` on. A Smith predictor: the law acts on the state its
    command will meet. ``lead_s``: how far into its hold the command is aimed (:func:`hold_lead_s`);
    ``wind_mps``: the wind the model flies in [m/s; {0}] (the agent's estimate, :mod:`heliform_core.windest`).
    """
    t = now_s - sample_age_s
    t_end = min(now_s + latency_s + lead_s, t + MAX_HORIZON_S)
    if not sent or t_end <= t:
        return state
    x = np.asarray(state, dtype=float)
    # The command in force at t: the newest sent at or before t - latency (else the oldest known). Found
    # from the newest end (``sent`` is in time order): the state is at most a few commands old.
    n = len(sent)
    k = n - 1
    while k > 0 and sent[k][0] + latency_s > t:
        k -= 1
    out = np.empty(12)
    while t < t_end - 1e-9:
        t_next = sent[k + 1][0] + latency_s if k + 1 < n else t_end
        t_next = min(max(t_next, t), t_end)
        if t < t_next - 1e-9:  # the span's RK4 steps of at most max_step_s, in one compiled call
            rk4_span(x, np.asarray(sent[k][1], dtype=float), t, t_next, max_step_s, _P_NOMINAL, wind_mps, out)
            x = out
        if k + 1 < n:
            k += 1
        t = t_next
    return x


def replayed_between(
    x0: np.ndarray,
    dt_s: float,
    sent: Sequence[tuple[float, np.ndarray]],
    t1_s: float,
    latency_s: float,
    wind_mps: np.ndarray,
) -> np.ndarray | None:
    """``x0`` (12,), sampled ``dt_s`` before ``t1_s``, moved to ``t1_s`` with the commands the vehicle
    applied meanwhile (:func:`replayed_state`'s replay, without its lead): what the model says the next
    sample should be, for the wind estimate (:mod:`heliform_core.windest`). None if no command is known."""
    if not sent:
        return None
    return replayed_state(x0, dt_s, sent, t1_s, latency_s, lead_s=-latency_s, wind_mps=wind_mps)


def hold_lead_s(period_s: float) -> float:
    """Where in its hold a command is aimed [s after it takes effect]: the middle. A command is held for one
    control period, so on average it acts half a period after it takes effect (a zero-order hold's delay of
    T/2). In the loop model this moved the cube's limit at 10 % loss from 0-20 to 0-40 ms of delay
    (benchmarks/bench_robustness.py, variant ``no-hold-lead``)."""
    return 0.5 * period_s


#: Time for an ODOMETRY to reach the agent when nothing delays it (loopback, kernel-stamped) [s].
ODOMETRY_TRIP_S = 0.0005
#: Window of the smallest observed trip: what the vehicle-to-agent path takes at best [s]. Short enough to
#: follow a vehicle whose simulation slips against the wall clock, long enough to hold a quiet sample.
TRIP_WINDOW_S = 1.0
#: Cap on the extra trip read from the time stamps [s]: a vehicle that stalls must not make us predict
#: far ahead (MAX_HORIZON_S bounds the prediction anyway).
MAX_EXTRA_TRIP_S = 0.05
#: A sample this much older than the held one is no reordering but a vehicle whose clock started again
#: (an autopilot reboot: ``time_usec`` counts from boot) [us]: taken, and the trip learnt anew.
CLOCK_RESET_US = 1_000_000


class OdometryAge:
    """How old the held ODOMETRY is, from its own sampling time stamps and no clock agreement (pure).

    The vehicle's ``time_usec`` and our arrival time are on different clocks, so their difference is an
    unknown offset plus the trip. The smallest difference over the last :data:`TRIP_WINDOW_S` is that
    offset plus the quickest trip (taken to be :data:`ODOMETRY_TRIP_S`); a sample's difference beyond it
    is the extra delay it met on the way (jitter, a queue, an impairing relay). A sample not newer than the
    held one (reordered or duplicated on the way) is refused: it must not replace a newer state — unless
    it is older by more than :data:`CLOCK_RESET_US`, the vehicle's clock having started again.
    """

    def __init__(self, trip_s: float = ODOMETRY_TRIP_S, window_s: float = TRIP_WINDOW_S) -> None:
        self.trip_s = trip_s
        self.window_s = window_s
        self.sample_us: int | None = None
        self.arrival_s = -float("inf")
        """Arrival of the held sample on the caller's (monotonic) clock [s]."""
        self.extra_s = 0.0
        self.refused = 0
        self._lows: deque[tuple[float, float]] = deque()
        """(arrival [s], difference [s]) with increasing differences: the window's minimum first."""

    def offer(self, sample_us: int, arrival_s: float, difference_s: float) -> bool:
        """Take a sample sampled at ``sample_us`` (vehicle clock [us]) that arrived at ``arrival_s``
        (monotonic [s]); ``difference_s`` = its arrival on any wall clock minus ``sample_us`` [s].
        False (and counted) if it is not newer than the held one."""
        lows = self._lows
        if self.sample_us is not None and sample_us <= self.sample_us:
            if self.sample_us - sample_us <= CLOCK_RESET_US:
                self.refused += 1
                return False
            lows.clear()  # the vehicle's clock started again: its offset to ours is a new one
        while lows and lows[-1][1] >= difference_s:
            lows.pop()
        lows.append((arrival_s, difference_s))
        while lows[0][0] < arrival_s - self.window_s:
            lows.popleft()
        self.extra_s = min(difference_s - lows[0][1], MAX_EXTRA_TRIP_S)
        self.sample_us = sample_us
        self.arrival_s = arrival_s
        return True

    def sampled_at_s(self) -> float:
        """When the held sample was taken, on the caller's clock [s] (its arrival less its trip)."""
        return self.arrival_s - self.trip_s - self.extra_s

    def age_s(self, now_s: float) -> float:
        """Age of the held sample at ``now_s`` (monotonic [s]): since its arrival, plus its trip."""
        return now_s - self.arrival_s + self.trip_s + self.extra_s
