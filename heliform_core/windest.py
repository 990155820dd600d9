"""The wind a helicopter flies in, estimated from its own state samples (pure).

The law (Eq. 74), the neighbour records' accelerations and the agent's own-state prediction all use the
nominal model, whose drag assumes still air. In a steady wind the model is then wrong by the wind's drag
(1.7 m/s² at the paper's 8 m/s crosswind): the leader's record carries an acceleration it does not have,
and every prediction over a delay drifts by it. The sliding-mode law rejects the error as a disturbance
when leader and follower are predicted over the same delay, but on links with jitter they are not, and
the formation settles off its slots: paper-cube with 10 % loss and 0-20 ms of delay on every link, at
14 s into the paper's rising wind, had angle errors of 0.01-0.03 rad (``heliform.loopsim``, 6 seeds);
with the true wind in the agents' model, under 0.0005 rad.

:class:`WindEstimator` takes consecutive state samples (ODOMETRY), timed on the vehicle's clock, each with
what the caller's model predicted for it: the previous sample moved to it with the commands the vehicle
applied meanwhile, in the current estimate's wind (the agent's Smith-predictor replay,
:func:`agent.predict.replayed_between`). Their velocities' difference over the interval is the drag the
model is missing; that drag is low-passed over ``tau_s`` and turned back into a wind velocity at the
helicopter's current velocity (the drag ``-c |v - w| (v - w)`` inverted for ``w``). What is estimated is
the drag, so any steady unmodelled force (a heavier airframe than the model's) is absorbed the same way;
where the drag is small, the wind it stands for matters as little to the model. Predicting with the
commands in force, not the latest one alone, keeps a starved agent's late, large corrections out of it.

Exact state samples (simulation) or a navigation filter's smooth velocity are assumed: a noisy velocity is
differentiated here, and only ``tau_s`` stands between its noise and the law.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit

#: Time constant of the drag estimate's low-pass [s]: several times the formation loop's settling, so
#: that the estimate does not chase the law's own transients, and short against the paper's wind ramps
#: (0 to 10 m/s over 17.5 s).
TAU_S = 0.5
#: Pairs are at least this far apart [s]: samples in between are passed over. Low-passed over
#: :data:`TAU_S` anyway, the estimate is as good from pairs 40 ms apart as from the 10 ms of a 100 Hz
#: ODOMETRY, at a quarter of the replays: 3.2 instead of 12.8 us per ODOMETRY (bench_windest.py).
MIN_GAP_S = 0.04
#: Samples further apart than this [s] (a lost stretch, a stalled vehicle) are not differentiated.
MAX_GAP_S = 0.08
_EPS_S = 1e-6  # (sample times k * 10 ms are not exact in binary)
#: Bounds on what is believed [m/s², m/s]: a collision or a bad sample must not steer the law.
MAX_DRAG_MPS2 = 10.0
MAX_WIND_MPS = 30.0


@njit
def drag_accel(x: np.ndarray, P: np.ndarray, wind: np.ndarray, out: np.ndarray) -> None:
    """The model's drag acceleration [m/s²; {0}] at state ``x`` in ``wind`` [m/s; {0}], into ``out``."""
    vax = x[3] - wind[0]
    vay = x[4] - wind[1]
    vaz = x[5] - wind[2]
    q = -0.5 * P[9] * P[10] * math.sqrt(vax * vax + vay * vay + vaz * vaz) / P[0]
    out[0] = q * vax
    out[1] = q * vay
    out[2] = q * vaz


@njit
def wind_for_drag(v: np.ndarray, drag: np.ndarray, P: np.ndarray, out: np.ndarray) -> None:
    """The wind [m/s; {0}] in which a helicopter moving at ``v`` [m/s; {0}] meets the drag acceleration
    ``drag`` [m/s²] of the model (``-c |va| va`` with ``va = v - w``, ``c = rho CdA / (2 m)``), capped at
    :data:`MAX_WIND_MPS`; into ``out``."""
    c = 0.5 * P[9] * P[10] / P[0]
    d = math.sqrt(drag[0] * drag[0] + drag[1] * drag[1] + drag[2] * drag[2])
    if d <= 0.0 or c <= 0.0:
        out[0], out[1], out[2] = v[0], v[1], v[2]  # no drag: the air moves with the helicopter
        return
    speed = math.sqrt(d / c)  # |va|
    for i in range(3):
        out[i] = v[i] + drag[i] / d * speed  # w = v - va, va = -drag/|drag| * |va|
    w = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2])
    if w > MAX_WIND_MPS:
        for i in range(3):
            out[i] *= MAX_WIND_MPS / w


