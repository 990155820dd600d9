"""A SITL fleet whose every link runs through an impairing relay (``heliform fleet up --impair``).

Three kinds of link, each through ``heliform relay`` (:mod:`heliform.relay`) with the same impairment:

* every vehicle's GCS link: vehicle ``--gcs`` → GCS relay (one UDP rule; a session per vehicle) → GCS port;
* every agent↔vehicle link: agent ``--vehicle`` → links relay (one UDP rule per vehicle) → onboard port;
* every Zenoh link: each agent listens on its own port and the others connect to that agent's relay
  port (one TCP rule per agent), so every peer-to-peer Zenoh session crosses one relay. TCP links get
  delay/jitter and the rate cap only (loss, duplication and reordering are UDP-only, see
  :mod:`heliform_core.impair`).

Two relay processes: the GCS relay (started before the vehicles, which need its port) and the links
relay (started once the vehicles report their onboard ports). Both bind OS-assigned ports and report
them in a ready file; their counters go to ``relay-gcs.json`` / ``relay-links.json`` in the run
directory and into ``summary.json`` under ``impairment``.

The impairment is what the fleet meets in *simulated* time: at ``speed`` X != 1 the relays, which run on
the wall clock, apply its delays, jitter and reorder gap divided by X and its rate cap multiplied by X
(:meth:`heliform_core.impair.Impairment.on_wire`; ``impairment.on_wire`` in fleet.json/summary.json).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from heliform_core.impair import Impairment, ImpairmentError, parse_impairment_spec
from mission.model import Mission

from .clock_faults import ClockFaults
from .fleet_run import START_LEAD_S, FleetRun, Member, Process, fly_and_summarise, free_tcp_port
from .procstop import stop_processes

log = logging.getLogger("heliform.fleet")

#: Chance per agent that every copy of the fleet's start instant is lost on the way to it, which the start's
#: lead is chosen for (:func:`start_lead_s`); such an agent joins the flying fleet at that instant.
START_MISS_CHANCE = 1e-4
#: The least lead of the fleet-wide start [s]: FleetRun's, over unimpaired links.
MIN_START_LEAD_S = START_LEAD_S
#: The most [s]: past ~40 % loss per hop the fleet waits no longer, and an agent whose copies were all lost
#: joins the flying fleet at the instant (the ground station goes on offering it).
MAX_START_LEAD_S = 30.0


def start_lead_s(loss: float, hops: int) -> float:
    """Lead of the fleet-wide start [wall s] over ``hops`` links (the GCS's, the agent's to its vehicle)
    that each lose ``loss`` of the packets. Until its acknowledgement is back, an agent is sent a copy of
    the instant about once a second (FleetClient.command's 1 s wait, then the offer's retry) up to a second
    before it, so a lead of n + 1 s gives it n copies, each lost with q = 1 - (1 - loss)^hops: n is the
    least with q^n <= :data:`START_MISS_CHANCE`. On both hops 10 % loss: 7 s; 20 %: 11 s; 30 %: 15 s
    (the lead was 10 s for any impairment)."""
    q = 1.0 - (1.0 - min(max(loss, 0.0), 0.9)) ** hops
    if q <= 0.0:
        return MIN_START_LEAD_S
    copies = math.ceil(math.log(START_MISS_CHANCE) / math.log(q))
    return min(MAX_START_LEAD_S, max(MIN_START_LEAD_S, copies + 1.0))


#: Whole mission transfers tried per vehicle before the run fails.
UPLOAD_ATTEMPTS = 3
#: Re-sends of an unanswered mission-protocol request by the GCS at the full 0.5 s wait over impaired links.
TRANSFER_RETRIES = 12


def _relay_args(imp: Impairment, seed: int | None) -> list[str]:
    args = [
        f"--loss={imp.loss}",
        f"--delay-ms={imp.delay_s * 1e3}",
        f"--jitter-ms={imp.jitter_s * 1e3}",
        f"--duplicate={imp.duplicate}",
        f"--reorder={imp.reorder}",
        f"--reorder-gap-ms={imp.reorder_gap_s * 1e3}",
        f"--burst-bytes={imp.burst}",
    ]
    if imp.rate_bps is not None:
        args.append(f"--rate-kbps={imp.rate_bps / 1e3}")
    if seed is not None:
        args.append(f"--seed={seed}")
    return args


#: The link classes that can be impaired.
LINKS = ("gcs", "onboard", "zenoh")


class ImpairedFleetRun(FleetRun):
    """:class:`gcs.fleet_run.FleetRun` with a relay in front of every GCS, agent↔vehicle and Zenoh link.

    ``links`` chooses which of :data:`LINKS` are impaired. With ``"zenoh"`` the agents become Zenoh
    clients of a ``heliform router`` the run starts, each reaching it through its own relay rule: Zenoh
    peers gossip their listening locators and connect to them directly, so a peer mesh would bypass
    the relays. Without it the agents form FleetRun's direct peer mesh.
    """

    def __init__(
        self,
        mission: Mission,
        run_dir: Path,
        impairment: Impairment,
        seed: int | None = None,
        fleet_name: str = "sitl",
        speed: float = 1.0,
        links: Sequence[str] = LINKS,
        clocks: ClockFaults | None = None,
    ) -> None:
        super().__init__(mission, run_dir, fleet_name, speed, clocks=clocks)
        unknown = set(links) - set(LINKS)
        if unknown:
            raise ImpairmentError(f"unknown link class(es) {sorted(unknown)}; choose from {', '.join(LINKS)}")
        self.impairment = impairment
        """The impairment in simulated time (what the mission asks for)."""
        self.wire = impairment.on_wire(self.speed)
        """What the relays apply on the wall clock: the same impairment at this speed."""
        self.seed = seed
        self.links = frozenset(links)
        self.relays: dict[str, Process] = {}
        self.relay_ready: dict[str, dict[str, Any]] = {}
        self.agent_vehicle_url: dict[int, str] = {}
        self.zenoh_via: dict[int, str] = {}
        self.relay_counters: dict[str, Any] = {}
        self.router: Process | None = None
        self.router_listen = ""
        # A PARAM_SET and its PARAM_VALUE cross the lossy GCS hop: at 10 % each way FleetRun's 4 tries all
        # fail about once in 800 per vehicle, which failed a CI chaos flight of 8 (vehicle 7's wind start).
        self.param_retries = TRANSFER_RETRIES
        # A timed formation command crosses the same hops as the start: the same lead, as many copies.
        self.command_lead_s = start_lead_s(impairment.loss, len(self.links & {"gcs", "onboard"}))
        """The start's lead too (:func:`start_lead_s` over the impaired command hops) [wall s]."""

    async def _start_relay(
        self, name: str, udp: Sequence[str], tcp: Sequence[str], seed_offset: int
    ) -> dict[str, Any]:
        ready = self.run_dir / f"relay-{name}.ready.json"
        ready.unlink(missing_ok=True)
        args = [
            "-m",
            "heliform",
            "relay",
            f"--ready-file={ready}",
            f"--stats-file={self.run_dir / f'relay-{name}.json'}",
        ]
        args += [f"--udp={r}" for r in udp] + [f"--tcp={r}" for r in tcp]
        args += _relay_args(self.wire, None if self.seed is None else self.seed + seed_offset)
        proc = self._spawn(args, self.run_dir / f"relay-{name}.log")
        self.relays[name] = proc
        deadline = time.monotonic() + 30.0
        while not ready.exists():
            if proc.poll() is not None:
                raise RuntimeError(f"relay {name} exited with {proc.returncode}; see relay-{name}.log")
            if time.monotonic() > deadline:
                raise TimeoutError(f"relay {name} not ready after 30 s")
            await asyncio.sleep(0.05)
        doc: dict[str, Any] = json.loads(ready.read_text())
        self.relay_ready[name] = doc
        return doc

    async def _start_router(self) -> None:
        self.router_listen = f"tcp/127.0.0.1:{free_tcp_port()}"
        log_path = self.run_dir / "router.log"
        self.router = self._spawn(["-m", "heliform", "router", "--listen", self.router_listen], log_path)
        deadline = time.monotonic() + 30.0
        while "listening on" not in (log_path.read_text(errors="replace") if log_path.exists() else ""):
            if self.router.poll() is not None:
                raise RuntimeError(f"zenoh router exited with {self.router.returncode}; see router.log")
            if time.monotonic() > deadline:
                raise TimeoutError("zenoh router not listening after 30 s")
            await asyncio.sleep(0.05)

    async def vehicles_gcs_port(self, port: int) -> int:
        """The vehicles reach the GCS through the ``gcs`` relay when that link is impaired."""
        if "gcs" not in self.links:
            return port
        gcs_relay = await self._start_relay("gcs", [f"127.0.0.1:0=127.0.0.1:{port}"], [], 0)
        return int(gcs_relay["rules"][0]["listen"].rsplit(":", 1)[1])

    async def prepare_agent_links(self) -> None:
        """The ``links`` relay (each agent's vehicle link and/or its Zenoh link to the router) and the
        router, before the agents start (:meth:`agent_args` points them through it)."""
        members = list(self.members.values())
        for m in members:
            self.agent_vehicle_url[m.sysid] = m.onboard_url.replace("udpin:", "udpout:", 1)
            m.zenoh_listen = f"tcp/127.0.0.1:{free_tcp_port()}"
        udp = (
            [f"127.0.0.1:0={m.onboard_url.split(':', 1)[1]}" for m in members]
            if "onboard" in self.links
            else []
        )
        tcp: list[str] = []
        if "zenoh" in self.links:
            await self._start_router()
            tcp = [f"127.0.0.1:0={self.router_listen.split('/', 1)[1]}" for _ in members]
        if udp or tcp:
            rules = (await self._start_relay("links", udp, tcp, 1))["rules"]
            for k, m in enumerate(members):
                if udp:
                    self.agent_vehicle_url[m.sysid] = f"udpout:{rules[k]['listen']}"
                if tcp:
                    self.zenoh_via[m.sysid] = f"tcp/{rules[len(udp) + k]['listen']}"

    def fleet_doc(self, gcs_port: int) -> dict[str, Any]:
        """The fleet's ``fleet.json`` with the impairment and the relays' rules; agents reach their
        vehicles and Zenoh through the relays."""
        doc = super().fleet_doc(gcs_port)
        doc["impairment"] = {
            **asdict(self.impairment),
            "on_wire": asdict(self.wire),
            "seed": self.seed,
            "links": sorted(self.links),
            "zenoh_router": self.router_listen or None,
            "relays": {
                n: {"pid": p.pid, "rules": self.relay_ready[n]["rules"]} for n, p in self.relays.items()
            },
        }
        for h in doc["helicopters"]:
            h["agent"]["vehicle"] = self.agent_vehicle_url[h["sysid"]]
            if self.zenoh_via:
                h["agent"]["zenoh_listen"] = None
                h["agent"]["zenoh_connect"] = self.zenoh_via[h["sysid"]]
        return doc

    def status_endpoints(self) -> tuple[str, list[str]]:
        """With Zenoh impaired, the agents are clients of the router: the ground station is one too
        (directly, not through a relay: its view is not the link under test)."""
        return ("client", [self.router_listen]) if self.zenoh_via else super().status_endpoints()

    def agent_args(self, m: Member) -> list[str]:
        """FleetRun's agent command line through the relay: the vehicle link and/or Zenoh (as router
        clients). :meth:`FleetRun.restart_agent` uses it too, so a restarted agent keeps its relays."""
        args = ["-m", "agent", "--sysid", str(m.sysid), "--fleet", self.fleet_name]
        args += ["--vehicle", self.agent_vehicle_url[m.sysid]]
        args += ["--stats-file", str(self.run_dir / f"agent-{m.sysid}.json")]
        args += self.fleet_agent_args(m)
        if self.zenoh_via:
            args += ["--zenoh-mode", "client", "--zenoh-connect", self.zenoh_via[m.sysid]]
        else:
            args += self.mesh_zenoh_args(m)
        return args

    async def upload(self, attempts: int = UPLOAD_ATTEMPTS) -> None:
        """FleetRun's upload with more attempts, each request re-sent up to :data:`TRANSFER_RETRIES`
        times: at 10 % loss each way about one flight in two lost some vehicle's transfer once with the
        default 6, and at 30 % the verifying download (26 exchanges, each lost half the time) failed
        about one in five."""
        assert self.client is not None
        self.client.transfer_retries = TRANSFER_RETRIES
        await super().upload(attempts)

    async def start(self, lead_s: float | None = None, timeout_s: float = 90.0) -> int:
        """FleetRun's start with a lead long enough for a copy of the instant to reach every agent through
        the impaired command links (:attr:`command_lead_s`, from :func:`start_lead_s`; ``lead_s`` to choose
        another)."""
        return await super().start(self.command_lead_s if lead_s is None else lead_s, timeout_s)

    def stuck_window_s(self) -> float:
        """FleetRun's, stretched by the chance that a round's answer survives the four lossy hops of a
        command and its acknowledgement: an agent's bring-up (its mission download, its clock exchange)
        goes slower by about that much (STUCK_AGENT_S / 0.8⁴ ≈ 49 s at 20 % loss)."""
        return super().stuck_window_s() / (1.0 - min(self.impairment.loss, 0.9)) ** 4

    def watched_processes(self) -> list[tuple[int | None, str, Process]]:
        """The helicopters' processes, and the relays and router every link of theirs goes through."""
        fleet: list[tuple[int | None, str, Process]] = [
            (None, f"relay {name}", p) for name, p in self.relays.items()
        ]
        if self.router is not None:
            fleet.append((None, "router", self.router))
        return super().watched_processes() + fleet

    def close(self) -> dict[int, dict[str, dict[str, float]]]:
        figures = super().close()
        stop_processes([*self.relays.values(), *([self.router] if self.router else [])])
        for name in self.relays:
            stats = self.run_dir / f"relay-{name}.json"
            if stats.exists():
                self.relay_counters[name] = json.loads(stats.read_text())
        return figures


