"""Mission files, schema level: every rule names the key path and the line, nothing but MissionError."""

from __future__ import annotations

from pathlib import Path

import pytest

from mission import MissionError, Problem, dump, load_file, loads, parse
from mission.model import SlotSpec

ROOT = Path(__file__).resolve().parent.parent
LINE4 = (ROOT / "examples" / "line-4.yaml").read_text()


def problems(text: str) -> list[Problem]:
    with pytest.raises(MissionError) as info:
        loads(text, "m.yaml")
    return list(info.value.problems)


def line_of(text: str, needle: str) -> int:
    return next(i for i, ln in enumerate(text.splitlines(), start=1) if needle in ln)


def only(text: str, rule: str) -> Problem:
    ps = [p for p in problems(text) if p.rule == rule]
    assert ps, f"no {rule!r} problem in {problems(text)}"
    return ps[0]


def test_examples_load() -> None:
    m = load_file(ROOT / "examples" / "line-4.yaml")
    assert [f.sysid for f in m.fleet] == [1, 2, 3, 4]
    assert m.fleet[0].name == "lead" and m.fleet[1].name is None
    assert m.formation("echelon").slot(3) == SlotSpec(3, "l-alpha", (2,), (5.0, 135.0, 0.0, 0.0))
    assert m.timeline[1].on_command == "regroup" and m.timeline[1].at_s is None
    assert m.simulation is not None and m.simulation.commands[0].t_s == 20.0
    cube = load_file(ROOT / "examples" / "paper-cube.yaml")
    assert len(cube.fleet) == 8 and cube.formation("cube").slot(5).params == (5.0, 180.0, -5.0, 0.0)
    assert cube.simulation is not None and [k.velocity_mps[1] for k in cube.simulation.wind] == [0, -10, 0]


def test_defaults_are_filled_and_dump_round_trips() -> None:
    m = loads(LINE4)
    assert m.formation("trail").slot(2).params == (5.0, 180.0, 0.0, 0.0)  # z_m, psi_deg default 0
    assert m.control.rate_hz == 100.0 and m.min_separation_m == 2.5
    assert loads(dump(m)) == m


def test_unknown_key_names_path_and_line() -> None:
    text = LINE4.replace("{sysid: 3, start_m: [-10, 0, -10]}", "{sysid: 3, start_m: [-10, 0, -10], alt: 3}")
    p = only(text, "unknown key")
    assert p.path == "fleet[2].alt" and p.line == line_of(text, "alt: 3") and p.file == "m.yaml"
    assert str(p).startswith(f"m.yaml:{p.line}: fleet[2].alt: unknown key 'alt'")


def test_unknown_slot_key_for_the_scheme() -> None:
    text = LINE4.replace(
        "{sysid: 4, l_m: 5, alpha_deg: 135, z_m: 0}", "{sysid: 4, l_m: 5, alpha_deg: 135, beta_deg: 3}"
    )
    p = only(text, "unknown key")
    assert p.path == "formations.echelon.slots[3].beta_deg" and p.line == line_of(text, "beta_deg: 3")


def test_duplicate_key() -> None:
    text = LINE4.replace("name: line-4", "name: line-4\nname: again")
    p = only(text, "duplicate key")
    assert p.path == "name" and p.line == line_of(text, "name: again")


def test_missing_required_key() -> None:
    text = LINE4.replace("initial_formation: trail\n", "")
    assert only(text, "required").message == "missing required key 'initial_formation'"
    text = LINE4.replace("{sysid: 2, l_m: 5, alpha_deg: 180}", "{sysid: 2, alpha_deg: 180}")
    p = only(text, "required")
    assert p.path == "formations.trail.slots[1]" and "'l_m'" in p.message


