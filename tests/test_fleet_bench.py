"""`heliform fleet bench` on the smallest fleet: the figures, the JSON other tools read, and the run
directory `--keep-runs` keeps."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from gcs.fleet_cli import main


def _strict_json(text: str) -> dict:
    """``text`` parsed as any strict JSON parser would: NaN and Infinity refused."""

    def refuse(name: str) -> None:
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=refuse)


def test_fleet_bench_reports_every_figure(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    keep = tmp_path / "runs"
    # At twice real time (the verdict is then relative to it, and the flight takes half the wall time).
    argv = [
        "bench",
        "--max",
        "2",
        "--flight-s",
        "8",
        "--speed",
        "2",
        "--json",
        str(out),
        "--keep-runs",
        str(keep),
    ]
    assert main(argv) == 0
    doc = json.loads(out.read_text())
    run_dir = keep / "fleet-2"
    assert doc["kept_runs"] == {"2": str(run_dir)}
    for name in ("fleet.json", "summary.json", "gcs.tlog", "agent-2.json", "agent-1.log", "vehicle-2.log"):
        assert (run_dir / name).stat().st_size > 0, name
    summary_doc = json.loads((run_dir / "summary.json").read_text())
    assert summary_doc["vehicles"]["2"]["final_error"]
    assert doc["max_realtime_fleet"] in (0, 2)
    (row,) = doc["sizes"]
    assert row["helicopters"] == 2 and row["speed"] == doc["speed"] == 2.0
    for key in (
        "realtime_factor_min",
        "deadline_miss_pct",
        "flight_miss_pct",
        "age_p50_ms",
        "age_p99_ms",
        "latency_p50_ms",
        "latency_p99_ms",
        "vehicle_cpu_pct",
        "agent_cpu_pct",
        "vehicle_rss_mb",
        "agent_rss_mb",
    ):
        assert row[key] == row[key] and row[key] >= 0, key  # measured, finite
    assert 0.5 < row["realtime_factor_min"] < 1.5
    for sysid in (1, 2):  # the in-flight figures count from the start command on, not from the launch
        agent = _strict_json((run_dir / f"agent-{sysid}.json").read_text())
        assert 0 < agent["flight_ticks"] < agent["ticks"]
        assert agent["flight_deadline_misses"] <= agent["deadline_misses"]
        misses, ticks = agent["flight_deadline_misses"], agent["flight_ticks"]
        assert agent["flight_deadline_miss_fraction"] == misses / ticks
    assert row["flight_miss_pct"] == 100 * max(
        json.loads((run_dir / f"agent-{s}.json").read_text())["flight_deadline_miss_fraction"] for s in (1, 2)
    )
    # The worst agent is named, and set beside the median one (of two: their mean).
    fractions = {
        s: json.loads((run_dir / f"agent-{s}.json").read_text())["deadline_miss_fraction"] for s in (1, 2)
    }
    worst = fractions[row["deadline_miss_sysid"]]
    assert row["deadline_miss_pct"] == 100 * worst == 100 * max(fractions.values())
    assert row["deadline_miss_median_pct"] == pytest.approx(50 * (fractions[1] + fractions[2]))
    procs = {s: summary_doc["vehicles"][str(s)]["processes"]["agent"] for s in (1, 2)}
    cpu = {s: p["cpu_pct_flight"] for s, p in procs.items()}
    assert row["agent_cpu_max_pct"] == cpu[row["agent_cpu_max_sysid"]] == max(cpu.values())
    assert row["agent_cpu_max_pct"] >= row["agent_cpu_pct"] > 0
    # What nothing measured is null, as in summary.json: the lead follows no one.
    assert _strict_json((run_dir / "agent-1.json").read_text())["neighbour_age_p50_ms"] is None
    assert row["max_final_error_m"] < 0.1
    assert row["zenoh_links_per_agent"] == 1.0  # the pair links to each other only
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["vehicles"]["1"]["crashes"] == summary["vehicles"]["2"]["crashes"] == []
    assert 0 < row["machine_busy_pct"] == 100 * summary["machine_busy_share_peak"] <= 100.5
    assert 0 <= row["machine_steal_pct"] == 100 * summary["machine_steal_share_peak"] <= 100.5
    assert 0 <= row["background_busy_pct"] <= 100.5
    # The ground station ran in this process: its link, status feed and tlog cost something, not a core.
    assert 0 < row["gcs_cpu_pct"] == summary["gcs_cpu_pct_flight"] < 100
    assert row["estimated_busy_pct"] == pytest.approx(100 * 2 * (0.024 + 0.061 * 2) / (os.cpu_count() or 1))
