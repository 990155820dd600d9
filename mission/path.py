"""A waypoint path for the virtual leader with smooth corners, sampled like ``StraightPath``.

Legs are flown at constant speed from waypoint to waypoint. At every corner (and at the last waypoint,
where the leader comes to rest) the velocity is blended from one leg's to the next's with a quintic
(minimum-jerk) profile of duration ``blend_s`` centred on the nominal corner time. Because the profile
is antisymmetric about its midpoint, the blended path rejoins the nominal constant-speed schedule exactly
when the blend ends: the leader is back on the next leg, on time, and stops exactly at the last waypoint.
Position is C^3, velocity C^2 and acceleration C^1 (what the sliding-mode reference needs).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class WaypointPath:
    """Virtual leader through ``waypoints`` [m; {0}] from ``start_m``; leg i flown at ``speeds_mps[i]``."""

    start_m: tuple[float, float, float]
    waypoints: tuple[tuple[float, float, float], ...]
    speeds_mps: tuple[float, ...]
    yaw_rad: float = 0.0
    blend_s: float = 2.0

    def __post_init__(self) -> None:
        if not self.waypoints or len(self.waypoints) != len(self.speeds_mps):
            raise ValueError("a waypoint path needs one speed per waypoint and at least one waypoint")
        if not self.blend_s > 0.0:
            raise ValueError("blend_s must be positive")
        for i, d in enumerate(self.leg_durations_s()):
            if d < self.blend_s:
                raise ValueError(f"leg {i} lasts {d:.3g} s, shorter than blend_s = {self.blend_s:g} s")

    def _points(self) -> np.ndarray:
        return np.array([self.start_m, *self.waypoints], dtype=float)

    def leg_durations_s(self) -> list[float]:
        pts = self._points()
        return [float(np.linalg.norm(pts[i + 1] - pts[i])) / v for i, v in enumerate(self.speeds_mps)]

    def _velocities(self) -> np.ndarray:
        pts = self._points()
        vel = np.zeros((len(self.waypoints) + 1, 3))
        for i, v in enumerate(self.speeds_mps):
            d = pts[i + 1] - pts[i]
            vel[i] = d / np.linalg.norm(d) * v
        return vel  # last row: at rest

    @property
    def initial_velocity_mps(self) -> tuple[float, float, float]:
        v = self._velocities()[0]
        return (float(v[0]), float(v[1]), float(v[2]))

    @property
    def end_time_s(self) -> float:
        """When the leader comes to rest at the last waypoint [s]."""
        return float(sum(self.leg_durations_s())) + 0.5 * self.blend_s

    def sample(self, t: np.ndarray) -> np.ndarray:
        """(n, 3, 4) [value; rate; acceleration] of [x, y, z, psi] at times t [s]."""
        t = np.asarray(t, dtype=float)
        pts = self._points()
        vel = self._velocities()
        durs = self.leg_durations_s()
        knots = np.concatenate([[0.0], np.cumsum(durs)])  # nominal arrival times
        n_legs = len(durs)
        out = np.zeros((t.shape[0], 3, 4))
        # Nominal constant-speed schedule (leg 0 extrapolated backwards for t < 0; rest after the end).
        leg = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, n_legs)
        t0 = knots[leg]
        pos = pts[leg] + vel[leg] * (t - t0)[:, None]
        v = vel[leg].copy()
        a = np.zeros_like(pos)
        tau = self.blend_s
        for i in range(n_legs):
            tc = knots[i + 1]
            ta = tc - 0.5 * tau
            m = (t >= ta) & (t < tc + 0.5 * tau)
            if not np.any(m):
                continue
            s = (t[m] - ta) / tau
            dv = vel[i + 1] - vel[i]
            q = s**3 * (10.0 - 15.0 * s + 6.0 * s * s)
            dq = 30.0 * s * s * (1.0 - s) ** 2
            Q = s**4 * (2.5 - 3.0 * s + s * s)
            p_a = pts[i] + vel[i] * (ta - knots[i])
            pos[m] = p_a + vel[i] * (t[m] - ta)[:, None] + dv * (tau * Q)[:, None]
            v[m] = vel[i] + dv * q[:, None]
            a[m] = dv * (dq / tau)[:, None]
        out[:, 0, :3] = pos
        out[:, 1, :3] = v
        out[:, 2, :3] = a
        out[:, 0, 3] = self.yaw_rad
        return out


def heading_rad(v: tuple[float, float, float]) -> float:
    """Horizontal heading of a velocity [rad] (0 when hovering)."""
    return math.atan2(v[1], v[0]) if (v[0] or v[1]) else 0.0
