"""vehicle_sim.telemetry.StreamSchedule against the plain pass over every stream it replaced."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from vehicle_sim import telemetry as tm


class ReferenceSchedule:
    """The straightforward schedule: every call looks at every stream (the previous implementation)."""

    def __init__(self, defaults_hz: dict[int, float]) -> None:
        self.defaults_hz = dict(defaults_hz)
        self.interval_s: dict[int, float] = {}
        self.next_s: dict[int, float] = {}
        for mid in tm.STREAM_CLOCK:
            self.set_interval(mid, 0.0)

    def set_interval(self, msg_id: int, interval_s: float) -> None:
        hz = self.defaults_hz.get(msg_id, 0.0)
        default = 1.0 / hz if hz > 0 else -1.0
        self.interval_s[msg_id] = default if interval_s == 0 else interval_s
        self.next_s[msg_id] = -math.inf

    def due(self, wall_s: float, sim_s: float) -> list[int]:
        out = []
        for mid, iv in self.interval_s.items():
            if iv <= 0:
                continue
            now = sim_s if tm.STREAM_CLOCK[mid] == tm.SIM else wall_s
            nxt = self.next_s[mid]
            if now >= nxt:
                out.append(mid)
                if mid == tm.mavlink2.MAVLINK_MSG_ID_ODOMETRY:
                    self.next_s[mid] = now + iv if now - nxt > iv else nxt + iv
                else:  # the first k * iv after now (a hair early: k * iv is not exact in binary)
                    self.next_s[mid] = (math.floor(now / iv + 1e-6) + 1) * iv - 1e-9
        return out


stream_ids = st.sampled_from(sorted(tm.STREAM_CLOCK))
intervals = st.one_of(st.just(0.0), st.just(-1.0), st.sampled_from([0.001, 0.01, 0.02, 0.1, 0.5, 1.0, 2.0]))
steps = st.lists(
    st.one_of(
        st.tuples(st.just("due"), st.sampled_from([0.0, 0.001, 0.005, 0.01, 0.01, 0.01, 0.3, 3.0])),
        st.tuples(st.just("set"), st.tuples(stream_ids, intervals)),
    ),
    max_size=300,
)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(["gcs", "onboard"]), steps, st.floats(0.25, 4.0))
def test_schedule_matches_the_reference(role: str, ops: list, speed: float) -> None:
    fast, ref = tm.StreamSchedule(tm.DEFAULT_RATES_HZ[role]), ReferenceSchedule(tm.DEFAULT_RATES_HZ[role])
    wall = sim = 0.0
    for kind, arg in ops:
        if kind == "due":
            wall += arg
            sim += arg * speed
            assert fast.due(wall, sim) == ref.due(wall, sim)
        else:
            fast.set_interval(*arg)
            ref.set_interval(*arg)
    assert fast.interval_s == ref.interval_s


@settings(max_examples=100, deadline=None)
@given(st.lists(st.sampled_from([1] * 40 + [2, 7, 16, 31]), min_size=200, max_size=600))
def test_streams_of_every_rate_fall_due_together_on_both_links_after_stalls(gaps: list[int]) -> None:
    """The vehicle's wake-ups (10 ms apart, some late by several periods) on both links' default schedules
    at speed 1: the wake-ups at which anything but ODOMETRY is due are no more than the 10 Hz instants
    (simulated time) and whole wall seconds passed — the 5, 2, 1 and 0.5 Hz streams of either link add
    none of their own, whatever the stalls (each such wake-up is one the compiled steady loop hands back
    to Python)."""
    links = [tm.StreamSchedule(tm.DEFAULT_RATES_HZ[r]) for r in ("gcs", "onboard")]
    odometry = tm.mavlink2.MAVLINK_MSG_ID_ODOMETRY
    wall0 = 5.0037  # the monotonic clock's origin is not the simulation's
    step, due_wakes = 10, 0
    for sched in links:  # the first wake-up: everything is due
        sched.due(wall0 + 0.01, 0.01)
    for gap in gaps:
        step += gap * 10  # physics steps of 1 ms
        sim, wall = step * 0.001, wall0 + step * 0.001
        due = [mid for sched in links for mid in sched.due(wall, sim)]  # (every link asked)
        due_wakes += any(mid != odometry for mid in due)
    sim_instants = math.floor(step * 0.001 * 10 + 1e-6) - math.floor(0.01 * 10)
    wall_seconds = math.floor(wall0 + step * 0.001 + 1e-6) - math.floor(wall0 + 0.01)
    assert due_wakes <= sim_instants + wall_seconds, (due_wakes, sim_instants, wall_seconds)


def test_fastest_interval_per_clock() -> None:
    s = tm.StreamSchedule(tm.DEFAULT_RATES_HZ["onboard"])
    assert s.fastest_s[tm.SIM] == 0.01 and s.fastest_s[tm.WALL] == 1.0
    s.set_interval(tm.mavlink2.MAVLINK_MSG_ID_ODOMETRY, -1.0)
    assert s.fastest_s[tm.SIM] == 0.5  # ACTUATOR_OUTPUT_STATUS at 2 Hz
    changes = s.changes
    s.set_default_rate(tm.mavlink2.MAVLINK_MSG_ID_ODOMETRY, 50.0)  # off, not at its default: unchanged
    assert s.changes == changes and s.interval_s[tm.mavlink2.MAVLINK_MSG_ID_ODOMETRY] == -1.0
