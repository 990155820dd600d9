"""MAVLink item encoding: exact round trips (file -> items -> file), pymavlink wire, tamper detection."""

from __future__ import annotations

import contextlib
import math
import zlib
from dataclasses import replace
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.plan import plan_from_items
from mission import Mission, MissionError, decode, dump, encode, load_file, parse
from mission.items import HEADER, MissionItem, from_mavlink, to_mavlink_kwargs
from mission.model import (
    GAIN_PRESETS,
    LALPHA_FRAMES,
    CommandTime,
    ControlSpec,
    FleetMember,
    FormationSpec,
    GainsSpec,
    PathSpec,
    SimulationSpec,
    SlotSpec,
    TimelineEntry,
    TopologyEntry,
    VehicleCondition,
    Waypoint,
    WindKnot,
)
from mission.numbers import from_f32, survives_f32

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = sorted((ROOT / "examples").glob("*.yaml"))

# ---- strategies ------------------------------------------------------------------------------------
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False).map(from_f32)
decimal = st.integers(-(10**6), 10**6).map(lambda k: k / 1000)
number = st.one_of(decimal, f32)
positive = st.one_of(st.integers(1, 10**6).map(lambda k: k / 1000), f32.map(abs).filter(lambda v: v > 0))
nonneg = st.one_of(st.integers(0, 10**6).map(lambda k: k / 100), f32.map(abs))
e4 = st.integers(-(2**31) + 1, 2**31 - 1).map(lambda i: i / 1e4)
vec3 = st.tuples(number, number, number)
name = st.text(
    alphabet=st.characters(codec="utf-8", categories=("L", "N", "P", "S", "Zs")), min_size=1, max_size=10
).filter(lambda s: s == s.strip() and s.isprintable() and len(s.encode()) <= 32)


@st.composite
def missions(draw: st.DrawFn) -> Mission:
    ids = draw(st.lists(st.integers(1, 254), min_size=1, max_size=6, unique=True))
    topo = [TopologyEntry(ids[0], "leader")]
    for i, sid in enumerate(ids[1:], start=1):
        choices = ["leader", "l-alpha"] + (["l-l"] if i >= 2 else [])
        scheme = draw(st.sampled_from(choices))
        n = {"leader": 0, "l-alpha": 1, "l-l": 2}[scheme]
        leaders = tuple(draw(st.lists(st.sampled_from(ids[:i]), min_size=n, max_size=n, unique=True)))
        topo.append(TopologyEntry(sid, scheme, leaders))
    names = draw(st.lists(st.one_of(st.none(), name), min_size=len(ids), max_size=len(ids)))
    fleet = tuple(FleetMember(sid, draw(vec3), draw(number), nm) for sid, nm in zip(ids, names, strict=True))
    fnames = draw(st.lists(name, min_size=1, max_size=3, unique=True))
    formations = []
    for fname in fnames:
        order = draw(st.permutations(topo))
        slots = tuple(
            SlotSpec(t.sysid, t.scheme, t.leaders, (draw(number), draw(number), draw(number), draw(number)))
            for t in order
        )
        formations.append(FormationSpec(fname, slots, draw(st.one_of(st.none(), nonneg))))
    labels = iter(draw(st.lists(name, min_size=4, max_size=4, unique=True)))
    timeline = []
    for _ in range(draw(st.integers(0, 4))):
        target = draw(st.sampled_from(fnames))
        if draw(st.booleans()):
            timeline.append(TimelineEntry(target, draw(nonneg), draw(nonneg), None))
        else:
            timeline.append(TimelineEntry(target, draw(nonneg), None, next(labels)))
    if draw(st.booleans()):
        start = draw(st.one_of(st.none(), st.tuples(e4, e4, number)))
        path = PathSpec(start, draw(number), draw(vec3))
    else:
        wps = tuple(
            Waypoint((draw(e4), draw(e4), draw(number)), draw(positive))
            for _ in range(draw(st.integers(1, 3)))
        )
        path = PathSpec(draw(st.tuples(e4, e4, number)), draw(number), None, wps, draw(positive))
    overrides = tuple(
        GainsSpec(s, *(tuple(draw(positive) for _ in range(4)) for _ in range(3)))  # type: ignore[arg-type]
        for s in draw(st.lists(st.sampled_from(("leader", "l-alpha", "l-l")), unique=True, max_size=3))
    )
    frame = draw(st.sampled_from(LALPHA_FRAMES))
    control = ControlSpec(draw(positive), draw(st.sampled_from(GAIN_PRESETS)), overrides, frame)
    sim = draw(
        st.one_of(
            st.none(),
            st.builds(
                SimulationSpec,
                duration_s=st.one_of(st.none(), st.integers(1, 3600).map(float)),
                wind=st.lists(
                    st.builds(WindKnot, st.floats(0, 100), st.tuples(*[st.floats(-20, 20)] * 3)), max_size=3
                ).map(tuple),
                mass_scale=st.floats(0.1, 3.0),
                vehicles=st.just(tuple(VehicleCondition(s, 1.1, 0.5) for s in ids[:1])),
                commands=st.just(tuple(CommandTime(e.on_command, 3.0) for e in timeline if e.on_command)),
                delay_ticks=st.integers(0, 5),
                substeps=st.integers(1, 4),
            ),
        )
    )
    return Mission(
        fleet=fleet,
        topology=tuple(topo),
        formations=tuple(formations),
        initial_formation=draw(st.sampled_from(fnames)),
        path=path,
        timeline=tuple(timeline),
        control=control,
        min_separation_m=draw(nonneg),
        name=draw(st.one_of(st.none(), name)),
        simulation=sim,
    )


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(missions())
def test_file_items_file_round_trip_is_exact(m: Mission) -> None:
    text = dump(m)
    loaded, _ = parse(text, "gen.yaml")
    assert loaded == m
    items = encode(loaded)
    assert all(it.seq == i for i, it in enumerate(items)) and items[0].command == HEADER
    back = decode(items)
    assert back == m.proper()
    assert parse(dump(back))[0] == back


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_examples_round_trip(path: Path) -> None:
    m = load_file(path)
    assert decode(encode(m)) == m.proper()


