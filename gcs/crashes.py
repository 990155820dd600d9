"""Which of a fleet's vehicles crashed in flight, from what they tell the ground station (pure).

A heliform vehicle that crashes (attitude past 80°, or the ground hit hard) resets itself to the ground,
disarmed, and says so twice over MAVLink: a STATUSTEXT of severity CRITICAL, ``Crash: ...``, and from then
on HEARTBEATs in STANDBY, disarmed (``vehicle_sim.flight``). On a lossy link the one STATUSTEXT may be lost,
so an armed vehicle whose heartbeat turns to STANDBY counts too: in flight that is a crash and nothing else
(a landing ends disarmed in LANDED; a disarm by command is refused in the air). The two signals of one
crash arrive within a heartbeat period of each other: within :data:`SAME_CRASH_S` they are one crash.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

#: Signals of one vehicle this close in mission time [s] are one crash (heartbeats come at 1 Hz).
SAME_CRASH_S = 2.5
#: HEARTBEAT custom_mode of STANDBY (vehicle_sim.modes.Mode.STANDBY).
MODE_STANDBY = 0
AUTOPILOT_COMPONENT = 1


@dataclass
class CrashWatch:
    """Fed the GCS link's messages with the mission time; keeps each member vehicle's crash times."""

    members: frozenset[int] | None = None
    """The vehicles watched (None: every vehicle heard)."""
    crashes: dict[int, list[float]] = field(default_factory=dict)
    """Per sysid, the mission times [s] of its crashes, in order."""
    _armed: dict[int, bool] = field(default_factory=dict)

    def on_message(self, msg: Any, mission_s: float) -> int | None:
        """Take one message heard at mission time ``mission_s`` (any steady clock [s]); the sysid if it
        tells a new crash."""
        sysid = msg.get_srcSystem()
        if msg.get_srcComponent() != AUTOPILOT_COMPONENT:
            return None
        if self.members is not None and sysid not in self.members:
            return None
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("utf-8", "replace")
            if msg.severity <= mavlink2.MAV_SEVERITY_CRITICAL and text.startswith("Crash"):
                return self._note(sysid, mission_s)
        elif kind == "HEARTBEAT":
            armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            was = self._armed.get(sysid, False)
            self._armed[sysid] = armed
            if was and not armed and msg.custom_mode == MODE_STANDBY:
                return self._note(sysid, mission_s)
        return None

    def _note(self, sysid: int, mission_s: float) -> int | None:
        times = self.crashes.setdefault(sysid, [])
        if times and mission_s - times[-1] < SAME_CRASH_S:
            return None
        times.append(mission_s)
        return sysid
