"""Simulated fleet time at a speed factor (heliform_core.simtime): exact, invertible, the same for all."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from heliform_core.simtime import EPOCH_NS, MAX_SPEED, SimTime, SpeedError, check_speed

SPEEDS = st.sampled_from([0.001, 0.1, 0.25, 0.3, 0.5, 1.0, 2.0, 3.7, 10.0])
#: Wall instants from 2020 to 2050 [ns].
WALL = st.integers(1_577_836_800 * 10**9, 2_524_608_000 * 10**9)


def test_speed_one_is_the_wall_clock() -> None:
    t = SimTime(1.0)
    assert t.identity and t.from_wall_ns(1_800_000_000_123_456_789) == 1_800_000_000_123_456_789


@given(SPEEDS, WALL, st.integers(0, 3600 * 10**9))
def test_simulated_time_runs_speed_times_the_wall_clock(speed: float, wall_ns: int, dt_ns: int) -> None:
    t = SimTime(speed)
    elapsed = t.from_wall_ns(wall_ns + dt_ns) - t.from_wall_ns(wall_ns)
    assert abs(elapsed - dt_ns * speed) <= 1 + 1e-9 * dt_ns  # exact up to the ns rounding
    assert t.from_wall_ns(EPOCH_NS) == EPOCH_NS  # the epoch is where the clocks agree


@given(SPEEDS, WALL)
def test_to_wall_inverts_from_wall(speed: float, wall_ns: int) -> None:
    t = SimTime(speed)
    sim = t.from_wall_ns(wall_ns)
    assert abs(t.to_wall_ns(sim) - wall_ns) <= 1 / speed + 1
    assert abs(t.from_wall_ns(t.to_wall_ns(sim)) - sim) <= speed + 1


def test_two_members_with_the_same_speed_read_the_same_instant() -> None:
    # A restarted agent, or a ground station started later, needs nothing but the speed.
    a, b = SimTime(0.25), SimTime(0.25)
    w = 1_800_000_000_000_000_000
    assert a.from_wall_ns(w) == b.from_wall_ns(w) and a == b


def test_stamps_stay_in_int64_until_2049_at_the_largest_speed() -> None:
    assert SimTime(MAX_SPEED).from_wall_ns(2_493_072_000 * 10**9) < 2**63  # 2049-01-01


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), MAX_SPEED * 2, "fast"])
def test_bad_speeds_are_refused_by_name(bad: object) -> None:
    with pytest.raises(SpeedError, match="--speed"):
        check_speed(bad, "--speed")  # type: ignore[arg-type]
    if isinstance(bad, float):
        with pytest.raises(SpeedError):
            SimTime(bad)
