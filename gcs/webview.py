"""The web view's pure part: what the page is pushed (one JSON frame), who may command, what a command is.

No sockets, no event loop, no clock: :class:`WebModel` is fed MAVLink yaw and the GCS tables with the time
passed in; :func:`build_frame` turns them into the frame (``schema`` 1) that ``heliform gcs web`` pushes
over its WebSocket at ~10 Hz and serves at ``/api/state``::

    schema, seq, t_s      frame number, monotonic time of the frame [s]
    fleet, gcs_port       Zenoh fleet name, the UDP port the GCS listens on
    zenoh                 whether agents' status is known (else role/errors/ghosts are null)
    formations            formation names the command buttons offer (from the mission; may be empty)
    commands              whether this page may command (never the token itself)
    vehicles              the :func:`gcs.status.snapshot` rows, each with also:
      yaw_rad               ATTITUDE yaw [rad; NED, 0 north, clockwise] or null
      link                  "ok" / "degraded" / "lost" / "none" (see :func:`link_quality`)
      lost_leaders          the agent's lost leaders (list; null: unknown)
      ghost_ned_m           the desired slot [m; local NED] computed from the errors, or null
      trail_ned_m           recent positions [[x, y, z] ...], oldest first
      error_history         [[t_s, {name: error}] ...] from the agent's status, oldest first
    events                the newest events: {id, t_s, kind, sysid, text}; kinds: failsafe, crash,
                          leader_lost, leader_back, link_lost, link_back, command, command_failed

Ghost (desired slot) of a vehicle, from its agent's formation errors ``e = y - y_d``
(:mod:`heliform_core.smc`) and the positions/yaws the GCS receives: a leader's path error is a position
error, ghost = p - (x1, y1, z1); an l-alpha follower's ghost is its own position moved by
``slot(y_d) - slot(y)`` with ``slot(l, alpha, z) = p_leader + Rz(psi_leader) (l cos alpha, l sin alpha, z)``;
an l-l follower likewise with :func:`heliform_core.mesh.ll_slot_position`. (Control-point offsets cancel in
the difference to first order.)
"""

from __future__ import annotations

import hmac
import math
import secrets
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from heliform_core.mesh import ll_slot_position
from mission.model import UnknownFormation

from .agents import AgentStatusTable
from .link import FleetView
from .status import MODE_NAMES, snapshot

SCHEMA = 1
TOKEN_HEADER = "X-Heliform-Token"
ACTIONS = ("formation", "hold", "land")
TRAIL_PERIOD_S = 0.2
"""Keep one trail point per this many seconds [s]."""
TRAIL_POINTS = 150
"""Trail length (points): 30 s at :data:`TRAIL_PERIOD_S`."""
ERROR_POINTS = 120
"""Error-history length per vehicle (agent status samples, ~2 Hz: a minute)."""
MAX_EVENTS = 100
LINK_LOST_S = 3.0
"""Heartbeat age beyond which a vehicle's link counts as lost [s]."""
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]", "::1")


class CommandError(ValueError):
    """A command request from the page that is not a valid command (HTTP 400)."""


@dataclass(frozen=True)
class WebCommand:
    """One command from the page: ``formation`` (with ``formation`` name), ``hold`` or ``land``."""

    action: str
    formation: str | None = None


def parse_command(doc: Any, formations: Sequence[str] = ()) -> WebCommand:
    """The command in a request body (``{"action": "formation", "formation": "echelon"}``).

    Unknown keys are rejected; a formation name must be one of ``formations`` when that is not empty.
    """
    if not isinstance(doc, dict):
        raise CommandError("the body must be a JSON object")
    unknown = set(doc) - {"action", "formation"}
    if unknown:
        raise CommandError(f"unknown key(s): {', '.join(sorted(map(str, unknown)))}")
    action = doc.get("action")
    if action not in ACTIONS:
        raise CommandError(f"action must be one of {', '.join(ACTIONS)}, not {action!r}")
    name = doc.get("formation")
    if action == "formation":
        if not isinstance(name, str) or not name:
            raise CommandError("a formation command needs a formation name")
        if formations and name not in formations:
            raise CommandError(str(UnknownFormation(name, formations)))
        return WebCommand(action, name)
    if name is not None:
        raise CommandError(f"{action} takes no formation")
    return WebCommand(action)


def new_token() -> str:
    """A fresh command token (32 random bytes, URL-safe)."""
    return secrets.token_urlsafe(32)


def token_ok(expected: str, presented: str | None) -> bool:
    """Whether ``presented`` is the command token (constant-time comparison; empty never matches)."""
    if not expected or not presented:
        return False
    return hmac.compare_digest(expected.encode(), presented.encode())


