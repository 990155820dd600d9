"""Fleet status as data (the JSON snapshot of ``heliform gcs status --json``) and as a text table (pure).

Snapshot keys (``schema`` = 1)::

    schema            1
    port              the UDP port listened on
    fleet             the Zenoh fleet name
    listened_s        seconds listened before the snapshot
    datagrams         datagrams received
    bad_frames        datagrams / frames that were not valid MAVLink
    zenoh             true when agents' status came over Zenoh (else role/errors are null: unknown)
    vehicles          list, by sysid, of:
      sysid             MAVLink system id
      mode, mode_name   HEARTBEAT custom_mode and its name (vehicle_sim.modes.Mode; "?" if unknown)
      armed             bool
      position_ned_m    [x, y, z] local NED [m] (z down) or null
      heartbeat_age_s   seconds since the last HEARTBEAT (null: none yet)
      received, lost    frames received / missing from the sequence numbers
      loss_percent      100 * lost / (received + lost)
      uid               AUTOPILOT_VERSION uid as "0x..." hex (null: not answered yet)
      uids              every uid seen for this sysid
      addresses         every source address ("host:port") seen for this sysid
      duplicate_sysid   true when two vehicles claim this sysid; duplicate_reason says why
      role              agent's formation role ("leader", "l-alpha", "l-l") or null (unknown)
      formation         agent's current formation name or null
      leaders           agent's leaders or null
      errors            {output name: error} (m or rad, see gcs.agents) or null
      agent_status      the agent's status text or null
      agent_age_s       seconds since the agent's last status or null
      late_pct          the agent's control ticks that missed their deadline over its last ~5 s [%], or null
      wind_mps          the wind the agent's law flies in, its estimate [m/s; NED], or null (off, unknown)
      sim_speed         the vehicle's HF_SIM_SPEED (simulated s per wall s: heliform's vehicle_sim and the
                        fleet's --speed), or null (not answered yet, or an autopilot without it)
      crashes           crashes heard since listening began (gcs.crashes: a CRITICAL "Crash:" STATUSTEXT,
                        or armed -> STANDBY)
      last_crash_age_s  seconds since the newest of them, or null
"""

from __future__ import annotations

import logging
import math
import shutil
from collections.abc import Callable, Mapping
from typing import Any, TextIO

from .agents import AgentStatusTable
from .link import FleetView

MODE_NAMES = {
    0: "STANDBY",
    1: "HOLD",
    2: "OFFBOARD_FORMATION",
    3: "FAILSAFE_HOLD",
    4: "LANDED",
    5: "TAKEOFF",
    6: "LAND",
}
"""HEARTBEAT custom_mode names (vehicle_sim.modes.Mode; 1 is ARMED_IDLE, shown as HOLD)."""
#: An agent late on this share of its ticks [%] or more is flagged in the table (a quiet machine: under 0.5).
LATE_SHOWN_PCT = 5.0
#: A wind estimate this strong [m/s] or more is shown in the table (still air reads a few cm/s).
WIND_SHOWN_MPS = 0.5


def _finite(v: float) -> float | None:
    return round(v, 3) if math.isfinite(v) else None


def _num(v: Any) -> float | None:
    """A finite number from an agent's status document, else None (it is another process's JSON)."""
    return _finite(float(v)) if isinstance(v, int | float) and not isinstance(v, bool) else None


def _vec3(v: Any) -> list[float] | None:
    """Three finite numbers from an agent's status document, else None."""
    if not isinstance(v, list) or len(v) != 3:
        return None
    out = [_num(c) for c in v]
    return None if any(c is None for c in out) else out  # type: ignore[return-value]


def snapshot(
    view: FleetView,
    agents: AgentStatusTable | None,
    now_s: float,
    *,
    port: int,
    fleet: str,
    listened_s: float,
    datagrams: int,
    bad_frames: int,
    speeds: Mapping[int, float | None] | None = None,
) -> dict[str, Any]:
    """The snapshot (module doc); ``speeds``: each vehicle's ``HF_SIM_SPEED`` as far as read."""
    rows = []
    for sysid in sorted(view.vehicles):
        v = view.vehicles[sysid]
        crashes = view.crash_watch.crashes.get(sysid, [])
        st = agents.agents.get(sysid) if agents is not None else None
        reason = v.duplicate_reason(now_s)
        rows.append(
            {
                "sysid": sysid,
                "mode": v.mode,
                "mode_name": MODE_NAMES.get(v.mode, "?") if v.mode is not None else "?",
                "armed": v.armed,
                "position_ned_m": [round(c, 3) for c in v.position_ned_m] if v.position_ned_m else None,
                "heartbeat_age_s": _finite(v.heartbeat_age_s(now_s)),
                "received": v.received,
                "lost": v.lost,
                "loss_percent": round(100.0 * v.loss_fraction, 2),
                "uid": f"{v.uid:#x}" if v.uid is not None else None,
                "uids": [f"{u:#x}" for u in sorted(v.uids_seen)],
                "addresses": [f"{h}:{p}" for h, p in sorted(v.addresses_seen)],
                "duplicate_sysid": reason is not None,
                "duplicate_reason": reason,
                "role": st.role if st else None,
                "formation": st.doc.get("formation") if st else None,
                "leaders": st.doc.get("leaders") if st else None,
                "errors": st.errors if st else None,
                "agent_status": st.doc.get("status") if st else None,
                "agent_age_s": round(now_s - st.received_s, 3) if st else None,
                "late_pct": _num(st.doc.get("late_pct")) if st else None,
                "wind_mps": _vec3(st.doc.get("wind_mps")) if st else None,
                "sim_speed": speeds.get(sysid) if speeds is not None else None,
                "crashes": len(crashes),
                "last_crash_age_s": round(now_s - crashes[-1], 3) if crashes else None,
            }
        )
    return {
        "schema": 1,
        "port": port,
        "fleet": fleet,
        "listened_s": round(listened_s, 3),
        "datagrams": datagrams,
        "bad_frames": bad_frames,
        "zenoh": agents is not None,
        "vehicles": rows,
    }


