"""Fleet processes forked from one warmed interpreter (``heliform fleet up``'s default; ``--no-fork-server``).

Started the usual way, each vehicle and agent is a fresh interpreter (``python -m vehicle_sim``,
``python -m agent``): each imports numpy, numba, pymavlink and Zenoh and loads its compiled kernels, ~0.6 s
of CPU, and holds private copies of all of it. With the fork server, one process (``python -m
gcs.forkserver``) imports and warms that once and forks every vehicle and agent from it: each is still
its own OS process running the same ``main`` with the same arguments (and the same command line for ``ps``
and ``pgrep -f``), but the compiled code and the interpreter's objects are pages shared with its siblings
until written. On this VM a 100 Hz tick is
priced by the memory it touches after a sleep, and shared code lands on the same physical cache lines
for every process: ``benchmarks/bench_fork_share.py`` measured an agent-like tick at 131 against 172 µs
of CPU, and 6 against 73 MiB of PSS per process; a 16-helicopter fleet's agents used 12–22 % less CPU
(``docs/scale.md``). The agent's own code is unchanged (on a companion
computer it is started as usual).

Protocol on a socket pair (one JSON document per line): the server says ``{"ready": true}`` once warm;
each request ``{"argv": ["-m", "agent", ...], "log": PATH}`` is answered ``{"pid": N}`` (or
``{"error": "..."}``). The server forks twice, so that the process is adopted by the ground station
(which makes itself a child subreaper, ``PR_SET_CHILD_SUBREAPER``): it can then wait for it and read its
exit status as for a process it started itself (:class:`ForkedProcess`).

Only modules listed in :data:`MODULES` are forked; the server has one thread when it forks (no Zenoh
session, no BLAS threads: ``OPENBLAS_NUM_THREADS=1``).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import os
import random
import runpy
import shlex
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import setproctitle

MODULES = ("agent", "vehicle_sim")
"""``python -m`` modules the server forks (any other process is started as usual)."""
PR_SET_CHILD_SUBREAPER = 36
READY_TIMEOUT_S = 120.0


class ForkServerError(RuntimeError):
    pass


class ForkedProcess:
    """A process the fork server started and this process adopted: the part of
    :class:`subprocess.Popen` that :class:`gcs.fleet_run.FleetRun` uses."""

    def __init__(self, pid: int, args: list[str]) -> None:
        self.pid = pid
        self.args = args
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # not ours to wait for (not adopted): gone or alive, we cannot say
                return None if _alive(self.pid) else self._set(-signal.SIGKILL)
            if pid:
                self._set(os.waitstatus_to_exitcode(status))
        return self.returncode

    def _set(self, code: int) -> int:
        self.returncode = code
        return code

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while (code := self.poll()) is None:
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
            time.sleep(0.01)
        return code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


_subreaper_users = 0


def _set_subreaper(on: bool) -> None:
    """This process a child subreaper while any of its fork servers is open."""
    global _subreaper_users
    _subreaper_users += 1 if on else -1
    if (on and _subreaper_users > 1) or (not on and _subreaper_users > 0):
        return
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_CHILD_SUBREAPER, int(on), 0, 0, 0) != 0:
        err = ctypes.get_errno()
        raise ForkServerError(f"prctl(PR_SET_CHILD_SUBREAPER): {os.strerror(err)}")


class ForkServer:
    """The ground station's end: start the server, fork processes through it, stop it."""

    def __init__(self, proc: subprocess.Popen[bytes], sock: socket.socket) -> None:
        self.proc = proc
        self.sock = sock
        self._rx = sock.makefile("r", encoding="utf-8")

    @classmethod
    def open(
        cls, log_path: Path, timeout_s: float = READY_TIMEOUT_S, missions: Sequence[Path] = ()
    ) -> ForkServer:
        """Start ``python -m gcs.forkserver`` and wait until it has warmed up (on the kernels of the
        default mission and of ``missions``)."""
        _set_subreaper(True)
        ours, theirs = socket.socketpair()
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        try:
            with log_path.open("wb") as out:
                proc = subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "gcs.forkserver",
                        "--fd",
                        str(theirs.fileno()),
                        *(a for m in missions for a in ("--mission", str(m))),
                    ],
                    pass_fds=[theirs.fileno()],
                    stdin=subprocess.DEVNULL,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                    env=env,
                )
        except BaseException:
            ours.close()
            _set_subreaper(False)
            raise
        finally:
            theirs.close()
        server = cls(proc, ours)
        ours.settimeout(timeout_s)
        try:
            doc = server._reply()
        except (OSError, ForkServerError) as exc:
            server.close()
            raise ForkServerError(f"fork server did not get ready ({exc}); see {log_path}") from None
        if not doc.get("ready"):
            server.close()
            raise ForkServerError(f"fork server: unexpected {doc!r}; see {log_path}")
        ours.settimeout(30.0)
        return server

    def _reply(self) -> dict[str, Any]:
        line = self._rx.readline()
        if not line:
            raise ForkServerError(f"fork server exited (status {self.proc.poll()})")
        doc: dict[str, Any] = json.loads(line)
        return doc

    @staticmethod
    def handles(args: list[str]) -> bool:
        return len(args) >= 2 and args[0] == "-m" and args[1] in MODULES

    def spawn(self, args: list[str], log_path: Path) -> ForkedProcess:
        """Fork ``python {args}`` (one of :data:`MODULES`) with stdout and stderr to ``log_path``."""
        self.sock.sendall((json.dumps({"argv": args, "log": str(log_path)}) + "\n").encode())
        doc = self._reply()
        if "pid" not in doc:
            raise ForkServerError(f"fork server could not start {args[:2]}: {doc.get('error', doc)}")
        return ForkedProcess(int(doc["pid"]), [sys.executable, *args])

    def close(self) -> None:
        """Stop the server (its forked processes are not its: they stay until stopped themselves)."""
        try:
            self.sock.close()
            self._rx.close()
        finally:
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
            _set_subreaper(False)


