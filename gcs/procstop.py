"""Stop child processes: a signal, one deadline for all of them, then SIGKILL for whatever is left.

Everything that ends processes it started (the fleet's close, an impaired run's relays and router, the
tests' fixtures) takes the same three steps. What differs is the signal and the patience: heliform's own
processes get SIGINT, on which they write their figures before exiting; foreign ones, MAVProxy say, get
SIGTERM.
"""

from __future__ import annotations

import contextlib
import signal
import subprocess
import time
from collections.abc import Iterable
from typing import Protocol

#: Seconds to wait for the kernel to reap a process after SIGKILL (which it cannot refuse).
KILL_WAIT_S = 5.0

#: Each process's share of a spent deadline: the ones after a slow one still get a moment to exit.
MIN_WAIT_S = 0.1


class Stoppable(Protocol):
    """What :func:`stop_processes` needs of a process: :class:`subprocess.Popen`, or
    :class:`gcs.forkserver.ForkedProcess`."""

    def poll(self) -> int | None: ...

    def wait(self, timeout: float | None = None) -> int: ...

    def send_signal(self, sig: int) -> None: ...

    def kill(self) -> None: ...


def stop_processes(procs: Iterable[Stoppable], sig: int = signal.SIGINT, timeout_s: float = 10.0) -> None:
    """Send ``sig`` to each process in ``procs`` that is still running. Wait for all of them under one
    deadline, ``timeout_s`` from now, and kill those still running at it. Every one has exited when this
    returns. (A process that had exited already is not signalled: its pid may belong to another.)"""
    chosen = list(procs)
    for p in chosen:
        if p.poll() is None:
            p.send_signal(sig)
    deadline = time.monotonic() + timeout_s
    for p in chosen:
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=max(MIN_WAIT_S, deadline - time.monotonic()))
        if p.poll() is None:
            p.kill()
            p.wait(timeout=KILL_WAIT_S)


def stop_process(proc: Stoppable, sig: int = signal.SIGINT, timeout_s: float = 10.0) -> None:
    """:func:`stop_processes` for one process."""
    stop_processes([proc], sig, timeout_s)
