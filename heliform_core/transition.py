"""Formation-change planning: smooth reference trajectories between two sets of slot parameters.

Switching a formation's parameters must not step the references (a step in a desired distance asks the
sliding-mode law for an unbounded acceleration and saturates the rotor). The simulator and the agents
blend every output with the quintic (minimum-jerk) polynomial of :func:`heliform_core.fleetsim.smooth_blend`
over a duration T. For a change of size Delta its peak rate is ``1.875 Delta / T`` (at mid-course) and its
peak acceleration ``(10 / sqrt 3) Delta / T^2 = 5.7735 Delta / T^2``; :func:`min_duration` picks the
shortest T that keeps every output within its rate and acceleration limits, and :func:`change_report`
simulates a change and reports what it costs each helicopter (peak thrust, closest approach).

Limits are per output *kind*: lengths (l, z, l1, l2, leader offsets) in m/s and m/s^2, angles (alpha,
beta, psi) in rad/s and rad/s^2. Leader slots are blended like the others by the agents, but the
in-process simulator holds leader offsets at the initial formation's values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .fleetsim import smooth_blend
from .mesh import Formation, validate
from .scenario import FormationChange, Scenario, SimResult, run
from .smc import ANGLE_MASK

#: Peak |rate| of the quintic blend per unit change and unit duration (30/16).
QUINTIC_PEAK_RATE = 1.875
#: Peak |acceleration| of the quintic blend per unit change and unit duration squared (10/sqrt 3).
QUINTIC_PEAK_ACCEL = 10.0 / math.sqrt(3.0)


class TransitionError(ValueError):
    """Two formations cannot be blended (different helicopters, schemes or leaders; bad limits)."""


@dataclass(frozen=True)
class RateLimits:
    """Per-kind limits on the desired outputs' rate and acceleration (None: unlimited)."""

    max_rate_mps: float | None = None
    max_rate_radps: float | None = None
    max_accel_mps2: float | None = None
    max_accel_radps2: float | None = None

    def __post_init__(self) -> None:
        for name in ("max_rate_mps", "max_rate_radps", "max_accel_mps2", "max_accel_radps2"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0.0):
                raise TransitionError(f"{name} must be positive and finite (or None), got {v!r}")


@dataclass(frozen=True)
class OutputChange:
    """How far one output of one helicopter moves in a change and the duration its limits ask for."""

    helicopter: str
    output: int
    """Index 0..3 into the slot's outputs (see :func:`heliform_core.mesh.output_names`)."""
    is_angle: bool
    delta: float
    """new - old [m or rad]."""
    min_duration_s: float


def _check_compatible(old: Formation, new: Formation) -> None:
    if set(old.ids) != set(new.ids):
        raise TransitionError(
            f"formations {old.name!r} and {new.name!r} have different helicopters: "
            f"{sorted(set(old.ids) ^ set(new.ids))}"
        )
    for s in new.slots:
        o = old.slot(s.helicopter)
        if (o.scheme, o.leaders) != (s.scheme, s.leaders):
            raise TransitionError(
                f"helicopter {s.helicopter}: {o.scheme} {o.leaders} -> {s.scheme} {s.leaders} changes the "
                "scheme or leaders; only parameters can be blended"
            )


def output_changes(old: Formation, new: Formation, limits: RateLimits) -> list[OutputChange]:
    """Per helicopter and output: the change and the shortest quintic duration within ``limits``."""
    _check_compatible(old, new)
    out = []
    for s in new.slots:
        o = old.slot(s.helicopter)
        mask = ANGLE_MASK[s.scheme]
        for j in range(4):
            is_angle = bool(mask[j])
            delta = float(s.params[j] - o.params[j])
            rate = limits.max_rate_radps if is_angle else limits.max_rate_mps
            acc = limits.max_accel_radps2 if is_angle else limits.max_accel_mps2
            t = 0.0
            if rate is not None:
                t = max(t, QUINTIC_PEAK_RATE * abs(delta) / rate)
            if acc is not None:
                t = max(t, math.sqrt(QUINTIC_PEAK_ACCEL * abs(delta) / acc))
            out.append(OutputChange(s.helicopter, j, is_angle, delta, t))
    return out


