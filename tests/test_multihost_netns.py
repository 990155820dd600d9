"""Several hosts on one machine: network namespaces joined by veth pairs and a bridge fly line-4 through
its first formation change (trail → echelon, `conftest.LINE4_ONE_CHANGE_S`).

Hosts (one network namespace each, unique names with a random suffix):

* ``gcs``    10.77.0.1 — the ground station (``FleetRun``'s upload/start/fly over a FleetClient)
* ``router`` 10.77.0.2 — ``heliform router`` (Zenoh router); every agent is a Zenoh client of it
* ``h1``     10.77.0.11 — vehicle + agent of helicopter 1
* ``h2``     10.77.0.12 — vehicle + agent of helicopter 2
* ``h3``     10.77.0.13 — vehicles + agents of helicopters 3 and 4 (two helicopters on one host)

The bridge lives in a sixth namespace (``sw``): the veth pairs are created inside it, so nothing is
added to the machine's own namespace and no namespace has a route anywhere but its /24. Agent and
vehicle talk over each host's own loopback. Fixed ports (the router's 7447) are safe: the namespaces are
new and empty. Every process is stopped and every namespace (with its veths and the bridge) removed in
``finally``; the test checks ``ip netns list`` afterwards.

The "impaired" variant puts ``heliform relay`` between namespaces: in the gcs namespace in front of the
GCS port (MAVLink, 10 % loss, 20 ± 10 ms) and in the router namespace in front of the router (Zenoh,
2 ms and a 2 Mbit/s cap).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import LINE4_ONE_CHANGE_S

from gcs.fleet_run import FleetRun
from gcs.procstop import stop_processes
from mission.load import load_file
from mission.scenario import initial_velocity_mps

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "examples" / "line-4.yaml"
NET = "10.77.0"
HOSTS = {"gcs": 1, "router": 2, "h1": 11, "h2": 12, "h3": 13}
PLACEMENT = {1: "h1", 2: "h2", 3: "h3", 4: "h3"}
ROUTER_PORT = 7447


def _ip_netns_usable() -> str | None:
    """None when we can create namespaces, else why not."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "`ip` (iproute2) is not installed"
    probe = f"hfprobe-{secrets.token_hex(3)}"
    r = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True, timeout=10)
    if r.returncode != 0:
        return f"`ip netns add` fails here: {r.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True, timeout=10)
    return None


@pytest.fixture(autouse=True, scope="module")
def _needs_netns() -> None:
    """Skip (with the reason) unless we may create network namespaces; probed at test time, not import."""
    reason = _ip_netns_usable()
    if reason is not None:
        pytest.skip(reason)


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


def _netns_list() -> set[str]:
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10).stdout
    return {line.split()[0] for line in out.splitlines() if line.strip()}


