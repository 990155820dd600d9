"""``heliform gcs web``: the live web view of the fleet (aiohttp), the I/O edge of :mod:`gcs.webview`.

Routes (everything is served by heliform itself, from the package's ``web_static`` folder; no CDN)::

    GET  /                 the page (index.html, app.js, app.css under /static/)
    GET  /api/state        one frame (JSON, :func:`gcs.webview.build_frame`), read-only
    GET  /ws               WebSocket: a frame every 1/rate_hz s (default 10 Hz), read-only
    POST /api/command      {"action": "formation", "formation": NAME}, {"action": "hold"}, {"action": "land"}
                           with header X-Heliform-Token: TOKEN; 403 without the right token (nothing sent),
                           400 for a bad command; else 200 {"ok": bool, "failed": {sysid: reason}}

The token is made at start and printed in the page's URL fragment (``http://127.0.0.1:8080/#token=...``:
a fragment never reaches a server or its logs); the page sends it as a header, which another site's page
cannot. Read-only views need no token. A loopback-bound server answers only requests whose Host is a
loopback name (no DNS rebinding).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import WSMsgType, web

from heliform_core import fleet_commands as fc
from heliform_core.simtime import SimTime

from .agents import AgentStatusFeed, AgentStatusTable
from .fleet import FleetClient, FleetError
from .webview import (
    TOKEN_HEADER,
    CommandError,
    WebCommand,
    WebModel,
    build_frame,
    host_allowed,
    parse_command,
    token_ok,
)

log = logging.getLogger("heliform.gcs.web")

STATIC = {
    "index.html": "text/html",
    "app.js": "text/javascript",
    "app.css": "text/css",
}
COMMAND_LEAD_S = 1.0
"""A formation change takes effect at now + this [s] on every agent at once."""
TARGET_MAX_AGE_S = 5.0
"""Commands go to every vehicle whose heartbeat is younger than this [s]."""


@dataclass(frozen=True)
class WebConfig:
    host: str = "127.0.0.1"
    port: int = 8080
    """HTTP port (0: OS-assigned)."""
    fleet: str = "sitl"
    zenoh_connect: tuple[str, ...] = ()
    zenoh_mode: str = "peer"
    rate_hz: float = 10.0
    mission: Path | None = None
    """Take formation names from this mission file instead of downloading the vehicles' mission."""
    speed: float | None = None
    """The fleet's ``--speed``: a formation change's instant is sent as simulated fleet time (None: the
    vehicles' ``HF_SIM_SPEED``, read at the first command; 1 for autopilots without it)."""


def _static(name: str) -> bytes:
    return (resources.files("gcs") / "web_static" / name).read_bytes()


