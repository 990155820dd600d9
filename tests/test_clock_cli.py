"""Clock fault-injection flags: parsing and clear errors naming the culprit (no processes started)."""

from __future__ import annotations

from pathlib import Path

import pytest

from agent import cli as agent_cli
from gcs import fleet_cli
from gcs.clock_faults import ClockFaultError, ClockFaults, parse_clock_offset

ROOT = Path(__file__).resolve().parent.parent
MISSION = str(ROOT / "examples" / "line-4.yaml")


def test_offsets_parse_and_become_agent_flags() -> None:
    assert parse_clock_offset("3=-50") == (3, -50.0)
    faults = ClockFaults({2: 50.0}, sync=False)
    assert faults.agent_args(2) == ["--clock-sync", "off", "--clock-offset-ms=50.0"]
    assert faults.agent_args(1) == ["--clock-sync", "off"] and ClockFaults().agent_args(1) == []
    assert faults.doc() == {"sync": False, "injected_offset_ms": {"2": 50.0}}


@pytest.mark.parametrize("spec", ["3", "x=5", "0=5", "3=nan", "3=1e9", "=5"])
def test_bad_offsets_are_refused(spec: str) -> None:
    with pytest.raises(ClockFaultError, match="SYSID=MS"):
        parse_clock_offset(spec)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--clock-offset", "9=50"], "no helicopter 9 in the mission"),
        (["--clock-offset", "2=50", "--clock-offset", "2=10"], "helicopter 2 given twice"),
        (["--clock-offset", "2:50"], "'2:50': expected SYSID=MS"),
    ],
)
def test_fleet_up_refuses_bad_clock_flags(args: list[str], message: str, capsys, tmp_path: Path) -> None:
    code = fleet_cli.main(["up", MISSION, "--run-dir", str(tmp_path / "run"), *args])
    assert code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "run").exists()  # refused before anything started


def test_agent_refuses_a_non_finite_offset(capsys) -> None:
    assert agent_cli.main(["--sysid", "2", "--clock-offset-ms", "nan"]) == 2
    assert "--clock-offset-ms" in capsys.readouterr().err
