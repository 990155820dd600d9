"""The loop's phase clock: thread CPU per phase per tick, every n-th tick, start-up ticks left out."""

from __future__ import annotations

import time

from agent.phases import PhaseClock


def _burn(ms: float) -> None:
    end = time.thread_time() + ms * 1e-3
    while time.thread_time() < end:
        pass


def test_phase_clock_times_every_nth_tick_after_the_skipped_ones() -> None:
    pc = PhaseClock(sample_every=2)
    pc.reset(skip_ticks=2)
    for _ in range(10):
        pc.begin()
        _burn(0.2)
        pc.mark("a")
        _burn(1.0)
        pc.mark("b")
    assert pc.ticks == 10 and pc.sampled == 4  # ticks 4, 6, 8, 10
    s = pc.summary()
    assert set(s) == {"a", "b"} and s["a"] >= 200 and s["b"] >= 1000  # µs: at least the CPU burnt per tick
    assert s["b"] > s["a"]
    pc.reset()
    assert pc.summary() == {}