def host_allowed(host_header: str | None, bound_host: str) -> bool:
    """Whether a request's Host header fits a server bound to ``bound_host``.

    A loopback-bound server answers only to loopback names, so a web page from elsewhere cannot reach it by
    DNS rebinding (a name of its own pointed at 127.0.0.1); a server bound to another address accepts any.
    """
    if bound_host not in LOOPBACK_NAMES:
        return True
    if not host_header:
        return False
    host = host_header.rsplit(":", 1)[0] if not host_header.endswith("]") else host_header
    return host in LOOPBACK_NAMES


def link_quality(heartbeat_age_s: float | None, loss_percent: float) -> str:
    """``none`` (never heard), ``lost`` (no heartbeat for :data:`LINK_LOST_S`), ``degraded`` (age > 1.5 s
    or loss >= 5 %) or ``ok``."""
    if heartbeat_age_s is None or not math.isfinite(heartbeat_age_s):
        return "none"
    if heartbeat_age_s > LINK_LOST_S:
        return "lost"
    if heartbeat_age_s > 1.5 or loss_percent >= 5.0:
        return "degraded"
    return "ok"


def _rz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def ghost_position(
    role: str | None,
    leaders: Sequence[int],
    errors: Mapping[str, float] | None,
    own: Sequence[float],
    positions: Mapping[int, Sequence[float]],
    yaws: Mapping[int, float],
) -> tuple[float, float, float] | None:
    """The desired slot [m; local NED] of a vehicle at ``own``, or None when it cannot be told.

    ``errors`` are the agent's outputs in order (``e = y - y_d``; see the module docstring);
    ``positions``/``yaws`` of the leaders come from MAVLink.
    """
    if not errors or role is None:
        return None
    e = list(errors.values())
    if len(e) != 4 or not all(math.isfinite(v) for v in e):
        return None
    p = np.asarray(own, dtype=float)
    try:
        if role == "leader":
            g = p - np.array(e[:3])
        elif role == "l-alpha":
            (j,) = leaders
            pj, psij = np.asarray(positions[j], dtype=float), yaws[j]
            r = _rz(psij).T @ (p - pj)
            l_now, a_now, z_now = math.hypot(r[0], r[1]), math.atan2(r[1], r[0]), float(r[2])

            def slot(ll: float, al: float, zz: float) -> np.ndarray:
                return pj + _rz(psij) @ np.array([ll * math.cos(al), ll * math.sin(al), zz])

            g = p + slot(l_now - e[0], a_now - e[1], z_now - e[2]) - slot(l_now, a_now, z_now)
        elif role == "l-l":
            a, b = leaders
            pa, pb = np.asarray(positions[a], dtype=float), np.asarray(positions[b], dtype=float)
            l1, l2 = float(np.linalg.norm(p - pa)), float(np.linalg.norm(p - pb))
            n3 = np.cross(pb - pa, p - pa)
            nr = np.cross(pb - pa, [0.0, 0.0, 1.0])
            beta = math.acos(max(-1.0, min(1.0, float(nr @ n3) / (np.linalg.norm(nr) * np.linalg.norm(n3)))))
            g = (
                p
                + ll_slot_position(pa, pb, l1 - e[0], l2 - e[1], beta - e[2])
                - ll_slot_position(pa, pb, l1, l2, beta)
            )
        else:
            return None
    except (KeyError, ValueError, ZeroDivisionError):
        return None
    if not np.all(np.isfinite(g)):
        return None
    return (round(float(g[0]), 3), round(float(g[1]), 3), round(float(g[2]), 3))


@dataclass(frozen=True)
class Event:
    id: int
    t_s: float
    kind: str
    sysid: int | None
    text: str


