"""An async API for protocol-level integration tests: a SITL fleet from a mission, and its ground station.

::

    async with await SitlFleet.up("examples/line-4.yaml", run_dir) as fleet:
        await fleet.upload()                      # every vehicle, verified by download
        await fleet.start()                       # one instant for every agent
        await fleet.wait_for_formation(tolerance_m=0.2, tolerance_rad=0.1, timeout_s=30)
        await fleet.formation("echelon")
        failed = await fleet.client.command_all(MAV_CMD_..., params, fleet.sysids)   # anything MAVLink

The processes are :class:`gcs.fleet_run.FleetRun`'s (one vehicle and one agent per helicopter, logs in
``run_dir``); the ground station is a :class:`gcs.fleet.FleetClient` on an OS-assigned port; agents'
status comes over Zenoh (a peer connected to every agent's endpoint). :meth:`SitlFleet.forward_to`
shares the fleet port with another ground station (e.g. MAVSDK on ``udpin://127.0.0.1:PORT``).
Everything started is stopped by :meth:`SitlFleet.close` (the ``async with`` exit), also on failure.
"""

from __future__ import annotations

import asyncio
import math
import socket
import time
from pathlib import Path
from typing import Any

from heliform_core import fleet_commands as fc
from mission.model import UnknownFormation

from .agents import AgentStatusFeed, AgentStatusTable
from .fleet import FleetClient, FleetError
from .fleet_run import FleetRun
from .forward import Forwarder
from .ports import free_port
from .status import MODE_NAMES

OFFBOARD_FORMATION = 2
"""HEARTBEAT custom_mode of a vehicle flying its agent's setpoints."""


