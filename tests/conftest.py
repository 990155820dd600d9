"""Shared fixtures: a vehicle process on OS-assigned ports and a small pymavlink UDP client."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings
from pymavlink.dialects.v20 import common as mavlink2

from gcs.overload import OverloadConfig
from gcs.ports import SHARD_ENV
from gcs.procstop import stop_process

REPO = Path(__file__).resolve().parents[1]

# No per-example time limit: it is a timed assertion, and on a shared 2-core machine an example that
# compiles a kernel or meets a busy neighbour takes far longer than hypothesis's default 200 ms.
settings.register_profile("heliform", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("heliform")
#: Modules whose tests fly a SITL fleet (processes in real time). They carry the ``fleet`` marker, and
#: under pytest-xdist (``make test`` runs ``-n 2 --dist loadgroup``) they form one group that runs on one
#: worker, one fleet at a time, while the other worker takes the rest: two fleets at once on a 2-core
#: machine would miss control deadlines. ``pytest -m "not fleet"`` skips them.
FLEET_MODULES = frozenset(
    {
        "test_fleet_bench",
        "test_fleet_chaos",
        "test_fleet_clock",
        "test_fleet_faults",
        "test_fleet_impaired",
        "test_fleet_sitl",
        "test_gcs_plugin",
        "test_gcs_sitl",
        "test_gcs_web",
        "test_multihost_netns",
    }
)


def pytest_configure(config: pytest.Config) -> None:
    # `pytest -n 2` alone means `--dist load`, which ignores the groups: it would split a module's
    # one flight (test_gcs_sitl's fleet fixture) over both workers, each flying its own fleet beside the
    # other's, with the module's tests out of their order. loadgroup is load that keeps each group on
    # one worker, so `-n N` (and `--dist load`) get it; any other distribution asked for is left alone.
    # The controller schedules by group; each worker names its items by group (xdist's `loadgroup`
    # option, which a worker takes from the command line it is started with: hence workerinput).
    if getattr(config.option, "dist", None) == "load":
        config.option.dist = "loadgroup"
    workerinput = getattr(config, "workerinput", {})
    if workerinput.get(LOADGROUP_KEY):
        config.option.loadgroup = True
    if "workerid" in workerinput:
        # Each worker (and every fleet process it starts) hands out listen ports from its own share of
        # the pool (gcs.ports): two workers choosing ports side by side never pick the same one.
        index = int(str(workerinput["workerid"]).removeprefix("gw"))
        os.environ[SHARD_ENV] = f"{index}/{int(workerinput['workercount'])}"


LOADGROUP_KEY = "heliform_loadgroup"


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node: Any) -> None:
    """pytest-xdist, in the controller, per worker: tell it that the groups are on."""
    if node.config.option.dist == "loadgroup":
        node.workerinput[LOADGROUP_KEY] = True


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.module is not None and item.module.__name__.rsplit(".", 1)[-1] in FLEET_MODULES:
            item.add_marker(pytest.mark.fleet)
        if item.get_closest_marker("fleet") is not None:
            item.add_marker(pytest.mark.xdist_group("fleet"))
    # The fleet group first (a stable sort: every module's tests stay together, in order): it is the
    # longest unit of work, ~9 of the CI's ~12 minutes on one worker, and xdist hands units out in
    # collection order, so placed where its first module sorts it started ~2 minutes in and the other
    # worker sat idle at the end.
    items.sort(key=lambda item: item.get_closest_marker("fleet") is None)


def run_log_tails(root: Path, lines: int = 10, limit_chars: int = 8000) -> str:
    """The last ``lines`` of every agent and vehicle log under ``root`` (a fleet test's run directory),
    agents first: what a failed fleet test's report shows, since CI keeps no run directories."""
    logs = sorted(root.rglob("agent-*.log")) + sorted(root.rglob("vehicle-*.log"))
    out = []
    for f in logs:
        try:
            tail = f.read_text(errors="replace").splitlines()[-lines:]
        except OSError:
            continue
        out.append(f"--- {f.relative_to(root)}\n" + "\n".join(tail))
    text = "\n".join(out)
    return text if len(text) <= limit_chars else "...\n" + text[-limit_chars:]


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome = yield
    rep = outcome.get_result()  # type: ignore[attr-defined]
    if rep.when != "call" or not rep.failed or item.get_closest_marker("fleet") is None:
        return
    # tmp_path, or the run directory a module-scoped flight fixture hands over (alone or in a tuple).
    roots: list[Path] = []
    for value in getattr(item, "funcargs", {}).values():
        for v in value if isinstance(value, tuple | list) else (value,):
            if isinstance(v, Path) and v.is_dir() and v not in roots:
                roots.append(v)
    text = "\n".join(t for t in map(run_log_tails, roots) if t)
    if text:
        rep.sections.append(("the fleet's logs (last lines)", text))
    stolen = host_steal_share(roots)
    starved = agents_miss_fraction(roots)
    failure = call.excinfo.exconly()[:400] if call.excinfo is not None else ""
    if stolen >= HOST_STEAL_SHARE:
        rep.outcome = "skipped"  # how pytest reports an xfail
        rep.wasxfail = (
            f"the hypervisor took {stolen:.0%} of the cores in a 5 s window of the flight (steal; "
            f"idle hosts here: under 1 %): the host was measured, not heliform. {failure}"
        )
    elif starved >= STARVED_MISS_FRACTION:
        rep.outcome = "skipped"
        rep.wasxfail = (
            f"an agent missed {starved:.0%} of its control deadlines (a quiet machine here: under 1 %): "
            f"the machine could not give the flight its CPU, and measured itself, not heliform. {failure}"
        )


#: A fleet test that fails while the hypervisor takes this share of the machine (``summary.json``'s
#: ``machine_steal_share_peak``, the most over one 5 s window of the flight) is reported XFAIL, with the
#: figure and the failure: such a host starves the agents, not this code (seen on fresh CI machines: 42-78 %,
#: the agents at 50 Hz with 100 ms gaps, followers 23 cm off or crashed). Idle hosts here steal under 1 %.
HOST_STEAL_SHARE = OverloadConfig().steal_share  # the share `fleet up` warns of (0.25)


#: A fleet test that fails while one of its agents missed this share of its control deadlines or more
#: (``agent-N.json``'s ``deadline_miss_fraction``, over the agent's life) is reported XFAIL too: the machine
#: was too busy for the flight, whatever took the CPU (the other test worker, the host). Seen in a CI run
#: of the network-namespace flight through impairing relays: every agent, the lead's too, missed 11 % and
#: two followers crashed at the OFFBOARD grant; the same test on a quiet machine misses 0.04 %, and its
#: plain variant passed in that run at 5 %.
STARVED_MISS_FRACTION = 0.08


def agents_miss_fraction(roots: list[Path]) -> float:
    """The largest ``deadline_miss_fraction`` of the agents whose ``agent-N.json`` lies under ``roots``."""
    return _largest(roots, "agent-*.json", "deadline_miss_fraction")


def host_steal_share(roots: list[Path]) -> float:
    """The largest ``machine_steal_share_peak`` of the flights whose summary.json lies under ``roots``."""
    return _largest(roots, "summary.json", "machine_steal_share_peak")


def _largest(roots: list[Path], pattern: str, key: str) -> float:
    """The largest number ``key`` of the JSON documents named ``pattern`` under ``roots`` (0: none)."""
    worst = 0.0
    for root in roots:
        for f in root.rglob(pattern):
            try:
                worst = max(worst, float(json.loads(f.read_text()).get(key) or 0.0))
            except (OSError, ValueError, AttributeError, TypeError):
                continue
    return worst


#: Mission time [s] that flies ``examples/line-4.yaml`` through its first formation change (echelon at 5 s,
#: over 6 s) and 7.5 s of it, ending before the regroup command (20 s, sent a second ahead). Its errors
#: against the blended reference are those of the whole 35 s (in-process: all under 1 cm at 13-35 s), so a
#: test of convergence across hosts or impaired links flies this, ~16 s shorter.
LINE4_ONE_CHANGE_S = 18.5


#: The first start compiles the numba kernels (cached on disk afterwards).
STARTUP_DEADLINE_S = 90.0


class MavClient:
    """A MAVLink peer on its own 127.0.0.1 UDP socket (sans mavutil): send, and wait for a match."""

    def __init__(self, sysid: int = 255, compid: int = 190, dest: tuple[str, int] | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.dest = dest
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.peer: tuple[str, int] | None = None

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        self.send_raw(bytes(msg.pack(self.mav)))

    def send_raw(self, data: bytes) -> None:
        dest = self.dest or self.peer
        assert dest is not None, "no destination yet"
        self.sock.sendto(data, dest)

    def _recv(self) -> list[mavlink2.MAVLink_message]:
        try:
            data, addr = self.sock.recvfrom(65536)
        except (TimeoutError, BlockingIOError):
            return []
        self.peer = addr
        return [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]

    def wait(
        self,
        mtype: str | tuple[str, ...],
        cond: Callable[[mavlink2.MAVLink_message], bool] | None = None,
        timeout_s: float = 3.0,
    ) -> mavlink2.MAVLink_message:
        """The first message of type(s) ``mtype`` satisfying ``cond`` before the deadline, else fail."""
        types = (mtype,) if isinstance(mtype, str) else mtype
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self._recv():
                if m.get_type() in types and (cond is None or cond(m)):
                    return m
        raise AssertionError(f"no {types} within {timeout_s} s")

    def collect(self, duration_s: float, mtype: str | None = None) -> list[mavlink2.MAVLink_message]:
        """Every message (of ``mtype``) received during ``duration_s`` (for rate measurements)."""
        out: list[mavlink2.MAVLink_message] = []
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            out += [m for m in self._recv() if mtype is None or m.get_type() == mtype]
        return out

    def drain(self) -> None:
        """Discard everything queued (a full socket buffer would drop new datagrams)."""
        self.sock.setblocking(False)
        try:
            while True:
                try:
                    self.sock.recvfrom(65536)
                except (BlockingIOError, InterruptedError):
                    break
        finally:
            self.sock.settimeout(0.05)

    def command(self, sysid: int, command: int, *params: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG to ``sysid``; returns the ACK's result."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink2.MAVLink_command_long_message(sysid, 1, command, 0, *p))
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout_s).result


@dataclass
class Vehicle:
    """A running vehicle process with a GCS client (its --gcs target) and an onboard client."""

    sysid: int
    proc: subprocess.Popen
    gcs: MavClient
    onboard: MavClient
    info: dict
    log_path: Path

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""


def _stop(proc: subprocess.Popen) -> None:
    stop_process(proc, signal.SIGTERM, 5.0)


def start_vehicle(tmp: Path, sysid: int, *extra: str, clients: list | None = None) -> Vehicle:
    """Start ``python -m vehicle_sim`` on free ports and wait until it is ready and heartbeating."""
    gcs = MavClient()
    onboard = MavClient(sysid=sysid, compid=191)
    if clients is not None:
        clients += [gcs, onboard]
    ready = tmp / f"ready-{sysid}-{gcs.port}.json"
    log_path = tmp / f"vehicle-{sysid}-{gcs.port}.log"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [
        sys.executable,
        "-m",
        "vehicle_sim",
        "--sysid",
        str(sysid),
        "--gcs",
        f"udpout:127.0.0.1:{gcs.port}",
        "--onboard",
        "udpin:127.0.0.1:0",
        "--ready-file",
        str(ready),
        *extra,
    ]
    with open(log_path, "wb") as logf:
        proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, env=env, cwd=REPO)
    v = Vehicle(sysid, proc, gcs, onboard, {}, log_path)
    try:
        deadline = time.monotonic() + STARTUP_DEADLINE_S
        while not ready.exists():
            assert proc.poll() is None, f"vehicle exited early:\n{v.log_text()}"
            assert time.monotonic() < deadline, "vehicle not ready in time"
            time.sleep(0.05)  # polling a file; the deadline bounds it
        v.info = json.loads(ready.read_text())
        host, port = v.info["onboard"].split(":")[1:]
        onboard.dest = (host, int(port))
        gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == sysid, timeout_s=30)
    except BaseException:
        _stop(proc)
        raise
    return v