# --- the server ----------------------------------------------------------------------------------
def _warm(missions: Sequence[Path] = ()) -> None:
    """Import and load what every vehicle and agent uses: the kernels of :mod:`heliform.warmup` for its
    default mission and ``missions`` (the fleet's), as the warm-up before compiled them."""
    import agent.cli  # noqa: F401
    import agent.runner  # noqa: F401
    import agent.zenoh_link  # noqa: F401
    import vehicle_sim.cli  # noqa: F401
    import vehicle_sim.runner  # noqa: F401
    from heliform import warmup

    warmup.load_missions_kernels(missions)


def _child(module: str, argv: list[str], fd: int, server: socket.socket) -> None:
    """In the forked process: its own stdio (stdout and stderr to the log file open on ``fd``), signals
    and randomness, then ``python -m module argv``."""
    code = 1
    try:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        os.close(server.detach())  # detached: no finalizer closes its number once the module reuses it
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.close(fd)
        os.close(null)
        random.seed()  # the siblings would otherwise draw the same numbers
        # ps, top and pgrep -f would otherwise show every vehicle and agent as the fork server itself.
        setproctitle.setproctitle(shlex.join([sys.executable, "-m", module, *argv]))
        setproctitle.setthreadtitle(Path(sys.executable).name[:15])  # comm, as top shows it: "python3"
        sys.argv = [module, *argv]
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except KeyboardInterrupt:
        code = 130
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 1
    finally:
        for f in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):  # a closed stream: nothing left to say
                f.flush()
        os._exit(code)


def _fork(module: str, argv: list[str], log_path: str, server: socket.socket) -> int:
    """Fork twice: the grandchild runs the module and is adopted by the subreaper (the ground station)."""
    # The log is made before the pid is told (whoever spawned it may read it at once), and here, so that a
    # path it cannot take is this request's error reply.
    fd = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    r, w = os.pipe()
    middle = os.fork()
    if middle == 0:
        os.close(r)
        grandchild = os.fork()
        if grandchild == 0:
            os.close(w)
            _child(module, argv, fd, server)
        os.write(w, str(grandchild).encode())
        os._exit(0)
    os.close(fd)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    os.waitpid(middle, 0)
    return int(data)


def serve(fd: int, missions: Sequence[Path] = ()) -> int:
    sock = socket.socket(fileno=fd)
    _warm(missions)
    sock.sendall(b'{"ready": true}\n')
    with sock, sock.makefile("r", encoding="utf-8") as rx:
        for line in rx:
            try:
                req = json.loads(line)
                args = [str(a) for a in req["argv"]]
                if not ForkServer.handles(args):
                    raise ValueError(f"not a forkable module: {args[:2]}")
                reply: dict[str, Any] = {"pid": _fork(args[1], args[2:], str(req["log"]), sock)}
            except (ValueError, KeyError, TypeError, OSError) as exc:
                reply = {"error": f"{type(exc).__name__}: {exc}"}
            sock.sendall((json.dumps(reply) + "\n").encode())
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gcs.forkserver", description=__doc__.split("\n")[0])
    p.add_argument("--fd", type=int, required=True, help="the socket to the ground station")
    p.add_argument(
        "--mission",
        type=Path,
        action="append",
        default=[],
        help="load the kernels of this mission too (repeatable; the default mission's always)",
    )
    args = p.parse_args(argv)
    return serve(args.fd, args.mission)


if __name__ == "__main__":
    sys.exit(main())
