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
are a fit to those flights, not a derived bound. What the flights show: the law tracks the control point
(``d`` above the centre of mass) while the body's attitude — the pendulum the outputs do not see, the
zero dynamics — swings under it; in the lost tail of an 8-deep column the pitch reached −77° (its
leader's −45°) with formation errors under 2 cm and thrust down to 1.7 N, then it flipped. The
in-process simulator (``heliform mission check --simulate``) has no loop delays and survives all of them.

Rule ``corner pace``: path corners (and the stop at the last waypoint) lose the tails of columns too,
although every slot moves rigidly with the virtual leader there and the slot pace is zero: in a 90°
corner blended over 2 s at 1 m/s (1.3 m/s²) the followers' thrust swing grew down the column (peaks
18.3, 22.6, 28.4 N on a 13.3 N hover) until the 3rd hit 0 N for ~0.8 s and fell 0.84 m off, and a 4th
crashed. Over 13 such flights (corner accelerations 0.66–1.77 m/s², depths 2–12) the deepest follower's
peak error stayed within 2 cm wherever depth × a² ≤ 3.6 m²/s⁴ (:data:`CORNER_DEPTH_ACCEL2`), reached 4–6
cm at 3.9–4.4 and 13 cm to a crash from 4.6 on; the rule warns above 3.6 and gives the ``blend_s`` that
keeps within it. It judges every formation the mission uses, whichever is in force at the corner.

Real SITL fleets (``heliform fleet up``) agree with both rules where checked: a 9-helicopter column swung
over 6 s lost helicopter 9 and flew the suggested 7.4 s within 1 mm; a 5-helicopter column lost helicopter
5 in a 2 s corner and flew the suggested 2.8 s within 1 mm.

