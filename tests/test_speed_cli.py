"""``--speed`` on the command lines: a bad factor is refused by name before anything starts."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent.cli import main as agent_main
from gcs.fleet_cli import main as fleet_main

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "inf", "1e6"])
def test_fleet_up_refuses_a_bad_speed(bad: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = fleet_main(
        ["up", str(ROOT / "examples" / "line-4.yaml"), "--speed", bad, "--run-dir", str(tmp_path)]
    )
    assert code == 2
    assert "--speed" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing was started


@pytest.mark.parametrize("bad", ["0", "-0.5", "nan"])
def test_agent_refuses_a_bad_speed(bad: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert agent_main(["--sysid", "1", "--speed", bad]) == 2
    assert "--speed" in capsys.readouterr().err
