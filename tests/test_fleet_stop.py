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
        + ["--duration", "60", "--quiet"],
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
        assert "terminated (SIGTERM); every process stopped" in out.read_text()
        wait_until(lambda: not any(alive(p) for p in pids), 10, "the fleet's processes to end")
        assert [p for p in _mentioning(str(run_dir)) if alive(p)] == []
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