@contextlib.contextmanager
def lan() -> Iterator[dict[str, str]]:
    """The namespaces (role → namespace name) on one bridge; all removed on exit, even on failure."""
    sfx = secrets.token_hex(3)
    names = {role: f"hf-{role}-{sfx}" for role in ("sw", *HOSTS)}
    made: list[str] = []
    try:
        for ns in names.values():
            _ip("netns", "add", ns)
            made.append(ns)
        sw = names["sw"]
        _ip("-n", sw, "link", "add", "br0", "type", "bridge")
        _ip("-n", sw, "link", "set", "br0", "up")
        for role, host in HOSTS.items():
            ns = names[role]
            _ip("-n", sw, "link", "add", f"v-{role}", "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("-n", sw, "link", "set", f"v-{role}", "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{NET}.{host}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield names
    finally:
        for ns in reversed(made):  # deleting a namespace deletes its veth ends; the sw one the bridge
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        left = _netns_list() & set(made)
        assert not left, f"namespaces left behind: {left}"


class Procs:
    """Processes started inside namespaces; stop() ends every one (SIGINT, then kill)."""

    def __init__(self, run_dir: Path) -> None:
        self.run_dir = run_dir
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))

    def start(self, name: str, ns: str, *args: str) -> subprocess.Popen[bytes]:
        with (self.run_dir / f"{name}.log").open("wb") as out:
            p = subprocess.Popen(
                ["ip", "netns", "exec", ns, sys.executable, *args],
                stdout=out,
                stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL,
                env=self.env,
                cwd=ROOT,
            )
        self.procs[name] = p
        return p

    def log(self, name: str) -> str:
        path = self.run_dir / f"{name}.log"
        return path.read_text(errors="replace")[-3000:] if path.exists() else ""

    def stop(self, *names: str) -> None:
        chosen = [self.procs[n] for n in names] if names else list(self.procs.values())
        stop_processes(chosen, signal.SIGINT, 10.0)

    def wait_file(self, path: Path, name: str, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        while True:
            p = self.procs[name]
            assert p.poll() is None, f"{name} exited with {p.returncode}:\n{self.log(name)}"
            if path.exists():
                with contextlib.suppress(json.JSONDecodeError):
                    return json.loads(path.read_text())
            assert time.monotonic() < deadline, (
                f"{name}: no {path.name} after {timeout_s} s\n{self.log(name)}"
            )
            time.sleep(0.05)  # polling a file; the deadline bounds it

    def wait_log(self, name: str, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while text not in self.log(name):
            p = self.procs[name]
            assert p.poll() is None, f"{name} exited with {p.returncode}:\n{self.log(name)}"
            assert time.monotonic() < deadline, f"{name}: no {text!r} after {timeout_s} s\n{self.log(name)}"
            time.sleep(0.05)


GCS_SCRIPT = textwrap.dedent(
    """
    # The ground station of the multi-host test: FleetRun's upload/start/fly over a FleetClient bound
    # to this namespace's address; writes gcs.json (port) at once and gcs-done.json after the flight.
    import asyncio, json, sys
    from pathlib import Path
    from gcs.fleet import FleetClient
    from gcs.fleet_run import FleetRun
    from gcs.impaired import start_lead_s
    from mission.load import load_file

    class Run(FleetRun):
        async def start(self, lead_s=None, timeout_s=90.0):
            # By default long enough for a copy of the instant to reach every agent through the GCS
            # namespace's relay (10 % loss on that one hop in the impaired variant).
            return await super().start(start_lead_s(0.1, 1) if lead_s is None else lead_s, timeout_s)

    async def main(mission, bind, run_dir, duration):
        run_dir = Path(run_dir)
        run = Run(load_file(mission), run_dir)
        run.client = await FleetClient.open(bind, 0, tlog=run_dir / "gcs.tlog")
        try:
            (run_dir / "gcs.tmp").write_text(json.dumps({"port": run.client.link.port}))
            (run_dir / "gcs.tmp").replace(run_dir / "gcs.json")
            await run.fly(duration, status=True)
            done = {"start_ns": run.started_at_ns, "min_separation_m": run.min_separation_m}
            (run_dir / "gcs-done.json").write_text(json.dumps(done))
        finally:
            run.client.link.close()

    asyncio.run(main(sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])))
    """
)


def fly_across_namespaces(run_dir: Path, impaired: bool) -> dict:
    mission = load_file(MISSION)
    duration = LINE4_ONE_CHANGE_S
    v0 = initial_velocity_mps(mission)
    with lan() as ns:
        procs = Procs(run_dir)
        try:
            router_at = f"{NET}.{HOSTS['router']}:{ROUTER_PORT}"
            procs.start("router", ns["router"], "-m", "heliform", "router", "--listen", f"tcp/{router_at}")
            procs.wait_log("router", "listening on", 30)
            zenoh_at = router_at
            # Zenoh (TCP) through a relay in the router's namespace: a small fixed delay and a rate cap
            # (neighbour-state jitter of 10 ms or more already breaks line-4: benchmarks/bench_impairment.py).
            if impaired:
                ready = run_dir / "relay-zenoh.json"
                procs.start(
                    "relay-zenoh",
                    ns["router"],
                    "-m",
                    "heliform",
                    "relay",
                    f"--tcp={NET}.{HOSTS['router']}:0={router_at}",
                    "--delay-ms=2",
                    "--rate-kbps=2000",
                    "--seed=3",
                    f"--ready-file={ready}",
                    f"--stats-file={run_dir / 'relay-zenoh.stats.json'}",
                )
                zenoh_at = procs.wait_file(ready, "relay-zenoh", 30)["rules"][0]["listen"]
            script = run_dir / "gcs_side.py"
            script.write_text(GCS_SCRIPT)
            gcs_ip = f"{NET}.{HOSTS['gcs']}"
            procs.start("gcs", ns["gcs"], str(script), str(MISSION), gcs_ip, str(run_dir), str(duration))
            gcs_at = f"{gcs_ip}:{procs.wait_file(run_dir / 'gcs.json', 'gcs', 30)['port']}"
            if impaired:  # MAVLink (UDP) through a relay in the GCS namespace: loss, delay, jitter
                ready = run_dir / "relay-mav.json"
                procs.start(
                    "relay-mav",
                    ns["gcs"],
                    "-m",
                    "heliform",
                    "relay",
                    f"--udp={gcs_ip}:0={gcs_at}",
                    "--loss=0.1",
                    "--delay-ms=20",
                    "--jitter-ms=10",
                    "--seed=4",
                    f"--ready-file={ready}",
                    f"--stats-file={run_dir / 'relay-mav.stats.json'}",
                )
                gcs_at = procs.wait_file(ready, "relay-mav", 30)["rules"][0]["listen"]
            for f in mission.fleet:
                ready = run_dir / f"vehicle-{f.sysid}.ready.json"
                procs.start(
                    f"vehicle-{f.sysid}",
                    ns[PLACEMENT[f.sysid]],
                    "-m",
                    "vehicle_sim",
                    "--sysid",
                    str(f.sysid),
                    f"--gcs=udpout:{gcs_at}",
                    "--onboard=udpin:127.0.0.1:0",
                    f"--ready-file={ready}",
                    f"--init-pos={','.join(map(str, f.start_m))}",
                    f"--init-vel={','.join(map(str, v0))}",
                    f"--init-yaw={math.radians(f.psi_deg)}",
                )
            for f in mission.fleet:
                info = procs.wait_file(run_dir / f"vehicle-{f.sysid}.ready.json", f"vehicle-{f.sysid}", 90)
                procs.start(
                    f"agent-{f.sysid}",
                    ns[PLACEMENT[f.sysid]],
                    "-m",
                    "agent",
                    "--sysid",
                    str(f.sysid),
                    "--fleet",
                    "netns",
                    "--vehicle",
                    info["onboard"].replace("udpin:", "udpout:", 1),
                    "--zenoh-mode",
                    "client",
                    "--zenoh-connect",
                    f"tcp/{zenoh_at}",
                    "--stats-file",
                    str(run_dir / f"agent-{f.sysid}.json"),
                )
            gcs = procs.procs["gcs"]
            try:
                gcs.wait(timeout=duration + 150)
            except subprocess.TimeoutExpired:
                pytest.fail(f"GCS side did not finish:\n{procs.log('gcs')}")
            assert gcs.returncode == 0, procs.log("gcs")
            procs.stop(*[n for n in procs.procs if n.startswith("agent")])  # agents write their figures
        finally:
            procs.stop()
        assert not [n for n, p in procs.procs.items() if p.poll() is None]
    assert not {n for n in _netns_list() if n.endswith(ns["sw"].rsplit("-", 1)[1])}
    done = json.loads((run_dir / "gcs-done.json").read_text())
    run = FleetRun(mission, run_dir)
    run.duration_s = duration
    doc = run.summary({})
    doc["min_separation_m"] = done["min_separation_m"]
    return doc


def _assert_converged(doc: dict) -> None:
    assert set(doc["vehicles"]) == {"1", "2", "3", "4"}
    for hid, v in doc["vehicles"].items():
        if v["scheme"] == "leader":
            continue
        assert len(v["final_error"]) == 4, (hid, v)
        for name, err in v["final_error"].items():
            tol = 0.05 if name.startswith(("alpha", "psi")) else 0.10
            assert abs(err) < tol, (hid, name, err)
    assert doc["min_separation_m"] > 2.5


@pytest.mark.parametrize("impaired", [False, True], ids=["plain", "relay-between-namespaces"])
def test_line4_across_network_namespaces(tmp_path: Path, impaired: bool) -> None:
    doc = fly_across_namespaces(tmp_path, impaired)
    _assert_converged(doc)
    if impaired:
        mav = json.loads((tmp_path / "relay-mav.stats.json").read_text())[0]
        zen = json.loads((tmp_path / "relay-zenoh.stats.json").read_text())[0]
        assert mav["up"]["dropped"] > 0.05 * mav["up"]["packets_in"] > 0  # the MAVLink really was lossy
        assert zen["sessions"] >= 4 and zen["up"]["bytes_out"] > 0 and zen["down"]["bytes_out"] > 0
