"""A whole control instant's arithmetic in one compiled call: input-output description, then the law.

:func:`heliform_core.law.law_tail` folded the law, saturation and the neighbour record into one call;
here the scheme's input-output description (:mod:`heliform_core.io`) joins it. Called from Python, the
description alone returns four boxed arrays (each boxing unpickles its dtype through a Python call) and
is one more dispatch; on an agent whose every 10 ms wake-up finds the caches cold, that costs more than
the arithmetic. Same kernels composed in the same order: the results are identical to calling them one
after the other (``tests/test_core_law.py``).

``out`` holds :func:`~heliform_core.law.law_tail`'s layout (:data:`~heliform_core.law.OUT_SIZE`
floats) followed by the outputs ``y`` (:data:`Y`), so it needs :data:`OUT_SIZE` floats. A singular
geometry raises ``ValueError`` as the description does.

The followers' steps that take the leaders' records (:func:`lalpha_record_step`, :func:`ll_record_step`)
also extrapolate them to the control instant (:func:`extrapolated`, which
:func:`heliform_core.neighbour.extrapolate_state` calls too): plain float arithmetic costs more in Python
on cold caches than a compiled call does.
"""

from __future__ import annotations

import math

import numpy as np

from . import law
from .io import lalpha_io, lalpha_leader, ll_io, tracker_io
from .jit import njit
from .law import law_tail

#: ``out[Y]``: the outputs y of the instant (after law_tail's :data:`heliform_core.law.OUT_SIZE` floats).
Y = slice(law.OUT_SIZE, law.OUT_SIZE + 4)
OUT_SIZE = law.OUT_SIZE + 4


@njit
def tracker_step(
    x: np.ndarray,
    ref: np.ndarray,
    gains: np.ndarray,
    angle_mask: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    P: np.ndarray,
    wind: np.ndarray,
    out: np.ndarray,
) -> int:
    """:func:`~heliform_core.io.tracker_io` then :func:`~heliform_core.law.law_tail` into ``out``."""
    y, yd, f, b = tracker_io(x, P, wind)
    out[law.OUT_SIZE : law.OUT_SIZE + 4] = y
    return law_tail(y, yd, f, b, ref, gains, angle_mask, lo, hi, x, P, wind, out)


@njit
def lalpha_step(
    x: np.ndarray,
    leader: np.ndarray,
    ref: np.ndarray,
    gains: np.ndarray,
    angle_mask: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    P: np.ndarray,
    wind: np.ndarray,
    out: np.ndarray,
    frame: int,
) -> int:
    """:func:`~heliform_core.io.lalpha_io` with outputs in ``frame`` (:data:`heliform_core.io.LALPHA_BODY`
    or ``LALPHA_HEADING``) then :func:`~heliform_core.law.law_tail` into ``out``."""
    y, yd, f, b = lalpha_io(x, lalpha_leader(leader, frame), P, wind)
    out[law.OUT_SIZE : law.OUT_SIZE + 4] = y
    return law_tail(y, yd, f, b, ref, gains, angle_mask, lo, hi, x, P, wind, out)


@njit
def ll_step(
    x: np.ndarray,
    leader1: np.ndarray,
    leader2: np.ndarray,
    ref: np.ndarray,
    gains: np.ndarray,
    angle_mask: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    P: np.ndarray,
    wind: np.ndarray,
    out: np.ndarray,
) -> int:
    """:func:`~heliform_core.io.ll_io` then :func:`~heliform_core.law.law_tail` into ``out``."""
    y, yd, f, b = ll_io(x, leader1, leader2, P, wind)
    out[law.OUT_SIZE : law.OUT_SIZE + 4] = y
    return law_tail(y, yd, f, b, ref, gains, angle_mask, lo, hi, x, P, wind, out)


@njit
def extrapolated(s: tuple[float, ...], tau: float) -> np.ndarray:
    """A record's 18 state values ``s`` moved ``tau`` [s] ahead (already clipped to [0, max]): positions
    and velocities with the held acceleration, body rates with the held angular acceleration, and the
    Euler angles driven by the body rates at mid-horizon (Eq. 2). The one implementation of
    :func:`heliform_core.neighbour.extrapolate_state`."""
    px, py, pz, vx, vy, vz, ax, ay, az, phi, theta, psi, wx, wy, wz, dwx, dwy, dwz = s
    out = np.empty(18)
    if tau == 0.0:
        for i in range(18):
            out[i] = s[i]
        return out
    h = 0.5 * tau * tau
    mx, my, mz = wx + 0.5 * dwx * tau, wy + 0.5 * dwy * tau, wz + 0.5 * dwz * tau
    cf, sf, ct, tt = math.cos(phi), math.sin(phi), math.cos(theta), math.tan(theta)
    out[0] = px + vx * tau + ax * h
    out[1] = py + vy * tau + ay * h
    out[2] = pz + vz * tau + az * h
    out[3] = vx + ax * tau
    out[4] = vy + ay * tau
    out[5] = vz + az * tau
    out[6] = ax
    out[7] = ay
    out[8] = az
    out[9] = phi + (mx + sf * tt * my + cf * tt * mz) * tau
    out[10] = theta + (cf * my - sf * mz) * tau
    out[11] = psi + (sf * my + cf * mz) / ct * tau
    out[12] = wx + dwx * tau
    out[13] = wy + dwy * tau
    out[14] = wz + dwz * tau
    out[15] = dwx
    out[16] = dwy
    out[17] = dwz
    return out


@njit
def lalpha_record_step(
    x: np.ndarray,
    leader: tuple[float, ...],
    tau: float,
    ref: np.ndarray,
    gains: np.ndarray,
    angle_mask: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    P: np.ndarray,
    wind: np.ndarray,
    out: np.ndarray,
    frame: int,
) -> int:
    """:func:`lalpha_step` on the leader's record values extrapolated by ``tau`` [s]."""
    return lalpha_step(x, extrapolated(leader, tau), ref, gains, angle_mask, lo, hi, P, wind, out, frame)


@njit
def ll_record_step(
    x: np.ndarray,
    leader1: tuple[float, ...],
    tau1: float,
    leader2: tuple[float, ...],
    tau2: float,
    ref: np.ndarray,
    gains: np.ndarray,
    angle_mask: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    P: np.ndarray,
    wind: np.ndarray,
    out: np.ndarray,
) -> int:
    """:func:`ll_step` on the leaders' record values extrapolated by ``tau1``, ``tau2`` [s]."""
    l1, l2 = extrapolated(leader1, tau1), extrapolated(leader2, tau2)
    return ll_step(x, l1, l2, ref, gains, angle_mask, lo, hi, P, wind, out)
