"""`heliform fleet bench` on the smallest fleet: the figures and the JSON other tools read."""

from __future__ import annotations

import json
from pathlib import Path

from gcs.fleet_cli import main


def test_fleet_bench_reports_every_figure(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    assert main(["bench", "--max", "2", "--flight-s", "8", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["max_realtime_fleet"] in (0, 2)
    (row,) = doc["sizes"]
    assert row["helicopters"] == 2
    for key in (
        "realtime_factor_min",
        "deadline_miss_pct",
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
    assert row["max_final_error_m"] < 0.1
    assert row["zenoh_links_per_agent"] == 1.0  # the pair links to each other only