def render_table(snap: dict[str, Any]) -> str:
    """The snapshot as a fixed-width text table (one line per vehicle)."""
    head = (
        f"{'sysid':>5} {'mode':<18} {'armed':<5} {'position NED [m]':<24} {'hb age':>7} {'loss':>6} "
        f"{'role':<8} {'formation':<10} errors"
    )
    lines = [
        f"port {snap['port']}  fleet {snap['fleet']}  datagrams {snap['datagrams']}  "
        f"bad frames {snap['bad_frames']}",
        head,
    ]
    for r in snap["vehicles"]:
        pos = r["position_ned_m"]
        pos_s = "-" if pos is None else f"{pos[0]:7.1f} {pos[1]:7.1f} {pos[2]:7.1f}"
        age = r["heartbeat_age_s"]
        age_s = "-" if age is None else f"{age:6.1f}s"
        unknown = "?" if not snap["zenoh"] else "-"
        errs = r["errors"]
        err_s = unknown if errs is None else " ".join(f"{k}={v:+.3f}" for k, v in errs.items())
        line = (
            f"{r['sysid']:>5} {r['mode_name']:<18} {'yes' if r['armed'] else 'no':<5} {pos_s:<24} "
            f"{age_s:>7} {r['loss_percent']:5.1f}% {r['role'] or unknown:<8} "
            f"{r['formation'] or unknown:<10} {err_s}"
        )
        if (late := r.get("late_pct")) is not None and late >= LATE_SHOWN_PCT:
            line += f"  LATE {late:.0f}% of ticks"
        if (speed := r.get("sim_speed")) is not None and speed != 1.0:
            line += f"  speed {speed:g}"
        if (wind := r.get("wind_mps")) is not None and math.hypot(*wind) >= WIND_SHOWN_MPS:
            line += f"  wind {wind[0]:+.1f} {wind[1]:+.1f} {wind[2]:+.1f} m/s"
        if r["crashes"]:
            times = "" if r["crashes"] == 1 else f" {r['crashes']} times"
            line += f"  CRASHED{times}, {r['last_crash_age_s']:.0f} s ago"
        if r["duplicate_sysid"]:
            line += f"  DUPLICATE SYSID: {r['duplicate_reason']}"
        lines.append(line)
    if not snap["vehicles"]:
        lines.append("  (no vehicle heard yet)")
    return "\n".join(lines)


class LiveTable:
    """A status table shown as it changes: on a terminal redrawn in place at every :meth:`show`; written
    to a pipe or file whole, once every ``every_s`` seconds (a log of tables, not of escape codes). A table
    taller than the terminal (``lines()``, its height now) cannot be redrawn in place (the cursor does not
    go above the screen's top): it is then printed whole at the interval, as into a pipe.

    Text written below the table by anyone else (a log record) would be overwritten by the next redraw:
    :meth:`interrupted` (also a :class:`logging.Filter`, see :meth:`watching`) makes the next table start
    below it instead.
    """

    def __init__(
        self,
        out: TextIO,
        tty: bool,
        every_s: float,
        lines: Callable[[], int] = lambda: shutil.get_terminal_size().lines,
    ) -> None:
        self.out = out
        self.tty = tty
        self.every_s = every_s
        self.lines = lines
        self._height = 0
        self._next_s = -float("inf")

    def show(self, text: str, now_s: float) -> None:
        """Show ``text`` (lines, no trailing newline) at ``now_s`` [s, any monotonic clock]."""
        height = text.count("\n") + 1
        if self.tty and height < self.lines():
            up = f"\x1b[{self._height}F\x1b[J" if self._height else ""
            self.out.write(up + text + "\n")
            self._height = height
        elif now_s >= self._next_s:
            self._height = 0
            self._next_s = now_s + self.every_s
            self.out.write(text + "\n\n")
        self.out.flush()

    def interrupted(self) -> None:
        self._height = 0

    def filter(self, record: logging.LogRecord) -> bool:
        """As a handler's filter: every record passes, and the next table is drawn below it."""
        self.interrupted()
        return True

    def watching(self, logger: logging.Logger) -> list[logging.Handler]:
        """Add :meth:`filter` to ``logger``'s handlers; returns them (remove it with ``h.removeFilter``)."""
        handlers = list(logger.handlers)
        for h in handlers:
            h.addFilter(self.filter)
        return handlers
