"""Trim: the steady, unaccelerated flight state of a helicopter (used for initial conditions).

Three equations (the translational accelerations) in three unknowns (roll, pitch, thrust), solved by
a damped Newton iteration with a finite-difference Jacobian, not scipy.optimize: a vehicle process
trims its start state, and scipy.optimize would cost it about 35 MiB of memory.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .model import derivatives
from .params import HelicopterParams

#: Newton stops when no residual acceleration exceeds this [m/s^2] or no step exceeds STEP_TOL.
RESIDUAL_TOL = 1e-12
STEP_TOL = 1e-14
MAX_ITERATIONS = 60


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

    z = _newton(residual, np.array([0.0, 0.0, params.mass_kg * params.g_mps2]))
    phi, theta, thrust = z
    x = np.zeros(12)
    x[3:6] = v
    x[6:9] = (phi, theta, yaw_rad)
    u = np.array([thrust, 0.0, -thrust * params.l_r_m, -params.k_m_m * thrust / params.l_t_m])
    return x, u


def _newton(residual: Callable[[np.ndarray], np.ndarray], z0: np.ndarray) -> np.ndarray:
    """Root of ``residual`` (3 -> 3) near ``z0``: Newton steps, halved until the residual shrinks."""
    z = z0.astype(float)
    r = residual(z)
    for _ in range(MAX_ITERATIONS):
        if not np.all(np.isfinite(r)):
            break
        if np.max(np.abs(r)) <= RESIDUAL_TOL:
            return z
        J = np.empty((3, 3))
        for j in range(3):
            dz = 1e-7 * max(1.0, abs(z[j]))
            zp = z.copy()
            zp[j] += dz
            J[:, j] = (residual(zp) - r) / dz
        try:
            step = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            break
        norm = float(np.max(np.abs(r)))
        for _ in range(30):  # backtracking: accept the first step that reduces the residual
            zn = z + step
            rn = residual(zn)
            if np.all(np.isfinite(rn)) and float(np.max(np.abs(rn))) < norm:
                break
            step = step / 2.0
        else:
            break
        z, r = zn, rn
        if np.max(np.abs(step)) <= STEP_TOL * max(1.0, float(np.max(np.abs(z)))):
            return z
    raise RuntimeError(f"trim failed: residual {r} at roll, pitch, thrust = {z}")
