"""Simulated time at a speed factor: ``sim = epoch + (wall - epoch) * speed`` (pure, integer ns).

A SITL fleet may run faster or slower than real time (``heliform fleet up --speed X``): each vehicle
integrates X simulated seconds per wall second, so everything the fleet agrees on — neighbour-record
stamps, the start and formation-change instants, mission time, stale thresholds, the tick grid — must
be read on a clock that runs X times the wall clock too. Every member maps its (synced) wall clock
through the same :class:`SimTime`, so they all read the same simulated instant at the same wall
instant. At speed 1 the map is the identity: fleet time *is* the wall clock, as before.

The epoch is a constant (:data:`EPOCH_NS`, 2026-01-01T00:00:00Z), not a per-run choice, so a restarted
agent or a ground station started later needs nothing but the speed to agree with the others. Its
only role is to keep the numbers in range: mapped from the Unix epoch, a fleet at speed 5 would pass
int64 nanoseconds (the records' stamps); from 2026 it stays in range until 2049 at :data:`MAX_SPEED`.

Speeds are kept as an exact fraction, so that the map is exact integer arithmetic (a float product of
~1e17 ns loses tens of ns) and :meth:`SimTime.to_wall_ns` inverts :meth:`SimTime.from_wall_ns` to 1 ns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction

#: 2026-01-01T00:00:00Z [ns since the Unix epoch]: where simulated and wall time agree at any speed.
EPOCH_NS = 1_767_225_600_000_000_000
#: Largest speed factor accepted (a vehicle at 1 kHz physics then steps 10k times a wall second).
MAX_SPEED = 10.0
#: Smallest speed factor accepted.
MIN_SPEED = 0.001


class SpeedError(ValueError):
    """A speed factor that is not a finite number in [MIN_SPEED, MAX_SPEED]."""


def check_speed(speed: float | str, what: str = "speed") -> float:
    """``speed`` as a float, or :class:`SpeedError` naming ``what``."""
    try:
        v = float(speed)
    except (TypeError, ValueError):
        raise SpeedError(f"{what} must be a number, got {speed!r}") from None
    if not (math.isfinite(v) and MIN_SPEED <= v <= MAX_SPEED):
        raise SpeedError(
            f"{what} must be within [{MIN_SPEED:g}, {MAX_SPEED:g}] simulated s per wall s, got {v!r}"
        )
    return v


@dataclass(frozen=True)
class SimTime:
    """The fleet's map from wall time to simulated time at ``speed`` simulated seconds per wall second."""

    speed: float = 1.0
    epoch_ns: int = EPOCH_NS
    _num: int = field(default=1, init=False, repr=False, compare=False)
    _den: int = field(default=1, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        check_speed(self.speed)
        # Exact ratio, denominator bounded so that products stay small ints (speed 0.1 is 1/10, not the
        # binary float's 3602879701896397/36028797018963968).
        r = Fraction(self.speed).limit_denominator(1_000_000)
        object.__setattr__(self, "_num", r.numerator)
        object.__setattr__(self, "_den", r.denominator)

    @property
    def identity(self) -> bool:
        """Speed 1: simulated time is the wall clock."""
        return self._num == self._den

    def from_wall_ns(self, wall_ns: int) -> int:
        """Simulated instant [ns] at wall instant ``wall_ns`` [ns since the Unix epoch]."""
        if self._num == self._den:
            return wall_ns
        return self.epoch_ns + (wall_ns - self.epoch_ns) * self._num // self._den

    def to_wall_ns(self, sim_ns: int) -> int:
        """Wall instant [ns] at which the fleet reads simulated instant ``sim_ns`` [ns]."""
        if self._num == self._den:
            return sim_ns
        return self.epoch_ns + (sim_ns - self.epoch_ns) * self._den // self._num

    def sim_s(self, wall_s: float) -> float:
        """A wall duration (or monotonic reading) [s] in simulated seconds."""
        return wall_s * self.speed

    def wall_s(self, sim_s: float) -> float:
        """A simulated duration [s] in wall seconds."""
        return sim_s / self.speed
