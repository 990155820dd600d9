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
"""

from __future__ import annotations

import numpy as np

from . import law
from .io import lalpha_io, ll_io, tracker_io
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
) -> int:
    """:func:`~heliform_core.io.lalpha_io` then :func:`~heliform_core.law.law_tail` into ``out``."""
    y, yd, f, b = lalpha_io(x, leader, P, wind)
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