@njit
def wind_step(
    x0: np.ndarray,
    x1: np.ndarray,
    predicted: np.ndarray,
    dt_s: float,
    P: np.ndarray,
    alpha: float,
    drag: np.ndarray,
    wind: np.ndarray,
) -> bool:
    """One sample pair ``x0``, ``x1`` (12,) ``dt_s`` apart, and ``predicted`` (12,): ``x0`` moved to
    ``x1``'s instant by the model in ``wind``. ``drag`` (3,) moves by ``alpha`` toward the drag the pair
    shows, ``wind`` (3,) becomes the wind it stands for at ``x1``'s velocity; both in place. False (nothing
    changed) for a pair whose figures are not finite."""
    mid = 0.5 * (x0 + x1)
    model_drag = np.empty(3)
    drag_accel(mid, P, wind, model_drag)
    seen = np.empty(3)
    for i in range(3):
        # the drag modelled, plus what the model missed: measured minus predicted velocity over the pair
        seen[i] = model_drag[i] + (x1[3 + i] - predicted[3 + i]) / dt_s
    if not (np.isfinite(seen).all() and np.isfinite(x1[3:6]).all()):
        return False
    n = math.sqrt(seen[0] * seen[0] + seen[1] * seen[1] + seen[2] * seen[2])
    if n > MAX_DRAG_MPS2:
        for i in range(3):
            seen[i] *= MAX_DRAG_MPS2 / n
    for i in range(3):
        drag[i] += alpha * (seen[i] - drag[i])
    wind_for_drag(x1[3:6], drag, P, wind)
    return True


class WindEstimator:
    """The wind estimate of one helicopter (see the module). ``wind_mps`` (3,) [m/s; {0}] is updated in
    place, so that a caller may hand the same array to every kernel that takes a wind."""

    def __init__(self, P: np.ndarray, tau_s: float = TAU_S) -> None:
        if not tau_s > 0.0:
            raise ValueError(f"wind estimate time constant must be > 0 s, got {tau_s!r}")
        self.P = P
        self.tau_s = tau_s
        self.drag_mps2 = np.zeros(3)
        self.wind_mps = np.zeros(3)
        self.updates = 0
        self.previous: tuple[np.ndarray, float] | None = None
        """The last sample offered and its time [s; vehicle clock]: what the next one's prediction starts
        from (:meth:`gap_s`)."""

    def gap_s(self, t_s: float) -> float | None:
        """Time from the previous sample to one taken at ``t_s`` [s] if they make a pair to use
        (:data:`MIN_GAP_S` to :data:`MAX_GAP_S` apart), else None: then nothing need be predicted."""
        if self.previous is None:
            return None
        dt = t_s - self.previous[1]
        return dt if MIN_GAP_S - _EPS_S <= dt <= MAX_GAP_S else None

    def offer(self, x: np.ndarray, t_s: float, predicted: np.ndarray | None) -> None:
        """A state sample ``x`` (12,) taken at ``t_s`` (vehicle clock [s]) and ``predicted`` (12,): the
        previous sample moved to ``t_s`` by the model in :attr:`wind_mps` with the commands applied
        meanwhile (None: not known, e.g. the vehicle's own controller flew; the pair is skipped and the
        estimate held). A sample less than :data:`MIN_GAP_S` after the previous one is passed over."""
        prev = self.previous
        if prev is not None and 0.0 < t_s - prev[1] < MIN_GAP_S - _EPS_S:
            return
        dt = self.gap_s(t_s)
        self.previous = (x, t_s)
        if prev is None or dt is None or predicted is None:
            return
        alpha = dt / (self.tau_s + dt)
        if wind_step(prev[0], x, predicted, dt, self.P, alpha, self.drag_mps2, self.wind_mps):
            self.updates += 1