class WebServer:
    """The aiohttp app over a :class:`FleetClient` (and optionally the agents' Zenoh feed)."""

    def __init__(self, client: FleetClient, cfg: WebConfig, token: str, feed: AgentStatusFeed | None) -> None:
        self.client = client
        self.cfg = cfg
        self.token = token
        self.feed = feed
        self.model = WebModel()
        self.sockets: set[web.WebSocketResponse] = set()
        self.formation_names: dict[int, list[str]] = {}
        self.mission_names: list[str] = []
        self.commands_sent = 0
        self.seq = 0
        self._runner: web.AppRunner | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._site_port = 0
        client.link.listeners.append(self._on_msg)

    # --- lifecycle -----------------------------------------------------------------------------
    @classmethod
    async def start(
        cls, client: FleetClient, cfg: WebConfig, token: str, feed: AgentStatusFeed | None = None
    ) -> WebServer:
        srv = cls(client, cfg, token, feed)
        try:
            if cfg.mission is not None:
                from .cli import _load_mission

                srv.mission_names = [f.name for f in _load_mission(cfg.mission).formations]
            app = web.Application(middlewares=[srv._guard])
            app.router.add_get("/", srv._index)
            app.router.add_get("/static/{name}", srv._file)
            app.router.add_get("/api/state", srv._state)
            app.router.add_get("/ws", srv._ws)
            app.router.add_post("/api/command", srv._command)
            srv._runner = web.AppRunner(app, access_log=None, handle_signals=False)
            await srv._runner.setup()
            site = web.TCPSite(srv._runner, cfg.host, cfg.port)
            await site.start()
            srv._site_port = int(srv._runner.addresses[0][1])
            loop = asyncio.get_running_loop()
            srv._tasks = [loop.create_task(srv._push()), loop.create_task(srv._learn_formations())]
        except BaseException:
            await srv.close()
            raise
        log.info("web view on http://%s:%d/", cfg.host, srv.port)
        return srv

    @property
    def port(self) -> int:
        return self._site_port

    @property
    def url(self) -> str:
        host = self.cfg.host if self.cfg.host not in ("0.0.0.0", "::") else "127.0.0.1"
        return f"http://{host}:{self.port}/#token={self.token}"

    async def close(self) -> None:
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        for ws in list(self.sockets):
            with contextlib.suppress(Exception):
                await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()
        with contextlib.suppress(ValueError):
            self.client.link.listeners.remove(self._on_msg)

    # --- state ---------------------------------------------------------------------------------
    def _on_msg(self, m: Any, _addr: tuple[str, int]) -> None:
        if m.get_type() == "ATTITUDE" and m.get_srcComponent() == 1:
            self.model.on_attitude(m.get_srcSystem(), float(m.yaw))

    def _agents(self) -> AgentStatusTable | None:
        return self.feed.drain() if self.feed is not None else None

    @property
    def formations(self) -> list[str]:
        if self.mission_names:
            return self.mission_names
        for s in sorted(self.formation_names):
            return self.formation_names[s]
        return []

    def frame(self) -> dict[str, Any]:
        now = time.monotonic()
        agents = self._agents()
        self.model.update(self.client.link.view, agents, now)
        self.seq += 1
        return build_frame(
            self.client.link.view,
            agents,
            self.model,
            now,
            seq=self.seq,
            fleet=self.cfg.fleet,
            gcs_port=self.client.link.port,
            formations=self.formations,
            datagrams=self.client.link.datagrams,
            bad_frames=self.client.link.bad_frames,
        )

    async def _push(self) -> None:
        period = 1.0 / self.cfg.rate_hz
        while True:
            t0 = time.monotonic()
            try:
                if self.sockets:
                    text = json.dumps(self.frame(), allow_nan=False)
                    for ws in list(self.sockets):
                        if ws.closed:
                            self.sockets.discard(ws)
                            continue
                        with contextlib.suppress(ConnectionError, RuntimeError):
                            await ws.send_str(text)
                else:
                    self.frame()  # keep trails, history and events going with no page open
            except Exception:
                log.exception("web push")
            await asyncio.sleep(max(0.0, period - (time.monotonic() - t0)))  # the push rate's tick

    async def _learn_formations(self) -> None:
        """Download and decode each vehicle's mission (for the formation buttons and indices)."""
        from mission.model import MissionError

        from .cli import decode_items

        while True:
            for s in self._targets():
                if s in self.formation_names:
                    continue
                try:
                    mission = decode_items(await self.client.download(s))
                    self.formation_names[s] = [f.name for f in mission.formations]
                except (FleetError, KeyError, MissionError) as exc:
                    log.debug("formation names of vehicle %d: %s", s, exc)
            await asyncio.sleep(2.0)  # a periodic re-check for vehicles that appear later

    def _targets(self) -> list[int]:
        now = time.monotonic()
        return sorted(
            s
            for s, v in self.client.vehicles.items()
            if v.last_heartbeat_s >= 0 and v.heartbeat_age_s(now) < TARGET_MAX_AGE_S
        )

    # --- HTTP ----------------------------------------------------------------------------------
    @web.middleware
    async def _guard(self, request: web.Request, handler: Any) -> web.StreamResponse:
        if not host_allowed(request.headers.get("Host"), self.cfg.host):
            return web.Response(status=403, text="forbidden Host header\n")
        resp: web.StreamResponse = await handler(request)
        resp.headers.setdefault("Cache-Control", "no-store")
        resp.headers.setdefault("X-Content-Type-Options", "nosniff")
        return resp

    async def _index(self, _request: web.Request) -> web.Response:
        return web.Response(
            body=_static("index.html"),
            content_type="text/html",
            headers={"Content-Security-Policy": "default-src 'self'; connect-src 'self' ws: wss:"},
        )

    async def _file(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound()
        return web.Response(body=_static(name), content_type=STATIC[name])

    async def _state(self, _request: web.Request) -> web.Response:
        return web.json_response(self.frame(), dumps=lambda d: json.dumps(d, allow_nan=False))

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        self.sockets.add(ws)
        try:
            await ws.send_str(json.dumps(self.frame(), allow_nan=False))
            async for msg in ws:  # read-only: anything the page sends is ignored
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.sockets.discard(ws)
        return ws

    async def _command(self, request: web.Request) -> web.Response:
        if not token_ok(self.token, request.headers.get(TOKEN_HEADER)):
            log.warning("command refused: no or wrong token from %s", request.remote)
            return web.json_response(
                {"ok": False, "error": "forbidden: no or wrong command token"}, status=403
            )
        try:
            cmd = parse_command(await request.json(), self.formations)
        except (CommandError, ValueError) as exc:
            return web.json_response({"ok": False, "error": str(exc)}, status=400)
        ids = self._targets()
        if not ids:
            return web.json_response({"ok": False, "error": "no vehicle heard"}, status=409)
        failed = await self.execute(cmd, ids)
        return web.json_response(
            {"ok": not failed, "sysids": ids, "failed": {str(k): v for k, v in failed.items()}}
        )

    async def fleet_speed(self, ids: Sequence[int]) -> float:
        """The configured speed, else the vehicles' (kept once one says; 1 while none does)."""
        if self.cfg.speed is None:
            got = await self.client.fleet_speed(ids)
            if got is None:
                return 1.0
            self.cfg = dataclasses.replace(self.cfg, speed=got)
            log.info("the vehicles simulate at speed %g", got)
        assert self.cfg.speed is not None
        return self.cfg.speed

    async def _change_formation(self, name: str, ids: Sequence[int], speed: float) -> dict[int, str]:
        """Formation ``name`` on every agent of ``ids`` at now + :data:`COMMAND_LEAD_S`, on the fleet
        clock of ``speed``, by each vehicle's own index of it; the agents that did not accept it."""
        at_wall_ns = time.time_ns() + int(COMMAND_LEAD_S * 1e9)
        at_ns = SimTime(speed).from_wall_ns(at_wall_ns)
        failed: dict[int, str] = {}
        sends: dict[int, fc.FleetCommand] = {}
        for s in ids:
            names = self.formation_names.get(s) or self.mission_names
            if name in names:
                sends[s] = fc.FleetCommand(fc.ACTION_FORMATION, at_ns, names.index(name), math.nan)
            else:
                failed[s] = f"formation {name!r} not known for this vehicle"
        failed.update(await self.client.change_formation(sends, at_wall_ns))
        return failed

    async def execute(self, cmd: WebCommand, ids: Sequence[int]) -> dict[int, str]:
        """Send ``cmd`` to ``ids``; logs it and every vehicle that did not accept it as events."""
        now = time.monotonic()
        what = f"formation {cmd.formation}" if cmd.action == "formation" else cmd.action
        self.commands_sent += 1
        failed: dict[int, str] = {}
        if cmd.action == "hold":
            failed = await self.client.set_mode_all(1, ids)
        elif cmd.action == "land":
            failed = await self.client.land_all(ids)
        else:
            try:
                speed = await self.fleet_speed(ids)
            except FleetError as exc:  # the vehicles disagree on their speed: no instant fits them all
                failed = {s: f"{why} (the vehicles disagree on the speed)" for s, why in exc.failed.items()}
            else:
                failed = await self._change_formation(str(cmd.formation), ids, speed)
        ok = [s for s in ids if s not in failed]
        if ok:
            self.model.add_event(now, "command", f"{what}: accepted by {', '.join(map(str, ok))}")
        for s, reason in sorted(failed.items()):
            self.model.add_event(now, "command_failed", f"{what}: vehicle {s}: {reason}", s)
        return failed


async def serve(
    cfg: WebConfig,
    gcs_host: str,
    gcs_port: int,
    token: str,
    token_file: Path | None = None,
    duration_s: float | None = None,
) -> int:
    """Run the web view until cancelled (or ``duration_s``); prints its URL (with the token) first."""
    feed = AgentStatusFeed(cfg.fleet, cfg.zenoh_connect, cfg.zenoh_mode) if cfg.zenoh_connect else None
    client: FleetClient | None = None
    srv: WebServer | None = None
    try:
        client = await FleetClient.open(gcs_host, gcs_port)
        srv = await WebServer.start(client, cfg, token, feed)
        if token_file is not None:
            token_file.parent.mkdir(parents=True, exist_ok=True)
            token_file.touch(mode=0o600)
            token_file.chmod(0o600)
            token_file.write_text(token + "\n")
        print(f"heliform gcs web: {srv.url}", flush=True)
        print(
            f"  (GCS on udp {gcs_host}:{client.link.port}; commands need the token in that URL)", flush=True
        )
        if duration_s is not None:
            await asyncio.sleep(duration_s)  # serving for a set time is the point
        else:
            await asyncio.Event().wait()
    finally:
        if srv is not None:
            await srv.close()
        if client is not None:
            client.link.close()
        if feed is not None:
            feed.close()
    return 0
