"""``heliform mission`` in-process: exit status, culprit on stderr, no traceback, --simulate."""

from __future__ import annotations

from pathlib import Path

import pytest

from heliform.cli import main as heliform_main
from mission.cli import main

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "tests" / "data"


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return rc, out, err


def test_check_example_prints_summary(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run(capsys, "check", str(ROOT / "examples" / "paper-cube.yaml"))
    assert rc == 0
    assert (
        "helicopters (8)" in out
        and "grid: 8 slots  (initial)" in out
        and "at 0 s: -> cube (8 s transition)" in out
    )


def test_check_prints_the_error_gain_of_l_l_followers(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from mission.columns import ladder, strip

    for name, text in (("ladder.yaml", ladder(8)), ("strip.yaml", strip(6))):
        (tmp_path / name).write_text(text, encoding="utf-8")
    rc, out, _ = run(capsys, "check", str(tmp_path / "ladder.yaml"))
    assert rc == 0
    heli = {ln.split()[0]: ln for ln in out.splitlines() if ln.startswith("    ")}
    assert "error gain" not in heli["2"]  # an l-α follower moves with its leader
    assert heli["3"].endswith("start [-5.0, 5.0, -10.0] m  error gain 1.41 (from 2)")
    assert heli["8"].endswith("start [-15.0, 0.0, -10.0] m  error gain 3.70 (from 3)")
    rc, out, _ = run(capsys, "check", str(tmp_path / "strip.yaml"))
    assert rc == 0 and "error gain 2.68" in out


def test_simulate_line4_reports_each_change(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run(capsys, "check", str(ROOT / "examples" / "line-4.yaml"), "--simulate")
    assert rc == 0
    rows = [ln for ln in out.splitlines() if ln.startswith(("initial trail", "-> "))]
    assert [r[:44].split(" (")[0].strip() for r in rows] == [
        "initial trail",
        "-> echelon at 5 s",
        "-> trail at 20 s",
    ]
    for r in rows:
        thrust = float(r[44:].split()[0])
        sep = float(r.split(" m (")[-2].split()[-1])
        assert 10.0 < thrust <= 30.0 and 4.0 < sep < 5.5  # 5 m trail/echelon spacing kept, ~m g of thrust


@pytest.mark.parametrize(
    ("name", "culprits"),
    [
        ("mission-bad-syntax.yaml", [":4:", "[rule: yaml syntax]"]),
        ("mission-bad-unknown-key.yaml", [":4: fleet[0].altitude_m: unknown key", "[rule: unknown key]"]),
        (
            "mission-bad-separation.yaml",
            [":16: formations.close.slots[2] (helicopter 3):", "[rule: minimum separation]"],
        ),
        (
            "mission-bad-semantics.yaml",
            [
                ":20: timeline[0].formation:",
                "[rule: known formation]",
                "[rule: reachable]",
                ":22: control.rate_hz:",
                "[rule: gain bound]",
            ],
        ),
    ],
)
def test_bad_files_exit_2_naming_the_culprit(
    capsys: pytest.CaptureFixture[str], name: str, culprits: list[str]
) -> None:
    path = str(DATA / name)
    rc, out, err = run(capsys, "check", path, "--simulate")
    assert rc == 2 and out == ""
    assert err.startswith(path + ":")
    for c in culprits:
        assert c in err


def test_missing_file_and_usage_errors(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    rc, _, err = run(capsys, "check", str(tmp_path / "nope.yaml"))
    assert rc == 2 and "cannot read the file" in err
    rc, _, err = run(capsys, "frobnicate")
    assert rc == 2 and "invalid choice" in err
    rc, _, _ = run(capsys, "--help")
    assert rc == 0


def test_binary_garbage_is_a_clean_error(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    f = tmp_path / "x.yaml"
    f.write_bytes(b"\xff\xfe\x00garbage")
    rc, _, err = run(capsys, "check", str(f))
    assert rc == 2 and "[rule: read]" in err


def test_items_table(capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = run(capsys, "items", str(ROOT / "examples" / "line-4.yaml"))
    assert rc == 0
    lines = out.splitlines()
    assert "HEADER" in lines[1] and sum("SLOT" in ln for ln in lines) == 8


def test_dispatch_through_heliform(capsys: pytest.CaptureFixture[str]) -> None:
    assert heliform_main(["mission", "check", str(DATA / "mission-bad-separation.yaml")]) == 2
    assert "minimum separation" in capsys.readouterr().err
