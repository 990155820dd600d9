"""The mission proper as MAVLink mission items (MISSION_ITEM_INT), and back: ``encode`` / ``decode``.

Encoding version 1 (``format_version`` of the header). Every item: ``mission_type`` 0 (MISSION),
``autocontinue`` 1, ``current`` 1 for seq 0 else 0; ``frame`` 2 (MAV_FRAME_MISSION) except PATH and
WAYPOINT, which use 1 (MAV_FRAME_LOCAL_NED: x/y in 1e-4 m, z in m, our frame {0}). Integers travel in
x/y (int32) or as small integral floats; real numbers in param1..4 and z as float32 and are decoded as the
shortest decimal that maps to that float32 (exact for the numbers the loader accepts, see
`mission.numbers`). NaN marks an absent optional number. Items come in exactly this order:

========  =========  =============================================  ====================================
cmd       record     param1..param4                                 x / y / z
========  =========  =============================================  ====================================
31010 U1  HEADER     format_version, n_fleet, n_forms, n_timeline   x CRC-32 of items 1..N-1 (signed),
          (seq 0)                                                   y N (all items), z n_waypoints
31003 W4  CONTROL    rate_hz, gains preset (0 rate, 1 paper),       x 0, y l-alpha frame (0 body,
                     initial formation index, min_separation_m      1 heading)
31003 W4  GAINS      4 values of one vector (3 items per scheme)    x 1 + scheme (0 leader, 1 l-alpha,
                                                                    2 l-l), y 0 lambda, 1 k, 2 delta
31000 W1  PATH       kind (0 straight, 1 waypoints), psi_deg,       x, y start [1e-4 m], z start z [m]
                     blend_s (NaN if straight), has_start (0/1)     frame 1 (LOCAL_NED)
31002 W3  VELOCITY   vx, vy, vz [m/s] (straight paths only)
31001 W2  WAYPOINT   speed_mps of the leg ending here               x, y to [1e-4 m], z to z; frame 1
31011 U2  MEMBER     start x, y, z [m], start psi_deg               x sysid, y scheme | leader_a << 8
                                                                    | leader_b << 16 (topology)
31012 U3  FORMATION  min_separation_m (NaN: default), n_slots       x formation index (file order)
31013 U4  SLOT       the slot's 4 parameters, file units (deg)      x formation index, y sysid
31014 U5  TIMELINE   at_s (NaN: on command), transition_s           x entry index, y formation index
31004 W5  TEXT       target (0 mission, 1 member, 2 formation,      x, y 8 UTF-8 bytes, little-endian,
                     3 command label), target index, chunk, length  zero-padded
========  =========  =============================================  ====================================

U1..U5: MAV_CMD_USER_1..5 (31010..31014); W1..W5: MAV_CMD_WAYPOINT_USER_1..5 (31000..31004).

``decode(encode(m)) == m.proper()``: everything but the ``simulation`` section round-trips exactly,
names included. ``decode`` checks the layout, counts and CRC and raises :class:`MissionError` (rule
``item encoding``) for anything else; it never raises another exception type.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from heliform_core.mission_item import MissionItem

from .model import (
    FORMAT_VERSION,
    GAIN_PRESETS,
    LALPHA_FRAMES,
    MAX_NAME_BYTES,
    SCHEMES,
    ControlSpec,
    FleetMember,
    FormationSpec,
    GainsSpec,
    Mission,
    MissionError,
    PathSpec,
    Problem,
    SlotSpec,
    TimelineEntry,
    TopologyEntry,
    Waypoint,
)
from .numbers import INT32_MAX, INT32_MIN, from_e4, from_f32, survives_e4, survives_f32, to_e4, to_f32

HEADER = 31010  # MAV_CMD_USER_1
MEMBER = 31011  # MAV_CMD_USER_2
FORMATION = 31012  # MAV_CMD_USER_3
SLOT = 31013  # MAV_CMD_USER_4
TIMELINE = 31014  # MAV_CMD_USER_5
PATH = 31000  # MAV_CMD_WAYPOINT_USER_1
WAYPOINT = 31001  # MAV_CMD_WAYPOINT_USER_2
VELOCITY = 31002  # MAV_CMD_WAYPOINT_USER_3
CONTROL = 31003  # MAV_CMD_WAYPOINT_USER_4 (x = 0: control, x = 1 + scheme: gains)
TEXT = 31004  # MAV_CMD_WAYPOINT_USER_5

FRAME_LOCAL_NED = 1
FRAME_MISSION = 2
MISSION_TYPE_MISSION = 0
TEXT_MISSION, TEXT_MEMBER, TEXT_FORMATION, TEXT_COMMAND = range(4)
_NAN = math.nan


_FIELDS = (
    "seq",
    "frame",
    "command",
    "current",
    "autocontinue",
    "param1",
    "param2",
    "param3",
    "param4",
    "x",
    "y",
    "z",
    "mission_type",
)


def to_mavlink_kwargs(item: MissionItem, target_system: int, target_component: int) -> dict[str, Any]:
    """Keyword arguments of pymavlink's ``MAVLink_mission_item_int_message`` / ``mission_item_int_send``."""
    kw: dict[str, Any] = {"target_system": target_system, "target_component": target_component}
    kw.update({k: getattr(item, k) for k in _FIELDS})
    return kw


