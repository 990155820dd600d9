"""Async ground-station API over :class:`gcs.link.GcsLink`: wait, upload, command — per vehicle, concurrently.

Meant for tools and for protocol-level integration tests::

    async with await FleetClient.open(port=14550) as fleet:
        await fleet.wait_for_vehicles([1, 2, 3], timeout_s=30)
        results = await fleet.upload_all(items)            # {sysid: None or error text}
        await fleet.command_all(MAV_CMD_COMPONENT_ARM_DISARM, [1])
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from heliform_core import fleet_commands as fc
from heliform_core.mission_client import MissionDownload, MissionUpload
from heliform_core.mission_item import MissionItem

from .link import GcsLink

RESULT_NAMES = {v: k for k, v in vars(mavlink2).items() if k.startswith("MAV_RESULT_") and isinstance(v, int)}
OFFER_RETRY_S = 0.3
"""Interval at which :meth:`FleetClient.offer` asks the refusing agents again [wall s]."""
COMMAND_LATE_S = 3.0
"""How long after its instant [wall s] a formation change is still offered to an agent that has not
acknowledged it (:meth:`FleetClient.change_formation`): one that hears it late switches late (a step into
the transition), not never."""
TRANSFER_RETRIES = 6
"""Default of :attr:`FleetClient.transfer_retries` (re-sends at the full 0.5 s wait; quicker ones before
them do not count: :mod:`heliform_core.mission_client`)."""
SIM_SPEED_PARAM = "HF_SIM_SPEED"
"""The simulated vehicle's read-only speed factor (:meth:`FleetClient.fleet_speed`)."""
NO_ACK = "no COMMAND_ACK"
"""How a command's failure reads when no acknowledgement came back (the link may have lost it)."""


class Refusal(str):
    """Why one agent did not accept a fleet command (:meth:`FleetClient.fleet_command_all`): the text, as
    every report shows it, and what a program decides on (:mod:`gcs.stuck`) — ``lost``: no COMMAND_ACK
    came (the command or its acknowledgement was lost, or the vehicle is not known), ``reason``: the
    ``REFUSED_*`` code the agent answered with (:mod:`heliform_core.fleet_commands`; None: it gave none),
    ``final``: the agent answered other than TEMPORARILY_REJECTED (DENIED: no such formation, not a valid
    command, an instant off its clock), so asking again is pointless.
    A string, so that the reports, the JSON answers and the logs that print it need nothing new."""

    lost: bool
    reason: int | None
    final: bool

    def __new__(
        cls, text: str, *, lost: bool = False, reason: int | None = None, final: bool = False
    ) -> Refusal:
        self = super().__new__(cls, text)
        self.lost = lost
        self.reason = reason
        self.final = final
        return self


class FleetError(RuntimeError):
    """A fleet operation failed for some vehicles; ``failed`` maps sysid to the reason."""

    def __init__(self, what: str, failed: Mapping[int, str]) -> None:
        self.failed = dict(failed)
        detail = "; ".join(f"vehicle {s}: {r}" for s, r in sorted(failed.items()))
        super().__init__(f"{what} failed for {len(failed)} vehicle(s): {detail}")