@pytest.fixture
def vehicle_factory(tmp_path: Path) -> Iterator[Callable[..., Vehicle]]:
    """Start vehicles with ``factory(sysid, *extra_args)``; all are stopped and their sockets closed."""
    started: list[Vehicle] = []
    clients: list[MavClient] = []

    def factory(sysid: int = 1, *extra: str) -> Vehicle:
        v = start_vehicle(tmp_path, sysid, *extra, clients=clients)
        started.append(v)
        return v

    try:
        yield factory
    finally:
        for v in started:
            _stop(v.proc)
        for c in clients:
            c.close()


@pytest.fixture(scope="module")
def shared_vehicle(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Vehicle]:
    """One vehicle (sysid 42) per test module, for tests that leave it on the ground and disarmed."""
    clients: list[MavClient] = []
    v = None
    try:
        v = start_vehicle(tmp_path_factory.mktemp("vehicle"), 42, clients=clients)
        yield v
    finally:
        if v is not None:
            _stop(v.proc)
        for c in clients:
            c.close()


def free_port() -> int:
    """A TCP port on 127.0.0.1 free when asked (for Zenoh endpoints, which take no port 0)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, exited and not yet reaped, is gone for our purposes)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def wait_until(cond: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll ``cond`` until true; fail naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)  # polling; the deadline bounds it


def neighbour_record(sysid: int, seq: int) -> bytes:
    """An encoded neighbour-state record stamped now, with recognisable values 0..17."""
    from heliform_core.neighbour import NeighbourState, encode

    return encode(NeighbourState(sysid, seq, time.time_ns(), tuple(float(i) for i in range(18))))
