"""The one mission-item type: MISSION_ITEM_INT's fields, exactly what is on the wire.

The vehicle stores these, the mission protocol client (GCS and agent) moves them, and the formation
mission format (:mod:`mission.items`) encodes formations into them. ``x``/``y`` are integers as in
MISSION_ITEM_INT; the legacy float MISSION_ITEM is converted by frame (degrees·1e7 for global frames,
metres·1e4 for local ones, unscaled otherwise), as the MAVLink mission protocol specifies.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

MISSION_TYPE_MISSION = mavlink2.MAV_MISSION_TYPE_MISSION

_GLOBAL_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_GLOBAL,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        mavlink2.MAV_FRAME_GLOBAL_INT,
        mavlink2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        mavlink2.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
_LOCAL_FRAMES = frozenset(
    {
        mavlink2.MAV_FRAME_LOCAL_NED,
        mavlink2.MAV_FRAME_LOCAL_ENU,
        mavlink2.MAV_FRAME_LOCAL_OFFSET_NED,
        mavlink2.MAV_FRAME_BODY_NED,
        mavlink2.MAV_FRAME_BODY_OFFSET_NED,
        mavlink2.MAV_FRAME_BODY_FRD,
        mavlink2.MAV_FRAME_LOCAL_FRD,
        mavlink2.MAV_FRAME_LOCAL_FLU,
    }
)
_PACKED = struct.Struct("<HHBBBffffiifB")


#: Frames an item may name: the MAV_FRAME values in use (not RESERVED_13..19, not ENUM_END).
KNOWN_FRAMES = frozenset(
    v
    for v, e in mavlink2.enums["MAV_FRAME"].items()
    if "RESERVED" not in e.name and not e.name.endswith("ENUM_END")
)
_LAT_MAX_DEGE7 = 90 * 10**7
_LON_MAX_DEGE7 = 180 * 10**7


def item_problem(msg: Any) -> tuple[int, str] | None:
    """Why a vehicle refuses a received MISSION_ITEM_INT or MISSION_ITEM: (MAV_MISSION_RESULT, reason), or
    None. An unknown frame is MAV_MISSION_UNSUPPORTED_FRAME; in a global frame a latitude beyond ±90° is
    INVALID_PARAM5_X and a longitude beyond ±180° INVALID_PARAM6_Y; a legacy float x/y that does not fit
    MISSION_ITEM_INT's int32 once scaled (e.g. a local x beyond ±214 km) is refused the same way rather than
    clamped. (A non-finite legacy x/y becomes 0, as unused positions are sent NaN.)"""
    frame = int(msg.frame)
    if frame not in KNOWN_FRAMES:
        return mavlink2.MAV_MISSION_UNSUPPORTED_FRAME, f"item {msg.seq}: unknown frame {frame}"
    legacy = msg.get_type() == "MISSION_ITEM"
    for value, result, name in (
        (msg.x, mavlink2.MAV_MISSION_INVALID_PARAM5_X, "x"),
        (msg.y, mavlink2.MAV_MISSION_INVALID_PARAM6_Y, "y"),
    ):
        if legacy:
            if not math.isfinite(value):
                continue
            scaled = value * xy_scale(frame)
            if not -(2**31) <= round(scaled) <= 2**31 - 1:
                return (
                    result,
                    f"item {msg.seq}: {name} = {value:g} does not fit MISSION_ITEM_INT in frame {frame}",
                )
        else:
            scaled = value
        limit = _LAT_MAX_DEGE7 if name == "x" else _LON_MAX_DEGE7
        if frame in _GLOBAL_FRAMES and abs(scaled) > limit:
            what = "latitude" if name == "x" else "longitude"
            return result, f"item {msg.seq}: {what} {scaled / 1e7:g}° is beyond ±{limit // 10**7}°"
    return None


def xy_scale(frame: int) -> float:
    """MISSION_ITEM_INT x/y units per MISSION_ITEM unit in ``frame``."""
    return 1e7 if frame in _GLOBAL_FRAMES else 1e4 if frame in _LOCAL_FRAMES else 1.0


def float_xy_to_int(frame: int, v: float) -> int:
    """A legacy MISSION_ITEM x/y as MISSION_ITEM_INT's integer (non-finite → 0, clamped to int32)."""
    if not math.isfinite(v):
        return 0
    return max(-(2**31), min(2**31 - 1, round(v * xy_scale(frame))))


@dataclass(frozen=True)
class MissionItem:
    """One MISSION_ITEM_INT without its target ids (floats hold float32 values)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    mission_type: int = MISSION_TYPE_MISSION

    @classmethod
    def from_msg(cls, msg: Any) -> MissionItem:
        """From a MISSION_ITEM_INT, or a legacy MISSION_ITEM (x/y converted by frame)."""
        if msg.get_type() == "MISSION_ITEM":
            x, y = float_xy_to_int(msg.frame, msg.x), float_xy_to_int(msg.frame, msg.y)
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(
            msg.seq,
            msg.frame,
            msg.command,
            msg.current,
            msg.autocontinue,
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            x,
            y,
            msg.z,
            msg.mission_type,
        )

    def to_msg(self, target_system: int, target_component: int) -> mavlink2.MAVLink_message:
        """As MISSION_ITEM_INT addressed to ``target_system``/``target_component``."""
        return mavlink2.MAVLink_mission_item_int_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x,
            self.y,
            self.z,
            self.mission_type,
        )

    def to_float_msg(self, target_system: int, target_component: int) -> mavlink2.MAVLink_message:
        """As the legacy MISSION_ITEM (for a client that asked with MISSION_REQUEST)."""
        scale = xy_scale(self.frame)
        return mavlink2.MAVLink_mission_item_message(
            target_system,
            target_component,
            self.seq,
            self.frame,
            self.command,
            self.current,
            self.autocontinue,
            self.param1,
            self.param2,
            self.param3,
            self.param4,
            self.x / scale,
            self.y / scale,
            self.z,
            self.mission_type,
        )

    def packed(self) -> bytes:
        """Canonical bytes (NaNs unified): what mission CRCs and ids cover, and how items compare."""

        def f(v: float) -> float:
            return math.nan if math.isnan(v) else v

        return _PACKED.pack(
            self.seq & 0xFFFF,
            self.command & 0xFFFF,
            self.frame & 0xFF,
            self.current & 0xFF,
            self.autocontinue & 0xFF,
            f(self.param1),
            f(self.param2),
            f(self.param3),
            f(self.param4),
            self.x,
            self.y,
            f(self.z),
            self.mission_type & 0xFF,
        )
