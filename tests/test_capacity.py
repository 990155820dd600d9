"""The pre-flight estimate of a fleet's CPU (gcs.capacity) and ``fleet up --speed auto``."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from gcs import capacity
from gcs.fleet_bench import mission_text
from gcs.fleet_cli import main as fleet_main


def test_the_estimate_matches_the_measured_fleets_it_comes_from() -> None:
    # 16 helicopters flew in real time on 2 cores at 66-74 % busy; 32 saturated them (100 %).
    assert capacity.fleet_cores(16, 1.0) == pytest.approx(16 * 0.085, rel=0.01)
    assert capacity.fleet_cores(16, 1.0) <= capacity.BUSY_TARGET * 2 < capacity.fleet_cores(32, 1.0)
    # a 32-helicopter fleet at speed 0.25 took ~3.9 % of a core per helicopter
    assert capacity.fleet_cores(32, 0.25) / 32 == pytest.approx(0.039, abs=0.001)


@pytest.mark.parametrize(
    ("helicopters", "cores", "speed"),
    [(4, 2, 1.0), (16, 2, 1.0), (20, 2, 0.75), (32, 2, 0.3), (32, 8, 1.0), (48, 2, 0.05), (64, 2, None)],
)
def test_fitting_speed_is_the_highest_step_within_the_budget(
    helicopters: int, cores: int, speed: float | None
) -> None:
    got = capacity.fitting_speed(helicopters, cores)
    assert got == speed
    if got is not None:
        assert capacity.fleet_cores(helicopters, got) <= capacity.BUSY_TARGET * cores + 1e-9
        if got < 1.0:  # one step faster would not fit
            assert capacity.fleet_cores(helicopters, got + capacity.SPEED_STEP) > capacity.BUSY_TARGET * cores


def test_advice_warns_only_past_the_budget_and_names_the_speed_that_fits() -> None:
    assert capacity.advice(16, 2, 1.0) is None
    assert capacity.advice(32, 2, 0.3) is None
    text = capacity.advice(32, 2, 1.0)
    assert text is not None and "32 helicopters at speed 1 need about 2.7" in text and "--speed 0.3" in text
    assert "no speed fits" in (capacity.advice(64, 2, 1.0) or "")


def test_speed_auto_refuses_a_fleet_no_speed_fits(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = tmp_path / "big.yaml"
    mission.write_text(mission_text(64, 10.0))
    monkeypatch.setattr(os, "sched_getaffinity", lambda _pid: {0, 1})
    run_dir = tmp_path / "run"
    assert fleet_main(["up", str(mission), "--speed", "auto", "--run-dir", str(run_dir)]) == 2
    assert "--speed auto: 64 helicopters do not fit this machine's 2 cores" in capsys.readouterr().err
    assert not run_dir.exists()  # nothing was started
