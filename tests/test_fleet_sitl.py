"""A real SITL fleet: vehicle and agent processes, MAVLink over UDP, Zenoh peers — against heliform sim."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import HOST_STEAL_SHARE, alive, host_steal_share
from pymavlink import mavutil

from gcs.fleet_cli import STRICT_EXIT, exit_status, status_warnings
from heliform_core.scenario import run as run_sim
from mission.load import load_file
from mission.scenario import to_scenario

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "examples" / "line-4.yaml"


@pytest.fixture(scope="module")
def fleet_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp("fleet")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "heliform",
            "fleet",
            "up",
            str(MISSION),
            "--run-dir",
            str(run_dir),
            "--json",
            str(run_dir / "copy.json"),
            "--strict",  # a clean flight: exit 0 all the same
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        out, _ = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    (run_dir / "fleet-up.out").write_bytes(out)
    if proc.returncode != 0 and (stolen := host_steal_share([run_dir])) >= HOST_STEAL_SHARE:
        # The module's fixture: conftest's report hook sees a test's failure, not its fixture's.
        pytest.xfail(f"the hypervisor took {stolen:.0%} of the cores in flight (steal): {out[-600:]!r}")
    assert proc.returncode == 0, out.decode(errors="replace")[-3000:]
    return run_dir


def _no_constant(name: str) -> None:
    raise AssertionError(f"summary.json holds {name}: not strict JSON")


def test_every_follower_reaches_its_formation(fleet_run: Path) -> None:
    doc = json.loads((fleet_run / "summary.json").read_text(), parse_constant=_no_constant)
    assert doc["vehicles"]["1"]["neighbour_age_p99_ms"] is None  # the leader follows no one: null, not NaN
    assert json.loads((fleet_run / "copy.json").read_text()) == doc
    assert set(doc["vehicles"]) == {"1", "2", "3", "4"}
    for hid, v in doc["vehicles"].items():
        assert v["control_rate_hz"] > 90, (hid, v["control_rate_hz"])
        if v["scheme"] == "leader":
            continue
        assert len(v["final_error"]) == 4
        for name, err in v["final_error"].items():
            tol = 0.05 if name.startswith(("alpha", "psi")) else 0.10
            assert abs(err) < tol, (hid, name, err)
    assert doc["min_separation_m"] > 2.5
    # The load watch sampled the flight: the fleet's own share of the cores is part of the machine's.
    assert 0.0 < doc["fleet_cpu_share_peak"] <= doc["machine_busy_share_peak"] + 0.05 <= 1.1
    assert isinstance(doc["machine_saturated"], bool)
    assert doc["lalpha_frame"] == "body"  # the mission's control.lalpha_frame (default)
    assert (
        status_warnings(doc) == [] and b"warning: helicopter" not in (fleet_run / "fleet-up.out").read_bytes()
    )
    assert 0.0 <= doc["machine_steal_share_peak"] <= doc["machine_busy_share_peak"] + 0.05


def test_a_helicopter_that_did_not_fly_its_slot_is_named_at_the_end() -> None:
    doc = {
        "vehicles": {
            "1": {"scheme": "leader", "status": "ok", "final_error": {}},
            "9": {"scheme": "l-alpha", "status": "leader(s) 8 stale or missing", "final_error": {}},
            "8": {"scheme": "l-alpha", "status": "leader(s) 7 stale or missing", "final_error": {}},
        }
    }
    assert status_warnings(doc) == [
        "helicopter 8 ended the flight with agent status 'leader(s) 7 stale or missing' (agent-8.log)",
        "helicopter 9 ended the flight with agent status 'leader(s) 8 stale or missing' (agent-9.log)",
    ]
    warnings = status_warnings(doc)
    assert exit_status(warnings, strict=True) == STRICT_EXIT and exit_status(warnings, strict=False) == 0
    crashed = {"vehicles": {"1": {"scheme": "leader", "status": "ok", "crashes": [6.25]}}}
    assert status_warnings(crashed) == ["helicopter 1's vehicle crashed at t=6.2 s (vehicle-1.log)"]
    assert exit_status(status_warnings(crashed), strict=True) == STRICT_EXIT


def test_the_live_status_table_shows_mode_link_role_and_errors(fleet_run: Path) -> None:
    # Piped, fleet up prints the whole table every few seconds; the flight's last one is checked.
    out = (fleet_run / "fleet-up.out").read_text(errors="replace")
    assert "\x1b[" not in out  # no terminal escapes into a pipe
    tables = re.findall(r"^t= *-?[0-9.]+s  min separation .*?\n\n", out, re.M | re.S)
    assert len(tables) >= 4, out[-3000:]
    last = tables[-1].splitlines()
    assert all(col in last[2] for col in ("sysid", "mode", "hb age", "loss", "role", "formation", "errors"))
    rows = {int(line.split()[0]): line for line in last[3:] if line.strip()}
    assert sorted(rows) == [1, 2, 3, 4], tables[-1]
    for sysid, row in rows.items():
        assert "OFFBOARD_FORMATION" in row and re.search(r" \d+\.\d% ", row), row  # mode; link loss
        if sysid > 1:  # the followers' errors, from their agents' status over Zenoh
            assert "l-alpha" in row and f"l{sysid - 1}{sysid}=" in row and f"psi{sysid}=" in row, row


def test_every_process_is_gone_and_recorded(fleet_run: Path) -> None:
    fleet = json.loads((fleet_run / "fleet.json").read_text())
    pids = []
    for h in fleet["helicopters"]:
        assert h["vehicle"]["onboard"].startswith("udpin:127.0.0.1:")
        assert h["agent"]["vehicle"].startswith("udpout:127.0.0.1:")
        assert h["agent"]["zenoh_listen"].startswith("tcp/127.0.0.1:")
        pids += [h["vehicle"]["pid"], h["agent"]["pid"]]
    assert len(set(pids)) == 8
    assert not [p for p in pids if alive(p)]
    for n in range(1, 5):
        assert (fleet_run / f"vehicle-{n}.log").exists() and (fleet_run / f"agent-{n}.log").exists()


def test_tlog_is_readable_by_pymavlink(fleet_run: Path) -> None:
    log = mavutil.mavlink_connection(str(fleet_run / "gcs.tlog"))
    seen = set()
    while (msg := log.recv_match()) is not None:
        seen.add((msg.get_srcSystem(), msg.get_type()))
    for n in range(1, 5):
        assert (n, "HEARTBEAT") in seen and (n, "LOCAL_POSITION_NED") in seen
    # and what the ground station sent: its heartbeat, the mission upload, the arm and start commands
    for kind in ("HEARTBEAT", "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_LIST", "COMMAND_LONG"):
        assert (255, kind) in seen, kind


def test_sitl_agrees_with_the_in_process_simulator(fleet_run: Path) -> None:
    doc = json.loads((fleet_run / "summary.json").read_text())
    sim = run_sim(to_scenario(load_file(MISSION)))
    # Formation errors over the flight: RMS difference of the 10 Hz agent series and the simulation.
    for hid in ("2", "3", "4"):
        series = json.loads((fleet_run / f"agent-{hid}.json").read_text())["series"]
        t = np.array(series["t"])
        names = [n for n in series if n != "t"]
        i = sim.index(hid)
        for k, name in enumerate(names):
            e_sim = np.interp(t, sim.t, sim.E[:, i, k])
            rms = math.sqrt(float(np.mean((np.array(series[name]) - e_sim) ** 2)))
            # A gross-divergence guard: the tail of the chain sees SITL's timing jitter amplified, and its
            # in-flight transients differ from the jitter-free simulation by up to ~0.3 m / 0.15 rad.
            assert rms < (0.25 if name.startswith(("alpha", "psi")) else 0.5), (hid, name, rms)
        assert abs(doc["vehicles"][hid]["final_error"][names[0]] - sim.E[-1, i, 0]) < 0.10
    # Paths relative to the lead (the SITL lead starts its path where it is at the start), each sample
    # compared with the lead's position interpolated to the same receive instant.
    start_s = doc["start_ns"] * 1e-9
    log = mavutil.mavlink_connection(str(fleet_run / "gcs.tlog"))
    track: dict[int, list[tuple[float, float, float, float]]] = {}
    while (msg := log.recv_match(type="LOCAL_POSITION_NED")) is not None:
        track.setdefault(msg.get_srcSystem(), []).append((msg._timestamp - start_s, msg.x, msg.y, msg.z))
    lead = np.array(track[1])
    diffs = []
    dt = sim.t[1] - sim.t[0]
    for s, rows in track.items():
        if s == 1:
            continue
        for t, *p in rows:
            if not 0.0 <= t <= min(sim.t[-1], lead[-1, 0]):
                continue
            lead_p = np.array([np.interp(t, lead[:, 0], lead[:, j]) for j in (1, 2, 3)])
            k = min(int(round(t / dt)), len(sim.t) - 1)
            rel_sim = sim.X[k, sim.index(str(s)), 0:3] - sim.X[k, sim.index("1"), 0:3]
            diffs.append(float(np.linalg.norm((np.array(p) - lead_p) - rel_sim)))
    assert len(diffs) > 100
    assert math.sqrt(float(np.mean(np.square(diffs)))) < 0.3
