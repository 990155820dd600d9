"""Where the agent loop's CPU goes, per tick: thread CPU time of each phase (read, periodic, law, send).

Thread CPU time (``time.thread_time_ns``), not wall time: on a shared, loaded machine a phase's wall
time includes the time it was preempted. Each reading is a system call, so only every
``sample_every``-th tick is timed (the loop is periodic: the mean per tick is the same). The Zenoh
runtime's threads are not counted; ``benchmarks/bench_agent.py`` reads those per thread from /proc.
"""

from __future__ import annotations

import time


class PhaseClock:
    """Accumulates the main thread's CPU time per named phase; :meth:`summary` gives µs per tick."""

    def __init__(self, sample_every: int = 10) -> None:
        self.total_ns: dict[str, int] = {}
        self.sample_every = sample_every
        self.ticks = 0
        """Ticks seen since the last reset."""
        self.sampled = 0
        """Ticks timed since the last reset."""
        self._skip = 0
        self._on = False
        self._t = 0

    def begin(self) -> bool:
        """Start a tick; True if it is timed (a caller may leave out the :meth:`mark` calls otherwise:
        they do nothing then)."""
        self.ticks += 1
        self._on = self.ticks > self._skip and self.ticks % self.sample_every == 0
        if self._on:
            self.sampled += 1
            self._t = time.thread_time_ns()
        return self._on

    def mark(self, phase: str) -> None:
        if self._on:
            t = time.thread_time_ns()
            self.total_ns[phase] = self.total_ns.get(phase, 0) + (t - self._t)
            self._t = t

    def reset(self, skip_ticks: int = 0) -> None:
        """Forget the totals and leave the next ``skip_ticks`` ticks out (mid-tick is fine)."""
        self.total_ns.clear()
        self.ticks = self.sampled = 0
        self._skip = skip_ticks
        self._on = False

    def summary(self) -> dict[str, float]:
        """Mean thread CPU per timed tick of each phase [µs]."""
        n = max(1, self.sampled)
        return {k: v / n / 1e3 for k, v in self.total_ns.items()}
