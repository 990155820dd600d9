"""Quaternion <-> ZYX Euler conversions ([w, x, y, z], body -> inertial), shared by the MAVLink codecs.

Plain float arithmetic, so that the vehicle's compiled ODOMETRY kernel (``vehicle_sim.kernels``) compiles
these same functions with numba instead of keeping a copy: one formula, the same float64 operations, the
same bytes on the wire from either path. (numba's on-disk cache is keyed by the caller's source file
only: after editing a function here, delete ``vehicle_sim/__pycache__`` or the vehicle keeps the old one.)
"""

from __future__ import annotations

import math


def euler_to_quaternion(phi: float, theta: float, psi: float) -> tuple[float, float, float, float]:
    cf, sf = math.cos(phi / 2), math.sin(phi / 2)
    ct, st = math.cos(theta / 2), math.sin(theta / 2)
    cp, sp = math.cos(psi / 2), math.sin(psi / 2)
    return (
        cf * ct * cp + sf * st * sp,
        sf * ct * cp - cf * st * sp,
        cf * st * cp + sf * ct * sp,
        cf * ct * sp - sf * st * cp,
    )


def ned_to_body(
    phi: float, theta: float, psi: float, vx: float, vy: float, vz: float
) -> tuple[float, float, float]:
    """A vector (vx, vy, vz) in NED expressed in the body frame of ZYX Euler angles: R_0B^T v (the rows
    are the columns of ``heliform_core.model.rotation``)."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        cp * ct * vx + sp * ct * vy - st * vz,
        (-sp * cf + cp * st * sf) * vx + (cp * cf + sp * st * sf) * vy + ct * sf * vz,
        (sp * sf + cp * st * cf) * vx + (-cp * sf + sp * st * cf) * vy + ct * cf * vz,
    )


def quaternion_to_euler(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"not a rotation quaternion: {q}")
    w, x, y, z = w / n, x / n, y / n, z / n
    phi = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    psi = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return phi, theta, psi
