"""Advice on a valid mission: what it asks that SITL flights show helicopters do not survive.

:func:`advise` returns :class:`~mission.model.Problem` findings that do not make a mission invalid
(it still loads, uploads and flies) but that the SITL loop model (:mod:`heliform.loopsim`: 100 Hz agents,
the ``rate`` gain preset, the vehicle's delays) loses helicopters on. Rule ``transition pace``: during a
timeline change each slot moves relative to the virtual leader, and down a chain of followers the motions
add up — the tail of an l-α column swings through the sum of every link's change. Measured in the loop
model on trail → echelon changes of l-α columns (depth 2–16, transition 2.6–16 s; ``benchmarks/
bench_chain.py``), a slot's peak speed relative to the virtual leader of 8.6 m/s and acceleration of
4.4 m/s² flew; 9.8 m/s (at any acceleration, down to 2.5 m/s²) and 6.7 m/s² (at 5.7 m/s) crashed the
helicopter (attitude past 80°) while every helicopter ahead of it held its slot within 2 cm. The limits
are a fit to those flights, not a derived bound: the onset is abrupt (no gradual growth down the chain)
and its mechanism is not established. The in-process simulator (``heliform mission check --simulate``)
has no loop delays and survives all of them.

Not assessed: instant changes (``transition_s`` 0, steps by design), and path corners, which also lose
the tails of columns in the loop model (a 90° corner blended over 2 s at 1 m/s sent the 3rd follower of
a column 0.84 m off and crashed the 4th, where every slot moves rigidly with the virtual leader and the
slot pace is zero; over 4 s a 6-deep column held 1.4 cm).
"""

from __future__ import annotations

import math

import numpy as np

from heliform_core.fleetsim import smooth_blend
from heliform_core.mesh import Formation, FormationError, formation_shape

from .load import SourceMap
from .model import Mission, Problem
from .scenario import to_formation
from .validate import blend_formations

PACE_MAX_MPS = 8.0
"""Peak slot speed relative to the virtual leader during a change [m/s] (9.8 lost helicopters)."""
PACE_MAX_MPS2 = 5.0
"""Peak slot acceleration relative to the virtual leader during a change [m/s^2] (6.7 lost them)."""
PACE_SAMPLES = 81
"""Instants sampled over a transition (finite differences of the blended shapes)."""


def slot_pace(a: Formation, b: Formation, transition_s: float) -> dict[str, tuple[float, float]]:
    """Per helicopter, (peak speed [m/s], peak acceleration [m/s^2]) of its slot relative to the virtual
    leader while the references blend from ``a`` to ``b`` over ``transition_s`` (the agents' quintic)."""
    ts = np.linspace(0.0, transition_s, PACE_SAMPLES)
    dt = float(ts[1] - ts[0])
    ids = sorted(s.helicopter for s in b.slots)
    pos = np.empty((PACE_SAMPLES, len(ids), 3))
    for k, t in enumerate(ts):
        p = smooth_blend(0.0, 1.0, float(t), 0.0, transition_s)[0]
        shape = formation_shape(blend_formations(a, b, p))
        pos[k] = [shape[h] for h in ids]
    vel = np.gradient(pos, dt, axis=0)
    acc = np.gradient(vel, dt, axis=0)
    speed = np.linalg.norm(vel, axis=2).max(axis=0)
    accel = np.linalg.norm(acc, axis=2).max(axis=0)
    return {h: (float(speed[i]), float(accel[i])) for i, h in enumerate(ids)}


def shortest_transition_s(transition_s: float, speed_mps: float, accel_mps2: float) -> float:
    """The shortest transition that keeps a slot with these peaks within both limits [s]: speed scales
    with 1/T and acceleration with 1/T^2 (same shapes, slower blend)."""
    factor = max(speed_mps / PACE_MAX_MPS, math.sqrt(accel_mps2 / PACE_MAX_MPS2), 1.0)
    return math.ceil(transition_s * factor * 10.0) / 10.0


def advise(mission: Mission, source: SourceMap | None = None) -> list[Problem]:
    """Advice on a valid mission (empty: nothing to say); ``source`` adds file and line numbers."""
    source = source or SourceMap()
    sep = mission.min_separation_m
    forms = {f.name: f for f in mission.formations}
    found: list[Problem] = []
    prev = mission.initial_formation
    for i, e in enumerate(mission.timeline):
        if e.transition_s > 0.0 and prev != e.formation and prev in forms and e.formation in forms:
            try:
                with np.errstate(all="ignore"):
                    pace = slot_pace(
                        to_formation(forms[prev], sep), to_formation(forms[e.formation], sep), e.transition_s
                    )
            except (FormationError, ValueError, ArithmeticError):
                pace = {}  # an impossible halfway shape: validation's "transition geometry" reports it
            over = {h: (v, a) for h, (v, a) in pace.items() if v > PACE_MAX_MPS or a > PACE_MAX_MPS2}
            if over:
                h, (v, a) = max(
                    over.items(), key=lambda kv: max(kv[1][0] / PACE_MAX_MPS, kv[1][1] / PACE_MAX_MPS2)
                )
                path = f"timeline[{i}].transition_s"
                others = f" (and {len(over) - 1} more)" if len(over) > 1 else ""
                msg = (
                    f"changing {prev!r} -> {e.formation!r} over {e.transition_s:g} s, helicopter {h}'s slot "
                    f"moves at up to {v:.1f} m/s and {a:.1f} m/s^2 relative to the virtual leader{others}; "
                    f"SITL flights lost helicopters above {PACE_MAX_MPS:g} m/s or {PACE_MAX_MPS2:g} m/s^2 "
                    f"(mission.advice): a transition_s of {shortest_transition_s(e.transition_s, v, a):g} s "
                    "keeps every slot within both"
                )
                found.append(
                    Problem(
                        path,
                        "transition pace",
                        msg,
                        source.line(path),
                        source.file,
                        int(h) if h.isdigit() else None,
                    )
                )
        prev = e.formation
    return found