def min_duration(old: Formation, new: Formation, limits: RateLimits) -> float:
    """The shortest duration [s] of a quintic change from ``old`` to ``new`` that respects ``limits``."""
    return max((c.min_duration_s for c in output_changes(old, new, limits)), default=0.0)


def blend_reference(
    y0: np.ndarray, y1: np.ndarray, t_s: np.ndarray, t0_s: float, duration_s: float
) -> np.ndarray:
    """Desired [value; rate; acceleration] (len(t), 3, k) of outputs blended from y0 to y1."""
    y0 = np.asarray(y0, dtype=float)
    y1 = np.asarray(y1, dtype=float)
    out = np.empty((len(t_s), 3, y0.shape[0]))
    for a, t in enumerate(np.asarray(t_s, dtype=float)):
        for j in range(y0.shape[0]):
            out[a, :, j] = smooth_blend(float(y0[j]), float(y1[j]), float(t), t0_s, duration_s)
    return out


def plan_change(
    sc: Scenario, new: Formation, t_s: float, limits: RateLimits, margin: float = 1.0
) -> Scenario:
    """``sc`` with a change to ``new`` at ``t_s`` lasting ``margin`` times the shortest allowed duration."""
    if margin < 1.0:
        raise TransitionError(f"margin must be >= 1, got {margin:g}")
    prev = sc.changes[-1].formation if sc.changes else sc.formation
    dur = margin * min_duration(prev, new, limits)
    return replace(sc, changes=sc.changes + (FormationChange(t_s, new, dur),))


@dataclass(frozen=True)
class HelicopterChangeReport:
    helicopter: str
    peak_thrust_n: float
    """Largest applied main-rotor thrust from the first change on [N]."""
    thrust_margin_n: float
    """Thrust limit minus peak thrust [N] (<= 0: the rotor saturated)."""
    saturation_time_s: float
    """Time with any input saturated over the whole run [s]."""
    min_separation_m: float
    """Closest approach of this helicopter's CoM to any other's over the run (logged samples) [m]."""


@dataclass(frozen=True)
class ChangeReport:
    scenario: str
    durations_s: tuple[float, ...]
    helicopters: tuple[HelicopterChangeReport, ...]

    @property
    def peak_thrust_n(self) -> float:
        return max(h.peak_thrust_n for h in self.helicopters)

    @property
    def min_separation_m(self) -> float:
        return min(h.min_separation_m for h in self.helicopters)


def report_from_result(res: SimResult) -> ChangeReport:
    """:class:`ChangeReport` of a finished simulation (see :func:`change_report`)."""
    sc = res.scenario
    t_first = min((c.t_s for c in sc.changes), default=0.0)
    after = res.t >= t_first - 1e-9
    pos = res.X[:, :, 0:3]
    n = pos.shape[1]
    helis = []
    for i, hid in enumerate(res.ids):
        others = [j for j in range(n) if j != i]
        if others:
            d = np.linalg.norm(pos[:, others, :] - pos[:, i : i + 1, :], axis=2)
            sep = float(d.min())
        else:
            sep = math.inf
        peak = float(res.U[after, i, 0].max())
        helis.append(
            HelicopterChangeReport(
                helicopter=hid,
                peak_thrust_n=peak,
                thrust_margin_n=sc.limits.thrust_max_n - peak,
                saturation_time_s=float(res.sat_time_s[i]),
                min_separation_m=sep,
            )
        )
    return ChangeReport(sc.name, tuple(c.duration_s for c in sc.changes), tuple(helis))


def change_report(sc: Scenario) -> ChangeReport:
    """Simulate ``sc`` (with its formation changes) and report per-helicopter peak thrust and separation."""
    ids = [v.helicopter for v in sc.vehicles]
    for ch in sc.changes:
        validate(ch.formation, ids)
    return report_from_result(run(sc))
