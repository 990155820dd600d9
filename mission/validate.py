"""Semantic checks of a mission: every rule a schema-valid file can still break.

:func:`validate` returns every :class:`~mission.model.Problem` found (empty: the mission can fly);
:func:`check` raises them as one :class:`~mission.model.MissionError`. Rules (the ``[rule: ...]`` tag):

* ``unique ids`` / ``unique names``: sysids and names of the fleet; ``topology``: every helicopter has
  exactly one topology entry, leaders are fleet members;
* the mesh rules of :func:`heliform_core.mesh.validate` for every formation (``one leader``, ``acyclic``,
  ``connected``, ``l > 0``, ``beta in (0, pi)``, ``l-l geometry``, ``minimum separation``, ...);
* ``known formation``, ``reachable`` (every formation is the initial one or a timeline target),
  ``timeline order``, ``transition overlap``, ``unique commands``, ``transition separation`` (the
  blended shapes during a change keep the minimum separation);
* ``gain bound`` (:meth:`heliform_core.smc.Gains.check_rate` for every scheme the topology uses);
* ``leg length``, ``blend fits`` (waypoint paths); ``start separation`` (fleet start positions);
* ``encoding limits`` (at most 255 formations, timeline entries and waypoints);
* simulation section: ``known ids``, ``known command``, ``wind order``.
"""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np

from heliform_core.mesh import Formation, FormationError, Slot, formation_shape
from heliform_core.mesh import validate as mesh_validate
from heliform_core.smc import OUTPUT_NAMES, GainBoundError, Gains

from .load import SourceMap
from .model import Mission, MissionError, Problem
from .scenario import gains_for, to_formation

MAX_RECORDS = 255
TRANSITION_SAMPLES = 21


class _Report:
    def __init__(self, source: SourceMap | None) -> None:
        self.source = source or SourceMap()
        self.problems: list[Problem] = []

    def add(self, path: str, rule: str, msg: str, helicopter: int | None = None) -> None:
        self.problems.append(Problem(path, rule, msg, self.source.line(path), self.source.file, helicopter))


def _slot_index(mission: Mission, form_index: int, helicopter: str | None) -> int | None:
    if helicopter is None:
        return None
    for i, s in enumerate(mission.formations[form_index].slots):
        if str(s.sysid) == helicopter:
            return i
    return None


def _strip_rule(exc: FormationError) -> str:
    msg = str(exc)
    msg = msg.removeprefix(f"helicopter {exc.helicopter}: ") if exc.helicopter is not None else msg
    return msg.removesuffix(f" [rule: {exc.rule}]")


def _check_formations(m: Mission, r: _Report) -> dict[str, Formation]:
    fleet_ids = [str(f.sysid) for f in m.fleet]
    good: dict[str, Formation] = {}
    for fi, spec in enumerate(m.formations):
        fp = f"formations.{spec.name}"
        form = to_formation(spec, m.min_separation_m)
        try:
            with np.errstate(all="ignore"):
                mesh_validate(form, fleet_ids)
        except FormationError as exc:
            si = _slot_index(m, fi, exc.helicopter)
            path = f"{fp}.slots[{si}]" if si is not None else fp
            heli = int(exc.helicopter) if exc.helicopter is not None and exc.helicopter.isdigit() else None
            r.add(path, exc.rule, _strip_rule(exc), heli)
            continue
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            r.add(fp, "l-l geometry", f"the formation has no shape: {exc}")
            continue
        good[spec.name] = form
    return good


def _min_pair(shape: dict[str, np.ndarray]) -> tuple[float, str, str]:
    ids = sorted(shape)
    best = (math.inf, "", "")
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            d = float(np.linalg.norm(shape[a] - shape[b]))
            if d < best[0]:
                best = (d, a, b)
    return best


def blend_formations(a: Formation, b: Formation, p: float) -> Formation:
    """The formation a fraction ``p`` of the way from ``a`` to ``b``: every slot parameter blended linearly
    (the agents blend the same parameters, with the quintic's progress as ``p``)."""
    slots = []
    for s in b.slots:
        s0 = a.slot(s.helicopter)
        params = tuple(x + (y - x) * p for x, y in zip(s0.params, s.params, strict=True))
        slots.append(Slot(s.helicopter, s.scheme, s.leaders, params))  # type: ignore[arg-type]
    return Formation(b.name, tuple(slots), min(a.min_separation_m, b.min_separation_m))


