"""`heliform fleet bench`'s run directories: which are kept, where, and why a size failed.

The flight itself is replaced by a stand-in that writes a run directory's files and returns a row and a
summary (`tests/test_fleet_bench.py` flies a real fleet): these are the bookkeeping rules only.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from gcs import fleet_bench, fleet_cli, stoppable
from gcs.fleet_bench import bench, failures, kept_lines

RUN_FILES = ("fleet.json", "summary.json", "gcs.tlog", "agent-2.log", "vehicle-2.log", "agent-2.json")


def _row(n: int, misses_pct: float = 0.2, factor: float = 1.0) -> dict[str, float]:
    return {"helicopters": n, "realtime_factor_min": factor, "deadline_miss_pct": misses_pct}


def _summary(errors: dict[str, dict[str, float]]) -> dict[str, Any]:
    vehicles: dict[str, Any] = {"1": {"scheme": "leader", "final_error": {}}}
    for s, err in errors.items():
        vehicles[s] = {"scheme": "l-alpha", "final_error": err, "status": "ok"}
    return {"vehicles": vehicles}


def _exit(sysid: int, process: str, returncode: int, t_s: float) -> dict[str, Any]:
    log = f"{process}-{sysid}.log"
    return {
        "helicopter": sysid,
        "process": process,
        "returncode": returncode,
        "t_s": t_s,
        "log": log,
        "restarted": False,
    }


GOOD = {"2": {"l12": 0.001, "alpha12": 0.0001, "z12": 0.0, "psi2": 0.0}}
OUTLIER = {"2": {"l12": 0.001, "alpha12": 0.0, "z12": 0.0, "psi2": 0.0}, "3": {"l23": 9.7, "alpha23": 0.0}}


class FakeFlights:
    """Stands in for :func:`gcs.fleet_bench.run_size`: per size, a result (row, summary) or an exception."""

    def __init__(self, results: dict[int, tuple[dict[str, float], dict[str, Any]] | BaseException]) -> None:
        self.results = results
        self.run_dirs: dict[int, Path] = {}
        self.fork_server: dict[int, bool] = {}

    def __call__(
        self, n: int, flight_s: float, run_dir: Path, fork_server: bool = False, speed: float = 1.0
    ) -> tuple[dict[str, float], dict[str, Any]]:
        assert run_dir.is_dir() and not any(run_dir.iterdir()), "each flight gets an empty run directory"
        self.run_dirs[n] = run_dir
        self.fork_server[n] = fork_server
        for name in RUN_FILES:
            (run_dir / name).write_text(f"{name} of {n}\n")
        result = self.results[n]
        if isinstance(result, BaseException):
            raise result
        return result


@pytest.fixture
def in_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.chdir(tmp_path)  # the failed runs' default home, runs/, is relative to the working directory
    return tmp_path


def test_failures_name_the_helicopter_and_output_over_the_tolerance() -> None:
    assert failures(_row(16), _summary(GOOD)) == []
    (why,) = failures(_row(16), _summary(OUTLIER))
    assert "helicopter 3" in why and "l23" in why and "9.7" in why
    assert failures(_row(16, misses_pct=1.3), _summary(GOOD))[0].startswith("not real time")
    assert failures(_row(16, factor=0.95), _summary(GOOD))[0].startswith("not real time")
    assert "steal" not in failures(_row(16, misses_pct=1.3), _summary(GOOD))[0]
    stolen = {**_row(16, misses_pct=1.3), "machine_steal_pct": 25.7}
    assert "the hypervisor took 25.7 % of the cores (steal)" in failures(stolen, _summary(GOOD))[0]
    shared = {**_row(16, misses_pct=1.9), "background_busy_pct": 8.4}
    assert "the machine was 8.4 % busy before the fleet started" in failures(shared, _summary(GOOD))[0]
    assert "before the fleet" not in failures({**shared, "background_busy_pct": 1.2}, _summary(GOOD))[0]
    # Angles against 0.1 rad, lengths against 10 cm; NaN and a missing error are failures too.
    assert failures(_row(4), _summary({"2": {"l12": 0.09, "alpha12": 0.11}})) == [
        "helicopter 2: alpha12 +0.11 rad"
    ]
    assert "l12" in failures(_row(4), _summary({"2": {"l12": math.nan}}))[0]
    assert "no final error" in failures(_row(4), _summary({"2": {}}))[0]
    died = {**_summary(GOOD), "process_exits": [_exit(2, "agent", -9, 4.21)]}
    assert failures(_row(4), died) == [
        "helicopter 2's agent exited with status -9 at t=4.2 s (see agent-2.log)"
    ]
    # A whole fleet off its slots: one reason per helicopter, the first few named.
    everyone = {str(s): {"l12": 5.0, "z12": -3.0} for s in range(2, 17)}
    whys = failures(_row(16), _summary(everyone), named=4)
    assert whys[0] == "helicopter 2: l12 +5 m, z12 -3 m"
    assert len(whys) == 5 and whys[-1] == "11 more helicopters over the tolerance"


def test_a_passing_size_leaves_nothing_behind(in_tmp: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeFlights({4: (_row(4), _summary(GOOD))})
    monkeypatch.setattr(fleet_bench, "run_size", fake)
    doc = bench([4], 1.0)
    assert doc["kept_runs"] == {} and doc["failed"] == {}
    assert not fake.run_dirs[4].exists()
    assert fake.fork_server == {4: False}
    bench([4], 1.0, fork_server=True)  # `fleet bench --fork-server` flies each size that way
    assert fake.fork_server == {4: True}
    assert not (in_tmp / "runs").exists()


def test_a_failed_size_is_kept_and_named(
    in_tmp: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    fake = FakeFlights({4: (_row(4), _summary(GOOD)), 8: (_row(8), _summary(OUTLIER))})
    monkeypatch.setattr(fleet_bench, "run_size", fake)
    doc = bench([4, 8], 1.0)
    assert not fake.run_dirs[4].exists()
    assert set(doc["kept_runs"]) == {"8"}
    kept = Path(doc["kept_runs"]["8"])
    assert kept.parent.parent == Path("runs") and kept.name == "fleet-8"
    for name in RUN_FILES:
        assert (in_tmp / kept / name).read_text() == f"{name} of 8\n"
    assert "helicopter 3: l23" in doc["failed"]["8"][0]
    (line,) = kept_lines(doc)
    assert line.startswith(f"8 helicopters: run directory {kept}") and "helicopter 3: l23" in line


def test_keep_runs_keeps_every_size(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fake = FakeFlights({4: (_row(4), _summary(GOOD)), 8: (_row(8, misses_pct=3.0), _summary(GOOD))})
    monkeypatch.setattr(fleet_bench, "run_size", fake)
    keep = tmp_path / "keep"
    (keep / "fleet-4").mkdir(parents=True)
    (keep / "fleet-4" / "stale.log").write_text("an earlier bench's\n")
    doc = bench([4, 8, 16], 1.0, keep_runs=keep)
    assert doc["kept_runs"] == {"4": str(keep / "fleet-4"), "8": str(keep / "fleet-8")}  # 16 not flown
    assert sorted(p.name for p in (keep / "fleet-4").iterdir()) == sorted(RUN_FILES)
    assert (keep / "fleet-8" / "summary.json").exists()
    assert set(doc["failed"]) == {"8"}
    assert doc["max_realtime_fleet"] == 4


def test_a_flight_that_did_not_finish_is_kept_and_ends_the_bench_with_the_sizes_before_it(
    in_tmp: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    fake = FakeFlights(
        {8: (_row(8), _summary(GOOD)), 16: TimeoutError("vehicle 9 not ready after 90 s"), 32: AssertionError}
    )
    monkeypatch.setattr(fleet_bench, "run_size", fake)
    doc = bench([8, 16, 32], 1.0)
    assert [r["helicopters"] for r in doc["sizes"]] == [8] and doc["max_realtime_fleet"] == 8
    assert doc["failed"] == {"16": ["flight did not finish: TimeoutError('vehicle 9 not ready after 90 s')"]}
    assert 32 not in fake.run_dirs  # a larger fleet is not tried after one that could not fly
    (kept,) = (in_tmp / "runs").glob("fleet-bench-*/fleet-16")
    assert (kept / "fleet.json").read_text() == "fleet.json of 16\n"
    assert (in_tmp / doc["kept_runs"]["16"]) == kept and doc["interrupted"] is None


def test_a_repeated_size_is_judged_by_its_median_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    results = {
        4: [_row(4, misses_pct=0.1), _row(4, misses_pct=0.3), _row(4, misses_pct=2.0)],
        8: [_row(8, misses_pct=0.5), _row(8, misses_pct=4.0), _row(8, misses_pct=1.5)],
    }
    flown: list[tuple[int, str]] = []

    def fake(
        n: int, flight_s: float, run_dir: Path, fork_server: bool = False, speed: float = 1.0
    ) -> tuple[dict[str, float], dict[str, Any]]:
        flown.append((n, run_dir.name))
        (run_dir / "summary.json").write_text("{}")
        return results[n].pop(0), _summary(GOOD)

    monkeypatch.setattr(fleet_bench, "run_size", fake)
    keep = tmp_path / "keep"
    doc = bench([4, 8, 16], 1.0, keep_runs=keep, repeat=3)
    assert flown == [(4, "fleet-4-1"), (4, "fleet-4-2"), (4, "fleet-4-3")] + [
        (8, f"fleet-8-{k}") for k in (1, 2, 3)
    ]  # 8's median run is not real time: 16 is not flown
    assert [r["deadline_miss_pct"] for r in doc["sizes"]] == [
        0.3,
        1.5,
    ]  # one lucky or unlucky run decides nothing
    assert doc["max_realtime_fleet"] == 4
    assert [r["deadline_miss_pct"] for r in doc["repeats"]["8"]] == [0.5, 4.0, 1.5]
    assert set(doc["failed"]) == {"4-3", "8-2", "8-3"}
    assert doc["kept_runs"]["8-2"] == str(keep / "fleet-8-2")
    assert f"8 helicopters (run 2): run directory {keep / 'fleet-8-2'} (failed: not real time" in "\n".join(
        kept_lines(doc)
    )
    # Two runs: the worse of the two decides.
    assert (
        fleet_bench.median_run([_row(4, misses_pct=0.2), _row(4, misses_pct=1.2)])["deadline_miss_pct"] == 1.2
    )
    with pytest.raises(ValueError, match="repeat"):
        bench([4], 1.0, repeat=0)


@pytest.mark.parametrize(
    ("stop", "reason", "status"),
    [
        (stoppable.Terminated(), "SIGTERM", stoppable.TERMINATED_EXIT),
        (KeyboardInterrupt(), "Ctrl-C (SIGINT)", 130),
    ],
)
def test_a_stopped_bench_keeps_the_sizes_it_flew(
    in_tmp: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    stop: BaseException,
    reason: str,
    status: int,
) -> None:
    fake = FakeFlights({4: (_row(4), _summary(GOOD)), 8: (_row(8), _summary(GOOD)), 16: stop})
    monkeypatch.setattr(fleet_bench, "run_size", fake)
    out = in_tmp / "bench.json"
    assert fleet_cli.main(["bench", "--max", "32", "--json", str(out)]) == status
    doc = json.loads(out.read_text())
    assert doc["interrupted"] == reason and [r["helicopters"] for r in doc["sizes"]] == [4, 8]
    assert (
        doc["max_realtime_fleet"] == 8 and "16" in doc["kept_runs"]
    )  # the size cut short is kept to look at
    said = capsys.readouterr()
    assert "every process stopped; the 2 sizes flown to their end follow" in said.err
    assert said.out.count("\n") >= 3  # the table of the two sizes


def test_a_bench_flown_to_its_end_says_it_was_not_interrupted(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setattr(fleet_bench, "run_size", FakeFlights({4: (_row(4), _summary(GOOD))}))
    assert bench([4], 1.0, keep_runs=tmp_path)["interrupted"] is None


def test_the_table_has_a_line_per_figure_and_a_column_per_size() -> None:
    rows = [_row(4, misses_pct=0.05), _row(8, misses_pct=1.5, factor=0.98)]
    lines = fleet_bench.table(rows).splitlines()
    assert [ln.split()[0] for ln in lines[:3]] == ["helicopters", "realtime_factor_min", "deadline_miss_pct"]
    assert lines[0].split()[1:] == ["4", "8"] and lines[2].split()[1:] == ["0.05", "1.5"]
    assert len({len(ln) for ln in lines[:3]}) == 1  # the columns line up
    assert lines[-1].startswith("largest real-time fleet: 4 helicopters")  # 8 missed 1.5 %