def from_mavlink(msg: Any) -> MissionItem:
    """A :class:`MissionItem` from a MISSION_ITEM_INT message object (or anything with those attributes)."""
    vals = {k: getattr(msg, k) for k in _FIELDS}
    if isinstance(msg, Mapping):  # pragma: no cover - convenience for dicts
        vals = {k: msg[k] for k in _FIELDS}
    for k in ("param1", "param2", "param3", "param4", "z"):
        vals[k] = to_f32(float(vals[k]))
    for k in ("seq", "frame", "command", "current", "autocontinue", "x", "y", "mission_type"):
        vals[k] = int(vals[k])
    return MissionItem(**vals)


# ---- encoding ------------------------------------------------------------------------------------
class _Encoder:
    def __init__(self) -> None:
        self.items: list[tuple[int, int, tuple[float, float, float, float], int, int, float]] = []

    def add(
        self,
        command: int,
        params: Sequence[float] = (),
        x: int = 0,
        y: int = 0,
        z: float = 0.0,
        frame: int = FRAME_MISSION,
        what: str = "",
    ) -> None:
        p = [*params, 0.0, 0.0, 0.0, 0.0][:4]
        for i, v in enumerate([*p, z]):
            if not math.isnan(v) and not survives_f32(v):
                raise MissionError(
                    [
                        Problem(
                            what,
                            "float32 decimal",
                            f"value {v!r} (param {i + 1 if i < 4 else 'z'}) does not survive float32; "
                            "use at most 6 significant digits",
                        )
                    ]
                )
        for v in (x, y):
            if not INT32_MIN <= v <= INT32_MAX:
                raise MissionError([Problem(what, "0.1 mm grid", f"{v} does not fit an int32")])
        self.items.append((command, frame, (p[0], p[1], p[2], p[3]), x, y, z))

    def e4(self, v: float, what: str) -> int:
        if not survives_e4(v):
            raise MissionError(
                [Problem(what, "0.1 mm grid", f"{v!r} is not a multiple of 0.0001 m within +-214 km")]
            )
        return to_e4(v)

    def text(self, kind: int, index: int, s: str, what: str) -> None:
        data = s.encode("utf-8")
        if not 0 < len(data) <= MAX_NAME_BYTES:
            raise MissionError([Problem(what, "name", f"{s!r} must be 1..{MAX_NAME_BYTES} UTF-8 bytes")])
        for c in range(0, len(data), 8):
            chunk = data[c : c + 8].ljust(8, b"\0")
            x, y = struct.unpack("<ii", chunk)
            self.add(TEXT, (kind, index, c // 8, len(data)), x, y, what=what)


def _topo_word(t: TopologyEntry) -> int:
    word = SCHEMES.index(t.scheme)
    for j, lead in enumerate(t.leaders):
        word |= lead << (8 * (j + 1))
    return word


def encode(mission: Mission) -> list[MissionItem]:
    """The mission proper as MISSION_ITEM_INT items (layout: module doc). Raises :class:`MissionError`."""
    m = mission
    e = _Encoder()
    form_index = {f.name: i for i, f in enumerate(m.formations)}
    if m.initial_formation not in form_index:
        raise MissionError([Problem("initial_formation", "known formation", "is not defined")])
    e.add(
        CONTROL,
        (
            m.control.rate_hz,
            GAIN_PRESETS.index(m.control.gains_preset),
            form_index[m.initial_formation],
            m.min_separation_m,
        ),
        0,
        LALPHA_FRAMES.index(m.control.lalpha_frame),
        what="control",
    )
    for g in m.control.gains:
        for vi, vec in enumerate((g.lam, g.k, g.delta)):
            e.add(CONTROL, vec, 1 + SCHEMES.index(g.scheme), vi, what=f"control.gains.{g.scheme}")
    p = m.path
    start = p.start_m or (0.0, 0.0, 0.0)
    e.add(
        PATH,
        (
            0 if p.velocity_mps is not None else 1,
            p.psi_deg,
            _NAN if p.velocity_mps is not None else p.blend_s,
            1 if p.start_m is not None else 0,
        ),
        e.e4(start[0], "path.start_m[0]"),
        e.e4(start[1], "path.start_m[1]"),
        start[2],
        FRAME_LOCAL_NED,
        "path",
    )
    if p.velocity_mps is not None:
        e.add(VELOCITY, p.velocity_mps, what="path.velocity_mps")
    for i, w in enumerate(p.waypoints):
        wp = f"path.waypoints[{i}]"
        e.add(
            WAYPOINT, (w.speed_mps,), e.e4(w.to_m[0], wp), e.e4(w.to_m[1], wp), w.to_m[2], FRAME_LOCAL_NED, wp
        )
    topo = {t.sysid: t for t in m.topology}
    if set(topo) != {f.sysid for f in m.fleet} or len(topo) != len(m.topology):
        raise MissionError([Problem("topology", "topology", "must have exactly one entry per fleet member")])
    for i, f in enumerate(m.fleet):
        e.add(MEMBER, (*f.start_m, f.psi_deg), f.sysid, _topo_word(topo[f.sysid]), what=f"fleet[{i}]")
    for fi, form in enumerate(m.formations):
        fp = f"formations.{form.name}"
        sep = _NAN if form.min_separation_m is None else form.min_separation_m
        e.add(FORMATION, (sep, len(form.slots)), fi, what=fp)
        for si, s in enumerate(form.slots):
            e.add(SLOT, s.params, fi, s.sysid, what=f"{fp}.slots[{si}]")
    for ti, t in enumerate(m.timeline):
        if t.formation not in form_index:
            raise MissionError(
                [Problem(f"timeline[{ti}]", "known formation", f"{t.formation!r} is not defined")]
            )
        at = _NAN if t.at_s is None else t.at_s
        e.add(TIMELINE, (at, t.transition_s), ti, form_index[t.formation], what=f"timeline[{ti}]")
    if m.name is not None:
        e.text(TEXT_MISSION, 0, m.name, "name")
    for i, f in enumerate(m.fleet):
        if f.name is not None:
            e.text(TEXT_MEMBER, i, f.name, f"fleet[{i}].name")
    for fi, form in enumerate(m.formations):
        e.text(TEXT_FORMATION, fi, form.name, f"formations.{form.name}")
    for ti, t in enumerate(m.timeline):
        if t.on_command is not None:
            e.text(TEXT_COMMAND, ti, t.on_command, f"timeline[{ti}].on_command")
    body = [
        MissionItem(
            seq, frame, cmd, 0, 1, to_f32(pp[0]), to_f32(pp[1]), to_f32(pp[2]), to_f32(pp[3]), x, y, to_f32(z)
        )
        for seq, (cmd, frame, pp, x, y, z) in enumerate(e.items, start=1)
    ]
    crc = zlib.crc32(b"".join(it.packed() for it in body))
    crc_signed = crc - 2**32 if crc > INT32_MAX else crc
    header = MissionItem(
        0,
        FRAME_MISSION,
        HEADER,
        1,
        1,
        float(FORMAT_VERSION),
        float(len(m.fleet)),
        float(len(m.formations)),
        float(len(m.timeline)),
        crc_signed,
        len(body) + 1,
        float(len(p.waypoints)),
    )
    return [header, *body]


# ---- decoding ------------------------------------------------------------------------------------
class _Bad(Exception):
    def __init__(self, index: int, msg: str) -> None:
        self.index = index
        self.msg = msg


def _int(v: float, index: int, what: str, lo: int, hi: int) -> int:
    if not (math.isfinite(v) and v == int(v) and lo <= int(v) <= hi):
        raise _Bad(index, f"{what} must be an integer in {lo}..{hi}, got {v!r}")
    return int(v)


def _real(v: float, index: int, what: str, optional: bool = False) -> float | None:
    if math.isnan(v) and optional:
        return None
    if not math.isfinite(v):
        raise _Bad(index, f"{what} must be finite, got {v!r}")
    return from_f32(v)


def _req(v: float, index: int, what: str) -> float:
    r = _real(v, index, what)
    assert r is not None
    return r


class _Cursor:
    def __init__(self, items: Sequence[MissionItem]) -> None:
        self.items = items
        self.i = 1

    def peek(self) -> MissionItem | None:
        return self.items[self.i] if self.i < len(self.items) else None

    def take(self, command: int, what: str, frame: int = FRAME_MISSION) -> MissionItem:
        it = self.peek()
        if it is None:
            raise _Bad(self.i, f"the list ends where a {what} item was expected")
        if it.command != command:
            raise _Bad(self.i, f"expected a {what} item (command {command}), got command {it.command}")
        if it.frame != frame:
            raise _Bad(self.i, f"{what} item has frame {it.frame}, expected {frame}")
        self.i += 1
        return it


def _check_items(items: Sequence[MissionItem]) -> None:
    if not items:
        raise _Bad(0, "the item list is empty")
    for i, it in enumerate(items):
        if not isinstance(it, MissionItem):
            raise _Bad(i, f"not a MissionItem: {type(it).__name__}")
        if it.seq != i:
            raise _Bad(i, f"seq {it.seq} where {i} was expected (items must be in order)")
        if it.mission_type != MISSION_TYPE_MISSION:
            raise _Bad(i, f"mission_type {it.mission_type}, expected 0 (MISSION)")
        if it.current != (1 if i == 0 else 0) or it.autocontinue != 1:
            raise _Bad(i, "current must be 1 on seq 0 only, and autocontinue 1")
        for k in ("param1", "param2", "param3", "param4", "z"):
            v = getattr(it, k)
            if not isinstance(v, float | int) or isinstance(v, bool):
                raise _Bad(i, f"{k} is not a number")
        for k in ("x", "y"):
            v = getattr(it, k)
            if not isinstance(v, int) or isinstance(v, bool) or not INT32_MIN <= v <= INT32_MAX:
                raise _Bad(i, f"{k} is not an int32")


def _decode(items: Sequence[MissionItem]) -> Mission:
    _check_items(items)
    h = items[0]
    if h.command != HEADER or h.frame != FRAME_MISSION:
        raise _Bad(0, f"the first item must be the header (command {HEADER})")
    version = _int(h.param1, 0, "format_version", 0, 2**24)
    if version != FORMAT_VERSION:
        raise _Bad(0, f"encoding format_version {version}; this heliform reads {FORMAT_VERSION}")
    n_fleet = _int(h.param2, 0, "n_fleet", 0, 254)
    n_forms = _int(h.param3, 0, "n_formations", 0, 255)
    n_time = _int(h.param4, 0, "n_timeline", 0, 255)
    n_wp = _int(h.z, 0, "n_waypoints", 0, 255)
    if h.y != len(items):
        raise _Bad(0, f"the header announces {h.y} items, the list has {len(items)}")
    crc = zlib.crc32(b"".join(it.packed() for it in items[1:]))
    if (crc - 2**32 if crc > INT32_MAX else crc) != h.x:
        raise _Bad(0, "CRC-32 mismatch: the items were changed or reordered")
    c = _Cursor(items)
    ctl = c.take(CONTROL, "CONTROL")
    if ctl.x != 0:
        raise _Bad(1, "the CONTROL item must have x = 0")
    rate = _req(ctl.param1, 1, "rate_hz")
    preset = GAIN_PRESETS[_int(ctl.param2, 1, "gains preset", 0, len(GAIN_PRESETS) - 1)]
    initial = _int(ctl.param3, 1, "initial formation index", 0, max(0, n_forms - 1))
    sep = _req(ctl.param4, 1, "min_separation_m")
    if not 0 <= ctl.y < len(LALPHA_FRAMES):
        raise _Bad(1, f"CONTROL item y = {ctl.y} is no l-alpha frame (0 body, 1 heading)")
    lalpha_frame = LALPHA_FRAMES[ctl.y]
    gains: list[GainsSpec] = []
    while (it := c.peek()) is not None and it.command == CONTROL:
        vecs = []
        scheme_x = it.x
        if not 1 <= scheme_x <= len(SCHEMES) or any(g.scheme == SCHEMES[scheme_x - 1] for g in gains):
            raise _Bad(c.i, f"GAINS item with bad or repeated scheme code x = {scheme_x}")
        for vi in range(3):
            g = c.take(CONTROL, "GAINS")
            if g.x != scheme_x or g.y != vi:
                raise _Bad(c.i - 1, f"GAINS items must come as lambda, k, delta of one scheme (x={scheme_x})")
            vecs.append(tuple(_req(v, c.i - 1, "gain") for v in (g.param1, g.param2, g.param3, g.param4)))
        lam, k, delta = (tuple(v) for v in vecs)
        gains.append(GainsSpec(SCHEMES[scheme_x - 1], lam, k, delta))  # type: ignore[arg-type]
    pi = c.i
    pit = c.take(PATH, "PATH", FRAME_LOCAL_NED)
    kind = _int(pit.param1, pi, "path kind", 0, 1)
    psi = _req(pit.param2, pi, "path psi_deg")
    has_start = _int(pit.param4, pi, "has_start", 0, 1)
    start = (from_e4(pit.x), from_e4(pit.y), _req(pit.z, pi, "start z")) if has_start else None
    vel = None
    wps: list[Waypoint] = []
    if kind == 0:
        if n_wp:
            raise _Bad(pi, "a straight path has no waypoints")
            # (blend_s is NaN for straight paths)
        v = c.take(VELOCITY, "VELOCITY")
        vel = (_req(v.param1, c.i - 1, "vx"), _req(v.param2, c.i - 1, "vy"), _req(v.param3, c.i - 1, "vz"))
        blend = PathSpec().blend_s
    else:
        blend = _req(pit.param3, pi, "blend_s")
        for _ in range(n_wp):
            w = c.take(WAYPOINT, "WAYPOINT", FRAME_LOCAL_NED)
            wps.append(
                Waypoint(
                    (from_e4(w.x), from_e4(w.y), _req(w.z, c.i - 1, "z")), _req(w.param1, c.i - 1, "speed")
                )
            )
    fleet: list[FleetMember] = []
    topo: list[TopologyEntry] = []
    for _ in range(n_fleet):
        mi = c.i
        it = c.take(MEMBER, "MEMBER")
        sysid = it.x
        if not 1 <= sysid <= 254:
            raise _Bad(mi, f"sysid {sysid} outside 1..254")
        word = it.y
        if word < 0 or word >> 24:
            raise _Bad(mi, "bad topology word")
        code = word & 0xFF
        if code >= len(SCHEMES):
            raise _Bad(mi, f"unknown scheme code {code}")
        scheme = SCHEMES[code]
        need = {"leader": 0, "l-alpha": 1, "l-l": 2}[scheme]
        leaders = tuple((word >> (8 * (j + 1))) & 0xFF for j in range(need))
        if any(not 1 <= ld <= 254 for ld in leaders) or word >> (8 * (need + 1)):
            raise _Bad(mi, "bad leaders in the topology word")
        fleet.append(
            FleetMember(
                sysid,
                (_req(it.param1, mi, "x"), _req(it.param2, mi, "y"), _req(it.param3, mi, "z")),
                _req(it.param4, mi, "psi_deg"),
            )
        )
        topo.append(TopologyEntry(sysid, scheme, leaders))
    topo_by_id = {t.sysid: t for t in topo}
    if len(topo_by_id) != len(topo):
        raise _Bad(c.i - 1, "a sysid appears twice in the fleet")
    forms: list[tuple[float | None, list[SlotSpec]]] = []
    for fi in range(n_forms):
        it = c.take(FORMATION, "FORMATION")
        if it.x != fi:
            raise _Bad(c.i - 1, f"FORMATION index {it.x}, expected {fi}")
        fsep = _real(it.param1, c.i - 1, "min_separation_m", optional=True)
        n_slots = _int(it.param2, c.i - 1, "n_slots", 0, 254)
        slots = []
        for _ in range(n_slots):
            si = c.i
            s = c.take(SLOT, "SLOT")
            if s.x != fi or s.y not in topo_by_id:
                raise _Bad(
                    si,
                    f"SLOT item of formation {s.x} for sysid {s.y} (expected formation {fi}, a fleet sysid)",
                )
            t = topo_by_id[s.y]
            params = tuple(_req(v, si, "slot parameter") for v in (s.param1, s.param2, s.param3, s.param4))
            slots.append(SlotSpec(s.y, t.scheme, t.leaders, params))  # type: ignore[arg-type]
        forms.append((fsep, slots))
    timeline: list[tuple[float | None, float, int]] = []
    for ti in range(n_time):
        it = c.take(TIMELINE, "TIMELINE")
        if it.x != ti or not 0 <= it.y < n_forms:
            raise _Bad(
                c.i - 1, f"TIMELINE entry {it.x} -> formation {it.y} (expected entry {ti}, a formation)"
            )
        at = _real(it.param1, c.i - 1, "at_s", optional=True)
        timeline.append((at, _req(it.param2, c.i - 1, "transition_s"), it.y))
    texts: dict[tuple[int, int], tuple[int, dict[int, bytes]]] = {}
    while c.peek() is not None:
        ti = c.i
        it = c.take(TEXT, "TEXT")
        kind_t = _int(it.param1, ti, "text target", 0, 3)
        index = _int(it.param2, ti, "text index", 0, 255)
        chunk = _int(it.param3, ti, "chunk index", 0, MAX_NAME_BYTES // 8)
        length = _int(it.param4, ti, "text length", 1, MAX_NAME_BYTES)
        n0, chunks = texts.setdefault((kind_t, index), (length, {}))
        if n0 != length or chunk in chunks:
            raise _Bad(ti, "inconsistent or repeated TEXT chunk")
        chunks[chunk] = struct.pack("<ii", it.x, it.y)

    def text(kind_t: int, index: int, required: bool) -> str | None:
        entry = texts.pop((kind_t, index), None)
        if entry is None:
            if required:
                raise _Bad(len(items) - 1, f"missing TEXT for target {kind_t} index {index}")
            return None
        length, chunks = entry
        n_chunks = (length + 7) // 8
        if sorted(chunks) != list(range(n_chunks)):
            raise _Bad(len(items) - 1, f"TEXT target {kind_t} index {index} has missing chunks")
        data = b"".join(chunks[k] for k in range(n_chunks))
        if any(data[length:]):
            raise _Bad(len(items) - 1, "TEXT padding is not zero")
        try:
            return data[:length].decode("utf-8")
        except UnicodeDecodeError:
            raise _Bad(len(items) - 1, f"TEXT target {kind_t} index {index} is not UTF-8") from None

    mission_name = text(TEXT_MISSION, 0, False)
    fleet = [
        FleetMember(f.sysid, f.start_m, f.psi_deg, text(TEXT_MEMBER, i, False)) for i, f in enumerate(fleet)
    ]
    form_specs = tuple(
        FormationSpec(str(text(TEXT_FORMATION, fi, True)), tuple(sl), fs) for fi, (fs, sl) in enumerate(forms)
    )
    tl = []
    for ti, (at, tr, fidx) in enumerate(timeline):
        cmd = text(TEXT_COMMAND, ti, at is None)
        if at is not None and cmd is not None:
            raise _Bad(len(items) - 1, f"timeline entry {ti} has both a time and a command label")
        tl.append(TimelineEntry(form_specs[fidx].name, tr, at, cmd))
    if texts:
        raise _Bad(len(items) - 1, f"TEXT items for unknown targets {sorted(texts)}")
    if not form_specs:
        raise _Bad(0, "the mission has no formation")
    return Mission(
        fleet=tuple(fleet),
        topology=tuple(topo),
        formations=form_specs,
        initial_formation=form_specs[initial].name,
        path=PathSpec(start, psi, vel, tuple(wps), blend),
        timeline=tuple(tl),
        control=ControlSpec(rate, preset, tuple(gains), lalpha_frame),
        min_separation_m=sep,
        name=mission_name,
    )


def decode(items: Iterable[MissionItem]) -> Mission:
    """The mission an :func:`encode` item list carries.

    Raises :class:`MissionError` (rule ``item encoding``) and nothing else.
    """
    lst = list(items)
    try:
        return _decode(lst)
    except _Bad as exc:
        raise MissionError([Problem(f"items[{exc.index}]", "item encoding", exc.msg)]) from None
    except (ValueError, TypeError, OverflowError, IndexError, KeyError, struct.error) as exc:
        raise MissionError([Problem("items", "item encoding", f"malformed item list: {exc}")]) from None