class FormationTimeout(TimeoutError):
    """The fleet did not reach its formation in time; ``problems`` maps sysid to the reason."""

    def __init__(self, timeout_s: float, problems: dict[int, str]) -> None:
        self.problems = problems
        detail = "; ".join(f"vehicle {s}: {r}" for s, r in sorted(problems.items()))
        super().__init__(f"not in formation after {timeout_s:g} s: {detail}")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 free right now (for a listener that must bind it itself, e.g. MAVSDK;
    :func:`gcs.ports.free_port`: outside the ephemeral range)."""
    return free_port(socket.SOCK_DGRAM)


async def _wait_listening(endpoints: list[str], timeout_s: float) -> None:
    """Until every ``tcp/HOST:PORT`` Zenoh endpoint accepts a connection (a peer that connects too
    early does not retry)."""
    deadline = time.monotonic() + timeout_s
    for ep in endpoints:
        host, _, port = ep.removeprefix("tcp/").rpartition(":")
        while True:
            try:
                _r, w = await asyncio.open_connection(host, int(port))
                w.close()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"agent endpoint {ep} not listening after {timeout_s:g} s") from None
                await asyncio.sleep(0.05)


class SitlFleet:
    def __init__(self, run: FleetRun) -> None:
        self.run = run
        self.feed: AgentStatusFeed | None = None

    @classmethod
    async def up(
        cls, mission: str | Path | Any, run_dir: Path, fleet_name: str = "sitl", speed: float = 1.0
    ) -> SitlFleet:
        """Start one vehicle and one agent per helicopter of ``mission`` (a path or a loaded Mission),
        running ``speed`` simulated seconds per wall second (fleet instants are then simulated time)."""
        if isinstance(mission, (str, Path)):
            from mission.load import load_file

            mission = load_file(Path(mission))
        fleet = cls(FleetRun(mission, Path(run_dir), fleet_name=fleet_name, speed=speed))
        try:
            await fleet.run.bring_up(0)
            await fleet.client.wait_for_vehicles(fleet.sysids, timeout_s=60)
            await _wait_listening(fleet.zenoh_endpoints, timeout_s=60)
            fleet.agents()  # subscribe now, so the agents' status is there when it is asked for
        except BaseException:
            fleet.close()
            raise
        return fleet

    async def __aenter__(self) -> SitlFleet:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.feed is not None:
            self.feed.close()
            self.feed = None
        self.run.close()

    # --- what is there -------------------------------------------------------------------------
    @property
    def client(self) -> FleetClient:
        assert self.run.client is not None
        return self.run.client

    @property
    def sysids(self) -> list[int]:
        return sorted(self.run.members)

    @property
    def mission(self) -> Any:
        return self.run.mission

    @property
    def gcs_port(self) -> int:
        return self.client.link.port

    @property
    def zenoh_endpoints(self) -> list[str]:
        return [m.zenoh_listen for m in self.run.members.values()]

    def agents(self) -> AgentStatusTable:
        """The agents' newest Zenoh status (the feed is opened on first use)."""
        if self.feed is None:
            self.feed = AgentStatusFeed(self.run.fleet_name, self.zenoh_endpoints)
        return self.feed.drain()

    async def forward_to(self, port: int, host: str = "127.0.0.1") -> None:
        """Forward the fleet port to ``host:port`` too (replies are routed back by sysid)."""
        if self.run.forwarder is None:
            self.run.forwarder = await Forwarder.attach(self.client.link, [])
        await self.run.forwarder.add_target((host, port))
        self.run.forward_urls.append(f"udpout:{host}:{port}")

    # --- doing things --------------------------------------------------------------------------
    async def upload(self) -> None:
        """Upload the fleet's mission to every vehicle, verified by download (raises on failure)."""
        await self.run.upload()

    async def start(self, lead_s: float = 2.0, timeout_s: float = 30.0) -> int:
        """Start every agent at one instant ``lead_s`` wall seconds ahead (fleet time [simulated ns],
        returned), retrying until all accept."""
        return await self.run.start(lead_s=lead_s, timeout_s=timeout_s)

    def mission_time_s(self) -> float:
        """Simulated seconds since the start (NaN before it)."""
        return self.run.mission_time_s()

    async def formation(self, name: str, lead_s: float = 1.0, transition_s: float = math.nan) -> int:
        """Change every agent to formation ``name`` ``lead_s`` wall seconds from now (the commands' trip);
        returns the instant (fleet time [simulated ns]). ``transition_s`` is simulated time. An agent whose
        copy or acknowledgement is lost is asked again until :data:`gcs.fleet.COMMAND_LATE_S` after it."""
        names = [f.name for f in self.mission.formations]
        if name not in names:
            raise ValueError(str(UnknownFormation(name, names)))
        at_wall_ns = time.time_ns() + int(lead_s * 1e9)
        cmd = fc.FleetCommand(
            fc.ACTION_FORMATION, self.run.fleet_ns(at_wall_ns), names.index(name), transition_s
        )
        failed = await self.client.change_formation(dict.fromkeys(self.sysids, cmd), at_wall_ns)
        if failed:
            raise FleetError(f"formation {name}", failed)
        return cmd.at_ns

    async def hold(self) -> None:
        failed = await self.client.set_mode_all(1, self.sysids)
        if failed:
            raise FleetError("hold", failed)

    async def land(self) -> None:
        failed = await self.client.land_all(self.sysids)
        if failed:
            raise FleetError("land", failed)

    async def wait_for_formation(
        self,
        tolerance_m: float = 0.2,
        tolerance_rad: float = 0.1,
        timeout_s: float = 30.0,
        formation: str | None = None,
        hold_s: float = 0.0,
    ) -> dict[int, dict[str, float]]:
        """Wait until every follower's formation errors (agents' Zenoh status) are within tolerance
        (lengths [m], angles [rad]) for ``hold_s`` seconds; returns the errors by sysid. ``timeout_s`` and
        ``hold_s`` are wall seconds (the test's patience, whatever the fleet's speed).

        Raises :class:`FormationTimeout` naming each vehicle that is not in formation and why.
        """
        deadline = time.monotonic() + timeout_s
        ok_since: float | None = None
        while True:
            now = time.monotonic()
            table = self.agents()
            problems = table.formation_problems(
                self.sysids, tolerance_m, tolerance_rad, now, formation=formation
            )
            # A formation is reached only under the agents' control: a vehicle still holding on its own
            # (its OFFBOARD request not yet granted, or fallen back to failsafe) is not in formation.
            for s in self.sysids:
                v = self.client.vehicles.get(s)
                mode = v.mode if v is not None else None
                if mode != OFFBOARD_FORMATION and s not in problems:
                    name = MODE_NAMES.get(mode, "?") if mode is not None else "unknown"
                    problems[s] = f"vehicle in mode {name}"
            # A process gone is the reason whatever its vehicle's mode says (a test may restart it).
            self.run.watch_processes()
            for e in self.run.exits:
                if e.helicopter is None or e.helicopter not in self.sysids:
                    continue  # a relay or the router (an impaired run): no helicopter of ours
                proc = getattr(self.run.members[e.helicopter], e.process)
                if proc is not None and proc.poll() is not None:
                    problems[e.helicopter] = e.describe()
            if not problems:
                ok_since = now if ok_since is None else ok_since
                if now - ok_since >= hold_s:
                    return {s: table.agents[s].errors or {} for s in self.sysids}
            else:
                ok_since = None
            if now > deadline:
                raise FormationTimeout(timeout_s, problems)
            await asyncio.sleep(0.1)
