"""Fuzzing mission files: whatever the text, the loader returns a valid mission or raises MissionError."""

from __future__ import annotations

from pathlib import Path

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mission import MissionError, decode, encode, loads

ROOT = Path(__file__).resolve().parent.parent
VALID = [(ROOT / "examples" / n).read_text() for n in ("line-4.yaml", "paper-cube.yaml")]
WORDS = [
    "format_version",
    "fleet",
    "topology",
    "formations",
    "initial_formation",
    "timeline",
    "path",
    "control",
    "simulation",
    "sysid",
    "scheme",
    "leaders",
    "slots",
    "l_m",
    "alpha_deg",
    "z_m",
    "psi_deg",
    "l1_m",
    "l2_m",
    "beta_deg",
    "offset_m",
    "start_m",
    "velocity_mps",
    "waypoints",
    "to_m",
    "speed_mps",
    "rate_hz",
    "gains",
    "at_s",
    "on_command",
    "formation",
    "transition_s",
    "leader",
    "l-alpha",
    "l-l",
    "trail",
    "wind",
    "t_s",
]
SNIPPETS = [
    "\n",
    ": ",
    "- ",
    "[",
    "]",
    "{",
    "}",
    ", ",
    "&a ",
    "*a",
    "!!python/object ",
    "1e400",
    ".nan",
    "-1",
    "0",
    "300",
    "'",
    '"',
    "#",
    "  ",
    "\t",
    "~",
    "yes",
    "<<: ",
    "? ",
    "|",
]

scalar = st.one_of(
    st.integers(-300, 300),
    st.floats(allow_nan=True),
    st.booleans(),
    st.none(),
    st.sampled_from(WORDS),
    st.text(max_size=5),
)
yamlish = st.recursive(
    scalar,
    lambda kids: st.one_of(
        st.lists(kids, max_size=4), st.dictionaries(st.sampled_from(WORDS), kids, max_size=5)
    ),
    max_leaves=30,
)


def _load(text: str) -> None:
    try:
        m = loads(text, "fuzz.yaml")
    except MissionError as exc:
        assert exc.problems and all(p.rule for p in exc.problems)
        return
    # Whatever loads must encode and decode to itself.
    assert decode(encode(m)) == m.proper()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.sampled_from(VALID),
    st.lists(
        st.tuples(
            st.floats(0, 1),
            st.integers(0, 40),
            st.one_of(st.sampled_from(WORDS + SNIPPETS), st.text(max_size=4)),
        ),
        min_size=1,
        max_size=4,
    ),
)
def test_mutated_files_fail_cleanly(base: str, edits: list[tuple[float, int, str]]) -> None:
    text = base
    for where, cut, ins in edits:
        i = int(where * len(text))
        text = text[:i] + ins + text[i + cut :]
    _load(text)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(VALID), st.data())
def test_line_shuffles_and_deletions_fail_cleanly(base: str, data: st.DataObject) -> None:
    lines = base.splitlines()
    i = data.draw(st.integers(0, len(lines) - 1))
    j = data.draw(st.integers(0, len(lines) - 1))
    lines[i], lines[j] = lines[j], lines[i]
    if data.draw(st.booleans()):
        del lines[data.draw(st.integers(0, len(lines) - 1))]
    _load("\n".join(lines))


@settings(max_examples=200, deadline=None)
@given(st.one_of(yamlish, st.dictionaries(st.sampled_from(WORDS), yamlish, max_size=8)))
def test_random_yaml_documents_fail_cleanly(doc: object) -> None:
    _load(yaml.safe_dump(doc))


@settings(max_examples=150, deadline=None)
@given(st.text(max_size=200))
def test_random_text_fails_cleanly(text: str) -> None:
    _load(text)


def test_pathological_yaml() -> None:
    for text in (
        "[" * 5000 + "]" * 5000,
        "a: &a [*a]\n",
        "&x a: 1\n*x : 2\n",
        "format_version: 1\n" * 3,
        "\x00",
    ):
        _load(text)
