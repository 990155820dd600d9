"""Input-output descriptions ``y_ddot = f + b u`` of the three controlled systems (paper Secs. 3.1, 3.2).

Each function returns ``(y, y_dot, f, b)`` for the follower state x (12,), the neighbour-state vectors of
its leader(s) (18,, see :func:`heliform_core.model.kinematics`), the follower's packed parameters and
the wind it assumes (the controller passes zero: Eq. 73's "nominal values and zero wind").

Derived afresh rather than transcribed; where the paper's printed equations go wrong:

* l-alpha (Eqs. 12-35): the relative vector is ``r = R_1^T (p2 - p1) = [l cos a, l sin a, z]`` and
  ``r_ddot = R_1^T (a_p2 - a_p1) - w1_dot x r - 2 w1 x r_dot - w1 x (w1 x r)``; the leader's control-point
  acceleration ``a_p1 = a_c1 + w1_dot x d + w1 x (w1 x d)`` (Eq. 14 prints only ``w x d``). The
  follower's yaw row uses Eq. (4)'s moment ``T_T l_t + K_m T`` (Eq. 33 drops ``l_t`` and flips K_m).
* l-l (Eqs. 36-67): the formation-frame derivation drops the rate of change of gamma13/gamma23 and
  mixes l12 into Eqs. (49)/(56). Here the outputs are differentiated exactly: ``l13 = |p3 - p1|``,
  ``l23 = |p3 - p2|`` and ``beta = arccos(n_r . n3)`` are evaluated on second-order Taylor jets of the
  three control points (value, rate, acceleration), which is exact (no truncation) because each output
  is a smooth function of the positions; ``b`` follows from linearity of the jets in ``p3_ddot``.
* The plant's rotor-lag force and the fuselage drag are part of ``f`` and ``b``, so the description is
  exact for the modelled helicopter (checked against finite differences in the tests).

**The l-alpha frame.** The paper defines l, alpha and z in the leader's body frame {1} (``LALPHA_BODY``,
the default): a leader that pitches by theta tilts its follower's slot with it, moving it by about
``l theta`` — vertically, for a follower behind it. Down an l-alpha column each follower then has to pitch
more than the helicopter it follows to keep up, and a fast manoeuvre for the column's depth loses its tail
(``mission.advice``; benchmarks/bench_chain.py). ``LALPHA_HEADING`` reads the same outputs in the leader's
*heading* frame (its yaw alone; roll and pitch ignored): the slot turns with the leader's heading but does not
tilt. It is the same description applied to :func:`heading_record` of the leader's record — a frame with
the leader's yaw psi1, rotating at (0, 0, psi1_dot) with angular acceleration (0, 0, psi1_ddot) — so
every l-alpha kernel serves both.
"""

from __future__ import annotations

import math

import numpy as np

from .jit import njit
from .model import cross, euler_rates, mat_t_vec, mat_vec, rotation

#: Below this |sin gamma| or |sin beta| an l-l description is singular (collinear or folded).
LL_SINGULAR_EPS = 1e-6

#: Frames of the l-alpha outputs (see the module doc), by index; the mission's ``control.lalpha_frame``.
LALPHA_FRAMES = ("body", "heading")
LALPHA_BODY, LALPHA_HEADING = 0, 1


@njit
def yaw_accel(phi: float, theta: float, wx: float, wy: float, wz: float, wdy: float, wdz: float) -> float:
    """psi_ddot: the derivative of Eq. (2)'s psi_dot = (s_phi wy + c_phi wz) / c_theta for body rates
    (wx, wy, wz) and body angular accelerations (., wdy, wdz) [rad/s^2]."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st, tt = math.cos(theta), math.sin(theta), math.tan(theta)
    phid = wx + sf * tt * wy + cf * tt * wz  # Eq. (2), as euler_rates
    thd = cf * wy - sf * wz
    out = ((cf * phid * wy - sf * phid * wz) * ct + (sf * wy + cf * wz) * st * thd) / (ct * ct)
    return out + (sf * wdy + cf * wdz) / ct


@njit
def heading_record_into(rec: np.ndarray, out: np.ndarray) -> None:
    """The neighbour-state record (18,) of a frame at the same control point with the leader's yaw only,
    into ``out``: roll and pitch 0, body rates (0, 0, psi_dot) and angular acceleration (0, 0, psi_ddot),
    the yaw's rate by Eq. (2) and its acceleration by differentiating it (the leader's attitude, rates and
    angular acceleration). Position, velocity and acceleration are the control point's, unchanged."""
    phi, theta = rec[9], rec[10]
    wy, wz = rec[13], rec[14]
    psid = (math.sin(phi) * wy + math.cos(phi) * wz) / math.cos(theta)  # Eq. (2)
    psidd = yaw_accel(phi, theta, rec[12], wy, wz, rec[16], rec[17])
    for i in range(9):
        out[i] = rec[i]
    out[9] = 0.0
    out[10] = 0.0
    out[11] = rec[11]
    out[12] = 0.0
    out[13] = 0.0
    out[14] = psid
    out[15] = 0.0
    out[16] = 0.0
    out[17] = psidd