def _check_timeline(m: Mission, r: _Report, good: dict[str, Formation]) -> None:
    names = {f.name for f in m.formations}
    if m.initial_formation not in names:
        r.add(
            "initial_formation",
            "known formation",
            f"formation {m.initial_formation!r} is not defined (formations: {', '.join(sorted(names))})",
        )
    labels: set[str] = set()
    last_timed: tuple[float, float, int] | None = None  # (at_s, end_s, index)
    prev = m.initial_formation
    for i, e in enumerate(m.timeline):
        p = f"timeline[{i}]"
        if e.formation not in names:
            r.add(
                f"{p}.formation",
                "known formation",
                f"formation {e.formation!r} is not defined (formations: {', '.join(sorted(names))})",
            )
        if e.on_command is not None:
            if e.on_command in labels:
                r.add(f"{p}.on_command", "unique commands", f"command {e.on_command!r} triggers two entries")
            labels.add(e.on_command)
        if e.at_s is not None:
            if last_timed is not None and e.at_s < last_timed[0]:
                r.add(
                    f"{p}.at_s",
                    "timeline order",
                    f"at {e.at_s:g} s comes before timeline[{last_timed[2]}] at {last_timed[0]:g} s",
                )
            elif last_timed is not None and e.at_s < last_timed[1]:
                r.add(
                    f"{p}.at_s",
                    "transition overlap",
                    f"at {e.at_s:g} s starts before timeline[{last_timed[2]}]'s transition ends "
                    f"at {last_timed[1]:g} s",
                )
            last_timed = (e.at_s, e.at_s + e.transition_s, i)
        if prev in good and e.formation in good:
            a, b = good[prev], good[e.formation]
            sep = min(a.min_separation_m, b.min_separation_m)
            for k in range(1, TRANSITION_SAMPLES - 1):
                p_ = k / (TRANSITION_SAMPLES - 1)
                try:
                    with np.errstate(all="ignore"):
                        shape = formation_shape(blend_formations(a, b, p_))
                except (FormationError, ValueError, ArithmeticError) as exc:
                    r.add(
                        p,
                        "transition geometry",
                        f"halfway shapes from {prev!r} to {e.formation!r} are impossible: {exc}",
                    )
                    break
                d, ha, hb = _min_pair(shape)
                if d < sep:
                    r.add(
                        p,
                        "transition separation",
                        f"changing {prev!r} -> {e.formation!r}, helicopters {ha} and {hb} come "
                        f"{d:.3g} m apart ({p_:.0%} of the way), below {sep:g} m",
                        int(hb),
                    )
                    break
        prev = e.formation
    used = {m.initial_formation} | {e.formation for e in m.timeline}
    for f in m.formations:
        if f.name not in used:
            r.add(
                f"formations.{f.name}",
                "reachable",
                f"formation {f.name!r} is neither the initial formation nor a timeline target",
            )


def _check_fleet(m: Mission, r: _Report) -> None:
    if not m.fleet:
        r.add("fleet", "length", "the fleet is empty")
    seen: dict[int, int] = {}
    names: dict[str, int] = {}
    for i, f in enumerate(m.fleet):
        if f.sysid in seen:
            r.add(
                f"fleet[{i}].sysid", "unique ids", f"sysid {f.sysid} is also fleet[{seen[f.sysid]}]", f.sysid
            )
        seen.setdefault(f.sysid, i)
        if f.name is not None:
            if f.name in names:
                r.add(
                    f"fleet[{i}].name",
                    "unique names",
                    f"name {f.name!r} is also fleet[{names[f.name]}]'s",
                    f.sysid,
                )
            names.setdefault(f.name, i)
    topo_ids = {t.sysid for t in m.topology}
    for i, t in enumerate(m.topology):
        if t.sysid not in seen:
            r.add(f"topology[{i}].sysid", "known ids", f"sysid {t.sysid} is not in the fleet", t.sysid)
        for lead in t.leaders:
            if lead not in seen:
                r.add(
                    f"topology[{i}].leaders",
                    "known ids",
                    f"follows {lead}, which is not in the fleet",
                    t.sysid,
                )
    for i, f in enumerate(m.fleet):
        if f.sysid not in topo_ids:
            r.add(f"fleet[{i}]", "topology", f"helicopter {f.sysid} has no topology entry", f.sysid)
    for i, a in enumerate(m.fleet):
        for j in range(i + 1, len(m.fleet)):
            b = m.fleet[j]
            d = math.dist(a.start_m, b.start_m)
            if d < m.min_separation_m:
                r.add(
                    f"fleet[{j}].start_m",
                    "start separation",
                    f"starts {d:.3g} m from helicopter {a.sysid}, below {m.min_separation_m:g} m",
                    b.sysid,
                )


