"""How mission numbers survive the MAVLink item encoding (float32 params, int32 x/y).

* **float32 params / z** carry a number ``v`` as ``float32(v)``; the decoder returns the *shortest decimal*
  that maps to that float32, parsed as a double. Every number written with at most 6 significant digits
  (``7.07107``, ``0.1``, ``33.3``) comes back bit-exact; most 7-digit ones do too. The loader rejects
  numbers that would not (rule ``float32 decimal``), naming a rounded value that would.
* **int32 x / y of waypoints** carry a local position in units of 1e-4 m (MAVLink's MISSION_ITEM_INT
  convention for local frames): the value must be a multiple of 0.1 mm and within +-214 km
  (rule ``0.1 mm grid``).
"""

from __future__ import annotations

import math

import numpy as np

INT32_MIN = -(2**31)
INT32_MAX = 2**31 - 1
E4 = 1e4


def to_f32(v: float) -> float:
    """The float32 nearest ``v`` (as a Python float); NaN stays NaN."""
    return float(np.float32(v))


def from_f32(f: float) -> float:
    """The shortest decimal that rounds to float32 ``f``, as a double (the decoder's rule)."""
    if not math.isfinite(f):
        return float(f)
    return float(str(np.float32(f)))


def survives_f32(v: float) -> bool:
    if not math.isfinite(v):
        return False
    with np.errstate(over="ignore"):
        return from_f32(to_f32(v)) == v


def suggest_f32(v: float) -> str:
    """A nearby value that survives (6 significant digits)."""
    return f"{v:.6g}"


def to_e4(v: float) -> int:
    return int(round(v * E4))


def from_e4(i: int) -> float:
    return i / E4


def survives_e4(v: float) -> bool:
    if not math.isfinite(v) or abs(v) * E4 > INT32_MAX:
        return False
    return from_e4(to_e4(v)) == v