async def impaired_fleet_up(
    mission: Mission,
    run_dir: Path,
    duration_s: float,
    impairment: Impairment,
    seed: int | None = None,
    speed: float = 1.0,
    status: bool = True,
    gcs_port: int = 0,
    forward: Sequence[str] = (),
    links: Sequence[str] = LINKS,
    clocks: ClockFaults | None = None,
    restart_agents: bool = False,
    fork_server: bool = False,
    wind_tau_s: float | None = None,
) -> dict[str, Any]:
    """:func:`gcs.fleet_run.fleet_up` with the ``links`` impaired; summary.json gains ``impairment``."""
    run_dir.mkdir(parents=True, exist_ok=True)
    run = ImpairedFleetRun(mission, run_dir, impairment, seed, speed=speed, links=links, clocks=clocks)
    run.restart_agents = restart_agents
    run.use_fork_server = fork_server
    run.wind_tau_s = wind_tau_s
    log.info(
        "impairment on every link: %s (simulated time; on the wire %s)",
        impairment.describe(),
        run.wire.describe(),
    )

    def extra() -> dict[str, Any]:
        return {
            "impairment": {
                **asdict(impairment),
                "on_wire": asdict(run.wire),
                "seed": seed,
                "links": sorted(links),
                "relays": run.relay_counters,
            }
        }

    return await fly_and_summarise(run, duration_s, status, gcs_port, forward, extra)


