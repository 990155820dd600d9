"""The own-state prediction's integration in compiled code (pure): one call per held command.

:func:`agent.predict.replayed_state` moves the agent's state over the loop's delay with the commands the
vehicle applied meanwhile, a few RK4 steps per control tick. Called one step at a time from Python, each
step is a dispatch and a boxed result array (whose boxing unpickles its dtype through a Python call);
:func:`rk4_span` takes every step of one command's span in a single call. Same steps, same order, same
kernel: the results are identical to the step-by-step loop (``tests/test_agent_predict.py``).
"""

from __future__ import annotations

import numpy as np

from .jit import njit
from .model import rk4_step


@njit
def rk4_span(
    x: np.ndarray,
    u: np.ndarray,
    t: float,
    t_next: float,
    max_step_s: float,
    P: np.ndarray,
    wind: np.ndarray,
    out: np.ndarray,
) -> None:
    """``x`` (12,) at time ``t`` [s] moved to ``t_next`` with input ``u`` held, in RK4 steps of at most
    ``max_step_s``, into ``out`` (which may be ``x``): ``h = min(max_step_s, t_next - t)`` while
    ``t < t_next - 1e-9``, as the Python loop it replaces."""
    y = np.copy(x)
    while t < t_next - 1e-9:
        h = min(max_step_s, t_next - t)
        y = rk4_step(y, u, h, P, wind)
        t += h
    out[:] = y
