"""gcs.procstop: the signal, one deadline, SIGKILL for what ignores it (real child processes)."""

from __future__ import annotations

import select
import signal
import subprocess
import sys

from gcs.procstop import stop_process, stop_processes

#: Seconds a child may take to start (an interpreter's start on a loaded machine).
READY_S = 30.0

#: A child that says it is ready once its SIGINT handling is in place, then waits to be stopped.
CHILD = """
import signal, sys, time
if sys.argv[1] == "ignore":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
print("ready", flush=True)
time.sleep(120)
"""


def _child(mode: str, started: list[subprocess.Popen[str]]) -> subprocess.Popen[str]:
    p = subprocess.Popen(
        [sys.executable, "-c", CHILD, mode], stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True
    )
    started.append(p)
    assert p.stdout is not None
    ready, _, _ = select.select([p.stdout], [], [], READY_S)
    assert ready and p.stdout.readline().strip() == "ready", f"child ({mode}) not ready in {READY_S} s"
    return p


def _reap(started: list[subprocess.Popen[str]]) -> None:
    for p in started:
        if p.poll() is None:
            p.kill()
        p.wait()
        if p.stdout is not None:
            p.stdout.close()


def test_the_signal_then_sigkill_for_a_process_that_ignores_it() -> None:
    started: list[subprocess.Popen[str]] = []
    try:
        polite, stubborn = _child("default", started), _child("ignore", started)
        stop_processes([stubborn, polite], signal.SIGINT, timeout_s=0.5)
        # Python exits by SIGINT itself on an uncaught KeyboardInterrupt; SIG_IGN leaves SIGKILL.
        assert polite.returncode == -signal.SIGINT
        assert stubborn.returncode == -signal.SIGKILL
    finally:
        _reap(started)


def test_a_process_that_has_exited_is_left_alone() -> None:
    started: list[subprocess.Popen[str]] = []
    try:
        done = subprocess.Popen([sys.executable, "-c", "pass"], text=True)
        started.append(done)
        done.wait(timeout=READY_S)
        stop_process(done, signal.SIGTERM, timeout_s=0.5)
        assert done.returncode == 0
    finally:
        _reap(started)
