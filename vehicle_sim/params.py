"""Vehicle parameters and the MAVLink parameter protocol (pure: message in -> messages out).

Parameters (PARAM_VALUE param_id, type, unit, range; RO = read-only):

================  ======  =====================================================================
name              type    meaning
================  ======  =====================================================================
HF_SYSID          INT32   MAVLink system id (RO)
HF_SP_TIMEOUT     REAL32  setpoint-stream timeout before FAILSAFE_HOLD [s], 0.05..10
HF_ODOM_HZ        REAL32  ODOMETRY rate on the onboard link [Hz, simulated time], 1..physics rate
HF_FS_ACTION      INT32   failsafe action: 0 hold position, 1 land
HF_TKO_ALT        REAL32  default takeoff altitude above home [m], 0.5..500
HF_TKO_SPEED      REAL32  built-in climb speed [m/s], 0.1..5
HF_LAND_SPEED     REAL32  built-in descent speed [m/s], 0.1..3
HF_MASS_SCALE     REAL32  plant mass scale of this simulation (RO; sim truth, not for controllers)
HF_SIM_SPEED      REAL32  simulated seconds per wall second (RO)
HF_PHYS_HZ        INT32   physics step rate [Hz] (RO)
HF_MIS_ID         INT32   id of the stored mission: CRC-32 of its items, masked to 31 bits (RO)
HF_WIND_T0        REAL32  simulated time [s] that the wind knots' t = 0 corresponds to (a fleet runner
                          sets it to the mission start so the wind follows mission time)
================  ======  =====================================================================

Integer parameters are encoded *bytewise* (the int32's little-endian bytes reinterpreted as the float
field), as MAVSDK and QGroundControl expect from non-ArduPilot autopilots (AUTOPILOT_VERSION advertises
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE). Caveat: Python floats cannot carry a float32 signalling
NaN, so int32 values whose bytes form one (0x7F800001..0x7FBFFFFF and 0xFF800001..0xFFBFFFFF) do not
survive pymavlink; every integer parameter here stays far from those ranges.

PARAM_SET behaviour (PX4-like): unknown name -> no change, no PARAM_VALUE, a STATUSTEXT (WARNING);
read-only, type mismatch, non-finite or out-of-range -> no change, PARAM_VALUE with the current value and
a STATUSTEXT; accepted -> PARAM_VALUE with the new value to every link.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
INT32 = mavlink2.MAV_PARAM_TYPE_INT32


def encode_int32_bytewise(value: int) -> float:
    """The float whose IEEE-754 single bytes equal those of the int32 ``value``."""
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


def decode_int32_bytewise(param_value: float) -> int:
    """The int32 whose bytes the float32 ``param_value`` carries."""
    return int(struct.unpack("<i", struct.pack("<f", param_value))[0])


def to_float32(value: float) -> float:
    """``value`` rounded to the nearest float32 (what the wire carries)."""
    return float(struct.unpack("<f", struct.pack("<f", value))[0])


def encode_value(param_type: int, value: float) -> float:
    """The PARAM_VALUE/PARAM_SET float field for a typed value."""
    return encode_int32_bytewise(int(value)) if param_type == INT32 else to_float32(float(value))


def decode_value(param_type: int, param_value: float) -> float | int:
    """The typed value a PARAM_VALUE/PARAM_SET float field carries."""
    return decode_int32_bytewise(param_value) if param_type == INT32 else float(param_value)


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), MAV_PARAM_TYPE, default, inclusive range, read-only flag."""

    name: str
    param_type: int
    default: float
    minimum: float
    maximum: float
    read_only: bool = False

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= 16):
            raise ValueError(f"param name {self.name!r} must be 1..16 characters")
        if self.param_type not in (REAL32, INT32):
            raise ValueError(f"param {self.name}: only REAL32 and INT32 are supported")


@dataclass(frozen=True)
class Reply:
    """A message the parameter server wants sent: to the requester only, or to every link."""

    msg: mavlink2.MAVLink_message
    broadcast: bool = False


def _statustext(text: str, severity: int = mavlink2.MAV_SEVERITY_WARNING) -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_statustext_message(severity, text[:50].encode("ascii", "replace"))


def _param_id(msg: mavlink2.MAVLink_message) -> str:
    raw = msg.param_id
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]


