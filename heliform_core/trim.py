"""Trim: the steady, unaccelerated flight state of a helicopter (used for initial conditions)."""

from __future__ import annotations

import numpy as np
from scipy.optimize import fsolve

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
    z, _info, ok, msg = fsolve(residual, z0, full_output=True, xtol=1e-13)
    if ok != 1:
        raise RuntimeError(f"trim failed: {msg}")
    phi, theta, thrust = z
    x = np.zeros(12)
    x[3:6] = v
    x[6:9] = (phi, theta, yaw_rad)
    u = np.array([thrust, 0.0, -thrust * params.l_r_m, -params.k_m_m * thrust / params.l_t_m])
    return x, u