def max_follower_error_m(doc: dict[str, Any]) -> float:
    """The largest final length/height error of any follower in a summary (angles excluded) [m]."""
    worst = 0.0
    for v in doc["vehicles"].values():
        for name, err in (v.get("final_error") or {}).items():
            if not name.startswith(("alpha", "psi")):
                worst = max(worst, abs(err) if math.isfinite(err) else math.inf)
    return worst


# --- for ``heliform fleet up`` --------------------------------------------------------------------
def add_arguments(up: argparse.ArgumentParser) -> None:
    up.add_argument(
        "--impair",
        metavar="LOSS[,DELAY_MS[,JITTER_MS]]",
        help="put an impairing relay (heliform relay) in front of every GCS, agent-vehicle and Zenoh "
        "link: e.g. 0.1,20,10 = 10 %% datagram loss, 20 ms delay ±10 ms (loss is UDP-only; fields left "
        "out are 0)",
    )
    up.add_argument(
        "--impair-links",
        default=",".join(LINKS),
        metavar="LIST",
        help="which links --impair applies to, comma-separated from gcs (vehicle-GCS MAVLink), onboard "
        "(agent-vehicle MAVLink), zenoh (agent-agent; the agents then become clients of a Zenoh "
        "router the fleet starts) (default: all)",
    )
    up.add_argument("--impair-seed", type=int, help="random seed of the relays (default: fresh entropy)")


def impairment_from_args(args: argparse.Namespace) -> tuple[Impairment, tuple[str, ...]] | None:
    """--impair and --impair-links as (Impairment, links); None when --impair is not given.

    Raises ImpairmentError on a malformed value.
    """
    if not args.impair:
        return None
    links = tuple(x.strip() for x in args.impair_links.split(",") if x.strip())
    bad = set(links) - set(LINKS)
    if bad or not links:
        raise ImpairmentError(f"--impair-links: choose from {', '.join(LINKS)}, got {args.impair_links!r}")
    return parse_impairment_spec(args.impair), links


__all__ = [
    "LINKS",
    "ImpairedFleetRun",
    "ImpairmentError",
    "add_arguments",
    "impaired_fleet_up",
    "impairment_from_args",
    "max_follower_error_m",
]
