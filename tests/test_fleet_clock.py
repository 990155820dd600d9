"""line-4 in a real SITL fleet whose agents' clocks are off by ±50 ms: clock agreement removes the error."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

from gcs.clock_faults import ClockFaults
from gcs.fleet_run import fleet_up
from gcs.truth import lalpha_errors
from mission.load import load_file

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "examples" / "line-4.yaml"
#: Injected host-clock errors [ms]; the lead (1) is the fleet's reference clock.
OFFSETS_MS = {2: 50.0, 3: -50.0, 4: 50.0}


def test_line4_with_offset_clocks_flies_as_tight_as_with_one_clock(tmp_path: Path) -> None:
    mission = load_file(MISSION)
    duration = float(mission.simulation.duration_s if mission.simulation else 35.0)
    doc = asyncio.run(
        fleet_up(mission, tmp_path, duration, status=False, clocks=ClockFaults(OFFSETS_MS, sync=True))
    )
    assert doc["clocks"] == {"sync": True, "injected_offset_ms": {"2": 50.0, "3": -50.0, "4": 50.0}}
    assert json.loads((tmp_path / "fleet.json").read_text())["clocks"] == doc["clocks"]
    # Each agent estimated its clock against the lead's: fleet offset = lead's error - own error.
    for hid, v in doc["vehicles"].items():
        clock = v["clock"]
        assert clock["synced"] is True and clock["sync"] is True, (hid, clock)
        want = -OFFSETS_MS.get(int(hid), 0.0)
        assert abs(clock["fleet_offset_ms"] - want) < 2.0, (hid, clock)
        assert clock["uncertainty_ms"] < 5.0, (hid, clock)
    # Each follows the most certain of its leader and further ancestors (the lead among them): 2 the lead.
    parents = [doc["vehicles"][h]["clock"]["parent"] for h in "1234"]
    assert parents[:2] == [None, 1] and parents[2] in (1, 2) and parents[3] in (1, 2, 3), parents
    # The agents' own formation errors: the thresholds of the ordinary line-4 test.
    for hid, v in doc["vehicles"].items():
        if v["scheme"] == "leader":
            continue
        for name, err in v["final_error"].items():
            tol = 0.05 if name.startswith(("alpha", "psi")) else 0.10
            assert abs(err) < tol, (hid, name, err)
    assert doc["min_separation_m"] > 2.5
    # The true geometry from the vehicles' telemetry over the last 4 s (trail): without clock agreement
    # 2 sits ~5 cm and 4 ~10 cm short of their leaders (v * 50 ms, v * 100 ms at 1 m/s).
    true = lalpha_errors(tmp_path, mission, "trail", duration - 4.0, duration, doc["start_ns"])
    assert set(true) == {"2", "3", "4"}
    for hid, errs in true.items():
        for name, err in errs.items():
            assert abs(err) < (0.01 if name.startswith("alpha") else 0.03), (hid, name, err, true)
    # The start and the commanded regroup took effect at one instant on the host's clock for all.
    instants: dict[str, list[int]] = {}
    for hid in "1234":
        for ev in json.loads((tmp_path / f"agent-{hid}.json").read_text())["clock"]["instants"]:
            instants.setdefault(ev["label"], []).append(ev["host_ns"])
    assert set(instants) == {"start", "trail"} and all(len(v) == 4 for v in instants.values()), instants
    for label, ts in instants.items():
        assert max(ts) - min(ts) < 3_000_000, (label, [t - min(ts) for t in ts])
    # Every agent kept its vehicle's clock by TIMESYNC, so it knew each ODOMETRY's age. (Not necessarily
    # synced at its exit: a SITL vehicle slipping behind the wall clock under load looks like a clock
    # step, which restarts the filter's window.)
    for hid in "1234":
        vehicle = json.loads((tmp_path / f"agent-{hid}.json").read_text())["clock"]["vehicle"]
        assert vehicle["replies"] > 10 and vehicle["odometry_age_p50_ms"] is not None, vehicle
        # The vehicle stamps its answers midway through its hold of the request, so the ages are not
        # read ~a period short (before, every one was: clamped to 0).
        assert vehicle["odometry_age_p50_ms"] > 0, vehicle
