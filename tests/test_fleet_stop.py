"""``fleet up`` stopped by SIGTERM (``kill``, ``timeout``, a CI cancel, ``Popen.terminate``) stops every
process it started, as Ctrl-C does, and says so; none is left orphaned."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from conftest import alive, wait_until

from gcs.stoppable import TERMINATED_EXIT

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "tests" / "data" / "gcs-pair.yaml"


def _mentioning(text: str) -> list[int]:
    """Pids of processes whose command line holds ``text`` (a process started afresh names its run dir)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text.encode() in (d / "cmdline").read_bytes():
                    out.append(int(d.name))
            except OSError:
                pass
    return out


def test_sigterm_stops_the_fleet_and_every_process_it_started(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    log = (tmp_path / "fleet-up.out").open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "heliform", "fleet", "up", str(MISSION), "--run-dir", str(run_dir)]
        + ["--duration", "60", "--quiet", "--json", str(tmp_path / "copy.json")],
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    pids: list[int] = []
    try:
        out = tmp_path / "fleet-up.out"
        wait_until(lambda: b"fleet start at" in out.read_bytes() or proc.poll() is not None, 120, "the start")
        assert proc.poll() is None, out.read_text()[-3000:]
        doc = json.loads((run_dir / "fleet.json").read_text())
        pids = [h[p]["pid"] for h in doc["helicopters"] for p in ("vehicle", "agent")]
        assert len(pids) == 4 and all(alive(p) for p in pids)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == TERMINATED_EXIT, out.read_text()[-3000:]
        said = out.read_text()
        assert "terminated (SIGTERM); every process stopped; the flight's summary at mission time" in said
        wait_until(lambda: not any(alive(p) for p in pids), 10, "the fleet's processes to end")
        assert [p for p in _mentioning(str(run_dir)) if alive(p)] == []
        # What was flown is kept: the summary at the mission time reached, saying what cut it short.
        summary = json.loads((run_dir / "summary.json").read_text())
        assert summary["interrupted"]["reason"] == "SIGTERM"
        assert summary["duration_s"] == summary["interrupted"]["at_mission_s"] < 60
        assert summary["start_ns"] is not None and sorted(summary["vehicles"]) == ["1", "2"]
        for v in summary["vehicles"].values():
            assert v["processes"]["agent"]["cpu_s"] > 0  # each agent wrote its figures on the way out
        assert summary == json.loads((tmp_path / "copy.json").read_text())  # --json copies it
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        for p in pids + _mentioning(str(run_dir)):
            if alive(p):
                os.kill(p, signal.SIGKILL)
        log.close()


def test_run_off_the_main_thread_leaves_sigterm_to_the_main_thread() -> None:
    import asyncio
    import threading

    from gcs import stoppable

    async def answer() -> int:
        await asyncio.sleep(0.01)
        return 7

    out: list[int] = []
    worker = threading.Thread(target=lambda: out.append(stoppable.run(answer())))
    worker.start()
    worker.join(timeout=10)
    assert out == [7] and stoppable.run(answer()) == 7


def test_what_cut_a_flight_short_is_named() -> None:
    import asyncio

    from gcs.fleet_run import ended_by
    from gcs.stoppable import CANCELLED_BY_SIGTERM

    assert ended_by(asyncio.CancelledError()) == "Ctrl-C (SIGINT)"  # asyncio.run's own SIGINT handler
    assert ended_by(asyncio.CancelledError(CANCELLED_BY_SIGTERM)) == "SIGTERM"
    assert ended_by(KeyboardInterrupt()) == "Ctrl-C (SIGINT)"
    assert ended_by(RuntimeError("vehicle 3 refused")) == "RuntimeError: vehicle 3 refused"