class ParamServer:
    """Holds typed parameter values and answers PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET.

    ``on_change(name, value)`` is called after an accepted PARAM_SET.
    """

    def __init__(
        self,
        specs: Iterable[ParamSpec],
        values: dict[str, float] | None = None,
        on_change: Callable[[str, float | int], None] | None = None,
    ) -> None:
        self.specs = tuple(specs)
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        if len(self._index) != len(self.specs):
            raise ValueError("duplicate parameter names")
        self._values: dict[str, float | int] = {}
        for s in self.specs:
            self._values[s.name] = self._typed(s, s.default)
        for name, v in (values or {}).items():
            self.set_local(name, v)
        self.on_change = on_change

    @staticmethod
    def _typed(spec: ParamSpec, value: float) -> float | int:
        return int(value) if spec.param_type == INT32 else to_float32(float(value))

    def __getitem__(self, name: str) -> float | int:
        return self._values[name]

    def set_local(self, name: str, value: float) -> None:
        """Set a value from inside the vehicle (read-only parameters included); no range check."""
        self._values[name] = self._typed(self.specs[self._index[name]], value)

    def param_value(self, name: str) -> mavlink2.MAVLink_message:
        """PARAM_VALUE for ``name``."""
        i = self._index[name]
        s = self.specs[i]
        return mavlink2.MAVLink_param_value_message(
            name.encode("ascii"),
            encode_value(s.param_type, self._values[name]),
            s.param_type,
            len(self.specs),
            i,
        )

    def handle(self, msg: mavlink2.MAVLink_message) -> list[Reply]:
        """Answer one parameter-protocol message (others are ignored: empty list)."""
        t = msg.get_type()
        if t == "PARAM_REQUEST_LIST":
            return [Reply(self.param_value(s.name)) for s in self.specs]
        if t == "PARAM_REQUEST_READ":
            if msg.param_index >= 0:
                if msg.param_index >= len(self.specs):
                    return []
                return [Reply(self.param_value(self.specs[msg.param_index].name))]
            name = _param_id(msg)
            return [Reply(self.param_value(name))] if name in self._index else []
        if t == "PARAM_SET":
            return self._set(msg)
        return []

    def _set(self, msg: mavlink2.MAVLink_message) -> list[Reply]:
        name = _param_id(msg)
        if name not in self._index:
            return [Reply(_statustext(f"param set: unknown parameter {name}"))]
        spec = self.specs[self._index[name]]
        refuse = None
        if spec.read_only:
            refuse = f"param {name} is read-only"
        elif msg.param_type != spec.param_type:
            refuse = f"param {name}: wrong type {msg.param_type}"
        else:
            value = decode_value(spec.param_type, msg.param_value)
            if not math.isfinite(value):
                refuse = f"param {name}: value not finite"
            elif not (spec.minimum <= value <= spec.maximum):
                refuse = f"param {name}: {value:g} outside {spec.minimum:g}..{spec.maximum:g}"
        if refuse is not None:
            return [Reply(self.param_value(name)), Reply(_statustext(refuse))]
        self._values[name] = self._typed(spec, value)
        if self.on_change is not None:
            self.on_change(name, self._values[name])
        return [Reply(self.param_value(name), broadcast=True)]


def vehicle_param_specs(physics_hz: float) -> tuple[ParamSpec, ...]:
    """The parameter table of a heliform vehicle (see the module docstring)."""
    return (
        ParamSpec("HF_SYSID", INT32, 1, 1, 254, read_only=True),
        ParamSpec("HF_SP_TIMEOUT", REAL32, 0.5, 0.05, 10.0),
        ParamSpec("HF_ODOM_HZ", REAL32, 100.0, 1.0, physics_hz),
        ParamSpec("HF_FS_ACTION", INT32, 0, 0, 1),
        ParamSpec("HF_TKO_ALT", REAL32, 5.0, 0.5, 500.0),
        ParamSpec("HF_TKO_SPEED", REAL32, 1.0, 0.1, 5.0),
        ParamSpec("HF_LAND_SPEED", REAL32, 0.5, 0.1, 3.0),
        ParamSpec("HF_MASS_SCALE", REAL32, 1.0, 0.0, math.inf, read_only=True),
        ParamSpec("HF_SIM_SPEED", REAL32, 1.0, 0.0, math.inf, read_only=True),
        ParamSpec("HF_PHYS_HZ", INT32, int(physics_hz), 0, 1_000_000, read_only=True),
        ParamSpec("HF_MIS_ID", INT32, 0, 0, 2**31 - 1, read_only=True),
        ParamSpec("HF_WIND_T0", REAL32, 0.0, -1e6, 1e6),
    )
