"""gcs.procstop: the signal, one deadline, SIGKILL for what ignores it (real child processes)."""

from __future__ import annotations

import signal
import subprocess
import sys

from gcs.procstop import stop_process, stop_processes

#: A child that says it is ready once its SIGINT handling is in place, then waits to be stopped.
CHILD = """
import signal, sys, time
if sys.argv[1] == "ignore":
    signal.signal(signal.SIGINT, signal.SIG_IGN)
print("ready", flush=True)
time.sleep(120)
"""


def _child(mode: str) -> subprocess.Popen[str]:
    p = subprocess.Popen(
        [sys.executable, "-c", CHILD, mode], stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True
    )
    assert p.stdout is not None
    assert p.stdout.readline().strip() == "ready"  # ends at the child's exit too: no wait unbounded
    return p


def test_the_signal_then_sigkill_for_a_process_that_ignores_it() -> None:
    polite, stubborn = _child("default"), _child("ignore")
    try:
        stop_processes([stubborn, polite], signal.SIGINT, timeout_s=0.5)
        # Python exits by SIGINT itself on an uncaught KeyboardInterrupt; SIG_IGN leaves SIGKILL.
        assert polite.returncode == -signal.SIGINT
        assert stubborn.returncode == -signal.SIGKILL
    finally:
        for p in (polite, stubborn):
            if p.poll() is None:
                p.kill()
            p.wait()
            assert p.stdout is not None
            p.stdout.close()


def test_a_process_that_has_exited_is_left_alone() -> None:
    done = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        done.wait(timeout=30)
        stop_process(done, signal.SIGTERM, timeout_s=0.5)
        assert done.returncode == 0
    finally:
        if done.poll() is None:
            done.kill()
            done.wait()