def test_through_pymavlink_wire_bytes() -> None:
    from pymavlink.dialects.v20 import common as mavlink2

    m = load_file(ROOT / "examples" / "paper-cube.yaml")
    sender = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    receiver = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    wire = b"".join(
        mavlink2.MAVLink_mission_item_int_message(**to_mavlink_kwargs(it, 1, 1)).pack(sender)
        for it in encode(m)
    )
    msgs = receiver.parse_buffer(wire) or []
    assert len(msgs) == len(encode(m)) and all(msg.get_type() == "MISSION_ITEM_INT" for msg in msgs)
    assert decode([from_mavlink(msg) for msg in msgs]) == m.proper()


def test_names_are_kept() -> None:
    m = load_file(ROOT / "examples" / "line-4.yaml")
    back = decode(encode(m))
    assert back.name == "line-4" and back.fleet[0].name == "lead" and back.timeline[1].on_command == "regroup"


def _with_crc(items: list) -> list:
    """The items with the header's CRC-32 recomputed (an encoder that wrote them so)."""
    crc = zlib.crc32(b"".join(it.packed() for it in items[1:]))
    return [replace(items[0], x=crc - 2**32 if crc > 2**31 - 1 else crc), *items[1:]]


def test_the_l_alpha_frame_travels_in_the_control_item() -> None:
    m = load_file(ROOT / "examples" / "line-4.yaml")
    assert m.control.lalpha_frame == "body" and encode(m)[1].y == 0  # item lists before the key decode alike
    heading = replace(m, control=replace(m.control, lalpha_frame="heading"))
    items = encode(heading)
    assert items[1].y == 1 and decode(items).control.lalpha_frame == "heading"
    assert plan_from_items(items).lalpha_frame == "heading"  # what an agent flies after its download
    with pytest.raises(MissionError, match=r"CONTROL item y = 5 is no l-alpha frame"):
        decode(_with_crc([items[0], replace(items[1], y=5), *items[2:]]))


def test_tampering_is_detected() -> None:
    items = encode(load_file(ROOT / "examples" / "line-4.yaml"))
    changed = list(items)
    changed[9] = replace(changed[9], param1=6.0)
    with pytest.raises(MissionError, match="CRC-32"):
        decode(changed)
    with pytest.raises(MissionError, match="announces"):
        decode(items[:-1])
    with pytest.raises(MissionError, match=r"items\[3\]"):
        decode([*items[:3], replace(items[3], seq=7), *items[4:]])
    with pytest.raises(MissionError, match="format_version"):
        decode([replace(items[0], param1=2.0), *items[1:]])
    with pytest.raises(MissionError):
        decode([])


def test_encode_refuses_values_float32_would_change() -> None:
    m = load_file(ROOT / "examples" / "line-4.yaml")
    bad = replace(m, fleet=(replace(m.fleet[0], psi_deg=math.pi),) + m.fleet[1:])
    assert not survives_f32(math.pi)
    with pytest.raises(MissionError) as info:
        encode(bad)
    assert info.value.problems[0].rule == "float32 decimal" and info.value.problems[0].path == "fleet[0]"


fuzz_item = st.builds(
    MissionItem,
    st.integers(0, 40),
    st.integers(0, 3),
    st.sampled_from([31000, 31001, 31002, 31003, 31004, 31010, 31011, 31012, 31013, 31014, 16]),
    st.integers(0, 1),
    st.integers(0, 1),
    *[st.floats(width=32)] * 4,
    st.integers(-(2**31), 2**31 - 1),
    st.integers(-(2**31), 2**31 - 1),
    st.floats(width=32),
    st.integers(0, 2),
)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_decode_never_raises_anything_but_mission_error(data: st.DataObject) -> None:
    items = encode(load_file(ROOT / "examples" / "line-4.yaml"))
    mode = data.draw(st.sampled_from(["random", "mutate", "drop"]))
    if mode == "random":
        lst = data.draw(st.lists(fuzz_item, max_size=12))
    elif mode == "mutate":
        i = data.draw(st.integers(0, len(items) - 1))
        lst = list(items)
        lst[i] = data.draw(fuzz_item.map(lambda it: replace(it, seq=i)))
    else:
        i = data.draw(st.integers(0, len(items) - 1))
        lst = [replace(it, seq=k) for k, it in enumerate(items[:i] + items[i + 1 :])]
    with contextlib.suppress(MissionError):
        decode(lst)
