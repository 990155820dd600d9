"""The ``gcs.pytest_plugin`` as a user loads it: a small test suite in its own directory and pytest process,
with ``pytest_plugins = ["gcs.pytest_plugin"]`` in its conftest, flying a two-helicopter SITL fleet."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

from conftest import alive

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "tests" / "data" / "gcs-pair.yaml"

USER_TESTS = """
import json
import math
import os
import signal

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from gcs.sitl import FormationTimeout


@pytest.mark.sitl_mission({mission!r})
def test_fly_the_pair(sitl_fleet):
    assert sitl_fleet.sysids == [1, 2]
    sitl_fleet.upload()
    sitl_fleet.start(lead_s=2.0)
    errors = sitl_fleet.wait_for_formation(tolerance_m=0.3, tolerance_rad=0.1, timeout_s=30, hold_s=1.0)
    assert set(errors[2]) == {{"l12", "alpha12", "z12", "psi2"}}
    assert sitl_fleet.vehicle(1).mode == 2  # OFFBOARD_FORMATION
    sitl_fleet.formation("echelon", transition_s=3.0)
    sitl_fleet.wait_for_formation(0.3, 0.1, timeout_s=20, formation="echelon", hold_s=1.0)
    # any MAVLink command, acknowledged per vehicle
    failed = sitl_fleet.command(mavlink2.MAV_CMD_REQUEST_MESSAGE, [mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION])
    assert failed == {{}}
    with open(os.environ["PIDS_OUT"], "w") as f:
        f.write(str(sitl_fleet.run_dir))
    # A process gone is named as the reason (its vehicle still reports OFFBOARD for a moment: hold_s).
    with open(os.path.join(str(sitl_fleet.run_dir), "fleet.json")) as f:
        helicopters = json.load(f)["helicopters"]
    os.kill(next(h["agent"]["pid"] for h in helicopters if h["sysid"] == 2), signal.SIGKILL)
    with pytest.raises(FormationTimeout, match="helicopter 2's agent exited with status -9"):
        sitl_fleet.wait_for_formation(0.3, 0.1, timeout_s=2, hold_s=1.0)


@pytest.mark.sitl_mission({mission!r})
def test_failure_still_tears_down(sitl_fleet):
    with open(os.environ["PIDS_OUT"] + ".2", "w") as f:
        f.write(str(sitl_fleet.run_dir))
    sitl_fleet.wait_for_formation(timeout_s=0.5)  # not started: FormationTimeout names the vehicles
"""


def test_sitl_fleet_fixture_flies_changes_formation_and_tears_down(tmp_path: Path) -> None:
    suite = tmp_path / "suite"
    suite.mkdir()
    (suite / "conftest.py").write_text('pytest_plugins = ["gcs.pytest_plugin"]\n')
    (suite / "test_user.py").write_text(textwrap.dedent(USER_TESTS.format(mission=str(MISSION))))
    pids_out = tmp_path / "run-dir.txt"
    env = dict(os.environ, PYTHONPATH=str(ROOT), PIDS_OUT=str(pids_out))
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "--tb=short",
            "--timeout=120",
            str(suite),
        ],
        cwd=suite,
        env=env,
        capture_output=True,
        text=True,
        timeout=170,
    )
    assert "1 failed, 1 passed" in res.stdout, res.stdout[-4000:]
    assert "FormationTimeout: not in formation after 0.5 s: vehicle 1: " in res.stdout, res.stdout[-4000:]
    for marker in (pids_out, Path(str(pids_out) + ".2")):
        run_dir = Path(marker.read_text())
        fleet = json.loads((run_dir / "fleet.json").read_text())
        pids = [h[k]["pid"] for h in fleet["helicopters"] for k in ("vehicle", "agent")]
        assert not [p for p in pids if alive(p)], f"processes left running: {pids}"
