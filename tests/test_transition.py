"""Formation-change planning: shortest quintic duration within limits, and the change report."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from heliform_core import paper
from heliform_core.mesh import Formation, Slot
from heliform_core.smc import preset_for_rate
from heliform_core.transition import (
    QUINTIC_PEAK_ACCEL,
    QUINTIC_PEAK_RATE,
    RateLimits,
    TransitionError,
    blend_reference,
    change_report,
    min_duration,
    plan_change,
)

OLD = Formation("a", (Slot("1", "leader"), Slot("2", "l-alpha", ("1",), (5.0, math.pi / 2, 0.0, 0.0))))
NEW = Formation("b", (Slot("1", "leader"), Slot("2", "l-alpha", ("1",), (10.0, math.pi / 4, -2.0, 0.0))))


def test_rate_limit_sets_duration() -> None:
    # l moves 5 m at <= 1 m/s: T = 1.875 * 5 / 1; alpha moves pi/4 at <= 0.2 rad/s: T = 1.875 * 0.785 / 0.2
    t = min_duration(OLD, NEW, RateLimits(max_rate_mps=1.0, max_rate_radps=0.2))
    assert t == pytest.approx(max(1.875 * 5.0, 1.875 * (math.pi / 4) / 0.2))


def test_accel_limit_sets_duration() -> None:
    t = min_duration(OLD, NEW, RateLimits(max_accel_mps2=0.5))
    assert t == pytest.approx(math.sqrt(5.7735 * 5.0 / 0.5), rel=1e-4)


@pytest.mark.parametrize(
    "limits",
    [
        RateLimits(max_rate_mps=0.7, max_rate_radps=0.1),
        RateLimits(max_accel_mps2=0.3, max_accel_radps2=0.05),
        RateLimits(0.5, 0.2, 0.4, 0.1),
    ],
)
def test_planned_blend_respects_limits_and_is_tight(limits: RateLimits) -> None:
    dur = min_duration(OLD, NEW, limits)
    y0 = np.array(OLD.slot("2").params)
    y1 = np.array(NEW.slot("2").params)
    t = np.linspace(0.0, dur, 4001)
    ref = blend_reference(y0, y1, t, 0.0, dur)
    angle = np.array([False, True, False, True])
    peak_rate = np.abs(ref[:, 1]).max(axis=0)
    peak_acc = np.abs(ref[:, 2]).max(axis=0)
    tight = False
    for j in range(4):
        r_lim = limits.max_rate_radps if angle[j] else limits.max_rate_mps
        a_lim = limits.max_accel_radps2 if angle[j] else limits.max_accel_mps2
        if r_lim is not None:
            assert peak_rate[j] <= r_lim * (1 + 1e-9)
            tight |= peak_rate[j] > 0.999 * r_lim
        if a_lim is not None:
            assert peak_acc[j] <= a_lim * (1 + 1e-9)
            tight |= peak_acc[j] > 0.999 * a_lim
    assert tight, "the duration is the shortest: some limit is reached"
    np.testing.assert_allclose(ref[-1, 0], y1)
    np.testing.assert_allclose(ref[0, 0], y0)


def test_quintic_constants() -> None:
    assert pytest.approx(1.875) == QUINTIC_PEAK_RATE
    assert pytest.approx(5.7735, rel=1e-5) == QUINTIC_PEAK_ACCEL


def test_incompatible_formations_rejected() -> None:
    other = Formation("c", (Slot("1", "leader"), Slot("2", "leader", (), (0.0, 5.0, 0.0, 0.0))))
    with pytest.raises(TransitionError, match="helicopter 2"):
        min_duration(OLD, other, RateLimits(max_rate_mps=1.0))
    with pytest.raises(TransitionError, match="max_rate_mps"):
        RateLimits(max_rate_mps=0.0)


def test_change_report_slower_change_needs_less_thrust() -> None:
    gains = {s: preset_for_rate(100.0, s) for s in ("l-alpha", "l-l", "leader")}
    base = paper.cube(wind=False, rate_hz=100.0, gains=gains, duration_s=14.0)
    grid = base.formation
    cube = base.changes[0].formation
    start = replace(base, changes=())
    fast = change_report(plan_change(start, cube, 1.0, RateLimits(max_rate_mps=4.0, max_rate_radps=1.0)))
    slow = change_report(plan_change(start, cube, 1.0, RateLimits(max_rate_mps=1.0, max_rate_radps=0.25)))
    assert slow.durations_s[0] == pytest.approx(4 * fast.durations_s[0])
    assert {h.helicopter for h in slow.helicopters} == set(grid.ids)
    assert slow.peak_thrust_n < fast.peak_thrust_n
    assert slow.peak_thrust_n < base.limits.thrust_max_n
    assert all(h.thrust_margin_n > 0 for h in slow.helicopters)
    assert 2.0 < slow.min_separation_m < 5.5
