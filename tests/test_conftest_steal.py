"""The fleet tests' report hook (``tests/conftest.py``): a fleet test that fails while the hypervisor takes a
quarter of the machine or more, or while an agent missed 8 % of its deadlines or more, is reported XFAIL
with the figure and the failure; below that it fails."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent

#: Stand-ins for fleet tests: each leaves a run directory with a summary, as a flight does, then asserts.
FLIGHTS = """
import json

import pytest


@pytest.mark.fleet
@pytest.mark.parametrize(
    ("steal", "passes"), [(0.6, False), (0.2, False), (0.01, False), (0.6, True)], ids=["60", "20", "1", "ok"]
)
def test_flight(tmp_path, steal, passes):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "summary.json").write_text(json.dumps({"machine_steal_share_peak": steal}))
    assert passes, "helicopter 4 ended 23 cm off its slot"


@pytest.mark.fleet
@pytest.mark.parametrize("misses", [0.11, 0.03], ids=["starved", "busy"])
def test_starved_flight(tmp_path, misses):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "agent-3.json").write_text(json.dumps({"deadline_miss_fraction": misses}))
    (tmp_path / "run" / "agent-2.json").write_text(json.dumps({"deadline_miss_fraction": None}))
    assert False, "helicopter 3 crashed"


def test_not_a_flight(tmp_path):
    (tmp_path / "summary.json").write_text(json.dumps({"machine_steal_share_peak": 0.6}))
    assert False, "not a fleet test"
"""


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> str:
    root = tmp_path_factory.mktemp("steal")
    (root / "conftest.py").write_text((HERE / "conftest.py").read_text())
    (root / "test_fake_flights.py").write_text(FLIGHTS)
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-rA", "-p", "no:cacheprovider", "-p", "no:xdist", "."],
        cwd=root,
        capture_output=True,
        text=True,
        timeout=120,
    )
    return done.stdout


def _verdict(report: str, test: str) -> str:
    name = f"test_fake_flights.py::{test}"
    lines = [ln for ln in report.splitlines() if ln.split(" ", 1)[-1].startswith(name)]
    assert len(lines) == 1, report
    return lines[0]


def test_a_failed_flight_on_a_stolen_host_is_an_xfail_that_says_why(report: str) -> None:
    line = _verdict(report, "test_flight[60]")
    assert line.startswith("XFAIL"), report
    assert "the hypervisor took 60% of the cores" in line and "23 cm off its slot" in line, line


def test_below_a_quarter_of_the_machine_a_failed_flight_fails(report: str) -> None:
    assert _verdict(report, "test_flight[20]").startswith("FAILED"), report
    assert _verdict(report, "test_flight[1]").startswith("FAILED"), report


def test_a_failed_flight_whose_agents_were_starved_is_an_xfail_that_says_why(report: str) -> None:
    line = _verdict(report, "test_starved_flight[starved]")
    assert line.startswith("XFAIL"), report
    assert "an agent missed 11% of its control deadlines" in line and "helicopter 3 crashed" in line, line
    assert _verdict(report, "test_starved_flight[busy]").startswith("FAILED"), report  # 3 %: a failure


def test_a_passing_flight_and_a_failing_non_fleet_test_are_left_alone(report: str) -> None:
    assert _verdict(report, "test_flight[ok]").startswith("PASSED"), report
    assert _verdict(report, "test_not_a_flight").startswith("FAILED"), report