@dataclass
class WebModel:
    """What the page shows beyond the GCS tables: yaw, trails, error history and the event log."""

    yaw_rad: dict[int, float] = field(default_factory=dict)
    trails: dict[int, deque[tuple[float, float, float]]] = field(default_factory=dict)
    errors: dict[int, deque[tuple[float, dict[str, float]]]] = field(default_factory=dict)
    events: deque[Event] = field(default_factory=lambda: deque(maxlen=MAX_EVENTS))
    _trail_at: dict[int, float] = field(default_factory=dict)
    _error_at: dict[int, float] = field(default_factory=dict)
    _mode: dict[int, int | None] = field(default_factory=dict)
    _crashes: dict[int, int] = field(default_factory=dict)
    _lost: dict[int, tuple[int, ...]] = field(default_factory=dict)
    _link_lost: dict[int, bool] = field(default_factory=dict)
    _next_id: int = 1

    def on_attitude(self, sysid: int, yaw_rad: float) -> None:
        if math.isfinite(yaw_rad):
            self.yaw_rad[sysid] = float(yaw_rad)

    def add_event(self, now_s: float, kind: str, text: str, sysid: int | None = None) -> Event:
        ev = Event(self._next_id, round(now_s, 3), kind, sysid, text)
        self._next_id += 1
        self.events.append(ev)
        return ev

    def update(self, view: FleetView, agents: AgentStatusTable | None, now_s: float) -> list[Event]:
        """Sample trails and error history, and log what changed since the last update."""
        new: list[Event] = []
        for sysid, v in view.vehicles.items():
            if v.position_ned_m is not None and now_s - self._trail_at.get(sysid, -1e9) >= TRAIL_PERIOD_S:
                self._trail_at[sysid] = now_s
                self.trails.setdefault(sysid, deque(maxlen=TRAIL_POINTS)).append(v.position_ned_m)
            was = self._mode.get(sysid)
            if v.mode != was and v.mode == 3:
                new.append(self.add_event(now_s, "failsafe", f"vehicle {sysid}: FAILSAFE_HOLD", sysid))
            elif was == 3 and v.mode is not None and v.mode != 3:
                name = MODE_NAMES.get(v.mode, str(v.mode))
                new.append(
                    self.add_event(now_s, "failsafe", f"vehicle {sysid}: left failsafe ({name})", sysid)
                )
            self._mode[sysid] = v.mode
            crashes = len(view.crash_watch.crashes.get(sysid, ()))
            if crashes > self._crashes.get(sysid, 0):
                new.append(self.add_event(now_s, "crash", f"vehicle {sysid}: crashed", sysid))
            self._crashes[sysid] = crashes
            lost = v.last_heartbeat_s >= 0 and v.heartbeat_age_s(now_s) > LINK_LOST_S
            if lost != self._link_lost.get(sysid, False):
                kind, what = ("link_lost", "no heartbeat") if lost else ("link_back", "heartbeat back")
                new.append(self.add_event(now_s, kind, f"vehicle {sysid}: {what}", sysid))
            self._link_lost[sysid] = lost
        for sysid, st in (agents.agents if agents is not None else {}).items():
            errs = st.errors
            if errs and st.received_s != self._error_at.get(sysid):
                self._error_at[sysid] = st.received_s
                self.errors.setdefault(sysid, deque(maxlen=ERROR_POINTS)).append((st.received_s, errs))
            lost_now = tuple(int(x) for x in st.doc.get("lost_leaders") or ())
            before = self._lost.get(sysid, ())
            for j in lost_now:
                if j not in before:
                    new.append(self.add_event(now_s, "leader_lost", f"agent {sysid}: lost leader {j}", sysid))
            for j in before:
                if j not in lost_now:
                    new.append(self.add_event(now_s, "leader_back", f"agent {sysid}: leader {j} back", sysid))
            self._lost[sysid] = lost_now
        return new


def build_frame(
    view: FleetView,
    agents: AgentStatusTable | None,
    model: WebModel,
    now_s: float,
    *,
    seq: int,
    fleet: str,
    gcs_port: int,
    formations: Sequence[str] = (),
    commands: bool = True,
    datagrams: int = 0,
    bad_frames: int = 0,
    max_events: int = 30,
) -> dict[str, Any]:
    """The frame pushed to the page (see the module docstring); JSON-serialisable, NaN-free."""
    snap = snapshot(
        view,
        agents,
        now_s,
        port=gcs_port,
        fleet=fleet,
        listened_s=0.0,
        datagrams=datagrams,
        bad_frames=bad_frames,
    )
    positions = {s: v.position_ned_m for s, v in view.vehicles.items() if v.position_ned_m is not None}
    rows = []
    for r in snap["vehicles"]:
        s = r["sysid"]
        st = agents.agents.get(s) if agents is not None else None
        ghost = None
        if st is not None and s in positions:
            ghost = ghost_position(
                r["role"],
                [int(x) for x in r["leaders"] or ()],
                r["errors"],
                positions[s],
                positions,
                model.yaw_rad,
            )
        errs = r["errors"]
        rows.append(
            {
                **r,
                "errors": {k: (round(v, 4) if math.isfinite(v) else None) for k, v in errs.items()}
                if errs
                else errs,
                "yaw_rad": round(model.yaw_rad[s], 4) if s in model.yaw_rad else None,
                "link": link_quality(r["heartbeat_age_s"], r["loss_percent"]),
                "lost_leaders": st.doc.get("lost_leaders") if st else None,
                "ghost_ned_m": list(ghost) if ghost else None,
                "trail_ned_m": [[round(c, 2) for c in p] for p in model.trails.get(s, ())],
                "error_history": [
                    [round(t, 2), {k: round(v, 4) for k, v in e.items() if math.isfinite(v)}]
                    for t, e in model.errors.get(s, ())
                ],
            }
        )
    events = list(model.events)[-max_events:]
    return {
        "schema": SCHEMA,
        "seq": seq,
        "t_s": round(now_s, 3),
        "fleet": fleet,
        "gcs_port": gcs_port,
        "zenoh": agents is not None,
        "formations": list(formations),
        "commands": commands,
        "vehicles": rows,
        "events": [
            {"id": e.id, "t_s": e.t_s, "kind": e.kind, "sysid": e.sysid, "text": e.text} for e in events
        ],
    }
