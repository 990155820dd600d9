"""Trim: the steady, unaccelerated flight state of a helicopter (used for initial conditions).

Three equations in three unknowns (roll, pitch, thrust), solved by Newton's method with a
central-difference Jacobian: every agent and vehicle process trims at start-up, and SciPy's solver
would cost each of them ~35 MiB of memory and ~0.3 s of CPU to import.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .model import derivatives
from .params import HelicopterParams


def trim(
    params: HelicopterParams,
    velocity_mps: tuple[float, float, float] = (0.0, 0.0, 0.0),
    yaw_rad: float = 0.0,
    wind_mps: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Attitude and inputs for straight flight at ``velocity_mps`` [m/s; {0}] with zero body rates.

    Returns ``(x, u)``: the state at the origin with that velocity and the input that holds it.
    """
    P = params.packed()
    wind = np.asarray(wind_mps, dtype=float)
    v = np.asarray(velocity_mps, dtype=float)

    def residual(z: np.ndarray) -> np.ndarray:
        phi, theta, thrust = z
        x = np.zeros(12)
        x[3:6] = v
        x[6:9] = (phi, theta, yaw_rad)
        u = np.array([thrust, 0.0, -thrust * params.l_r_m, -params.k_m_m * thrust / params.l_t_m])
        return np.asarray(derivatives(x, u, P, wind)[3:6])

    z0 = np.array([0.0, 0.0, params.mass_kg * params.g_mps2])
    phi, theta, thrust = _newton3(residual, z0)
    x = np.zeros(12)
    x[3:6] = v
    x[6:9] = (phi, theta, yaw_rad)
    u = np.array([thrust, 0.0, -thrust * params.l_r_m, -params.k_m_m * thrust / params.l_t_m])
    return x, u


def _newton3(
    residual: Callable[[np.ndarray], np.ndarray], z0: np.ndarray, xtol: float = 1e-13, max_iter: int = 50
) -> np.ndarray:
    """A root of ``residual`` near ``z0``; raises RuntimeError("trim failed: ...") if there is none."""
    z = np.array(z0, dtype=float)
    for _ in range(max_iter):
        r = residual(z)
        if not np.all(np.isfinite(r)):
            raise RuntimeError(f"trim failed: non-finite residual at {z}")
        J = np.empty((3, 3))
        for i in range(3):
            h = 1e-6 * max(1.0, abs(z[i]))
            dz = np.zeros(3)
            dz[i] = h
            J[:, i] = (residual(z + dz) - residual(z - dz)) / (2.0 * h)
        try:
            step = np.linalg.solve(J, r)
        except np.linalg.LinAlgError:
            raise RuntimeError(f"trim failed: singular Jacobian at {z}") from None
        z = z - step
        if np.all(np.abs(step) <= xtol * (1.0 + np.abs(z))):
            return z
    raise RuntimeError(f"trim failed: no convergence in {max_iter} iterations (last {z})")