@njit
def heading_record(rec: np.ndarray) -> np.ndarray:
    """:func:`heading_record_into` a new array."""
    out = np.empty(18)
    heading_record_into(rec, out)
    return out


@njit
def lalpha_leader(rec: np.ndarray, frame: int) -> np.ndarray:
    """The record an l-alpha description takes for outputs in ``frame`` (:data:`LALPHA_BODY`: ``rec``
    itself; :data:`LALPHA_HEADING`: :func:`heading_record`)."""
    return heading_record(rec) if frame == LALPHA_HEADING else rec


@njit
def accel_affine(
    x: np.ndarray, P: np.ndarray, wind: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    """The control-point acceleration and yaw acceleration as affine maps of u.

    Returns ``(ap0, Bp, wd0, Bw, psidd0, bpsi)`` with ``a_p = ap0 + Bp u`` [m/s^2; {0}],
    ``w_dot = wd0 + Bw u`` [rad/s^2; {B}] and ``psi_ddot = psidd0 + bpsi . u``.
    """
    m = P[0]
    ixx, iyy, izz = P[1], P[2], P[3]
    lr, lt, d, km, g = P[4], P[5], P[6], P[7], P[8]
    rho, cda, tau = P[9], P[10], P[11]
    phi, theta = x[6], x[7]
    w = x[9:12]
    wx, wy, wz = w[0], w[1], w[2]
    R = rotation(phi, theta, x[8])

    # Translational: a_c = (R Fb(u) + D)/m + g e3, Fb = T(-tau wy, tau wx, -1) + T_T (0, -1, 0).
    va = x[3:6] - wind
    q = -0.5 * rho * cda * math.sqrt(va[0] ** 2 + va[1] ** 2 + va[2] ** 2)
    ac0 = q * va / m
    ac0[2] += g
    colT = mat_vec(R, np.array([-tau * wy, tau * wx, -1.0])) / m
    colTT = mat_vec(R, np.array([0.0, -1.0, 0.0])) / m

    # Rotational: I w_dot = M(u) - c_w w - w x I w.
    wd0 = np.empty(3)
    wd0[0] = (-P[12] * wx - (wy * izz * wz - wz * iyy * wy)) / ixx
    wd0[1] = (-P[13] * wy - (wz * ixx * wx - wx * izz * wz)) / iyy
    wd0[2] = (-P[14] * wz - (wx * iyy * wy - wy * ixx * wx)) / izz
    Bw = np.zeros((3, 4))
    Bw[0, 1] = 1.0 / ixx
    Bw[1, 0] = lr / iyy
    Bw[1, 2] = 1.0 / iyy
    Bw[2, 0] = km / izz
    Bw[2, 3] = lt / izz

    # a_p = a_c + R (w_dot x db + w x (w x db)), db = (0, 0, -d): w_dot x db = d (-wd_y, wd_x, 0).
    db = np.array([0.0, 0.0, -d])
    ap0 = ac0 + mat_vec(R, np.array([-d * wd0[1], d * wd0[0], 0.0]) + cross(w, cross(w, db)))
    Bp = np.zeros((3, 4))
    for j in range(4):
        rot = mat_vec(R, np.array([-d * Bw[1, j], d * Bw[0, j], 0.0]))
        for i in range(3):
            Bp[i, j] = rot[i]
    for i in range(3):
        Bp[i, 0] += colT[i]
        Bp[i, 3] += colTT[i]

    # Yaw: psi_dot = (s_phi wy + c_phi wz) / c_theta, differentiated.
    cf, sf = math.cos(phi), math.sin(phi)
    ct = math.cos(theta)
    psidd0 = yaw_accel(phi, theta, wx, wy, wz, wd0[1], wd0[2])
    bpsi = np.empty(4)
    for j in range(4):
        bpsi[j] = (sf * Bw[1, j] + cf * Bw[2, j]) / ct
    return ap0, Bp, wd0, Bw, psidd0, bpsi


@njit
def tracker_io(
    x: np.ndarray, P: np.ndarray, wind: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lead helicopter: outputs y = [x_p, y_p, z_p, psi] of its own control point, inertial frame."""
    ap0, Bp, _wd0, _Bw, psidd0, bpsi = accel_affine(x, P, wind)
    d = P[6]
    R = rotation(x[6], x[7], x[8])
    db = np.array([0.0, 0.0, -d])
    w = x[9:12]
    y = np.empty(4)
    yd = np.empty(4)
    y[0:3] = x[0:3] + mat_vec(R, db)
    yd[0:3] = x[3:6] + mat_vec(R, cross(w, db))
    y[3] = x[8]
    yd[3] = euler_rates(x[6], x[7], w)[2]
    f = np.empty(4)
    b = np.empty((4, 4))
    f[0:3] = ap0
    f[3] = psidd0
    b[0:3, :] = Bp
    b[3, :] = bpsi
    return y, yd, f, b


@njit
def _follower_point(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = P[6]
    R = rotation(x[6], x[7], x[8])
    db = np.array([0.0, 0.0, -d])
    return x[0:3] + mat_vec(R, db), x[3:6] + mat_vec(R, cross(x[9:12], db))


@njit
def lalpha_io(
    x: np.ndarray, leader: np.ndarray, P: np.ndarray, wind: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """l-alpha follower: y = [l12, alpha12, z12, psi2], relative position in the leader's body frame."""
    ap0, Bp, _wd0, _Bw, psidd0, bpsi = accel_affine(x, P, wind)
    p2, v2 = _follower_point(x, P)
    R1 = rotation(leader[9], leader[10], leader[11])
    w1 = leader[12:15]
    w1d = leader[15:18]
    r = mat_t_vec(R1, p2 - leader[0:3])
    rd = mat_t_vec(R1, v2 - leader[3:6]) - cross(w1, r)
    # r_ddot = R1^T (a_p2 - a_p1) - w1d x r - 2 w1 x r_dot - w1 x (w1 x r) = q0 + Q u
    q0 = mat_t_vec(R1, ap0 - leader[6:9]) - cross(w1d, r) - 2.0 * cross(w1, rd) - cross(w1, cross(w1, r))
    Q = np.empty((3, 4))
    for j in range(4):
        col = mat_t_vec(R1, Bp[:, j])
        for i in range(3):
            Q[i, j] = col[i]
    l = math.sqrt(r[0] * r[0] + r[1] * r[1])
    if l < 1e-9:
        raise ValueError("l-alpha: l12 is zero (follower on the leader's body z axis): alpha undefined")
    ca, sa = r[0] / l, r[1] / l
    ld = ca * rd[0] + sa * rd[1]
    ad = (ca * rd[1] - sa * rd[0]) / l
    y = np.array([l, math.atan2(r[1], r[0]), r[2], x[8]])
    yd = np.array([ld, ad, rd[2], euler_rates(x[6], x[7], x[9:12])[2]])
    f = np.empty(4)
    b = np.empty((4, 4))
    # Polar form of Eqs. (22)-(23): l_dd = c r_dd_x + s r_dd_y + l a_d^2,
    # a_dd = (-s r_dd_x + c r_dd_y - 2 l_d a_d) / l
    f[0] = ca * q0[0] + sa * q0[1] + l * ad * ad
    f[1] = (-sa * q0[0] + ca * q0[1] - 2.0 * ld * ad) / l
    f[2] = q0[2]
    f[3] = psidd0
    for j in range(4):
        b[0, j] = ca * Q[0, j] + sa * Q[1, j]
        b[1, j] = (-sa * Q[0, j] + ca * Q[1, j]) / l
        b[2, j] = Q[2, j]
        b[3, j] = bpsi[j]
    return y, yd, f, b


# --- second-order jets: arrays (3, n) holding value, first and second time derivative ---------------


@njit
def _jcross(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    C = np.empty((3, 3))
    C[0] = cross(A[0], B[0])
    C[1] = cross(A[1], B[0]) + cross(A[0], B[1])
    C[2] = cross(A[2], B[0]) + 2.0 * cross(A[1], B[1]) + cross(A[0], B[2])
    return C


@njit
def _jdot(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    out = np.empty(3)
    out[0] = np.sum(A[0] * B[0])
    out[1] = np.sum(A[1] * B[0] + A[0] * B[1])
    out[2] = np.sum(A[2] * B[0] + 2.0 * A[1] * B[1] + A[0] * B[2])
    return out


@njit
def _jsqrt(a: np.ndarray) -> np.ndarray:
    s0 = math.sqrt(a[0])
    s1 = a[1] / (2.0 * s0)
    return np.array([s0, s1, (a[2] - 2.0 * s1 * s1) / (2.0 * s0)])


@njit
def _jdiv(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    q0 = a[0] / b[0]
    q1 = (a[1] - q0 * b[1]) / b[0]
    return np.array([q0, q1, (a[2] - 2.0 * q1 * b[1] - q0 * b[2]) / b[0]])


@njit
def ll_outputs_jet(J1: np.ndarray, J2: np.ndarray, J3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """[l13, l23, beta123] and (3, 3) jets from jets of p1, p2, p3 (each (3, 3): pos, vel, acc).

    Returns ``(jets, geometry)``: ``jets[k] = [value, rate, acceleration]`` of output k, ``geometry =
    [sin gamma13, sin beta]`` for the singularity checks.
    """
    L12 = J2 - J1
    L13 = J3 - J1
    L23 = J3 - J2
    out = np.empty((3, 3))
    out[0] = _jsqrt(_jdot(L13, L13))
    out[1] = _jsqrt(_jdot(L23, L23))
    C = _jcross(L12, L13)  # normal of the formation plane, n3 = C / |C|
    E = np.zeros((3, 3))  # n_r direction = l12 x k0
    k0 = np.array([0.0, 0.0, 1.0])
    for o in range(3):
        E[o] = cross(L12[o], k0)
    ee = _jdot(E, E)
    cc = _jdot(C, C)
    l12 = math.sqrt(np.sum(L12[0] * L12[0]))
    l13 = out[0, 0]
    if l12 * l13 <= 0.0 or math.sqrt(cc[0]) < LL_SINGULAR_EPS * l12 * l13:
        raise ValueError("l-l: follower collinear with its two leaders (gamma = 0); use two l-alpha links")
    if math.sqrt(ee[0]) < LL_SINGULAR_EPS * l12:
        raise ValueError("l-l: the leaders' baseline l12 is vertical: the reference n_r is undefined")
    sin_gamma = math.sqrt(cc[0]) / (l12 * l13)
    ec = _jdot(E, C)
    # |E||C| as a jet: sqrt(ee * cc) with the product rule
    prod = np.array(
        [ee[0] * cc[0], ee[1] * cc[0] + ee[0] * cc[1], ee[2] * cc[0] + 2.0 * ee[1] * cc[1] + ee[0] * cc[2]]
    )
    cb = _jdiv(ec, _jsqrt(prod))
    c0 = min(1.0, max(-1.0, cb[0]))
    sb = math.sqrt(max(0.0, 1.0 - c0 * c0))
    geom = np.array([sin_gamma, sb])
    if sb < LL_SINGULAR_EPS:
        raise ValueError("l-l: beta123 is 0 or pi (follower straight above/below the leaders' line)")
    d1 = -1.0 / sb
    d2 = -c0 / (sb * sb * sb)
    out[2, 0] = math.acos(c0)
    out[2, 1] = d1 * cb[1]
    out[2, 2] = d2 * cb[1] * cb[1] + d1 * cb[2]
    return out, geom


@njit
def _point_jet(rec: np.ndarray) -> np.ndarray:
    J = np.empty((3, 3))
    J[0] = rec[0:3]
    J[1] = rec[3:6]
    J[2] = rec[6:9]
    return J


@njit
def ll_io(
    x: np.ndarray, leader1: np.ndarray, leader2: np.ndarray, P: np.ndarray, wind: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """l-l follower: y = [l13, l23, beta123, psi3] (exact, see the module doc)."""
    ap0, Bp, _wd0, _Bw, psidd0, bpsi = accel_affine(x, P, wind)
    p3, v3 = _follower_point(x, P)
    J1 = _point_jet(leader1)
    J2 = _point_jet(leader2)
    J3 = np.empty((3, 3))
    J3[0] = p3
    J3[1] = v3
    J3[2] = ap0
    base, _geom = ll_outputs_jet(J1, J2, J3)
    y = np.empty(4)
    yd = np.empty(4)
    f = np.empty(4)
    b = np.empty((4, 4))
    for k in range(3):
        y[k] = base[k, 0]
        yd[k] = base[k, 1]
        f[k] = base[k, 2]
    # The output accelerations are affine in p3_ddot: columns from unit perturbations are exact.
    grad = np.empty((3, 3))
    for c in range(3):
        J3[2] = ap0.copy()
        J3[2, c] += 1.0
        pert, _g = ll_outputs_jet(J1, J2, J3)
        for k in range(3):
            grad[k, c] = pert[k, 2] - base[k, 2]
    for k in range(3):
        for j in range(4):
            b[k, j] = grad[k, 0] * Bp[0, j] + grad[k, 1] * Bp[1, j] + grad[k, 2] * Bp[2, j]
    y[3] = x[8]
    yd[3] = euler_rates(x[6], x[7], x[9:12])[2]
    f[3] = psidd0
    for j in range(4):
        b[3, j] = bpsi[j]
    return y, yd, f, b