def _check_gains(m: Mission, r: _Report) -> None:
    used = {t.scheme for t in m.topology}
    overrides = {g.scheme for g in m.control.gains}
    try:
        gains: dict[str, Gains] = gains_for(m.control, used)
    except ValueError as exc:
        r.add("control.gains", "range", str(exc))
        return
    for scheme in sorted(used):
        try:
            gains[scheme].check_rate(m.control.rate_hz, tuple(f"{scheme} {n}" for n in OUTPUT_NAMES[scheme]))
        except GainBoundError as exc:
            path = f"control.gains.{scheme}" if scheme in overrides else "control.rate_hz"
            r.add(path, "gain bound", str(exc))


def _check_path(m: Mission, r: _Report) -> None:
    p = m.path
    if not p.waypoints:
        return
    prev = p.start_m
    for i, wp in enumerate(p.waypoints):
        if prev is not None:
            length = math.dist(prev, wp.to_m)
            if length <= 1e-6:
                r.add(f"path.waypoints[{i}]", "leg length", "the leg has zero length (repeated waypoint)")
            elif length / wp.speed_mps < p.blend_s:
                r.add(
                    f"path.waypoints[{i}]",
                    "blend fits",
                    f"the leg takes {length / wp.speed_mps:.3g} s at {wp.speed_mps:g} m/s, shorter than "
                    f"path.blend_s = {p.blend_s:g} s",
                )
        prev = wp.to_m
    if p.start_m is None:
        r.add("path.start_m", "required", "waypoint paths need an explicit start_m")


def _check_limits(m: Mission, r: _Report) -> None:
    for key, n in (
        ("formations", len(m.formations)),
        ("timeline", len(m.timeline)),
        ("path.waypoints", len(m.path.waypoints)),
    ):
        if n > MAX_RECORDS:
            r.add(key, "encoding limits", f"{n} entries; the item encoding carries at most {MAX_RECORDS}")


def _check_simulation(m: Mission, r: _Report) -> None:
    s = m.simulation
    if s is None:
        return
    ids = {f.sysid for f in m.fleet}
    seen: set[int] = set()
    for i, v in enumerate(s.vehicles):
        if v.sysid not in ids:
            r.add(
                f"simulation.vehicles[{i}].sysid",
                "known ids",
                f"sysid {v.sysid} is not in the fleet",
                v.sysid,
            )
        if v.sysid in seen:
            r.add(f"simulation.vehicles[{i}].sysid", "unique ids", f"sysid {v.sysid} appears twice", v.sysid)
        seen.add(v.sysid)
    labels = {e.on_command for e in m.timeline if e.on_command is not None}
    for c in s.commands:
        if c.command not in labels:
            r.add(
                f"simulation.commands.{c.command}",
                "known command",
                f"no timeline entry is triggered by command {c.command!r}",
            )
    for i, (a, b) in enumerate(pairwise(s.wind)):
        if b.t_s < a.t_s:
            r.add(f"simulation.wind[{i + 1}].t_s", "wind order", f"{b.t_s:g} s comes before {a.t_s:g} s")


def validate(mission: Mission, source: SourceMap | None = None) -> list[Problem]:
    """Every semantic problem of a (schema-valid) mission; ``source`` adds file and line numbers."""
    r = _Report(source)
    _check_fleet(mission, r)
    good = _check_formations(mission, r) if not r.problems else {}
    _check_timeline(mission, r, good)
    _check_gains(mission, r)
    _check_path(mission, r)
    _check_limits(mission, r)
    _check_simulation(mission, r)
    return r.problems


def check(mission: Mission, source: SourceMap | None = None) -> None:
    """Raise :class:`MissionError` listing every problem of ``mission`` (no-op when it is valid)."""
    problems = validate(mission, source)
    if problems:
        raise MissionError(problems)
