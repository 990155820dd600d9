"""Mission files: YAML text -> :class:`~mission.model.Mission`, keeping the line of every key.

The text is composed (``yaml.compose``, safe tags only) into a node tree and walked against the schema;
every key path (``formations.cube.slots[3].l_m``) is mapped to its 1-based line so that the semantic
checks of :mod:`mission.validate` can point at the file too. Unknown keys, duplicate keys, wrong types,
non-finite numbers and numbers the item encoding cannot carry are all reported, together, as one
:class:`~mission.model.MissionError`. Nothing here raises anything else.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import yaml
from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from .model import (
    DEFAULT_BLEND_S,
    DEFAULT_MIN_SEPARATION_M,
    FORMAT_VERSION,
    GAIN_PRESETS,
    LALPHA_FRAMES,
    MAX_NAME_BYTES,
    SCHEMES,
    SLOT_KEYS,
    CommandTime,
    ControlSpec,
    FleetMember,
    FormationSpec,
    GainsSpec,
    Mission,
    MissionError,
    PathSpec,
    Problem,
    SimulationSpec,
    SlotSpec,
    TimelineEntry,
    TopologyEntry,
    VehicleCondition,
    Waypoint,
    WindKnot,
)
from .numbers import suggest_f32, survives_e4, survives_f32

T = TypeVar("T")
_MISSING = object()
#: Encodings: "f32" (float32 param), "e4" (int32 x/y in 1e-4 m), None (not encoded: simulation section).
Enc = str | None


@dataclass(frozen=True)
class SourceMap:
    """Where each key path of a mission file is: ``line(path)`` falls back to the nearest parent."""

    file: str | None = None
    lines: dict[str, int] = field(default_factory=dict)

    def line(self, path: str) -> int | None:
        p = path
        while p:
            if p in self.lines:
                return self.lines[p]
            cut = max(p.rfind("."), p.rfind("["))
            if cut <= 0:
                break
            p = p[:cut]
        return self.lines.get(p)


def _line(node: Node) -> int:
    return int(node.start_mark.line) + 1


class _Walker:
    def __init__(self, file: str | None) -> None:
        self.file = file
        self.problems: list[Problem] = []
        self.lines: dict[str, int] = {}
        self._ctor = SafeConstructor()

    # -- reporting ---------------------------------------------------------------------------------
    def err(
        self, path: str, where: Node | int | None, rule: str, msg: str, helicopter: int | None = None
    ) -> None:
        line = _line(where) if isinstance(where, Node) else where
        self.problems.append(Problem(path, rule, msg, line, self.file, helicopter))

    def mark(self, path: str, node: Node) -> None:
        self.lines.setdefault(path, _line(node))

    # -- structure ---------------------------------------------------------------------------------
    def mapping(
        self, node: Node, path: str, allowed: tuple[str, ...], required: tuple[str, ...] = ()
    ) -> dict[str, Node] | None:
        if not isinstance(node, MappingNode):
            self.err(
                path, node, "type", f"must be a mapping of keys ({', '.join(allowed)}), got {_kind(node)}"
            )
            return None
        out: dict[str, Node] = {}
        for knode, vnode in node.value:
            key = self.scalar(knode)
            if not isinstance(key, str):
                self.err(path, knode, "type", f"keys must be strings, got {key!r}")
                continue
            kp = f"{path}.{key}" if path else key
            if key in out:
                self.err(kp, knode, "duplicate key", f"key {key!r} appears twice")
                continue
            if key not in allowed:
                self.err(kp, knode, "unknown key", f"unknown key {key!r} (allowed: {', '.join(allowed)})")
                continue
            self.lines[kp] = _line(knode)
            out[key] = vnode
        for key in required:
            if key not in out:
                self.err(path, node, "required", f"missing required key {key!r}")
        return out

    def sequence(self, node: Node, path: str, what: str) -> list[Node] | None:
        if not isinstance(node, SequenceNode):
            self.err(path, node, "type", f"must be a list of {what}, got {_kind(node)}")
            return None
        for i, item in enumerate(node.value):
            self.mark(f"{path}[{i}]", item)
        return list(node.value)

    def scalar(self, node: Node) -> Any:
        if not isinstance(node, ScalarNode):
            return _MISSING
        try:
            return self._ctor.construct_object(node)
        except Exception:  # a tag the safe constructor refuses or a malformed timestamp, ...
            return _MISSING

    # -- values ------------------------------------------------------------------------------------
    def number(
        self,
        node: Node,
        path: str,
        enc: Enc = "f32",
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
    ) -> float | None:
        v = self.scalar(node)
        if isinstance(v, bool) or not isinstance(v, int | float):
            self.err(path, node, "type", f"must be a number, got {_show(node, v)}")
            return None
        if isinstance(v, int) and abs(v) > 1e300:
            self.err(path, node, "finite", f"{v} is too large")
            return None
        f = float(v)
        if not math.isfinite(f):
            self.err(path, node, "finite", f"must be finite, got {f}")
            return None
        if lo is not None and (f <= lo if lo_open else f < lo):
            self.err(path, node, "range", f"{f:g} must be {'>' if lo_open else '>='} {lo:g}")
            return None
        if hi is not None and f > hi:
            self.err(path, node, "range", f"{f:g} must be <= {hi:g}")
            return None
        if enc == "f32" and not survives_f32(f):
            self.err(
                path,
                node,
                "float32 decimal",
                f"{f!r} has more digits than a MAVLink float32 item parameter keeps exactly "
                f"(use at most 6 significant digits, e.g. {suggest_f32(f)})",
            )
            return None
        if enc == "e4" and not survives_e4(f):
            self.err(
                path,
                node,
                "0.1 mm grid",
                f"{f!r} must be a multiple of 0.0001 m within +-214748 m (MISSION_ITEM_INT x/y in 1e-4 m)",
            )
            return None
        return f

    def integer(self, node: Node, path: str, lo: int, hi: int) -> int | None:
        v = self.scalar(node)
        if isinstance(v, bool) or not isinstance(v, int):
            self.err(path, node, "type", f"must be an integer, got {_show(node, v)}")
            return None
        if not lo <= v <= hi:
            self.err(path, node, "range", f"{v} must be in {lo}..{hi}")
            return None
        return v

    def sysid(self, node: Node, path: str) -> int | None:
        return self.integer(node, path, 1, 254)

    def text(self, node: Node, path: str, choices: tuple[str, ...] | None = None) -> str | None:
        v = self.scalar(node)
        if not isinstance(v, str):
            self.err(path, node, "type", f"must be a string, got {_show(node, v)}")
            return None
        if choices is not None and v not in choices:
            self.err(path, node, "choice", f"{v!r} is not one of {', '.join(choices)}")
            return None
        return v

    def name(self, node: Node, path: str) -> str | None:
        v = self.text(node, path)
        if v is None:
            return None
        return self.check_name(v, path, node)

    def check_name(self, v: str, path: str, node: Node) -> str | None:
        nbytes = len(v.encode("utf-8", "surrogatepass"))
        if not v or nbytes > MAX_NAME_BYTES or not v.isprintable() or v != v.strip() or _has_surrogate(v):
            self.err(
                path,
                node,
                "name",
                f"{v!r} must be 1..{MAX_NAME_BYTES} UTF-8 bytes of printable text without surrounding spaces",
            )
            return None
        return v

    def vector(
        self, node: Node, path: str, n: int, encs: tuple[Enc, ...] | Enc = "f32"
    ) -> tuple[float, ...] | None:
        items = self.sequence(node, path, f"{n} numbers")
        if items is None:
            return None
        if len(items) != n:
            self.err(path, node, "length", f"must have {n} values, got {len(items)}")
            return None
        enc_list = encs if isinstance(encs, tuple) else (encs,) * n
        vals = [self.number(it, f"{path}[{i}]", enc_list[i]) for i, it in enumerate(items)]
        if any(v is None for v in vals):
            return None
        return tuple(v for v in vals if v is not None)

    def each(
        self, nodes: list[Node] | None, path: str, fn: Callable[[_Walker, Node, str], T | None]
    ) -> list[T]:
        out: list[T] = []
        for i, nd in enumerate(nodes or []):
            r = fn(self, nd, f"{path}[{i}]")
            if r is not None:
                out.append(r)
        return out


def _has_surrogate(s: str) -> bool:
    return any(0xD800 <= ord(c) <= 0xDFFF for c in s)


def _kind(node: Node) -> str:
    if isinstance(node, MappingNode):
        return "a mapping"
    if isinstance(node, SequenceNode):
        return "a list"
    return repr(node.value) if isinstance(node, ScalarNode) else type(node).__name__


def _show(node: Node, v: Any) -> str:
    if v is _MISSING:
        return _kind(node)
    return repr(v)


def _v3(t: tuple[float, ...] | None) -> tuple[float, float, float] | None:
    return None if t is None else (t[0], t[1], t[2])


def _v4(t: tuple[float, ...] | None) -> tuple[float, float, float, float] | None:
    return None if t is None else (t[0], t[1], t[2], t[3])


# ---- sections ------------------------------------------------------------------------------------
TOP_KEYS = (
    "format_version",
    "name",
    "fleet",
    "topology",
    "formations",
    "initial_formation",
    "timeline",
    "path",
    "control",
    "min_separation_m",
    "simulation",
)
TOP_REQUIRED = ("format_version", "fleet", "topology", "formations", "initial_formation", "path")


def _fleet_member(w: _Walker, node: Node, path: str) -> FleetMember | None:
    m = w.mapping(node, path, ("sysid", "name", "start_m", "psi_deg"), ("sysid", "start_m"))
    if m is None:
        return None
    sysid = w.sysid(m["sysid"], f"{path}.sysid") if "sysid" in m else None
    name = w.name(m["name"], f"{path}.name") if "name" in m else None
    start = _v3(w.vector(m["start_m"], f"{path}.start_m", 3)) if "start_m" in m else None
    psi = w.number(m["psi_deg"], f"{path}.psi_deg") if "psi_deg" in m else 0.0
    if sysid is None or start is None or psi is None or ("name" in m and name is None):
        return None
    return FleetMember(sysid, start, psi, name)


def _topology_entry(w: _Walker, node: Node, path: str) -> TopologyEntry | None:
    m = w.mapping(node, path, ("sysid", "scheme", "leaders"), ("sysid", "scheme"))
    if m is None:
        return None
    sysid = w.sysid(m["sysid"], f"{path}.sysid") if "sysid" in m else None
    scheme = w.text(m["scheme"], f"{path}.scheme", SCHEMES) if "scheme" in m else None
    leaders: tuple[int, ...] | None = ()
    if "leaders" in m:
        leaders = _leaders(w, m["leaders"], f"{path}.leaders")
    if sysid is None or scheme is None or leaders is None:
        return None
    need = {"leader": 0, "l-alpha": 1, "l-l": 2}[scheme]
    if len(leaders) != need:
        w.err(
            f"{path}.leaders",
            m.get("leaders", node),
            "leader count",
            f"scheme {scheme} needs {need} leader(s), got {len(leaders)}",
            sysid,
        )
        return None
    return TopologyEntry(sysid, scheme, leaders)


def _leaders(w: _Walker, node: Node, path: str) -> tuple[int, ...] | None:
    items = w.sequence(node, path, "sysids")
    if items is None:
        return None
    vals = [w.sysid(it, f"{path}[{i}]") for i, it in enumerate(items)]
    if any(v is None for v in vals):
        return None
    return tuple(v for v in vals if v is not None)


_SLOT_REQUIRED = {"leader": (), "l-alpha": ("l_m", "alpha_deg"), "l-l": ("l1_m", "l2_m", "beta_deg")}


def _slot(w: _Walker, node: Node, path: str, topo: dict[int, TopologyEntry]) -> SlotSpec | None:
    if not isinstance(node, MappingNode):
        w.err(path, node, "type", f"must be a mapping (sysid and slot parameters), got {_kind(node)}")
        return None
    sysid_node = next((v for k, v in node.value if isinstance(k, ScalarNode) and k.value == "sysid"), None)
    if sysid_node is None:
        w.err(path, node, "required", "missing required key 'sysid'")
        return None
    sysid = w.sysid(sysid_node, f"{path}.sysid")
    if sysid is None:
        return None
    entry = topo.get(sysid)
    if entry is None:
        w.err(path, node, "known ids", f"sysid {sysid} has no topology entry", sysid)
        return None
    keys = SLOT_KEYS[entry.scheme]
    m = w.mapping(node, path, ("sysid", "scheme", "leaders", *keys), _SLOT_REQUIRED[entry.scheme])
    if m is None:
        return None
    ok = True
    if "scheme" in m:
        sch = w.text(m["scheme"], f"{path}.scheme", SCHEMES)
        if sch is not None and sch != entry.scheme:
            w.err(
                f"{path}.scheme",
                m["scheme"],
                "topology",
                f"scheme {sch} differs from the topology's {entry.scheme} (formations share the topology)",
                sysid,
            )
            ok = False
    if "leaders" in m:
        lead = _leaders(w, m["leaders"], f"{path}.leaders")
        if lead is not None and lead != entry.leaders:
            w.err(
                f"{path}.leaders",
                m["leaders"],
                "topology",
                f"leaders {list(lead)} differ from the topology's {list(entry.leaders)} "
                "(formations share the topology)",
                sysid,
            )
            ok = False
    vals: list[float | None]
    if entry.scheme == "leader":
        off = w.vector(m["offset_m"], f"{path}.offset_m", 3) if "offset_m" in m else (0.0, 0.0, 0.0)
        psi = w.number(m["psi_deg"], f"{path}.psi_deg") if "psi_deg" in m else 0.0
        vals = [*(off or (None, None, None)), psi]
    else:
        defaults = {"z_m": 0.0, "psi_deg": 0.0}
        vals = [w.number(m[k], f"{path}.{k}") if k in m else defaults.get(k) for k in keys]
    if not ok or any(v is None for v in vals):
        return None
    params = _v4(tuple(v for v in vals if v is not None))
    assert params is not None
    return SlotSpec(sysid, entry.scheme, entry.leaders, params)


def _formation(
    w: _Walker, name: str, node: Node, path: str, topo: dict[int, TopologyEntry]
) -> FormationSpec | None:
    m = w.mapping(node, path, ("slots", "min_separation_m"), ("slots",))
    if m is None:
        return None
    sep: float | None = None
    if "min_separation_m" in m:
        sep = w.number(m["min_separation_m"], f"{path}.min_separation_m", lo=0.0)
        if sep is None:
            return None
    if "slots" not in m:
        return None
    nodes = w.sequence(m["slots"], f"{path}.slots", "slots")
    if nodes is None:
        return None
    slots = [_slot(w, nd, f"{path}.slots[{i}]", topo) for i, nd in enumerate(nodes)]
    if any(s is None for s in slots):
        return None
    return FormationSpec(name, tuple(s for s in slots if s is not None), sep)


def _timeline_entry(w: _Walker, node: Node, path: str) -> TimelineEntry | None:
    m = w.mapping(node, path, ("formation", "transition_s", "at_s", "on_command"), ("formation",))
    if m is None:
        return None
    has_at, has_cmd = "at_s" in m, "on_command" in m
    if has_at == has_cmd:
        w.err(path, node, "trigger", "give exactly one of 'at_s' (mission time) or 'on_command' (label)")
        return None
    form = w.name(m["formation"], f"{path}.formation") if "formation" in m else None
    tr = w.number(m["transition_s"], f"{path}.transition_s", lo=0.0) if "transition_s" in m else 0.0
    at = w.number(m["at_s"], f"{path}.at_s", lo=0.0) if has_at else None
    cmd = w.name(m["on_command"], f"{path}.on_command") if has_cmd else None
    if form is None or tr is None or (has_at and at is None) or (has_cmd and cmd is None):
        return None
    return TimelineEntry(form, tr, at, cmd)


def _waypoint(w: _Walker, node: Node, path: str) -> Waypoint | None:
    m = w.mapping(node, path, ("to_m", "speed_mps"), ("to_m", "speed_mps"))
    if m is None or "to_m" not in m or "speed_mps" not in m:
        return None
    to = _v3(w.vector(m["to_m"], f"{path}.to_m", 3, ("e4", "e4", "f32")))
    speed = w.number(m["speed_mps"], f"{path}.speed_mps", lo=0.0, lo_open=True)
    if to is None or speed is None:
        return None
    return Waypoint(to, speed)


def _path(w: _Walker, node: Node, path: str) -> PathSpec | None:
    m = w.mapping(node, path, ("start_m", "psi_deg", "velocity_mps", "waypoints", "blend_s"))
    if m is None:
        return None
    if ("velocity_mps" in m) == ("waypoints" in m):
        w.err(path, node, "path kind", "give exactly one of 'velocity_mps' (straight line) or 'waypoints'")
        return None
    start = _v3(w.vector(m["start_m"], f"{path}.start_m", 3, ("e4", "e4", "f32"))) if "start_m" in m else None
    psi = w.number(m["psi_deg"], f"{path}.psi_deg") if "psi_deg" in m else 0.0
    if "blend_s" in m and "waypoints" not in m:
        w.err(f"{path}.blend_s", m["blend_s"], "path kind", "blend_s applies to waypoint paths only")
        return None
    blend = (
        w.number(m["blend_s"], f"{path}.blend_s", lo=0.0, lo_open=True) if "blend_s" in m else DEFAULT_BLEND_S
    )
    vel = None
    wps: list[Waypoint] = []
    if "velocity_mps" in m:
        vel = _v3(w.vector(m["velocity_mps"], f"{path}.velocity_mps", 3))
        if vel is None:
            return None
    else:
        nodes = w.sequence(m["waypoints"], f"{path}.waypoints", "waypoints")
        if nodes is None:
            return None
        if not nodes:
            w.err(f"{path}.waypoints", m["waypoints"], "length", "needs at least one waypoint")
            return None
        wps = w.each(nodes, f"{path}.waypoints", _waypoint)
        if len(wps) != len(nodes):
            return None
    if ("start_m" in m and start is None) or psi is None or blend is None:
        return None
    return PathSpec(start, psi, vel, tuple(wps), blend)


def _gains_entry(w: _Walker, scheme: str, node: Node, path: str) -> GainsSpec | None:
    m = w.mapping(node, path, ("lambda", "k", "delta"), ("lambda", "k", "delta"))
    if m is None or len(m) != 3:
        return None
    vals = [_v4(w.vector(m[k], f"{path}.{k}", 4)) for k in ("lambda", "k", "delta")]
    lam, k, delta = vals
    if lam is None or k is None or delta is None:
        return None
    for key, vec in zip(("lambda", "k", "delta"), vals, strict=True):
        assert vec is not None
        for i, v in enumerate(vec):
            if v <= 0.0:
                w.err(f"{path}.{key}[{i}]", m[key], "range", f"gains must be positive, got {v:g}")
                return None
    return GainsSpec(scheme, lam, k, delta)


def _control(w: _Walker, node: Node, path: str) -> ControlSpec | None:
    m = w.mapping(node, path, ("rate_hz", "gains", "lalpha_frame"))
    if m is None:
        return None
    frame: str | None = "body"
    if "lalpha_frame" in m:
        frame = w.text(m["lalpha_frame"], f"{path}.lalpha_frame", LALPHA_FRAMES)
    rate = w.number(m["rate_hz"], f"{path}.rate_hz", lo=0.0, lo_open=True) if "rate_hz" in m else 100.0
    preset: str | None = "rate"
    gains: list[GainsSpec] = []
    if "gains" in m:
        gnode = m["gains"]
        gp = f"{path}.gains"
        if isinstance(gnode, ScalarNode):
            preset = w.text(gnode, gp, GAIN_PRESETS)
        else:
            g = w.mapping(gnode, gp, ("preset", *SCHEMES))
            if g is None:
                return None
            if "preset" in g:
                preset = w.text(g["preset"], f"{gp}.preset", GAIN_PRESETS)
            for scheme in g:  # file order (the model keeps it, so that dump/encode round-trip exactly)
                if scheme in SCHEMES:
                    ge = _gains_entry(w, scheme, g[scheme], f"{gp}.{scheme}")
                    if ge is None:
                        return None
                    gains.append(ge)
    if rate is None or preset is None or frame is None:
        return None
    return ControlSpec(rate, preset, tuple(gains), frame)


def _wind_knot(w: _Walker, node: Node, path: str) -> WindKnot | None:
    m = w.mapping(node, path, ("t_s", "velocity_mps"), ("t_s", "velocity_mps"))
    if m is None or len(m) != 2:
        return None
    t = w.number(m["t_s"], f"{path}.t_s", None, lo=0.0)
    v = _v3(w.vector(m["velocity_mps"], f"{path}.velocity_mps", 3, None))
    return None if t is None or v is None else WindKnot(t, v)


def _vehicle_condition(w: _Walker, node: Node, path: str) -> VehicleCondition | None:
    m = w.mapping(node, path, ("sysid", "mass_scale", "wind_gain"), ("sysid",))
    if m is None or "sysid" not in m:
        return None
    sysid = w.sysid(m["sysid"], f"{path}.sysid")
    ms = (
        w.number(m["mass_scale"], f"{path}.mass_scale", None, lo=0.0, lo_open=True)
        if "mass_scale" in m
        else None
    )
    wg = w.number(m["wind_gain"], f"{path}.wind_gain", None, lo=0.0) if "wind_gain" in m else 1.0
    if sysid is None or wg is None or ("mass_scale" in m and ms is None):
        return None
    return VehicleCondition(sysid, ms, wg)


def _simulation(w: _Walker, node: Node, path: str) -> SimulationSpec | None:
    m = w.mapping(
        node, path, ("duration_s", "wind", "mass_scale", "vehicles", "commands", "delay_ticks", "substeps")
    )
    if m is None:
        return None
    dur = (
        w.number(m["duration_s"], f"{path}.duration_s", None, lo=0.0, lo_open=True, hi=3600.0)
        if "duration_s" in m
        else None
    )
    ms = (
        w.number(m["mass_scale"], f"{path}.mass_scale", None, lo=0.0, lo_open=True)
        if "mass_scale" in m
        else 1.0
    )
    delay = w.integer(m["delay_ticks"], f"{path}.delay_ticks", 0, 1000) if "delay_ticks" in m else 0
    sub = w.integer(m["substeps"], f"{path}.substeps", 1, 100) if "substeps" in m else 1
    wind = w.each(
        w.sequence(m["wind"], f"{path}.wind", "wind knots") if "wind" in m else [], f"{path}.wind", _wind_knot
    )
    veh = w.each(
        w.sequence(m["vehicles"], f"{path}.vehicles", "vehicle conditions") if "vehicles" in m else [],
        f"{path}.vehicles",
        _vehicle_condition,
    )
    cmds: list[CommandTime] = []
    if "commands" in m:
        cm = m["commands"]
        if not isinstance(cm, MappingNode):
            w.err(f"{path}.commands", cm, "type", "must be a mapping of command label -> time [s]")
        else:
            seen: set[str] = set()
            for k, v in cm.value:
                label = w.name(k, f"{path}.commands")
                if label is None:
                    continue
                kp = f"{path}.commands.{label}"
                w.mark(kp, k)
                if label in seen:
                    w.err(kp, k, "duplicate key", f"command {label!r} appears twice")
                    continue
                seen.add(label)
                t = w.number(v, kp, None, lo=0.0)
                if t is not None:
                    cmds.append(CommandTime(label, t))
    if ("duration_s" in m and dur is None) or ms is None or delay is None or sub is None:
        return None
    return SimulationSpec(dur, tuple(wind), ms, tuple(veh), tuple(cmds), delay, sub)


def _mission(w: _Walker, root: Node) -> Mission | None:
    m = w.mapping(root, "", TOP_KEYS, TOP_REQUIRED)
    if m is None:
        return None
    if "format_version" in m:
        fv = w.scalar(m["format_version"])
        if fv != FORMAT_VERSION or isinstance(fv, bool):
            w.err(
                "format_version",
                m["format_version"],
                "format_version",
                f"this heliform reads format_version {FORMAT_VERSION}, "
                f"the file says {_show(m['format_version'], fv)}",
            )
            return None
    name = w.name(m["name"], "name") if "name" in m else None
    fleet = (
        w.each(w.sequence(m["fleet"], "fleet", "helicopters"), "fleet", _fleet_member) if "fleet" in m else []
    )
    topo_list = (
        w.each(w.sequence(m["topology"], "topology", "topology entries"), "topology", _topology_entry)
        if "topology" in m
        else []
    )
    topo: dict[int, TopologyEntry] = {}
    for i, t in enumerate(topo_list):
        if t.sysid in topo:
            w.err(
                f"topology[{i}]",
                w.lines.get(f"topology[{i}]"),
                "unique ids",
                f"sysid {t.sysid} has two topology entries",
                t.sysid,
            )
        topo[t.sysid] = t
    formations: list[FormationSpec] = []
    if "formations" in m:
        fnode = m["formations"]
        if not isinstance(fnode, MappingNode):
            w.err(
                "formations",
                fnode,
                "type",
                f"must be a mapping of formation name -> formation, got {_kind(fnode)}",
            )
        else:
            seen: set[str] = set()
            for k, v in fnode.value:
                fname = w.name(k, "formations")
                if fname is None:
                    continue
                fp = f"formations.{fname}"
                w.mark(fp, k)
                if fname in seen:
                    w.err(fp, k, "duplicate key", f"formation {fname!r} is defined twice")
                    continue
                seen.add(fname)
                f = _formation(w, fname, v, fp, topo)
                if f is not None:
                    formations.append(f)
            if not fnode.value:
                w.err("formations", fnode, "length", "needs at least one formation")
    initial = w.name(m["initial_formation"], "initial_formation") if "initial_formation" in m else None
    timeline = (
        w.each(w.sequence(m["timeline"], "timeline", "timeline entries"), "timeline", _timeline_entry)
        if "timeline" in m
        else []
    )
    path = _path(w, m["path"], "path") if "path" in m else None
    control = _control(w, m["control"], "control") if "control" in m else ControlSpec()
    sep = (
        w.number(m["min_separation_m"], "min_separation_m", lo=0.0)
        if "min_separation_m" in m
        else DEFAULT_MIN_SEPARATION_M
    )
    sim = _simulation(w, m["simulation"], "simulation") if "simulation" in m else None
    if w.problems or path is None or control is None or sep is None or initial is None:
        return None
    # The model keeps the topology in fleet order (the item encoding carries it in the MEMBER items).
    rank = {f.sysid: i for i, f in enumerate(fleet)}
    order = sorted(range(len(topo_list)), key=lambda i: rank.get(topo_list[i].sysid, len(rank)))
    if order != sorted(order):  # renumber the topology[i] key paths to match
        moved = {f"topology[{old}]": f"topology[{new}]" for new, old in enumerate(order)}
        renamed = {}
        for key, line in w.lines.items():
            head, bracket, rest = key.partition("]")
            if head + bracket in moved:
                renamed[moved[head + bracket] + rest] = line
            else:
                renamed[key] = line
        w.lines = renamed
        topo_list = [topo_list[i] for i in order]
    return Mission(
        fleet=tuple(fleet),
        topology=tuple(topo_list),
        formations=tuple(formations),
        initial_formation=initial,
        path=path,
        timeline=tuple(timeline),
        control=control,
        min_separation_m=sep,
        name=name,
        format_version=FORMAT_VERSION,
        simulation=sim,
    )


def parse(text: str, file: str | None = None) -> tuple[Mission, SourceMap]:
    """Schema-check a mission file's text and build the model (no semantic checks: see :func:`loads`)."""
    w = _Walker(file)
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = int(mark.line) + 1 if mark is not None else None
        msg = " ".join(str(s) for s in (exc.context, exc.problem) if s)
        raise MissionError([Problem("", "yaml syntax", msg or str(exc), line, file)]) from None
    except yaml.YAMLError as exc:
        raise MissionError([Problem("", "yaml syntax", str(exc), None, file)]) from None
    except RecursionError:
        raise MissionError(
            [Problem("", "yaml syntax", "the document is nested too deeply", None, file)]
        ) from None
    if root is None:
        raise MissionError([Problem("", "required", "the file is empty", 1, file)])
    try:
        mission = _mission(w, root)
    except RecursionError:
        w.err("", root, "yaml syntax", "the document is nested too deeply")
        mission = None
    if mission is None or w.problems:
        if not w.problems:  # pragma: no cover - every None path reports
            w.err("", root, "schema", "not a valid mission")
        raise MissionError(w.problems)
    return mission, SourceMap(file, dict(w.lines))


def loads(text: str, file: str | None = None) -> Mission:
    """Parse and fully validate a mission file's text. Raises :class:`MissionError` and nothing else."""
    from .validate import check

    mission, source = parse(text, file)
    check(mission, source)
    return mission


def _read(path: str | Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionError([Problem("", "read", f"cannot read the file: {exc}", None, str(path))]) from None


def load_file(path: str | Path) -> Mission:
    """Read, parse and validate a mission file (errors name ``path``)."""
    return loads(_read(path), str(path))


def load_file_advised(path: str | Path) -> tuple[Mission, list[Problem]]:
    """:func:`load_file`, and the advice on the valid mission (:func:`mission.advice.advise`, with lines)."""
    from .advice import advise
    from .validate import check

    mission, source = parse(_read(path), str(path))
    check(mission, source)
    return mission, advise(mission, source)
