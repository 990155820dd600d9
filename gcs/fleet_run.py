"""``heliform fleet up``: a SITL fleet — one vehicle and one agent process per helicopter — flying a mission.

The ground-station side uploads the mission to every vehicle over the MAVLink mission protocol, waits
for every agent to have downloaded it, sends a fleet-wide start for one instant, relays on-command
timeline entries the mission's simulation section schedules, shows a live status line, and stops
every process it started at the end, on Ctrl-C and on failure.

Run directory: ``fleet.json`` (per helicopter: sysid, role, leaders, pids, every MAVLink URL and Zenoh
endpoint), ``vehicle-<N>.log`` / ``agent-<N>.log``, ``agent-<N>.json`` (loop figures), ``gcs.tlog``
and ``summary.json`` (layout of ``heliform sim --json``: ``vehicles -> <id> -> final_error``).

At ``speed`` X != 1 every vehicle and agent runs X simulated seconds per wall second and fleet time is
simulated time (:mod:`heliform_core.simtime`): the start and timeline instants this side sends, the
mission times of the simulation section and the flight's duration are simulated seconds. The leads it
gives commands (the time for a command to reach every agent) are wall seconds: they are network time.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from heliform.warmup import ensure_warm, mission_file
from heliform_core import fleet_commands as fc
from heliform_core import jsondoc, signing
from heliform_core.simtime import SimTime
from heliform_core.windest import TAU_S as WIND_TAU_S
from mission import items as mitems
from mission.model import Mission
from mission.scenario import initial_velocity_mps

from . import stoppable
from .agents import AgentStatusFeed, zenoh_connects, zenoh_peers
from .clock_faults import ClockFaults
from .crashes import CrashWatch
from .fleet import OFFER_RETRY_S, FleetClient, Refusal
from .forkserver import ForkedProcess, ForkServer, ForkServerError
from .forward import Forwarder, parse_target
from .overload import OverloadWatch, Sample, cpu_s_of, machine_times_s, process_cpu_s
from .ports import free_port
from .procstop import stop_process, stop_processes
from .status import LiveTable, render_table, snapshot
from .stuck import StuckAgents

log = logging.getLogger("heliform.fleet")

AGENT_WAVE = 8
"""Agents started together by :meth:`FleetRun.start_agents_in_waves`."""
AGENT_WAVE_TIMEOUT_S = 30.0
"""The longest wait for a wave's agents before the next wave starts anyway [s]."""
START_LEAD_S = 5.0
"""How far ahead [wall s] the fleet's start instant lies when it is first sent (:meth:`FleetRun.start`)."""
COMMAND_LEAD_S = 1.0
"""How far ahead [wall s] of its instant a timed formation command (``simulation.commands``) is first
sent over unimpaired links (:attr:`FleetRun.command_lead_s`; an impaired run gives it the start's lead)."""
STUCK_AGENT_S = 20.0
"""An agent that has given one answered refusal of the start this long [s], while another agent has
accepted it, is restarted, once (:meth:`FleetRun.start`, :class:`gcs.stuck.StuckAgents`)."""
READY_HOLD_S = 60.0
"""The readiness offer's start lies this far [wall s] beyond the start's timeout: never reached, it is
always replaced by the real instant (:meth:`FleetRun.start`)."""
AGENT_RESTARTS_MAX = 3
"""With :attr:`FleetRun.restart_agents`, how often one helicopter's agent is started again in flight."""
STATUS_TABLE_S = 5.0
"""Written to a pipe or file, how often :meth:`FleetRun.fly` prints the status table [wall s] (a terminal
redraws it every second)."""
PROCESS_WATCH_S = 0.5
"""How often :meth:`FleetRun.fly` looks for the fleet's processes that exited [wall s]."""


