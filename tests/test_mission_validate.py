"""Mission files, semantic level: mesh rules, gains vs rate, timeline, separation, path."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from mission import MissionError, Problem, check, loads, parse, validate

ROOT = Path(__file__).resolve().parent.parent
LINE4 = (ROOT / "examples" / "line-4.yaml").read_text()
CUBE = (ROOT / "examples" / "paper-cube.yaml").read_text()


def problems(text: str) -> list[Problem]:
    m, src = parse(text, "m.yaml")
    return validate(m, src)


def only(text: str, rule: str) -> Problem:
    ps = [p for p in problems(text) if p.rule == rule]
    assert ps, f"no {rule!r} problem in {[str(p) for p in problems(text)]}"
    return ps[0]


def line_of(text: str, needle: str) -> int:
    return next(i for i, ln in enumerate(text.splitlines(), start=1) if needle in ln)


def test_examples_are_valid() -> None:
    assert problems(LINE4) == [] and problems(CUBE) == []


def test_minimum_separation_names_slot_helicopter_and_line() -> None:
    text = (ROOT / "tests" / "data" / "mission-bad-separation.yaml").read_text()
    p = only(text, "minimum separation")
    assert p.path == "formations.close.slots[2]" and p.helicopter == 3
    assert p.line == line_of(text, "{sysid: 3, l_m: 6")
    assert str(p).startswith(f"m.yaml:{p.line}: formations.close.slots[2] (helicopter 3): ")
    # A formation's own override relaxes it.
    relaxed = text.replace("  close:\n", "  close:\n    min_separation_m: 0.5\n")
    assert problems(relaxed) == [] or all(p.rule == "start separation" for p in problems(relaxed))


def test_mesh_rules_from_heliform_core() -> None:
    # l-l with an impossible triangle
    slot4 = "{sysid: 4, l1_m: 5, l2_m: 5, beta_deg: 90}"
    text = CUBE.replace(slot4, "{sysid: 4, l1_m: 1, l2_m: 20, beta_deg: 90}", 1)
    p = only(text, "l-l geometry")
    assert p.path == "formations.grid.slots[3]" and p.helicopter == 4
    # beta at 0 is singular
    head, tail = CUBE.rsplit(slot4, 1)
    text = head + "{sysid: 4, l1_m: 5, l2_m: 5, beta_deg: 0}" + tail
    p = only(text, "beta in (0, pi)")
    assert p.path == "formations.cube.slots[3]"
    # l must be positive
    p = only(
        LINE4.replace("{sysid: 3, l_m: 5, alpha_deg: 180}", "{sysid: 3, l_m: 0, alpha_deg: 180}"), "l > 0"
    )
    assert p.path == "formations.trail.slots[2]" and p.helicopter == 3


def test_cycle_and_missing_slot() -> None:
    text = LINE4.replace("{sysid: 1, scheme: leader}", "{sysid: 1, scheme: l-alpha, leaders: [4]}")
    text = text.replace("      - {sysid: 1}\n", "      - {sysid: 1, l_m: 5, alpha_deg: 0}\n")
    rules = {p.rule for p in problems(text)}
    assert "one leader" in rules or "acyclic" in rules
    text = LINE4.replace("      - {sysid: 4, l_m: 5, alpha_deg: 180}\n", "")
    p = only(text, "connected")
    assert p.path == "formations.trail" and p.helicopter == 4


def test_gain_bound_against_rate() -> None:
    p = only(LINE4.replace("gains: rate", "gains: paper"), "gain bound")
    assert p.path == "control.rate_hz" and "100 Hz" in p.message and "637 Hz" in p.message
    over = LINE4.replace(
        "gains: rate",
        "gains:\n    preset: rate\n    l-alpha: {lambda: [0.5, 0.5, 0.5, 0.5], k: [50, 50, 50, 50], "
        "delta: [0.1, 0.1, 0.1, 0.1]}",
    )
    p = only(over, "gain bound")
    assert p.path == "control.gains.l-alpha" and p.line == line_of(over, "l-alpha: {lambda")
    assert problems(over.replace("k: [50, 50, 50, 50]", "k: [10, 10, 10, 10]")) == []


def test_timeline_rules() -> None:
    p = only(
        LINE4.replace("formation: echelon, transition_s: 6", "formation: wedge, transition_s: 6"),
        "known formation",
    )
    assert p.path == "timeline[0].formation" and "'wedge'" in p.message
    text = LINE4.replace("{on_command: regroup, formation: trail", "{at_s: 8, formation: trail")
    p = only(text, "transition overlap")
    assert p.path == "timeline[1].at_s" and p.line == line_of(text, "at_s: 8")
    p = only(
        LINE4.replace("{on_command: regroup, formation: trail", "{at_s: 2, formation: trail"),
        "timeline order",
    )
    assert p.path == "timeline[1].at_s"
    p = only(LINE4.replace("{on_command: regroup,", "{on_command: lead,"), "known command")
    assert p.path == "simulation.commands.regroup"


def test_unreachable_formation() -> None:
    text = LINE4.replace("  - {on_command: regroup, formation: trail, transition_s: 6}\n", "")
    text = text.replace("initial_formation: trail", "initial_formation: echelon").replace(
        "{at_s: 5, formation: echelon, transition_s: 6}", "{at_s: 5, formation: echelon, transition_s: 0}"
    )
    p = only(text, "reachable")
    assert p.path == "formations.trail" and p.line == line_of(text, "  trail:")


def test_transition_separation_is_checked_along_the_blend() -> None:
    # 2 swaps from 5 m behind 1 to 5 m ahead of it: the blend of alpha passes 2 through 1? No: l stays 5.
    # Here 2 moves from 5 m behind to 10 m behind while 3 (following 1 directly) goes the other way.
    text = (ROOT / "tests" / "data" / "mission-bad-separation.yaml").read_text()
    text = text.replace("{sysid: 3, l_m: 6, alpha_deg: 180}", "{sysid: 3, l_m: 10, alpha_deg: 180}")
    text = text.replace(
        "initial_formation: close",
        "  swapped:\n    slots:\n      - {sysid: 1}\n      - {sysid: 2, l_m: 10, alpha_deg: 180}\n"
        "      - {sysid: 3, l_m: 5, alpha_deg: 180}\ninitial_formation: close\n"
        "timeline:\n  - {at_s: 1, formation: swapped, transition_s: 5}",
    )
    p = only(text, "transition separation")
    assert p.path == "timeline[0]" and "'close' -> 'swapped'" in p.message


def test_start_separation_and_unique_ids() -> None:
    p = only(
        LINE4.replace("{sysid: 3, start_m: [-10, 0, -10]}", "{sysid: 3, start_m: [-5, 1, -10]}"),
        "start separation",
    )
    assert p.path == "fleet[2].start_m" and p.helicopter == 3
    p = only(LINE4.replace("{sysid: 4, start_m", "{sysid: 3, start_m"), "unique ids")
    assert p.path == "fleet[3].sysid"


def test_waypoint_path_rules() -> None:
    wp = (
        "start_m: [0, 0, -11]\n  waypoints:\n    - {to_m: [40, 0, -11], speed_mps: 2}\n"
        "    - {to_m: [40, 3, -11], speed_mps: 2}"
    )
    p = only(LINE4.replace("velocity_mps: [1, 0, 0]", wp), "blend fits")
    assert p.path == "path.waypoints[1]"
    assert problems(LINE4.replace("velocity_mps: [1, 0, 0]", wp + "\n  blend_s: 1")) == []
    p = only(
        LINE4.replace("velocity_mps: [1, 0, 0]", wp.replace("[40, 3, -11]", "[40, 0, -11]")), "leg length"
    )
    assert p.path == "path.waypoints[1]"


def test_simulation_section_rules() -> None:
    p = only(LINE4.replace("commands: {regroup: 20}", "commands: {regroop: 20}"), "known command")
    assert p.path == "simulation.commands.regroop" and p.line == line_of(LINE4, "commands:")


def test_check_raises_all_problems_at_once() -> None:
    text = (ROOT / "tests" / "data" / "mission-bad-semantics.yaml").read_text()
    with pytest.raises(MissionError) as info:
        loads(text, "s.yaml")
    rules = [p.rule for p in info.value.problems]
    assert "known formation" in rules and "reachable" in rules and "gain bound" in rules


def test_python_built_missions_are_checked_too() -> None:
    m = loads(LINE4)
    bad = replace(m, initial_formation="nope")
    with pytest.raises(MissionError) as info:
        check(bad)
    p = next(p for p in info.value.problems if p.rule == "known formation")
    assert p.line is None and str(p).startswith("<mission>: initial_formation:")