Both rules are for l-α outputs in the leader's body frame (``control.lalpha_frame: body``, the paper's and
the default). The lost tails are that frame's doing: a leader pitching by θ tilts its follower's slot with
it (by about l·θ), so each follower down a column must pitch more than the one it follows.
``lalpha_frame: heading`` (the leader's yaw alone, :mod:`heliform_core.io`) removes that coupling, and the
same loop-model columns fly far faster manoeuvres: every corner tried (90° at 1 m/s, blends down to 0.2 s,
up to 13.3 m/s², 4 to 16 followers deep) within 1.7 cm, and swings with slot accelerations up to 12.6 m/s²
and speeds up to 18.4 m/s. Its swings have a limit too: 14.5 m/s² left a helicopter 3 m off and 15.2 m/s²
and beyond lost helicopters, and in the fastest swings (2 s) 11.4 m/s² already left one 1.4 m off; so for
the heading frame ``transition pace`` warns above :data:`HEADING_PACE_MAX_MPS2` (no speed limit was seen;
conservative: of the flights in ``benchmarks/bench_chain.py`` it also warns on three that flew, at
10.9-11.4 m/s²; neither the acceleration nor the jerk alone separates the rest) and ``corner pace`` does not
apply (no corner tried lost anyone).

Instant changes (``transition_s`` 0, steps by design) are not assessed.
"""

from __future__ import annotations

import math

import numpy as np

from heliform_core.fleetsim import smooth_blend
from heliform_core.mesh import Formation, FormationError, formation_shape, mesh_levels
from heliform_core.transition import QUINTIC_PEAK_RATE

from .load import SourceMap
from .model import Mission, PathSpec, Problem
from .scenario import to_formation
from .validate import blend_formations

PACE_MAX_MPS = 8.0
"""Peak slot speed relative to the virtual leader during a change [m/s] (9.8 lost helicopters)."""
PACE_MAX_MPS2 = 5.0
"""Peak slot acceleration relative to the virtual leader during a change [m/s^2] (6.7 lost them)."""
HEADING_PACE_MAX_MPS2 = 10.0
"""The same for ``control.lalpha_frame: heading`` [m/s^2] (12.6 flew, 11.4 in a 2 s swing left a
helicopter 1.4 m off, 15.2 lost them); no speed limit (18.4 m/s flew)."""
CORNER_DEPTH_ACCEL2 = 3.6
"""Mesh depth × (peak corner acceleration of the virtual leader)² [m^2/s^4] up to which columns held their
slots within 2 cm at path corners in the loop model (a fit; see the module doc)."""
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


def shortest_transition_s(
    transition_s: float,
    speed_mps: float,
    accel_mps2: float,
    max_mps: float = PACE_MAX_MPS,
    max_mps2: float = PACE_MAX_MPS2,
) -> float:
    """The shortest transition that keeps a slot with these peaks within both limits [s]: speed scales
    with 1/T and acceleration with 1/T^2 (same shapes, slower blend)."""
    factor = max(speed_mps / max_mps, math.sqrt(accel_mps2 / max_mps2), 1.0)
    return math.ceil(transition_s * factor * 10.0) / 10.0


def corner_accels_mps2(path: PathSpec) -> list[float]:
    """Per waypoint of a waypoint path, the virtual leader's peak acceleration in the quintic velocity
    blend at its end [m/s^2]: ``1.875 |dv| / blend_s`` (the next leg's velocity, or rest after the last)."""
    if not path.waypoints or path.start_m is None:
        return []
    pts = [np.array(path.start_m, dtype=float), *(np.array(w.to_m, dtype=float) for w in path.waypoints)]
    vel = []
    for k, w in enumerate(path.waypoints):
        d = pts[k + 1] - pts[k]
        n = float(np.linalg.norm(d))
        vel.append(d / n * w.speed_mps if n > 0.0 else np.zeros(3))
    vel.append(np.zeros(3))
    return [
        QUINTIC_PEAK_RATE * float(np.linalg.norm(vel[k + 1] - vel[k])) / path.blend_s
        for k in range(len(path.waypoints))
    ]


def _corner_advice(mission: Mission, source: SourceMap) -> list[Problem]:
    accels = corner_accels_mps2(mission.path)
    if not accels or mission.control.lalpha_frame == "heading":
        return []
    used = [mission.initial_formation, *(e.formation for e in mission.timeline)]
    deepest: tuple[int, str, str] | None = None  # (depth, helicopter, formation)
    for f in mission.formations:
        if f.name in used:
            depths = mesh_levels(to_formation(f, mission.min_separation_m))
            h = max(depths, key=lambda x: depths[x])
            if deepest is None or depths[h] > deepest[0]:
                deepest = (depths[h], h, f.name)
    if deepest is None or deepest[0] == 0:
        return []
    depth, heli, form = deepest
    a_max = math.sqrt(CORNER_DEPTH_ACCEL2 / depth)
    found = []
    for k, a in enumerate(accels):
        if a <= a_max:
            continue
        path = f"path.waypoints[{k}]"
        what = "stop" if k == len(accels) - 1 else "corner"
        blend = math.ceil(mission.path.blend_s * a / a_max * 10.0) / 10.0
        msg = (
            f"the virtual leader's {what} here accelerates at up to {a:.2f} m/s^2 (blend_s "
            f"{mission.path.blend_s:g} s) with helicopter {heli} {depth} followers deep "
            f"(formation {form!r}); flights in the SITL loop model lost column tails above depth x accel^2 "
            f"= {CORNER_DEPTH_ACCEL2:g} m^2/s^4 ({a_max:.2f} m/s^2 at depth {depth}; mission.advice): "
            f"a blend_s of {blend:g} s (or slower legs) keeps within it, or {_HEADING_HINT}"
        )
        found.append(
            Problem(
                path,
                "corner pace",
                msg,
                source.line(path),
                source.file,
                int(heli) if heli.isdigit() else None,
            )
        )
    return found


_HEADING_HINT = (
    "control.lalpha_frame: heading (l-α slots in the leader's heading, not tilted by its pitch and roll), "
    "in which such columns fly much faster"
)


def advise(mission: Mission, source: SourceMap | None = None) -> list[Problem]:
    """Advice on a valid mission (empty: nothing to say); ``source`` adds file and line numbers."""
    source = source or SourceMap()
    heading = mission.control.lalpha_frame == "heading"
    max_mps, max_mps2 = (math.inf, HEADING_PACE_MAX_MPS2) if heading else (PACE_MAX_MPS, PACE_MAX_MPS2)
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
            over = {h: (v, a) for h, (v, a) in pace.items() if v > max_mps or a > max_mps2}
            if over:
                h, (v, a) = max(over.items(), key=lambda kv: max(kv[1][0] / max_mps, kv[1][1] / max_mps2))
                limits = f"{max_mps2:g} m/s^2" if heading else f"{max_mps:g} m/s or {max_mps2:g} m/s^2"
                shortest = shortest_transition_s(e.transition_s, v, a, max_mps, max_mps2)
                hint = "" if heading else f", or {_HEADING_HINT}"
                path = f"timeline[{i}].transition_s"
                others = f" (and {len(over) - 1} more)" if len(over) > 1 else ""
                msg = (
                    f"changing {prev!r} -> {e.formation!r} over {e.transition_s:g} s, helicopter {h}'s slot "
                    f"moves at up to {v:.1f} m/s and {a:.1f} m/s^2 relative to the virtual leader{others}; "
                    f"flights in the SITL loop model (l-α frame {mission.control.lalpha_frame}) lost "
                    f"helicopters above {limits} (mission.advice): a transition_s of {shortest:g} s "
                    f"keeps every slot within {'it' if heading else 'both'}{hint}"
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
    return found + _corner_advice(mission, source)