@pytest.mark.parametrize(
    ("old", "new", "path", "rule"),
    [
        (
            "{sysid: 2, start_m: [-5, 0, -10]}",
            "{sysid: 300, start_m: [-5, 0, -10]}",
            "fleet[1].sysid",
            "range",
        ),
        (
            "{sysid: 2, start_m: [-5, 0, -10]}",
            "{sysid: 2.0, start_m: [-5, 0, -10]}",
            "fleet[1].sysid",
            "type",
        ),
        ("{sysid: 2, start_m: [-5, 0, -10]}", "{sysid: 2, start_m: [-5, 0]}", "fleet[1].start_m", "length"),
        (
            "{sysid: 2, start_m: [-5, 0, -10]}",
            "{sysid: 2, start_m: [-5, yes, -10]}",
            "fleet[1].start_m[1]",
            "type",
        ),
        ("rate_hz: 100", "rate_hz: -5", "control.rate_hz", "range"),
        ("rate_hz: 100", "rate_hz: .nan", "control.rate_hz", "finite"),
        ("gains: rate", "gains: fast", "control.gains", "choice"),
        ("gains: rate", "gains: rate\n  lalpha_frame: world", "control.lalpha_frame", "choice"),
        ("scheme: l-alpha, leaders: [2]", "scheme: l-beta, leaders: [2]", "topology[2].scheme", "choice"),
        ("scheme: l-alpha, leaders: [2]", "scheme: l-l, leaders: [2]", "topology[2].leaders", "leader count"),
        ("transition_s: 6}\n  - {on", "transition_s: -1}\n  - {on", "timeline[0].transition_s", "range"),
        (
            "alpha_deg: 135, z_m: 0}\n      - {sysid: 4",
            "alpha_deg: 33.333333, z_m: 0}\n      - {sysid: 4",
            "formations.echelon.slots[2].alpha_deg",
            "float32 decimal",
        ),
        ("format_version: 1", "format_version: 2", "format_version", "format_version"),
        ("name: line-4", "name: ' padded'", "name", "name"),
        ("{on_command: regroup,", "{at_s: 30, on_command: regroup,", "timeline[1]", "trigger"),
        ("velocity_mps: [1, 0, 0]", "velocity_mps: [1, 0, 0]\n  waypoints: []", "path", "path kind"),
    ],
)
def test_schema_rules(old: str, new: str, path: str, rule: str) -> None:
    assert old in LINE4
    text = LINE4.replace(old, new, 1)
    p = only(text, rule)
    assert p.path == path
    assert p.line is not None and 1 <= p.line <= len(text.splitlines())


def test_slot_scheme_must_match_topology() -> None:
    text = LINE4.replace(
        "{sysid: 3, l_m: 5, alpha_deg: 180}",
        "{sysid: 3, scheme: l-alpha, leaders: [1], l_m: 5, alpha_deg: 180}",
    )
    p = only(text, "topology")
    assert p.path == "formations.trail.slots[2].leaders" and p.helicopter == 3
    # Repeating the topology's own scheme and leaders is allowed.
    ok = LINE4.replace(
        "{sysid: 3, l_m: 5, alpha_deg: 180}",
        "{sysid: 3, scheme: l-alpha, leaders: [2], l_m: 5, alpha_deg: 180}",
    )
    assert loads(ok) == loads(LINE4)


def test_waypoint_positions_on_the_01mm_grid() -> None:
    text = LINE4.replace(
        "velocity_mps: [1, 0, 0]",
        "start_m: [0, 0, -11]\n  waypoints:\n    - {to_m: [40.00001, 0, -11], speed_mps: 2}",
    )
    p = only(text, "0.1 mm grid")
    assert p.path == "path.waypoints[0].to_m[0]" and p.line == line_of(text, "40.00001")


def test_yaml_syntax_error_has_a_line() -> None:
    ps = problems(LINE4.replace("{sysid: 4, start_m: [-15, 0, -10]}", "{sysid: 4, start_m: [-15, 0, -10]"))
    assert ps[0].rule == "yaml syntax" and ps[0].line is not None and ps[0].line > 0


def test_unsafe_tags_are_a_clean_error() -> None:
    p = only(LINE4.replace("name: line-4", "name: !!python/object:os.system echo"), "type")
    assert p.path == "name"


def test_not_a_mapping_and_empty() -> None:
    assert problems("- 1\n- 2\n")[0].rule == "type"
    assert problems("")[0].rule == "required"


def test_parse_keeps_lines_of_key_paths() -> None:
    _, src = parse(LINE4, "x.yaml")
    assert src.line("formations.echelon.slots[2]") == line_of(LINE4, "{sysid: 3, l_m: 5, alpha_deg: 135")
    assert src.line("formations.echelon.slots[2].nonexistent") == src.line("formations.echelon.slots[2]")
    assert src.line("timeline[1]") == line_of(LINE4, "on_command: regroup")


def test_unreadable_file(tmp_path: Path) -> None:
    with pytest.raises(MissionError) as info:
        load_file(tmp_path / "missing.yaml")
    assert info.value.problems[0].rule == "read"


def test_topology_is_kept_in_fleet_order_with_its_lines() -> None:
    text = LINE4.replace(
        "  - {sysid: 1, scheme: leader}\n  - {sysid: 2, scheme: l-alpha, leaders: [1]}\n",
        "  - {sysid: 2, scheme: l-alpha, leaders: [1]}\n  - {sysid: 1, scheme: leader}\n",
    )
    m, src = parse(text)
    assert [t.sysid for t in m.topology] == [1, 2, 3, 4] and m == parse(LINE4)[0]
    assert src.line("topology[0]") == line_of(text, "{sysid: 1, scheme: leader}")
    assert src.line("topology[1].leaders") == line_of(text, "{sysid: 2, scheme: l-alpha")