Process = subprocess.Popen[bytes] | ForkedProcess
"""A vehicle's or agent's process: started afresh, or forked by :mod:`gcs.forkserver`."""


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 for a listener that binds it later (:func:`gcs.ports.free_port`: outside
    the ephemeral range, which the fleet's own connections take their ports from)."""
    return free_port(socket.SOCK_STREAM)


@dataclass
class Member:
    sysid: int
    role: str
    leaders: list[int]
    vehicle: Process | None = None
    agent: Process | None = None
    onboard_url: str = ""
    zenoh_listen: str = ""
    ready: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ProcessExit:
    """A process of the fleet that exited before the run stopped it."""

    helicopter: int | None
    """Whose process it was; None: the fleet's (an impaired run's relays and Zenoh router)."""
    process: str
    """``"vehicle"``, ``"agent"``, ``"relay <name>"`` or ``"router"``."""
    returncode: int
    """Its exit status; negative: the signal that ended it (-9: SIGKILL)."""
    t_s: float
    """Mission time at which the ground station noticed [simulated s since the start; NaN before it]."""
    log: str
    """Its log file's name in the run directory."""
    restarted: bool
    """Whether the ground station started it again (:attr:`FleetRun.restart_agents`)."""

    def describe(self) -> str:
        when = f"at t={self.t_s:.1f} s" if math.isfinite(self.t_s) else "before the start"
        again = "; started again" if self.restarted else ""
        whose = f"helicopter {self.helicopter}'s" if self.helicopter is not None else "the fleet's"
        return f"{whose} {self.process} exited with status {self.returncode} {when}{again} (see {self.log})"

    @classmethod
    def from_doc(cls, d: dict[str, Any]) -> ProcessExit:
        """Back from :meth:`doc` (summary.json's ``process_exits``)."""
        t_s, h = d.get("t_s"), d.get("helicopter")
        return cls(
            None if h is None else int(h),
            str(d["process"]),
            int(d["returncode"]),
            math.nan if t_s is None else float(t_s),
            str(d["log"]),
            bool(d["restarted"]),
        )

    def doc(self) -> dict[str, Any]:
        return {
            "helicopter": self.helicopter,
            "process": self.process,
            "returncode": self.returncode,
            "t_s": self.t_s if math.isfinite(self.t_s) else None,
            "log": self.log,
            "restarted": self.restarted,
        }


def _last_line(path: Path) -> str:
    """The last non-empty line of a log (the traceback's message, usually), or ""."""
    try:
        with path.open("rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - 4096))
            lines = [ln for ln in f.read().decode("utf-8", "replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1].strip() if lines else ""


def _proc_figures(pid: int) -> dict[str, float]:
    """CPU seconds and RSS of a live process from /proc (Linux)."""
    cpu = cpu_s_of(pid)
    if cpu is None:
        return {}
    try:
        rss_kb = next(
            int(line.split()[1])
            for line in Path(f"/proc/{pid}/status").read_text().splitlines()
            if line.startswith("VmRSS")
        )
        return {"cpu_s": cpu, "rss_mb": rss_kb / 1024.0}
    except (OSError, StopIteration, IndexError, ValueError):
        return {}


class FleetRun:
    def __init__(
        self,
        mission: Mission,
        run_dir: Path,
        fleet_name: str = "sitl",
        speed: float = 1.0,
        signing_key_file: Path | None = None,
        clocks: ClockFaults | None = None,
    ) -> None:
        self.mission = mission
        self.clocks = clocks or ClockFaults()
        """Injected host-clock errors per agent and whether the agents agree on a fleet clock."""
        self.run_dir = run_dir
        self.fleet_name = fleet_name
        self.time = SimTime(speed)
        """Wall clock to fleet (simulated) time; the identity at speed 1."""
        self.speed = self.time.speed
        self.signing_key_file = signing_key_file
        """MAVLink 2 signing key for every link (vehicles, agents, this GCS); None: unsigned."""
        init = mission.formation(mission.initial_formation)
        topo = {t.sysid: t for t in mission.topology}
        self.members = {
            f.sysid: Member(f.sysid, topo[f.sysid].scheme, list(init.slot(f.sysid).leaders))
            for f in mission.fleet
        }
        self.client: FleetClient | None = None
        self.min_separation_m = math.inf
        self.started_at_ns: int | None = None
        self.duration_s = math.inf
        self.cpu_at_start: dict[int, float] = {}
        self.gcs_cpu_at_start: float | None = None
        """This process's CPU [s] (every thread: the GCS link, the status feed, the tlog) at the start."""
        self.gcs_cpu_pct: float | None = None
        """This process's share of one core during the flight [%], set by :meth:`stop_all`."""
        self.cpu_t0: float | None = None
        self.forwarder: Forwarder | None = None
        self.forward_urls: list[str] = []
        self.wind_tau_s: float | None = None
        """Every agent's ``--wind-tau`` [simulated s] (None: the agent's default; 0: no wind estimate)."""
        self.overload = OverloadWatch(os.cpu_count() or 1, self.speed, helicopters=len(self.members))
        """Warns once in flight when the machine's cores are saturated (:mod:`gcs.overload`)."""
        self.uploaded = False
        """Whether :meth:`upload` has put the mission on every vehicle (then :meth:`fly` does not again)."""
        self.sim_clock: dict[int, list[tuple[float, float]]] = {}
        """Per vehicle, [(simulated time since boot [s], wall time [s]) at the first and newest ATTITUDE
        after the start]: how fast each vehicle's simulation really ran."""
        self.crash_watch = CrashWatch(frozenset(self.members))
        """The vehicles' crashes after the start (:mod:`gcs.crashes`)."""
        self.late_start: asyncio.Task[None] | None = None
        """Offers the start instant, during the flight, to agents that had not acknowledged it."""
        self.restart_agents = False
        """Start an agent that exits in flight again (at most :data:`AGENT_RESTARTS_MAX` times per
        helicopter), as a companion computer's supervisor would: it downloads the mission from its
        vehicle and rejoins its slot. Off: the vehicle's failsafe holds it and the exit is reported."""
        self.exits: list[ProcessExit] = []
        """Every process :meth:`watch_processes` found exited, in order."""
        self._exit_seen: set[Process] = set()  # the objects, not pids: a pid may be reused
        self._log_names: dict[int, str] = {}
        self._restarts: dict[int, int] = {}
        self.param_retries = 3
        """Re-sends of an unanswered PARAM_SET (the wind's start time) before the run fails."""
        self.command_lead_s = COMMAND_LEAD_S
        """How far ahead of its instant [wall s] a timed formation command is first sent; it is offered
        again to each agent that has not acknowledged it until :data:`gcs.fleet.COMMAND_LATE_S` after
        the instant."""
        self.command_tasks: set[asyncio.Task[None]] = set()
        """The timed formation commands still being offered (beside the flight loop, never blocking it)."""
        self.use_fork_server = False
        """Fork every vehicle and agent from one warmed interpreter (:mod:`gcs.forkserver`) instead of
        starting each afresh: shared compiled code and imports, less CPU per tick and start-up."""
        self.fork_server: ForkServer | None = None
        self._status_t0 = time.monotonic()

    # --- time ------------------------------------------------------------------------------------
    def fleet_ns(self, wall_ns: int | None = None) -> int:
        """Fleet time [simulated ns] at wall instant ``wall_ns`` (default now)."""
        return self.time.from_wall_ns(time.time_ns() if wall_ns is None else wall_ns)

    def mission_time_s(self) -> float:
        """Simulated seconds since the fleet's start (NaN before it)."""
        if self.started_at_ns is None:
            return math.nan
        return (self.fleet_ns() - self.started_at_ns) * 1e-9

    # --- processes -----------------------------------------------------------------------------
    def _spawn(self, args: list[str], log_path: Path) -> Process:
        p: Process
        if self.fork_server is not None and ForkServer.handles(args):
            p = self.fork_server.spawn(args, log_path)
        else:
            with log_path.open("wb") as out:
                p = subprocess.Popen(
                    [sys.executable, *args], stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
                )
        self._log_names[p.pid] = log_path.name
        return p

    def start_vehicles(self, gcs_port: int) -> None:
        sim = self.mission.simulation
        v0 = initial_velocity_mps(self.mission)
        # One instant for the whole fleet: each vehicle begins where cruising at v0 since then has taken
        # it, so the formation holds however far apart the processes finish starting.
        epoch_s = time.time()
        for f in self.mission.fleet:
            m = self.members[f.sysid]
            ready = self.run_dir / f"vehicle-{f.sysid}.ready.json"
            ready.unlink(missing_ok=True)  # a stale file from an earlier run would name dead ports
            args = [
                "-m",
                "vehicle_sim",
                "--sysid",
                str(f.sysid),
                f"--gcs=udpout:127.0.0.1:{gcs_port}",
                "--onboard=udpin:127.0.0.1:0",
                f"--ready-file={ready}",
                f"--init-pos={','.join(map(str, f.start_m))}",
                f"--init-vel={','.join(map(str, v0))}",
                f"--init-yaw={math.radians(f.psi_deg)}",
                f"--init-epoch={epoch_s!r}",
                f"--speed={self.speed}",
                # Slower than real time, wake as often per *simulated* second as at speed 1 (10 ms):
                # the CPU a vehicle costs then shrinks with the speed, as its physics does.
                *([f"--wake-hz={100.0 * self.speed:g}"] if self.speed < 1.0 else []),
                *([f"--signing-key={self.signing_key_file}"] if self.signing_key_file else []),
            ]
            if sim is not None:
                cond = {v.sysid: v for v in sim.vehicles}.get(f.sysid)
                ms = cond.mass_scale if cond is not None and cond.mass_scale is not None else sim.mass_scale
                args.append(f"--mass-scale={ms}")
                if sim.wind:
                    cfg = self.run_dir / f"vehicle-{f.sysid}.config.json"
                    cfg.write_text(json.dumps({"wind": _vehicle_wind(sim.wind)}))
                    args.append(f"--config={cfg}")
            m.vehicle = self._spawn(args, self.run_dir / f"vehicle-{f.sysid}.log")
            m.ready_path = ready  # type: ignore[attr-defined]

    async def wait_ready(self, timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        for m in self.members.values():
            path: Path = m.ready_path  # type: ignore[attr-defined]
            while True:
                if m.vehicle is not None and m.vehicle.poll() is not None:
                    raise RuntimeError(f"vehicle {m.sysid} exited with {m.vehicle.returncode}; see its log")
                if path.exists():
                    try:
                        m.ready = json.loads(path.read_text())
                        m.onboard_url = m.ready["onboard"]
                        break
                    except (json.JSONDecodeError, KeyError):
                        pass
                if time.monotonic() > deadline:
                    raise TimeoutError(f"vehicle {m.sysid} not ready after {timeout_s:g} s")
                await asyncio.sleep(0.05)

    def agent_args(self, m: Member) -> list[str]:
        url = m.onboard_url.replace("udpin:", "udpout:", 1)
        args = [
            "-m",
            "agent",
            "--sysid",
            str(m.sysid),
            "--fleet",
            self.fleet_name,
            "--vehicle",
            url,
            "--stats-file",
            str(self.run_dir / f"agent-{m.sysid}.json"),
            *(["--signing-key", str(self.signing_key_file)] if self.signing_key_file else []),
            *self.fleet_agent_args(m),
        ]
        return args + self.mesh_zenoh_args(m)

    def fleet_agent_args(self, m: Member) -> list[str]:
        """What every agent of the fleet is given alike, whatever its links: the speed, its clock faults,
        the wind estimate's time constant."""
        wind = [] if self.wind_tau_s is None else [f"--wind-tau={self.wind_tau_s:g}"]
        return [f"--speed={self.speed}", *self.clocks.agent_args(m.sysid), *wind]

    def mesh_zenoh_args(self, m: Member) -> list[str]:
        """Agent ``m``'s Zenoh peer options: its endpoint, and links only within the formation mesh
        (:func:`gcs.agents.zenoh_peers`) with gossip off so that no agent links to the rest (a full mesh
        costs every agent a link per member); of each linked pair the higher sysid connects
        (:func:`gcs.agents.zenoh_connects`)."""
        args = ["--zenoh-listen", m.zenoh_listen, "--zenoh-gossip", "off"]
        peers = zenoh_peers({s: x.leaders for s, x in self.members.items()})
        for other in zenoh_connects(peers)[m.sysid]:
            args += ["--zenoh-connect", self.members[other].zenoh_listen]
        return args

    def _choose_zenoh_endpoints(self) -> None:
        """A Zenoh listen endpoint for every agent that has none yet (a subclass may have chosen them)."""
        for m in self.members.values():
            if not m.zenoh_listen:
                m.zenoh_listen = f"tcp/127.0.0.1:{free_tcp_port()}"

    def start_agents(self) -> None:
        self._choose_zenoh_endpoints()
        for m in self.members.values():
            m.agent = self._spawn(self.agent_args(m), self.run_dir / f"agent-{m.sysid}.log")

    async def start_agents_in_waves(
        self, wave: int = AGENT_WAVE, timeout_s: float = AGENT_WAVE_TIMEOUT_S
    ) -> None:
        """:meth:`start_agents`, ``wave`` agents at a time: each wave once the one before is running (its
        agents' first HEARTBEAT, which their vehicles route to this GCS, or ``timeout_s``). An agent's start
        costs ~1 s of CPU (imports, Zenoh, the law's kernels); 32 at once hold a 2-core machine for ~20 s,
        and the agents already running miss their deadlines meanwhile."""
        assert self.client is not None
        self._choose_zenoh_endpoints()
        members = list(self.members.values())
        heard: set[int] = set()

        def on_msg(msg: Any, _addr: tuple[str, int]) -> None:
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == fc.AGENT_COMPONENT:
                heard.add(msg.get_srcSystem())

        self.client.link.listeners.append(on_msg)
        try:
            for k in range(0, len(members), wave):
                batch = members[k : k + wave]
                for m in batch:
                    m.agent = self._spawn(self.agent_args(m), self.run_dir / f"agent-{m.sysid}.log")
                if k + wave >= len(members):
                    break  # the last wave: the fleet start waits for every agent anyway
                deadline = time.monotonic() + timeout_s
                while time.monotonic() < deadline and not all(m.sysid in heard for m in batch):
                    if any(m.agent is not None and m.agent.poll() is not None for m in batch):
                        break  # a dead agent: the start reports it
                    await asyncio.sleep(0.05)
        finally:
            self.client.link.listeners.remove(on_msg)

    def restart_agent(self, sysid: int) -> Process:
        """Start helicopter ``sysid``'s agent again (after it died or was killed); same links.
        Its log is ``agent-N.restart.log`` (the k-th restart's ``agent-N.restart-k.log``); ``fleet.json``
        is written again with the new pid."""
        m = self.members[sysid]
        if m.agent is not None and m.agent.poll() is None:
            raise RuntimeError(f"agent {sysid} is still running (pid {m.agent.pid})")
        k = self._restarts[sysid] = self._restarts.get(sysid, 0) + 1
        name = f"agent-{sysid}.restart.log" if k == 1 else f"agent-{sysid}.restart-{k}.log"
        m.agent = self._spawn(self.agent_args(m), self.run_dir / name)
        if self.client is not None:
            self.write_fleet_json(self.client.link.port)
        return m.agent

    async def replace_agent(self, sysid: int, timeout_s: float = 10.0) -> Process:
        """Stop helicopter ``sysid``'s agent (SIGINT, so that it writes its figures; killed after
        ``timeout_s``) and start it again (:meth:`restart_agent`)."""
        p = self.members[sysid].agent
        if p is not None:
            await asyncio.to_thread(stop_process, p, signal.SIGINT, timeout_s)
        return self.restart_agent(sysid)

    def watch_processes(self) -> list[ProcessExit]:
        """The fleet's processes (:meth:`watched_processes`) found exited since the last call, each
        reported once with a warning naming its log's last line; with :attr:`restart_agents`, an exited
        agent is started again (``agent-N.restart.log``, fleet.json rewritten). Called by :meth:`fly`; a
        test's own flight loop can call it too."""
        new: list[ProcessExit] = []
        for sysid, kind, p in self.watched_processes():
            if p in self._exit_seen or p.poll() is None:
                continue
            self._exit_seen.add(p)
            name = self._log_names.get(p.pid, f"{kind}-{sysid}.log")
            restarts = sum(1 for e in self.exits if e.helicopter == sysid and e.restarted)
            again = kind == "agent" and self.restart_agents and restarts < AGENT_RESTARTS_MAX
            t_s = self.mission_time_s() if self.started_at_ns is not None else math.nan
            e = ProcessExit(sysid, kind, int(p.returncode or 0), t_s, name, again)
            last = _last_line(self.run_dir / name)
            log.warning("%s%s", e.describe(), f": {last}" if last else "")
            if again and sysid is not None:
                self.restart_agent(sysid)
            self.exits.append(e)
            new.append(e)
        return new

    def watched_processes(self) -> list[tuple[int | None, str, Process]]:
        """(helicopter, kind, process) of every process :meth:`watch_processes` looks after."""
        return [
            (m.sysid, kind, p)
            for m in self.members.values()
            for kind, p in (("vehicle", m.vehicle), ("agent", m.agent))
            if p is not None
        ]

    def agent_wind_tau_s(self) -> float:
        """The wind estimate's time constant every agent flies with [simulated s]; 0: still air."""
        return WIND_TAU_S if self.wind_tau_s is None else self.wind_tau_s

    def write_fleet_json(self, gcs_port: int) -> None:
        (self.run_dir / "fleet.json").write_text(json.dumps(self.fleet_doc(gcs_port), indent=1))

    def fleet_doc(self, gcs_port: int) -> dict[str, Any]:
        """``fleet.json``'s content: every process's pid and every URL it listens on."""
        return {
            "fleet": self.fleet_name,
            "clocks": self.clocks.doc(),
            "wind_tau_s": self.agent_wind_tau_s(),
            "gcs": {
                "pid": os.getpid(),
                "url": f"udpin:127.0.0.1:{gcs_port}",
                "forward": self.forward_urls,
            },
            "helicopters": [
                {
                    "sysid": m.sysid,
                    "role": m.role,
                    "leaders": m.leaders,
                    "vehicle": {
                        "pid": m.vehicle.pid if m.vehicle else None,
                        "forked": isinstance(m.vehicle, ForkedProcess),
                        "gcs": m.ready.get("gcs"),
                        "onboard": m.onboard_url,
                    },
                    "agent": {
                        "pid": m.agent.pid if m.agent else None,
                        "forked": isinstance(m.agent, ForkedProcess),
                        "vehicle": m.onboard_url.replace("udpin:", "udpout:", 1),
                        "zenoh_listen": m.zenoh_listen,
                    },
                }
                for m in self.members.values()
            ],
        }

    def _cpu_snapshot(self) -> dict[int, float]:
        out = {}
        for m in self.members.values():
            for p in (m.vehicle, m.agent):
                if p is not None:
                    out[p.pid] = _proc_figures(p.pid).get("cpu_s", math.nan)
        return out

    def stop_all(self) -> dict[int, dict[str, dict[str, float]]]:
        """SIGINT agents then vehicles (so they write their figures), kill what does not exit."""
        figures: dict[int, dict[str, dict[str, float]]] = {}
        flight_s = time.monotonic() - self.cpu_t0 if self.cpu_t0 is not None else math.nan
        if self.gcs_cpu_at_start is not None and self.gcs_cpu_pct is None:
            self.gcs_cpu_pct = 100.0 * (time.process_time() - self.gcs_cpu_at_start) / flight_s
        for m in self.members.values():
            figures[m.sysid] = {}
            for kind, p in (("vehicle", m.vehicle), ("agent", m.agent)):
                fig = _proc_figures(p.pid) if p is not None else {}
                if p is not None and "cpu_s" in fig and p.pid in self.cpu_at_start:
                    # CPU share of one core during the flight (start-up and imports excluded).
                    fig["cpu_pct_flight"] = 100.0 * (fig["cpu_s"] - self.cpu_at_start[p.pid]) / flight_s
                figures[m.sysid][kind] = fig
        for kind in ("agent", "vehicle"):
            stop_processes(getattr(m, kind) for m in self.members.values() if getattr(m, kind) is not None)
        return figures

    async def open_gcs(self, gcs_port: int = 0, forward: Sequence[str] = ()) -> int:
        """Bind the fleet's GCS port (0: OS-assigned; returned), logging to gcs.tlog, with forwarders."""
        key = signing.load_key(self.signing_key_file) if self.signing_key_file else None
        self.client = await FleetClient.open(
            "127.0.0.1", gcs_port, tlog=self.run_dir / "gcs.tlog", signing_key=key
        )
        if forward:
            self.forwarder = await Forwarder.attach(self.client.link, [parse_target(t) for t in forward])
            self.forward_urls = list(forward)
        return self.client.link.port

    async def bring_up(
        self, gcs_port: int = 0, forward: Sequence[str] = (), upload_first: bool = False
    ) -> int:
        """GCS port, vehicles, agents and fleet.json: everything but the flight. Returns the GCS port.

        ``upload_first``: the mission goes onto the vehicles before any agent starts (each agent then
        downloads it from its vehicle as it comes up), and the agents start in waves
        (:meth:`start_agents_in_waves`). On a machine that a large fleet saturates, the mission protocol
        to 32 vehicles timed out once 32 agents ran; with only the vehicles up it completes.
        """
        self.run_dir.mkdir(parents=True, exist_ok=True)
        # Before any process starts: a fresh checkout's processes would all compile the same kernels at once.
        await asyncio.to_thread(ensure_warm, self.run_dir, self.mission)
        if self.use_fork_server and self.fork_server is None:
            self.fork_server = await asyncio.to_thread(self.open_fork_server)
        port = await self.open_gcs(gcs_port, forward)
        self.start_vehicles(await self.vehicles_gcs_port(port))
        await self.wait_ready()
        await self.prepare_agent_links()
        if upload_first:
            await self.upload()
            await self.start_agents_in_waves()
        else:
            self.start_agents()
        self.write_fleet_json(port)
        return port

    async def vehicles_gcs_port(self, port: int) -> int:
        """The UDP port the vehicles send to for the GCS listening on ``port`` (a subclass's relay's)."""
        return port

    async def prepare_agent_links(self) -> None:
        """What the agents' links go through, set up once the vehicles are ready (nothing here: the agents
        reach their vehicles and each other directly)."""

    def open_fork_server(self) -> ForkServer | None:
        """The fork server :attr:`use_fork_server` asks for, or None (with a warning) when it cannot start:
        the fleet then starts each process afresh."""
        try:
            # With the fleet's own mission: kernels it reaches that the default does not are then loaded
            # from what the warm-up compiled, not compiled here (and held by every forked process).
            mission = mission_file(self.run_dir, self.mission)
            return ForkServer.open(self.run_dir / "forkserver.log", missions=[mission])
        except (ForkServerError, OSError, AttributeError) as exc:  # AttributeError: no prctl (not Linux)
            log.warning("no fork server (%s): every vehicle and agent is started afresh", exc)
            return None

    def close(self) -> dict[int, dict[str, dict[str, float]]]:
        """Stop every process and close the GCS link and forwarder (safe to call more than once)."""
        if self.late_start is not None:
            self.late_start.cancel()  # its loop is this one's (it runs while the flight does)
        for task in self.command_tasks:
            task.cancel()
        figures = self.stop_all()
        if self.fork_server is not None:
            self.fork_server.close()
            self.fork_server = None
        if self.forwarder is not None:
            self.forwarder.close()
        if self.client is not None:
            self.client.link.close()
        return figures

    # --- the ground-station side ---------------------------------------------------------------
    def _track_separation(self) -> None:
        assert self.client is not None
        pos = [v.position_ned_m for v in self.client.vehicles.values() if v.position_ned_m is not None]
        for i in range(len(pos)):
            for j in range(i + 1, len(pos)):
                d = math.dist(pos[i], pos[j])
                self.min_separation_m = min(self.min_separation_m, d)

    async def upload(self, attempts: int = 3) -> None:
        """Upload the mission to every vehicle (verified by download); a vehicle whose transfer failed
        (a lossy link) is tried again, up to ``attempts`` times in all."""
        client = self.client
        assert client is not None
        ids = sorted(self.members)
        await client.wait_for_vehicles(ids, timeout_s=60)
        items = mitems.encode(self.mission.proper())
        todo = ids
        why = ""
        for attempt in range(attempts):
            failed = await client.upload_all(items, todo)
            todo = sorted(failed)
            why = "; ".join(f"{s}: {e}" for s, e in sorted(failed.items()))
            if not todo or attempt + 1 == attempts:
                break
            log.warning("mission upload attempt %d failed for %s (%s); retrying", attempt + 1, todo, why)
        if todo:
            raise RuntimeError("mission upload failed: " + why)
        self.uploaded = True
        log.info("mission uploaded to %d vehicles (%d items)", len(ids), len(items))

    async def start(self, lead_s: float = START_LEAD_S, timeout_s: float = 60.0) -> int:
        """A fleet-wide start at one instant (returned, fleet time [simulated ns]); the instant lies
        ``lead_s`` wall seconds ahead when it is first sent (the commands' trip is network time).

        In two phases, so that no agent ever starts at an instant the others do not share. Agents accept a
        start only once they hold the mission and their fleet clock is synced, and a newer start replaces
        a pending one. First every agent is offered a start :data:`READY_HOLD_S` beyond the timeout,
        again to those that refuse it, until all have accepted: they are ready, and none starts meanwhile.
        Then the real instant goes to all of them, again to any whose acknowledgement has not come back,
        until a margin before it; it is never re-timed. An agent the instant reaches late (its every copy
        lost) joins the flying fleet at that start with its rejoin blend (``agent.runner``), so the
        ground station goes on offering it the same instant during the flight (:attr:`late_start`).

        An agent that keeps giving the same answered refusal for :meth:`stuck_window_s` while another has
        accepted is restarted once (:class:`gcs.stuck.StuckAgents`), with a warning naming its reason: a
        fresh process joins the fleet's Zenoh mesh anew (a CI run once saw a follower refuse the start for
        60 s while its leader accepted it).
        """
        client = self.client
        assert client is not None
        ids = sorted(self.members)
        deadline_wall_ns = time.time_ns() + int(timeout_s * 1e9)
        stuck = StuckAgents(self.stuck_window_s())

        async def restart_stuck(asked: list[int], refusals: dict[int, Refusal]) -> None:
            for s, for_s, why in stuck.observe(asked, refusals, time.monotonic()):
                log.warning(
                    "helicopter %d's agent refused the start for %.0f s (%s): restarting it", s, for_s, why
                )
                await self.replace_agent(s)

        hold = fc.FleetCommand(
            fc.ACTION_START, self.fleet_ns(time.time_ns() + int((timeout_s + READY_HOLD_S) * 1e9))
        )
        failed = await client.offer(hold, ids, deadline_wall_ns, restart_stuck)
        if failed:
            raise RuntimeError(self._not_accepted(failed))
        await asyncio.sleep(OFFER_RETRY_S)  # the hold's last copies are through before the instant's first
        start_wall_ns = time.time_ns() + int(lead_s * 1e9)
        start = fc.FleetCommand(fc.ACTION_START, self.fleet_ns(start_wall_ns))
        margin_ns = int(min(1.0, lead_s / 2) * 1e9)
        failed = await client.offer(start, ids, start_wall_ns - margin_ns)
        if failed:
            log.warning(
                "the start is not acknowledged by %s yet (%s): offering the same instant in flight",
                ", ".join(f"helicopter {s}" for s in sorted(failed)),
                "; ".join(sorted(set(failed.values()))),
            )
            until_ns = start_wall_ns + int(timeout_s * 1e9)
            self.late_start = asyncio.create_task(self._offer_late(start, sorted(failed), until_ns))
        self.started_at_ns = start.at_ns
        self.cpu_at_start = self._cpu_snapshot()
        self.gcs_cpu_at_start = time.process_time()
        self.cpu_t0 = time.monotonic()
        self._watch_sim_clocks()
        self._watch_crashes()
        if self.mission.simulation is not None and self.mission.simulation.wind:
            await self._sync_wind(start.at_ns)
        log.info("fleet start at %.3f (fleet time)", start.at_ns * 1e-9)
        return start.at_ns

    def _not_accepted(self, failed: Mapping[int, str]) -> str:
        """What to say of the agents that did not accept the start: each one's reason and log."""
        return "agents did not accept the start: " + "; ".join(
            f"helicopter {s}: {why} (see {self.run_dir / f'agent-{s}.log'})"
            for s, why in sorted(failed.items())
        )

    async def _offer_late(self, start: fc.FleetCommand, sysids: list[int], until_wall_ns: int) -> None:
        """The fleet's start instant, already under way, to the agents that have not acknowledged it: one
        whose every copy was lost joins the flying fleet at it (its rejoin blend)."""
        assert self.client is not None
        failed = await self.client.offer(start, sysids, until_wall_ns)
        if failed:
            log.warning("%s", self._not_accepted(failed))
        else:
            log.info("late start acknowledged by %s", ", ".join(map(str, sysids)))

    async def _offer_command(self, cmd: fc.FleetCommand, sysids: list[int], what: str) -> None:
        """A timed formation command to every agent, offered again to each that has not acknowledged it
        (its copy or the acknowledgement lost) until :data:`gcs.fleet.COMMAND_LATE_S` after its instant."""
        assert self.client is not None
        failed = await self.client.change_formation(
            dict.fromkeys(sysids, cmd), self.time.to_wall_ns(cmd.at_ns)
        )
        if failed:
            log.warning(
                "command %s not acknowledged by %s",
                what,
                "; ".join(f"helicopter {s}: {why}" for s, why in sorted(failed.items())),
            )
        else:
            log.info("command %s acknowledged by every agent", what)

    def stuck_window_s(self) -> float:
        """How long an agent may give one refusal, with another ready, before it is restarted [s]."""
        return STUCK_AGENT_S

    def _watch_sim_clocks(self) -> None:
        """From now on, note every vehicle's simulated clock (ATTITUDE time_boot_ms) against the wall."""
        assert self.client is not None
        clocks = self.sim_clock

        def on_msg(m: Any, _addr: tuple[str, int]) -> None:
            if m.get_type() == "ATTITUDE":
                sample = (m.time_boot_ms * 1e-3, time.monotonic())
                seen = clocks.setdefault(m.get_srcSystem(), [sample, sample])
                seen[1] = sample

        self.client.link.listeners.append(on_msg)

    def _watch_crashes(self) -> None:
        """From now on, warn of every vehicle that crashes (:mod:`gcs.crashes`); summary ``crashes``."""
        assert self.client is not None
        watch = self.crash_watch

        def on_msg(m: Any, _addr: tuple[str, int]) -> None:
            if m.get_type() in ("STATUSTEXT", "HEARTBEAT"):
                t = self.mission_time_s()
                if (s := watch.on_message(m, t)) is not None:
                    log.warning(
                        "helicopter %d's vehicle crashed at t=%.1f s (see %s)",
                        s,
                        t,
                        self.run_dir / f"vehicle-{s}.log",
                    )

        self.client.link.listeners.append(on_msg)

    def speed_achieved(self) -> dict[int, float]:
        """Per vehicle: simulated seconds its physics advanced per wall second since the start (the
        requested speed when it kept up; less when it slipped behind the wall clock)."""
        out = {}
        for s, ((t0, w0), (t1, w1)) in self.sim_clock.items():
            if w1 - w0 >= 1.0:
                out[s] = (t1 - t0) / (w1 - w0)
        return out

    async def fly(self, duration_s: float, status: bool = True) -> None:
        """Upload, start, and fly ``duration_s`` simulated seconds, sending the simulation section's
        timeline commands at their (simulated) mission times. With ``status``, the live status table
        (:meth:`status_table`) on standard output: redrawn every second on a terminal, else printed every
        :data:`STATUS_TABLE_S`."""
        self.duration_s = duration_s
        assert self.client is not None
        if not self.uploaded:
            await self.upload()
        start = fc.FleetCommand(fc.ACTION_START, await self.start())
        sim = self.mission.simulation
        commands = (
            sorted(((t, name) for name, t in ((c.command, c.t_s) for c in sim.commands)), key=lambda x: x[0])
            if sim
            else []
        )
        names = [f.name for f in self.mission.formations]
        if not status:
            await self._fly(duration_s, start, commands, names, None, None)
            return
        live = LiveTable(sys.stdout, sys.stdout.isatty(), STATUS_TABLE_S)
        feed = self.open_status_feed()
        handlers = live.watching(logging.getLogger())
        try:
            await self._fly(duration_s, start, commands, names, live, feed)
        finally:
            for h in handlers:
                h.removeFilter(live.filter)
            if feed is not None:
                feed.close()

    async def _fly(
        self,
        duration_s: float,
        start: fc.FleetCommand,
        commands: list[tuple[float, str]],
        names: list[str],
        live: LiveTable | None,
        feed: AgentStatusFeed | None,
    ) -> None:
        ids = sorted(self.members)
        next_status = 0.0
        next_load = 0.0
        next_watch = 0.0
        while (now_mission := self.mission_time_s()) < duration_s:
            # Sent command_lead_s early, effective exactly at the scheduled mission time (as the simulation
            # has it).
            while commands and commands[0][0] - self.time.sim_s(self.command_lead_s) <= now_mission:
                t_cmd, label = commands.pop(0)
                entry = next((e for e in self.mission.timeline if e.on_command == label), None)
                if entry is not None:
                    cmd = fc.FleetCommand(
                        fc.ACTION_FORMATION,
                        max(self.fleet_ns(time.time_ns() + 200_000_000), start.at_ns + int(t_cmd * 1e9)),
                        names.index(entry.formation),
                        entry.transition_s,
                    )
                    task = asyncio.create_task(
                        self._offer_command(cmd, ids, f"{label} (formation {entry.formation})")
                    )
                    self.command_tasks.add(task)
                    task.add_done_callback(self.command_tasks.discard)
            self._track_separation()
            if time.monotonic() >= next_watch:
                next_watch = time.monotonic() + PROCESS_WATCH_S
                self.watch_processes()
            if time.monotonic() >= next_load:
                next_load = time.monotonic() + self.overload.cfg.window_s
                self._watch_load()
            if live is not None and time.monotonic() >= next_status:
                next_status = time.monotonic() + 1.0
                live.show(self.status_table(now_mission, feed), time.monotonic())
            await asyncio.sleep(0.05)

    def _watch_load(self) -> None:
        # The pids are taken anew each window: an agent restarted in flight is a new process.
        pids = [p.pid for m in self.members.values() for p in (m.vehicle, m.agent) if p is not None]
        try:
            busy, steal = machine_times_s()
            sample = Sample(time.monotonic(), busy, process_cpu_s(pids), steal)
        except (OSError, ValueError, IndexError):  # no /proc/stat (not Linux): no watch
            return
        warning = self.overload.sample(sample)
        if warning is not None:
            log.warning("%s", warning)

    async def _sync_wind(self, start_ns: int) -> None:
        """Put every vehicle's wind knots on mission time: HF_WIND_T0 = its simulated time at the start."""
        assert self.client is not None
        boot: dict[int, tuple[float, float]] = {}

        def on_msg(m: Any, _addr: tuple[str, int]) -> None:
            if m.get_type() == "ATTITUDE":
                boot[m.get_srcSystem()] = (m.time_boot_ms * 1e-3, time.time())

        self.client.link.listeners.append(on_msg)
        try:
            # ATTITUDE flows at 10 Hz of simulated time: slower than real time, it takes longer to hear.
            patience_s = 5.0 / min(1.0, self.speed)
            await self.client.wait_for(
                lambda: set(self.members) <= set(boot), patience_s, "ATTITUDE from every vehicle"
            )
        finally:
            self.client.link.listeners.remove(on_msg)
        start_wall_s = self.time.to_wall_ns(start_ns) * 1e-9
        for s, (t_sim, t_wall) in boot.items():
            if s in self.members:
                t0 = t_sim + (start_wall_s - t_wall) * self.speed
                await self.client.set_param(s, "HF_WIND_T0", t0, retries=self.param_retries)

    def status_endpoints(self) -> tuple[str, list[str]]:
        """Zenoh mode and endpoints through which the ground station hears the agents' status: a peer
        linked to every agent's listener."""
        return "peer", [m.zenoh_listen for m in self.members.values() if m.zenoh_listen]

    def open_status_feed(self) -> AgentStatusFeed | None:
        """The agents' status over Zenoh (role, formation, errors) for the live table; None, with a
        warning, if it cannot be opened (the table then shows what MAVLink tells)."""
        mode, endpoints = self.status_endpoints()
        if not endpoints:  # agents this run did not start: their endpoints are not known here
            return None
        try:
            return AgentStatusFeed(self.fleet_name, endpoints, mode)
        except Exception as exc:  # zenoh raises its own ZError; the flight goes on without the feed
            log.warning("no agent status over Zenoh (%s): the status table shows MAVLink only", exc)
            return None

    def status_table(self, t_s: float, feed: AgentStatusFeed | None) -> str:
        """The live status (:func:`gcs.status.render_table`: per helicopter its mode, link, role,
        formation and errors) under a line with the mission time ``t_s`` and the minimum separation."""
        client = self.client
        assert client is not None
        link = client.link
        snap = snapshot(
            link.view,
            feed.drain() if feed is not None else None,
            time.monotonic(),
            port=link.port,
            fleet=self.fleet_name,
            listened_s=time.monotonic() - self._status_t0,
            datagrams=link.datagrams,
            bad_frames=link.bad_frames,
        )
        snap["vehicles"] = [r for r in snap["vehicles"] if r["sysid"] in self.members]
        return f"t={t_s:6.1f}s  min separation {self.min_separation_m:.2f} m\n" + render_table(snap)

    def summary(
        self, figures: dict[int, dict[str, dict[str, float]]], end_s: float | None = None
    ) -> dict[str, Any]:
        """summary.json's document; the errors are those at mission time ``end_s`` (default: the end of
        the flight asked for)."""
        at_s = self.duration_s if end_s is None else end_s
        vehicles: dict[str, Any] = {}
        achieved = self.speed_achieved()
        for s, m in self.members.items():
            stats_path = self.run_dir / f"agent-{s}.json"
            stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
            err = _error_at(stats, at_s) if m.role != "leader" else {}
            vehicles[str(s)] = {
                "scheme": m.role,
                "leaders": m.leaders,
                "final_error": err,
                "tracking_error": _error_at(stats, at_s) if m.role == "leader" else {},
                "status": stats.get("status"),
                # The fleet-clock instant its agent took as mission time 0: the fleet's start_ns, or later
                # for one that could not fly from the start.
                "t0_ns": stats.get("t0_ns"),
                "control_rate_hz": stats.get("achieved_rate_hz"),
                "speed_achieved": achieved.get(s),
                "deadline_misses": stats.get("deadline_misses"),
                "deadline_miss_fraction": stats.get("deadline_miss_fraction"),
                "flight_deadline_miss_fraction": stats.get("flight_deadline_miss_fraction"),
                "neighbour_age_p50_ms": stats.get("neighbour_age_p50_ms"),
                "neighbour_age_p99_ms": stats.get("neighbour_age_p99_ms"),
                "crashes": [round(t, 2) for t in self.crash_watch.crashes.get(s, [])],
                "clock": _clock_figures(stats.get("clock")),
                "processes": {
                    "vehicle": figures.get(s, {}).get("vehicle", {}),
                    "agent": {
                        "cpu_s": stats.get("cpu_s"),
                        "rss_mb": stats.get("rss_mb"),
                        **figures.get(s, {}).get("agent", {}),
                    },
                },
            }
        return {
            "scenario": self.mission.name or "mission",
            "mode": "sitl",
            "lalpha_frame": self.mission.control.lalpha_frame,
            "duration_s": None,
            "interrupted": None,
            "start_ns": self.started_at_ns,
            "speed": self.speed,
            "wind_tau_s": self.agent_wind_tau_s(),
            "speed_achieved_min": min(achieved.values()) if achieved else None,
            "machine_busy_share_peak": round(self.overload.peak_busy_share, 3),
            "fleet_cpu_share_peak": round(self.overload.peak_fleet_share, 3),
            "machine_steal_share_peak": round(self.overload.peak_steal_share, 3),
            "machine_saturated": self.overload.warned,
            "machine_stolen": self.overload.steal_warned,
            # The ground station (this process, all its threads) during the flight, % of one core.
            "gcs_cpu_pct_flight": self.gcs_cpu_pct,
            "min_separation_m": self.min_separation_m,
            "process_exits": [e.doc() for e in self.exits],
            "clocks": self.clocks.doc(),
            "vehicles": vehicles,
        }


def _clock_figures(doc: Any) -> dict[str, Any] | None:
    """An agent's fleet-clock figures at its exit (from its status' ``clock``)."""
    if not isinstance(doc, dict):
        return None
    keys = ("sync", "synced", "parent", "stratum", "fleet_offset_ms", "uncertainty_ms", "injected_offset_ms")
    return {k: doc.get(k) for k in keys}


def _error_at(stats: dict[str, Any], t_s: float) -> dict[str, float]:
    """The formation errors of an agent's 10 Hz series at mission time t_s (the end of the flight)."""
    series = stats.get("series") or {}
    ts = series.get("t") or []
    k = max((i for i, t in enumerate(ts) if t <= t_s + 1e-9), default=None)
    if k is None:
        return dict(stats.get("error", {}))
    return {name: jsondoc.num(vals[k]) for name, vals in series.items() if name != "t"}


#: Until the start sets HF_WIND_T0, the wind knots lie far in the future (the first knot's wind blows).
WIND_T0_UNSET_S = 1e5


def _vehicle_wind(knots: Any) -> dict[str, Any]:
    """The vehicle's wind config: the mission's knots, in mission time once HF_WIND_T0 is set."""
    return {
        "knots": [[k.t_s, *k.velocity_mps] for k in sorted(knots, key=lambda w: w.t_s)],
        "knots_t0_s": WIND_T0_UNSET_S,
    }


async def fleet_up(
    mission: Mission,
    run_dir: Path,
    duration_s: float,
    speed: float = 1.0,
    status: bool = True,
    gcs_port: int = 0,
    forward: Sequence[str] = (),
    signing_key_file: Path | None = None,
    clocks: ClockFaults | None = None,
    restart_agents: bool = False,
    fork_server: bool = False,
    wind_tau_s: float | None = None,
) -> dict[str, Any]:
    run_dir.mkdir(parents=True, exist_ok=True)
    run = FleetRun(mission, run_dir, speed=speed, signing_key_file=signing_key_file, clocks=clocks)
    run.restart_agents = restart_agents
    run.use_fork_server = fork_server
    run.wind_tau_s = wind_tau_s
    return await fly_and_summarise(run, duration_s, status, gcs_port, forward)


def ended_by(exc: BaseException) -> str:
    """What cut a flight short, in words for summary.json's ``interrupted.reason``."""
    if isinstance(exc, asyncio.CancelledError):
        return "SIGTERM" if exc.args and exc.args[0] == stoppable.CANCELLED_BY_SIGTERM else "Ctrl-C (SIGINT)"
    if isinstance(exc, KeyboardInterrupt):
        return "Ctrl-C (SIGINT)"
    return f"{type(exc).__name__}: {exc}"


async def fly_and_summarise(
    run: FleetRun,
    duration_s: float,
    status: bool = True,
    gcs_port: int = 0,
    forward: Sequence[str] = (),
    extra: Callable[[], dict[str, Any]] = dict,
) -> dict[str, Any]:
    """Bring ``run`` up, fly ``duration_s``, stop every process and write summary.json (with ``extra()``'s
    sections) — also for a flight cut short once started (Ctrl-C, SIGTERM, a failure): then its errors are
    those at the mission time reached, ``duration_s`` is that time and ``interrupted`` says what ended it.
    The exception goes on up either way."""
    (run.run_dir / "summary.json").unlink(missing_ok=True)  # a reused run directory's is not this flight's
    try:
        await run.bring_up(gcs_port, forward, upload_first=True)
        await run.fly(duration_s, status)
    except BaseException as exc:
        flown_s = run.mission_time_s()
        figures = run.close()
        if run.started_at_ns is not None:
            try:
                cut = {"reason": ended_by(exc), "at_mission_s": flown_s}
                write_summary(run, figures, flown_s, extra(), cut)
            except Exception:  # the flight's own failure is the one to report
                log.exception("no summary.json of the interrupted flight")
        raise
    return write_summary(run, run.close(), duration_s, extra())


def write_summary(
    run: FleetRun,
    figures: dict[int, dict[str, dict[str, float]]],
    end_s: float,
    extra: Mapping[str, Any],
    interrupted: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """``run``'s summary at mission time ``end_s``, written to its run directory's summary.json."""
    doc = run.summary(figures, end_s)
    doc["duration_s"] = end_s
    doc["interrupted"] = interrupted
    doc.update(extra)
    (run.run_dir / "summary.json").write_text(jsondoc.dumps(doc, indent=1, default=str))
    return doc
