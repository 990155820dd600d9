"""The tail of one control instant in a single compiled call: Eq. (74), saturation, the neighbour record.

An agent evaluates these every tick; as separate kernels (:func:`heliform_core.smc.smc_law`,
:func:`heliform_core.model.saturate`, :func:`heliform_core.model.kinematics`) plus a finiteness check
they are four dispatches and five boxed result arrays, which on a loaded machine cost far more than
their arithmetic. Same kernels, same formulas: the results are identical (``tests/test_core_law.py``).
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit
from .model import kinematics, saturate
from .smc import smc_law

#: ``out`` layout of :func:`law_tail`: u_cmd, e, u (4 each), then the 18-float record.
U_CMD, ERROR, U, RECORD = slice(0, 4), slice(4, 8), slice(8, 12), slice(12, 30)
OUT_SIZE = 30
NON_FINITE, OK, SATURATED = 0, 1, 2


@njit
def law_tail(
    y: np.ndarray,
    yd: np.ndarray,
    f: np.ndarray,
    b: np.ndarray,
    ref: np.ndarray,
    gains: np.ndarray,
    angle_mask: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    wind: np.ndarray,
    out: np.ndarray,
) -> int:
    """Eq. (74) for outputs (y, yd, f, b) and reference ``ref``, the input saturated to [lo, hi] and the
    neighbour-state record of state ``x`` under it, into ``out`` (see the slices above).

    Returns :data:`NON_FINITE` (only u_cmd and e written: the command must not be used), :data:`OK`
    or :data:`SATURATED` (u differs from u_cmd).
    """
    u_cmd, _s, e = smc_law(y, yd, f, b, ref, gains, angle_mask)
    out[0:4] = u_cmd
    out[4:8] = e
    for i in range(4):
        if not math.isfinite(u_cmd[i]):
            return NON_FINITE
    u = saturate(u_cmd, lo, hi)
    out[8:12] = u
    out[12:30] = kinematics(x, u, P, wind)
    for i in range(4):
        if u[i] != u_cmd[i]:
            return SATURATED
    return OK