class FleetClient:
    def __init__(self, link: GcsLink) -> None:
        self.link = link
        self.transfer_retries = TRANSFER_RETRIES
        """Re-sends of an unanswered mission-protocol request before a transfer fails (more on a lossy
        link: ``gcs.impaired`` raises it)."""

    @classmethod
    async def open(
        cls,
        host: str = "127.0.0.1",
        port: int = 14550,
        tlog: Path | None = None,
        signing_key: bytes | None = None,
    ) -> FleetClient:
        return cls(await GcsLink.open(host, port, tlog, signing_key=signing_key))

    async def __aenter__(self) -> FleetClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.link.close()

    @property
    def vehicles(self) -> dict[int, Any]:
        return self.link.view.vehicles

    async def wait_for_vehicles(self, sysids: Iterable[int], timeout_s: float = 30.0) -> None:
        want = set(sysids)
        deadline = time.monotonic() + timeout_s
        while not want <= (heard := {s for s, v in self.vehicles.items() if v.last_heartbeat_s >= 0}):
            if time.monotonic() > deadline:
                missing = sorted(want - heard)
                raise FleetError("waiting for heartbeats", {s: "no heartbeat" for s in missing})
            await asyncio.sleep(0.05)

    async def wait_for(self, predicate: Any, timeout_s: float, what: str) -> Any:
        """Poll ``predicate()`` until truthy (returned) or raise TimeoutError naming ``what``."""
        deadline = time.monotonic() + timeout_s
        while True:
            v = predicate()
            if v:
                return v
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out after {timeout_s:g} s waiting for {what}")
            await asyncio.sleep(0.05)

    async def _transfer(self, xfer: Any, sysid: int) -> None:
        loop = asyncio.get_running_loop()
        inbox: asyncio.Queue[Any] = asyncio.Queue()

        def on_msg(m: Any, _addr: tuple[str, int]) -> None:
            if m.get_srcSystem() == sysid and m.get_type().startswith("MISSION_"):
                inbox.put_nowait(m)

        self.link.listeners.append(on_msg)
        try:
            for out in xfer.start(loop.time()):
                self.link.send(out, sysid)
            while not xfer.finished:
                try:
                    m = await asyncio.wait_for(inbox.get(), 0.05)
                    outs = xfer.handle(m, loop.time())
                except TimeoutError:
                    outs = xfer.poll(loop.time())
                for out in outs:
                    self.link.send(out, sysid)
        finally:
            self.link.listeners.remove(on_msg)

    def refuse_duplicate(self, sysid: int, what: str) -> None:
        """Raise :class:`FleetError` when two vehicles claim ``sysid`` (a transfer would mix them up)."""
        v = self.vehicles.get(sysid)
        reason = v.duplicate_reason(time.monotonic()) if v is not None else None
        if reason:
            raise FleetError(
                what, {sysid: f"refused: two vehicles claim sysid {sysid} ({reason}); give one a new --sysid"}
            )

    async def upload(self, sysid: int, items: Sequence[MissionItem]) -> None:
        """Upload ``items`` to ``sysid`` (the vehicle swaps missions only once the whole upload is in)."""
        self.refuse_duplicate(sysid, "mission upload")
        up = MissionUpload(
            target_system=sysid, items=list(items), timeout_s=0.5, retries=self.transfer_retries
        )
        await self._transfer(up, sysid)
        if up.error:
            raise FleetError("mission upload", {sysid: up.error})

    async def download(self, sysid: int) -> list[MissionItem]:
        self.refuse_duplicate(sysid, "mission download")
        down = MissionDownload(target_system=sysid, timeout_s=0.5, retries=self.transfer_retries)
        await self._transfer(down, sysid)
        if down.error:
            raise FleetError("mission download", {sysid: down.error})
        return down.items

    async def upload_all(
        self, items: Sequence[MissionItem], sysids: Iterable[int], verify: bool = True
    ) -> dict[int, str]:
        """Upload to every vehicle concurrently (and verify by download); returns failures by sysid."""

        async def one(s: int) -> tuple[int, str | None]:
            try:
                await self.upload(s, items)
                if verify:
                    got = await self.download(s)
                    if [_key(i) for i in got] != [_key(i) for i in items]:
                        return s, "downloaded mission differs from the uploaded one"
                return s, None
            except (FleetError, KeyError) as exc:
                return s, str(exc)

        results = await asyncio.gather(*(one(s) for s in sysids))
        return {s: err for s, err in results if err}

    async def command(
        self,
        sysid: int,
        command: int,
        params: Sequence[float] = (),
        component: int = 1,
        retries: int = 3,
        timeout_s: float = 1.0,
        msg: Any = None,
    ) -> int:
        """Send COMMAND_LONG (or ``msg``, e.g. a COMMAND_INT, which must carry the same ``sysid``,
        ``component`` and ``command``: the ACK is matched on them) and wait for its COMMAND_ACK; returns the
        MAV_RESULT. Raises ValueError for a ``msg`` addressed otherwise, FleetError with no ACK."""
        ack = await self.command_ack(sysid, command, params, component, retries, timeout_s, msg)
        return int(ack.result)

    async def command_ack(
        self,
        sysid: int,
        command: int,
        params: Sequence[float] = (),
        component: int = 1,
        retries: int = 3,
        timeout_s: float = 1.0,
        msg: Any = None,
        until_wall_ns: int | None = None,
    ) -> Any:
        """:meth:`command`, returning the whole COMMAND_ACK (its ``result_param2`` may say why). With
        ``until_wall_ns``, no retry is sent once the wall clock has reached it."""
        if msg is not None:
            got = (getattr(msg, "target_system", None), getattr(msg, "target_component", None))
            if getattr(msg, "command", None) != command or got != (sysid, component):
                raise ValueError(
                    f"msg is command {getattr(msg, 'command', None)} for {got[0]}/{got[1]}; "
                    f"the ACK awaited is command {command} from {sysid}/{component}"
                )
        p = list(params) + [0.0] * (7 - len(params))
        out = msg or mavlink2.MAVLink_command_long_message(sysid, component, command, 0, *p)
        fut: asyncio.Future[Any] = asyncio.get_running_loop().create_future()

        def on_msg(m: Any, _addr: tuple[str, int]) -> None:
            if (
                m.get_type() == "COMMAND_ACK"
                and m.get_srcSystem() == sysid
                and m.get_srcComponent() == component
                and m.command == command
                and m.result != mavlink2.MAV_RESULT_IN_PROGRESS
                and not fut.done()
            ):
                fut.set_result(m)

        self.link.listeners.append(on_msg)
        try:
            sent = 0
            while sent <= retries:
                if sent and until_wall_ns is not None and time.time_ns() >= until_wall_ns:
                    break
                if sent and hasattr(out, "confirmation"):
                    out.confirmation = sent
                self.link.send(out, sysid)
                sent += 1
                try:
                    return await asyncio.wait_for(asyncio.shield(fut), timeout_s)
                except TimeoutError:
                    continue
            why = f"{NO_ACK} for command {command} after {sent} {'try' if sent == 1 else 'tries'}"
            raise FleetError(
                "command", {sysid: why + (" (the offer's deadline came)" if sent <= retries else "")}
            )
        finally:
            self.link.listeners.remove(on_msg)

    async def set_param(
        self, sysid: int, name: str, value: float, timeout_s: float = 1.0, retries: int = 3
    ) -> float:
        """PARAM_SET a REAL32 parameter and wait for the vehicle's PARAM_VALUE; returns the value it holds."""
        msg = mavlink2.MAVLink_param_set_message(
            sysid, 1, name.encode(), float(value), mavlink2.MAV_PARAM_TYPE_REAL32
        )
        got = await self._param_exchange(sysid, name, msg, timeout_s, retries)
        if got is None:
            raise FleetError("parameter set", {sysid: f"no PARAM_VALUE for {name}"})
        return got

    async def get_param(
        self, sysid: int, name: str, timeout_s: float = 0.5, retries: int = 2
    ) -> float | None:
        """PARAM_REQUEST_READ ``name``: the value the vehicle holds, or None if no PARAM_VALUE came back
        (an autopilot without that parameter stays silent, as PX4's and ArduPilot's do)."""
        msg = mavlink2.MAVLink_param_request_read_message(sysid, 1, name.encode(), -1)
        return await self._param_exchange(sysid, name, msg, timeout_s, retries)

    async def _param_exchange(
        self, sysid: int, name: str, msg: Any, timeout_s: float, retries: int
    ) -> float | None:
        """Send ``msg`` up to ``retries`` + 1 times until ``sysid`` answers with PARAM_VALUE ``name``."""
        fut: asyncio.Future[float] = asyncio.get_running_loop().create_future()

        def on_msg(m: Any, _addr: tuple[str, int]) -> None:
            ok = m.get_type() == "PARAM_VALUE" and m.get_srcSystem() == sysid and m.param_id == name
            if ok and not fut.done():
                fut.set_result(float(m.param_value))

        self.link.listeners.append(on_msg)
        try:
            for _ in range(retries + 1):
                self.link.send(msg, sysid)
                try:
                    return await asyncio.wait_for(asyncio.shield(fut), timeout_s)
                except TimeoutError:
                    continue
            return None
        finally:
            self.link.listeners.remove(on_msg)

    async def fleet_speed(self, sysids: Iterable[int]) -> float | None:
        """The speed factor the vehicles simulate at [simulated s per wall s]: their ``HF_SIM_SPEED``
        (heliform's ``vehicle_sim``; the fleet's ``--speed``), read to 6 significant digits (a REAL32
        holds 0.3 as 0.30000001, which would move a fleet instant by ~0.4 s). None when no vehicle has
        the parameter (real autopilots: fleet time is the wall clock). :class:`FleetError` naming every
        vehicle's speed when they disagree."""
        ids = sorted(set(sysids))
        got = await asyncio.gather(*(self.get_param(s, SIM_SPEED_PARAM) for s in ids))
        speeds = {s: float(f"{v:.6g}") for s, v in zip(ids, got, strict=True) if v is not None}
        if len(set(speeds.values())) > 1:
            raise FleetError(
                "fleet speed (the vehicles disagree)",
                {s: f"{SIM_SPEED_PARAM} = {v:g}" for s, v in speeds.items()},
            )
        return next(iter(speeds.values()), None)

    async def command_all(
        self, command: int, params: Sequence[float], sysids: Iterable[int], component: int = 1
    ) -> dict[int, str]:
        """The same command to every vehicle; returns {sysid: reason} for those that did not accept."""

        async def one(s: int) -> tuple[int, str | None]:
            try:
                r = await self.command(s, command, params, component)
            except (FleetError, KeyError) as exc:
                return s, str(exc)
            return s, None if r == mavlink2.MAV_RESULT_ACCEPTED else RESULT_NAMES.get(r, str(r))

        results = await asyncio.gather(*(one(s) for s in sysids))
        return {s: e for s, e in results if e is not None}

    async def set_mode_all(self, custom_mode: int, sysids: Iterable[int]) -> dict[int, str]:
        """MAV_CMD_DO_SET_MODE(custom mode) to every autopilot (hold = 1, see :mod:`vehicle_sim.modes`)."""
        return await self.command_all(
            mavlink2.MAV_CMD_DO_SET_MODE,
            [float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode)],
            sysids,
        )

    async def land_all(self, sysids: Iterable[int]) -> dict[int, str]:
        """MAV_CMD_NAV_LAND to every autopilot."""
        return await self.command_all(
            mavlink2.MAV_CMD_NAV_LAND, [0, 0, 0, math.nan, math.nan, math.nan, math.nan], sysids
        )

    async def fleet_command_all(
        self, cmd: fc.FleetCommand, sysids: Iterable[int], until_wall_ns: int | None = None
    ) -> dict[int, Refusal]:
        """A heliform fleet command (start / formation change) to every agent, acknowledged per agent
        (retries as :meth:`command_ack`'s, none sent from ``until_wall_ns`` on); the refusals by sysid."""

        async def one(s: int) -> tuple[int, Refusal | None]:
            try:
                ack = await self.command_ack(
                    s,
                    fc.HELIFORM_CMD,
                    component=fc.AGENT_COMPONENT,
                    msg=cmd.to_msg(s),
                    until_wall_ns=until_wall_ns,
                )
            except (FleetError, KeyError) as exc:  # no acknowledgement, or a vehicle never heard
                return s, Refusal(str(exc), lost=True)
            r = int(ack.result)
            if r == mavlink2.MAV_RESULT_ACCEPTED:
                return s, None
            code = int(getattr(ack, "result_param2", 0))
            reason = fc.REFUSALS.get(code)
            text = RESULT_NAMES.get(r, str(r)) + (f" ({reason})" if reason else "")
            final = r != mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
            return s, Refusal(text, reason=code if reason else None, final=final)

        results = await asyncio.gather(*(one(s) for s in sysids))
        return {s: e for s, e in results if e is not None}

    async def offer(
        self,
        cmd: fc.FleetCommand,
        sysids: Iterable[int],
        until_wall_ns: int,
        each_round: Callable[[list[int], dict[int, Refusal]], Awaitable[None]] | None = None,
    ) -> dict[int, Refusal]:
        """``cmd`` to every agent, and again to each that refused it for now (TEMPORARILY_REJECTED) or
        whose acknowledgement was lost, :data:`OFFER_RETRY_S` after its answer, until all have accepted or
        the wall clock reaches ``until_wall_ns`` (one try each at least, no retry sent after it); returns
        the refusals left. A final refusal (:attr:`Refusal.final`) is not asked again. Each agent is asked
        on its own cycle, so one that is ready is asked again at once, not after the slowest agent's
        retries on a lossy link. Agents refuse a start until they hold the mission and their fleet clock
        is synced, so one instant is offered again while it is still ahead. ``each_round(asked,
        refusals)`` is awaited after every answer (``asked`` one agent).
        """
        return await self.offer_each(dict.fromkeys(sorted(set(sysids)), cmd), until_wall_ns, each_round)

    async def offer_each(
        self,
        sends: Mapping[int, fc.FleetCommand],
        until_wall_ns: int,
        each_round: Callable[[list[int], dict[int, Refusal]], Awaitable[None]] | None = None,
    ) -> dict[int, Refusal]:
        """:meth:`offer` with a command per agent (``sends``: sysid -> command), e.g. a formation change,
        whose index is each agent's own mission's."""

        async def one(s: int) -> tuple[int, Refusal | None]:
            while True:
                failed = await self.fleet_command_all(sends[s], [s], until_wall_ns)
                if each_round is not None:
                    await each_round([s], failed)
                why = failed.get(s)
                if why is None or why.final or time.time_ns() >= until_wall_ns:
                    return s, why
                await asyncio.sleep(OFFER_RETRY_S)

        results = await asyncio.gather(*(one(s) for s in sorted(sends)))
        return {s: why for s, why in results if why is not None}

    async def change_formation(
        self, sends: Mapping[int, fc.FleetCommand], at_wall_ns: int, late_s: float = COMMAND_LATE_S
    ) -> dict[int, Refusal]:
        """Formation changes (``sends``: sysid -> command, all for one instant, which the wall clock reaches
        at ``at_wall_ns``) offered as :meth:`offer_each` does until ``late_s`` [wall s] after it: an agent
        that hears its copy late switches late (a step into the transition), not never."""
        return await self.offer_each(sends, at_wall_ns + int(late_s * 1e9))


def _key(i: MissionItem) -> tuple[Any, ...]:
    # NaN != NaN: compare params by their bits so NaN-carrying items verify.
    def f(v: float) -> Any:
        return "nan" if isinstance(v, float) and math.isnan(v) else v

    return (i.seq, i.frame, i.command, f(i.param1), f(i.param2), f(i.param3), f(i.param4), i.x, i.y, f(i.z))
