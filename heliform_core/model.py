"""The 6-DOF helicopter model of paper Sec. 2 (Eqs. 1-8) with drag and rotor damping, and RK4.

``derivatives(x, u, P, wind)`` is the plant: state x (12,) as documented in :mod:`heliform_core`,
input u = [T, M_phi, M_theta, T_T], packed parameters ``P`` (:meth:`HelicopterParams.packed`) and
the wind velocity [m/s; {0}] the fuselage moves through. Everything here is a numba kernel on float64
arrays; see :mod:`heliform_core.params` for the force and damping terms the paper leaves out.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit


@njit
def rotation(phi: float, theta: float, psi: float) -> np.ndarray:
    """R_0B of Eq. (1): body-to-inertial rotation for ZYX Euler angles."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    R = np.empty((3, 3))
    R[0, 0] = cp * ct
    R[0, 1] = -sp * cf + cp * st * sf
    R[0, 2] = sp * sf + cp * st * cf
    R[1, 0] = sp * ct
    R[1, 1] = cp * cf + sp * st * sf
    R[1, 2] = -cp * sf + sp * st * cf
    R[2, 0] = -st
    R[2, 1] = ct * sf
    R[2, 2] = ct * cf
    return R


@njit
def euler_rates(phi: float, theta: float, w: np.ndarray) -> np.ndarray:
    """[phi_dot, theta_dot, psi_dot] from body rates, Eq. (2). Singular at theta = +-pi/2."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct = math.cos(theta)
    tt = math.tan(theta)
    out = np.empty(3)
    out[0] = w[0] + sf * tt * w[1] + cf * tt * w[2]
    out[1] = cf * w[1] - sf * w[2]
    out[2] = (sf * w[1] + cf * w[2]) / ct
    return out


@njit
def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]
    return out


@njit
def mat_vec(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    for i in range(3):
        out[i] = R[i, 0] * v[0] + R[i, 1] * v[1] + R[i, 2] * v[2]
    return out


@njit
def mat_t_vec(R: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    for i in range(3):
        out[i] = R[0, i] * v[0] + R[1, i] * v[1] + R[2, i] * v[2]
    return out


@njit
def derivatives(x: np.ndarray, u: np.ndarray, P: np.ndarray, wind: np.ndarray) -> np.ndarray:
    """x_dot of the plant (Eqs. 2, 3, 5, 6 plus drag and rotor damping)."""
    m = P[0]
    ixx, iyy, izz = P[1], P[2], P[3]
    lr, lt, km, g = P[4], P[5], P[7], P[8]
    rho, cda, tau = P[9], P[10], P[11]
    T, mphi, mth, tt = u[0], u[1], u[2], u[3]
    wx, wy, wz = x[9], x[10], x[11]
    R = rotation(x[6], x[7], x[8])

    vax = x[3] - wind[0]
    vay = x[4] - wind[1]
    vaz = x[5] - wind[2]
    q = -0.5 * rho * cda * math.sqrt(vax * vax + vay * vay + vaz * vaz)
    fb = np.empty(3)
    fb[0] = -T * tau * wy
    fb[1] = -tt + T * tau * wx
    fb[2] = -T
    f0 = mat_vec(R, fb)

    xd = np.empty(12)
    xd[0] = x[3]
    xd[1] = x[4]
    xd[2] = x[5]
    xd[3] = (f0[0] + q * vax) / m
    xd[4] = (f0[1] + q * vay) / m
    xd[5] = (f0[2] + q * vaz) / m + g
    mx = mphi - P[12] * wx
    my = mth + T * lr - P[13] * wy
    mz = tt * lt + km * T - P[14] * wz
    # omega x I omega for diagonal I
    xd[9] = (mx - (wy * izz * wz - wz * iyy * wy)) / ixx
    xd[10] = (my - (wz * ixx * wx - wx * izz * wz)) / iyy
    xd[11] = (mz - (wx * iyy * wy - wy * ixx * wx)) / izz
    er = euler_rates(x[6], x[7], x[9:12])
    xd[6] = er[0]
    xd[7] = er[1]
    xd[8] = er[2]
    return xd


@njit
def rk4_step(x: np.ndarray, u: np.ndarray, h: float, P: np.ndarray, wind: np.ndarray) -> np.ndarray:
    """One classical RK4 step of length h [s] with u and wind held constant (zero-order hold)."""
    k1 = derivatives(x, u, P, wind)
    k2 = derivatives(x + 0.5 * h * k1, u, P, wind)
    k3 = derivatives(x + 0.5 * h * k2, u, P, wind)
    k4 = derivatives(x + h * k3, u, P, wind)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@njit
def rk4_batch(X: np.ndarray, U: np.ndarray, h: float, P: np.ndarray, W: np.ndarray) -> np.ndarray:
    """RK4 for a batch: X (N, 12), U (N, 4), P (N, n_params), W (N, 3) -> X_next (N, 12)."""
    out = np.empty_like(X)
    for i in range(X.shape[0]):
        out[i] = rk4_step(X[i], U[i], h, P[i], W[i])
    return out


@njit
def saturate(u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Clip u to [lo, hi] per component (NaN becomes lo: a non-finite command is never applied)."""
    out = np.empty(4)
    for i in range(4):
        v = u[i]
        if not (v >= lo[i]):
            v = lo[i]
        elif v > hi[i]:
            v = hi[i]
        out[i] = v
    return out


@njit
def control_point(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity of the control point p = c + R [0, 0, -d] [m, m/s; {0}]."""
    d = P[6]
    R = rotation(x[6], x[7], x[8])
    db = np.array([0.0, 0.0, -d])
    p = x[0:3] + mat_vec(R, db)
    v = x[3:6] + mat_vec(R, cross(x[9:12], db))
    return p, v


@njit
def kinematics(x: np.ndarray, u: np.ndarray, P: np.ndarray, wind: np.ndarray) -> np.ndarray:
    """The neighbour-state vector of a helicopter: what a follower needs of its leader.

    Layout (18,): control-point position [m; {0}], velocity [m/s; {0}], acceleration [m/s^2; {0}],
    Euler angles [rad], body rates [rad/s; {B}], body angular acceleration [rad/s^2; {B}]. Accelerations
    come from the model evaluated at (x, u): an agent uses its own command and the nominal model.
    """
    d = P[6]
    xd = derivatives(x, u, P, wind)
    R = rotation(x[6], x[7], x[8])
    db = np.array([0.0, 0.0, -d])
    w = x[9:12]
    wd = xd[9:12]
    out = np.empty(18)
    out[0:3] = x[0:3] + mat_vec(R, db)
    out[3:6] = x[3:6] + mat_vec(R, cross(w, db))
    out[6:9] = xd[3:6] + mat_vec(R, cross(wd, db) + cross(w, cross(w, db)))
    out[9:12] = x[6:9]
    out[12:15] = w
    out[15:18] = wd
    return out
