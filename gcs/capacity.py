"""Before a fleet starts: will this machine carry it, and at what ``--speed`` would it?

A SITL helicopter (its vehicle and its agent, forked) costs a share of one core made of a part that
does not shrink with the speed (Zenoh's threads, the floor of being woken) and one that scales with it
(the 100 Hz ticks run ``speed`` times as often per wall second). Measured on the reference machine
(2 cores, ``docs/scale.md``): 8.4–8.6 % of a core per helicopter at speed 1 (``fleet bench --max 16`` and
``--max 32``, session 11) and ~3.9 % at 0.25 (a 32-helicopter fleet, vehicle 0.6 + agent 3.3 %); the
line through them is :data:`FIXED_PCT` + :data:`PER_SPEED_PCT` × speed. A faster machine's costs are
lower, so the estimate errs on the side of flying slower than needed.
"""

from __future__ import annotations

import math
import os

FIXED_PCT = 2.4
"""Share of one core [%] a helicopter costs whatever the speed."""
PER_SPEED_PCT = 6.1
"""Share of one core [%] a helicopter costs per unit of ``--speed``."""
BUSY_TARGET = 0.70
"""Share of all cores a fleet may take by the estimate: the rest is head room for the tails of the
ticks, the ground station and the host (a 16-helicopter fleet at 66–74 % busy kept its deadlines, one at
≥ 95 % did not)."""
SPEED_STEP = 0.05
"""``--speed auto`` rounds down to a multiple of this (a figure a user can repeat)."""


def usable_cores() -> int:
    """Cores this process (and the fleet it starts) may run on: its CPU affinity where the OS has one
    (Linux), else every core."""
    affinity = getattr(os, "sched_getaffinity", None)
    return len(affinity(0)) if affinity else os.cpu_count() or 1


def fleet_cores(helicopters: int, speed: float) -> float:
    """Cores the fleet's processes take by the estimate."""
    return helicopters * (FIXED_PCT + PER_SPEED_PCT * speed) / 100.0


def fitting_speed(helicopters: int, cores: int, busy: float = BUSY_TARGET) -> float | None:
    """The highest speed ≤ 1 (a multiple of :data:`SPEED_STEP`) at which ``helicopters`` take at most
    ``busy`` of ``cores``; None when even the slowest step does not fit (the fixed part alone is too much)."""
    if helicopters <= 0:
        return 1.0
    s = (busy * cores * 100.0 / helicopters - FIXED_PCT) / PER_SPEED_PCT
    if s >= 1.0:
        return 1.0
    s = math.floor(s / SPEED_STEP + 1e-9) * SPEED_STEP
    return round(s, 2) if s >= SPEED_STEP else None


def advice(helicopters: int, cores: int, speed: float) -> str | None:
    """A warning when the fleet at ``speed`` is estimated past :data:`BUSY_TARGET` of ``cores`` (None if
    it fits), naming the speed that would fit."""
    need = fleet_cores(helicopters, speed)
    if need <= BUSY_TARGET * cores:
        return None
    fit = fitting_speed(helicopters, cores)
    fix = f"--speed {fit:g} (or --speed auto) would fit" if fit else "no speed fits: fly fewer helicopters"
    return (
        f"{helicopters} helicopters at speed {speed:g} need about {need:.1f} of this machine's {cores} cores "
        f"(estimated from the reference machine's costs, docs/scale.md): expect missed control deadlines "
        f"and a broken formation; {fix}, or use more cores"
    )
