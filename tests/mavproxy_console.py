"""MAVProxy, ArduPilot's ground station, driven by tests through its console on pipes."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from gcs.procstop import stop_process


class Console:
    """MAVProxy's console on pipes: commands in, every output line kept (read by a thread)."""

    def __init__(self, proc: subprocess.Popen[str]) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, pattern: str, timeout_s: float = 30.0, start: int = 0) -> re.Match[str]:
        """The first output line from index ``start`` on that matches ``pattern`` (waits for it)."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        i = start
        with self._cond:
            while True:
                for j in range(i, len(self.lines)):
                    if found := rx.search(self.lines[j]):
                        return found
                i = len(self.lines)
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    tail = "\n".join(self.lines[-30:])
                    raise AssertionError(f"MAVProxy never printed /{pattern}/; its last lines:\n{tail}")
                self._cond.wait(min(left, 0.5))

    def mark(self) -> int:
        with self._cond:
            return len(self.lines)


def stop(proc: subprocess.Popen[str] | subprocess.Popen[bytes]) -> None:
    """SIGTERM, then SIGKILL after 10 s: the process is gone when this returns."""
    stop_process(proc, signal.SIGTERM, 10.0)


@contextmanager
def mavproxy(master: str, state_dir: Path, env: dict[str, str] | None = None) -> Iterator[Console]:
    """MAVProxy on ``master`` (e.g. ``udpin:127.0.0.1:PORT``), its logs and parameter files in
    ``state_dir`` and HOME there too (no user's ``.mavinit.scr``); stopped after, even on failure."""
    state_dir.mkdir(parents=True, exist_ok=True)
    proc = subprocess.Popen(
        [
            sys.executable,
            str(Path(sys.executable).parent / "mavproxy.py"),
            f"--master={master}",
            f"--state-basedir={state_dir}",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**(env or os.environ), "HOME": str(state_dir)},
        cwd=state_dir,
    )
    try:
        yield Console(proc)
    finally:
        stop(proc)
        for pipe in (proc.stdin, proc.stdout):
            if pipe is not None:
                pipe.close()
