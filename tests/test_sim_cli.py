"""``heliform sim`` end to end, in-process: table, JSON document, figures, and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from heliform.cli import main


def test_sim_l_alpha_writes_json_and_figures(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "la.json"
    rc = main(
        ["sim", "l-alpha", "--compare-wind", "--duration", "12", "--json", str(out), "--plot", str(tmp_path)]
    )
    assert rc == 0
    table = capsys.readouterr().out
    assert "l12" in table and "alpha12" in table and "wind=on" in table and "wind=off" in table
    doc = json.loads(out.read_text())
    assert doc["scenario"] == "l-alpha" and doc["duration_s"] == 12
    assert [r["wind"] for r in doc["runs"]] == [False, True]
    assert doc["vehicles"]["2"]["scheme"] == "l-alpha"
    for name in ("paths", "positions", "angles", "outputs", "inputs"):
        png = tmp_path / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sim_rejects_gains_the_rate_cannot_support(capsys: pytest.CaptureFixture[str]) -> None:
    rc = main(["sim", "l-alpha", "--rate", "100", "--duration", "1"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "control period" in err and "100 Hz" in err


def test_sim_at_100hz_with_rate_gains(tmp_path: Path) -> None:
    out = tmp_path / "ll.json"
    assert (
        main(["sim", "l-l", "--rate", "100", "--gains", "rate", "--duration", "30", "--json", str(out)]) == 0
    )
    doc = json.loads(out.read_text())
    assert all(abs(v) < 0.02 for v in doc["vehicles"]["3"]["final_error"].values())


def test_unknown_command_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["frobnicate"]) == 2
    assert "unknown command 'frobnicate'" in capsys.readouterr().err


def test_sim_in_the_heading_frame_says_so_and_reads_other_outputs(tmp_path: Path) -> None:
    """The JSON names the frame; both fly the paper's l-alpha case (its wind is on the follower, so the
    leader stays level and the two frames' slots nearly agree); an unknown frame is a usage error."""
    docs = {}
    for frame in ("body", "heading"):
        out = tmp_path / f"{frame}.json"
        args = ["sim", "l-alpha", "--wind", "--duration", "20", "--lalpha-frame", frame, "--json", str(out)]
        assert main(args) == 0
        docs[frame] = json.loads(out.read_text())
        assert docs[frame]["lalpha_frame"] == frame
        assert all(abs(v) < 0.05 for v in docs[frame]["vehicles"]["2"]["final_error"].values())
    with pytest.raises(SystemExit) as exc:
        main(["sim", "l-alpha", "--lalpha-frame", "world"])
    assert exc.value.code == 2
