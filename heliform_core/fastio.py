"""Allocation-free twins of the plant, the input-output descriptions and the sliding-mode law.

The kernels in :mod:`heliform_core.model`, :mod:`heliform_core.io` and :mod:`heliform_core.smc` return
small numpy arrays; inside a control loop each allocation costs more than the arithmetic. The functions
here compute the same quantities with the same formulas, but keep 3-vectors as tuples (registers) and
write 12-/18-/4-vectors into caller-provided buffers. They never raise: singular geometry is returned
as a status code so that one diverged sample cannot abort a batch. ``tests/test_fastio.py`` checks
them against the reference kernels.

Status codes: :data:`OK`, :data:`SINGULAR_GEOMETRY` (l-alpha with l = 0, l-l collinear/folded/vertical
baseline), :data:`SINGULAR_B` (the input matrix of Eq. 74 cannot be inverted).
"""

from __future__ import annotations

import math

import numpy as np

from .io import LL_SINGULAR_EPS
from .jit import njit_ieee as njit

OK = 0
SINGULAR_GEOMETRY = 1
SINGULAR_B = 2

Vec3 = tuple[float, float, float]
Mat3 = tuple[float, float, float, float, float, float, float, float, float]


@njit
def rot(phi: float, theta: float, psi: float) -> Mat3:
    """R_0B (Eq. 1) row-major as a 9-tuple."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        cp * ct,
        -sp * cf + cp * st * sf,
        sp * sf + cp * st * cf,
        sp * ct,
        cp * cf + sp * st * sf,
        -cp * sf + sp * st * cf,
        -st,
        ct * sf,
        ct * cf,
    )


@njit
def mv(R: Mat3, a: Vec3) -> Vec3:
    return (
        R[0] * a[0] + R[1] * a[1] + R[2] * a[2],
        R[3] * a[0] + R[4] * a[1] + R[5] * a[2],
        R[6] * a[0] + R[7] * a[1] + R[8] * a[2],
    )


@njit
def mtv(R: Mat3, a: Vec3) -> Vec3:
    return (
        R[0] * a[0] + R[3] * a[1] + R[6] * a[2],
        R[1] * a[0] + R[4] * a[1] + R[7] * a[2],
        R[2] * a[0] + R[5] * a[1] + R[8] * a[2],
    )


@njit
def cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit
def add(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit
def sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@njit
def scale(c: float, a: Vec3) -> Vec3:
    return (c * a[0], c * a[1], c * a[2])


@njit
def dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit
def euler_rates(phi: float, theta: float, w: Vec3) -> Vec3:
    cf, sf = math.cos(phi), math.sin(phi)
    ct = math.cos(theta)
    tt = math.tan(theta)
    return (w[0] + sf * tt * w[1] + cf * tt * w[2], cf * w[1] - sf * w[2], (sf * w[1] + cf * w[2]) / ct)


@njit
def derivatives_into(x: np.ndarray, u: np.ndarray, P: np.ndarray, wind: Vec3, out: np.ndarray) -> None:
    """:func:`heliform_core.model.derivatives` written into ``out`` (12,)."""
    m = P[0]
    ixx, iyy, izz = P[1], P[2], P[3]
    lr, lt, km, g = P[4], P[5], P[7], P[8]
    rho, cda, tau = P[9], P[10], P[11]
    T, mphi, mth, tt = u[0], u[1], u[2], u[3]
    wx, wy, wz = x[9], x[10], x[11]
    R = rot(x[6], x[7], x[8])
    vax = x[3] - wind[0]
    vay = x[4] - wind[1]
    vaz = x[5] - wind[2]
    q = -0.5 * rho * cda * math.sqrt(vax * vax + vay * vay + vaz * vaz)
    f0 = mv(R, (-T * tau * wy, -tt + T * tau * wx, -T))
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = (f0[0] + q * vax) / m
    out[4] = (f0[1] + q * vay) / m
    out[5] = (f0[2] + q * vaz) / m + g
    mx = mphi - P[12] * wx
    my = mth + T * lr - P[13] * wy
    mz = tt * lt + km * T - P[14] * wz
    out[9] = (mx - (wy * izz * wz - wz * iyy * wy)) / ixx
    out[10] = (my - (wz * ixx * wx - wx * izz * wz)) / iyy
    out[11] = (mz - (wx * iyy * wy - wy * ixx * wx)) / izz
    er = euler_rates(x[6], x[7], (wx, wy, wz))
    out[6] = er[0]
    out[7] = er[1]
    out[8] = er[2]


@njit
def rk4_inplace(x: np.ndarray, u: np.ndarray, h: float, P: np.ndarray, wind: Vec3, work: np.ndarray) -> None:
    """One RK4 step of length h [s] applied to ``x`` in place; ``work`` is a (5, 12) scratch array."""
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    derivatives_into(x, u, P, wind, k1)
    for j in range(12):
        xt[j] = x[j] + 0.5 * h * k1[j]
    derivatives_into(xt, u, P, wind, k2)
    for j in range(12):
        xt[j] = x[j] + 0.5 * h * k2[j]
    derivatives_into(xt, u, P, wind, k3)
    for j in range(12):
        xt[j] = x[j] + h * k3[j]
    derivatives_into(xt, u, P, wind, k4)
    for j in range(12):
        x[j] = x[j] + (h / 6.0) * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])


@njit
def kinematics_into(
    x: np.ndarray, u: np.ndarray, P: np.ndarray, wind: Vec3, out: np.ndarray, xd: np.ndarray
) -> None:
    """:func:`heliform_core.model.kinematics` written into ``out`` (18,); ``xd`` (12,) is scratch."""
    d = P[6]
    derivatives_into(x, u, P, wind, xd)
    R = rot(x[6], x[7], x[8])
    db = (0.0, 0.0, -d)
    w = (x[9], x[10], x[11])
    wd = (xd[9], xd[10], xd[11])
    p = mv(R, db)
    v = mv(R, cross(w, db))
    a = mv(R, add(cross(wd, db), cross(w, cross(w, db))))
    for j in range(3):
        out[j] = x[j] + p[j]
        out[3 + j] = x[3 + j] + v[j]
        out[6 + j] = xd[3 + j] + a[j]
        out[9 + j] = x[6 + j]
    out[12] = w[0]
    out[13] = w[1]
    out[14] = w[2]
    out[15] = wd[0]
    out[16] = wd[1]
    out[17] = wd[2]


@njit
def accel_affine_t(
    x: np.ndarray, P: np.ndarray
) -> tuple[Vec3, Vec3, Vec3, Vec3, Vec3, float, tuple[float, float, float, float], Vec3, Vec3]:
    """:func:`heliform_core.io.accel_affine` at zero wind as tuples.

    Returns ``(ap0, Bp0, Bp1, Bp2, Bp3, psidd0, bpsi, p, v)``: ``a_p = ap0 + sum_j Bp_j u_j``, the yaw
    acceleration terms, and the control point's position and velocity.
    """
    m = P[0]
    ixx, iyy, izz = P[1], P[2], P[3]
    lr, lt, d, km, g = P[4], P[5], P[6], P[7], P[8]
    rho, cda, tau = P[9], P[10], P[11]
    phi, theta = x[6], x[7]
    wx, wy, wz = x[9], x[10], x[11]
    w = (wx, wy, wz)
    R = rot(phi, theta, x[8])
    va = (x[3], x[4], x[5])
    q = -0.5 * rho * cda * math.sqrt(va[0] ** 2 + va[1] ** 2 + va[2] ** 2)
    ac0 = (q * va[0] / m, q * va[1] / m, q * va[2] / m + g)
    colT = scale(1.0 / m, mv(R, (-tau * wy, tau * wx, -1.0)))
    colTT = scale(1.0 / m, mv(R, (0.0, -1.0, 0.0)))
    wd0x = (-P[12] * wx - (wy * izz * wz - wz * iyy * wy)) / ixx
    wd0y = (-P[13] * wy - (wz * ixx * wx - wx * izz * wz)) / iyy
    wd0z = (-P[14] * wz - (wx * iyy * wy - wy * ixx * wx)) / izz
    db = (0.0, 0.0, -d)
    ap0 = add(ac0, mv(R, add((-d * wd0y, d * wd0x, 0.0), cross(w, cross(w, db)))))
    # Bw: [0,1] = 1/ixx, [1,0] = lr/iyy, [1,2] = 1/iyy, [2,0] = km/izz, [2,3] = lt/izz
    b10, b12, b01, b20, b23 = lr / iyy, 1.0 / iyy, 1.0 / ixx, km / izz, lt / izz
    Bp0 = add(mv(R, (-d * b10, 0.0, 0.0)), colT)
    Bp1 = mv(R, (0.0, d * b01, 0.0))
    Bp2 = mv(R, (-d * b12, 0.0, 0.0))
    Bp3 = colTT
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    er = euler_rates(phi, theta, w)
    phid, thd = er[0], er[1]
    psidd0 = ((cf * phid * wy - sf * phid * wz) * ct + (sf * wy + cf * wz) * st * thd) / (ct * ct)
    psidd0 += (sf * wd0y + cf * wd0z) / ct
    bpsi = ((sf * b10 + cf * b20) / ct, 0.0, (sf * b12) / ct, (cf * b23) / ct)
    p = add((x[0], x[1], x[2]), mv(R, db))
    v = add(va, mv(R, cross(w, db)))
    return ap0, Bp0, Bp1, Bp2, Bp3, psidd0, bpsi, p, v


@njit
def _fill_b_rows(b: np.ndarray, Bp0: Vec3, Bp1: Vec3, Bp2: Vec3, Bp3: Vec3) -> None:
    for i in range(3):
        b[i, 0] = Bp0[i]
        b[i, 1] = Bp1[i]
        b[i, 2] = Bp2[i]
        b[i, 3] = Bp3[i]


@njit
def tracker_into(
    x: np.ndarray, P: np.ndarray, y: np.ndarray, yd: np.ndarray, f: np.ndarray, b: np.ndarray
) -> int:
    """:func:`heliform_core.io.tracker_io` (zero wind) into y, yd, f (4,) and b (4, 4)."""
    ap0, Bp0, Bp1, Bp2, Bp3, psidd0, bpsi, p, v = accel_affine_t(x, P)
    for i in range(3):
        y[i] = p[i]
        yd[i] = v[i]
        f[i] = ap0[i]
    _fill_b_rows(b, Bp0, Bp1, Bp2, Bp3)
    y[3] = x[8]
    yd[3] = euler_rates(x[6], x[7], (x[9], x[10], x[11]))[2]
    f[3] = psidd0
    for j in range(4):
        b[3, j] = bpsi[j]
    return OK


@njit
def lalpha_into(
    x: np.ndarray,
    leader: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    yd: np.ndarray,
    f: np.ndarray,
    b: np.ndarray,
) -> int:
    """:func:`heliform_core.io.lalpha_io` (zero wind); returns :data:`SINGULAR_GEOMETRY` for l = 0."""
    ap0, Bp0, Bp1, Bp2, Bp3, psidd0, bpsi, p2, v2 = accel_affine_t(x, P)
    R1 = rot(leader[9], leader[10], leader[11])
    w1 = (leader[12], leader[13], leader[14])
    w1d = (leader[15], leader[16], leader[17])
    r = mtv(R1, sub(p2, (leader[0], leader[1], leader[2])))
    rd = sub(mtv(R1, sub(v2, (leader[3], leader[4], leader[5]))), cross(w1, r))
    rel_acc = mtv(R1, sub(ap0, (leader[6], leader[7], leader[8])))
    q0 = sub(sub(sub(rel_acc, cross(w1d, r)), scale(2.0, cross(w1, rd))), cross(w1, cross(w1, r)))
    Q0, Q1, Q2, Q3 = mtv(R1, Bp0), mtv(R1, Bp1), mtv(R1, Bp2), mtv(R1, Bp3)
    l = math.sqrt(r[0] * r[0] + r[1] * r[1])
    if not (l >= 1e-9):
        return SINGULAR_GEOMETRY
    ca, sa = r[0] / l, r[1] / l
    ld = ca * rd[0] + sa * rd[1]
    ad = (ca * rd[1] - sa * rd[0]) / l
    y[0] = l
    y[1] = math.atan2(r[1], r[0])
    y[2] = r[2]
    y[3] = x[8]
    yd[0] = ld
    yd[1] = ad
    yd[2] = rd[2]
    yd[3] = euler_rates(x[6], x[7], (x[9], x[10], x[11]))[2]
    f[0] = ca * q0[0] + sa * q0[1] + l * ad * ad
    f[1] = (-sa * q0[0] + ca * q0[1] - 2.0 * ld * ad) / l
    f[2] = q0[2]
    f[3] = psidd0
    cols = (Q0, Q1, Q2, Q3)
    for j in range(4):
        Q = cols[j]
        b[0, j] = ca * Q[0] + sa * Q[1]
        b[1, j] = (-sa * Q[0] + ca * Q[1]) / l
        b[2, j] = Q[2]
        b[3, j] = bpsi[j]
    return OK


# --- second-order jets as tuples: a vector jet is (value, rate, acceleration) of 3-tuples -----------

VJet = tuple[Vec3, Vec3, Vec3]


@njit
def _jsub(A: VJet, B: VJet) -> VJet:
    return (sub(A[0], B[0]), sub(A[1], B[1]), sub(A[2], B[2]))


@njit
def _jcross(A: VJet, B: VJet) -> VJet:
    return (
        cross(A[0], B[0]),
        add(cross(A[1], B[0]), cross(A[0], B[1])),
        add(add(cross(A[2], B[0]), scale(2.0, cross(A[1], B[1]))), cross(A[0], B[2])),
    )


@njit
def _jdot(A: VJet, B: VJet) -> Vec3:
    return (
        dot(A[0], B[0]),
        dot(A[1], B[0]) + dot(A[0], B[1]),
        dot(A[2], B[0]) + 2.0 * dot(A[1], B[1]) + dot(A[0], B[2]),
    )


@njit
def _jsqrt(a: Vec3) -> Vec3:
    s0 = math.sqrt(a[0])
    s1 = a[1] / (2.0 * s0)
    return (s0, s1, (a[2] - 2.0 * s1 * s1) / (2.0 * s0))


@njit
def _jdiv(a: Vec3, b: Vec3) -> Vec3:
    q0 = a[0] / b[0]
    q1 = (a[1] - q0 * b[1]) / b[0]
    return (q0, q1, (a[2] - 2.0 * q1 * b[1] - q0 * b[2]) / b[0])


@njit
def _zcross(a: Vec3) -> Vec3:
    """a x k0 with k0 = (0, 0, 1)."""
    return (a[1], -a[0], 0.0)


@njit
def ll_outputs_jet_t(J1: VJet, J2: VJet, J3: VJet) -> tuple[Vec3, Vec3, Vec3, int]:
    """:func:`heliform_core.io.ll_outputs_jet` as tuples: jets of l13, l23, beta123 and a status."""
    L12 = _jsub(J2, J1)
    L13 = _jsub(J3, J1)
    L23 = _jsub(J3, J2)
    o0 = _jsqrt(_jdot(L13, L13))
    o1 = _jsqrt(_jdot(L23, L23))
    C = _jcross(L12, L13)
    E = (_zcross(L12[0]), _zcross(L12[1]), _zcross(L12[2]))
    ec = _jdot(E, C)
    ee = _jdot(E, E)
    cc = _jdot(C, C)
    prod = (ee[0] * cc[0], ee[1] * cc[0] + ee[0] * cc[1], ee[2] * cc[0] + 2.0 * ee[1] * cc[1] + ee[0] * cc[2])
    nn = _jsqrt(prod)
    cb = _jdiv(ec, nn)
    l12 = math.sqrt(dot(L12[0], L12[0]))
    sin_gamma = math.sqrt(cc[0]) / (l12 * o0[0])
    c0 = min(1.0, max(-1.0, cb[0]))
    sb = math.sqrt(max(0.0, 1.0 - c0 * c0))
    zero = (0.0, 0.0, 0.0)
    # "not (a >= eps)" also catches NaN from a diverged state.
    if not (sin_gamma >= LL_SINGULAR_EPS) or not (math.sqrt(ee[0]) >= LL_SINGULAR_EPS * l12):
        return o0, o1, zero, SINGULAR_GEOMETRY
    if not (sb >= LL_SINGULAR_EPS):
        return o0, o1, zero, SINGULAR_GEOMETRY
    d1 = -1.0 / sb
    d2 = -c0 / (sb * sb * sb)
    beta = (math.acos(c0), d1 * cb[1], d2 * cb[1] * cb[1] + d1 * cb[2])
    return o0, o1, beta, OK


@njit
def _rec_jet(rec: np.ndarray) -> VJet:
    return ((rec[0], rec[1], rec[2]), (rec[3], rec[4], rec[5]), (rec[6], rec[7], rec[8]))


@njit
def ll_into(
    x: np.ndarray,
    leader1: np.ndarray,
    leader2: np.ndarray,
    P: np.ndarray,
    y: np.ndarray,
    yd: np.ndarray,
    f: np.ndarray,
    b: np.ndarray,
) -> int:
    """:func:`heliform_core.io.ll_io` (zero wind); returns :data:`SINGULAR_GEOMETRY` instead of raising."""
    ap0, Bp0, Bp1, Bp2, Bp3, psidd0, bpsi, p3, v3 = accel_affine_t(x, P)
    J1 = _rec_jet(leader1)
    J2 = _rec_jet(leader2)
    a0, a1, a2, st = ll_outputs_jet_t(J1, J2, (p3, v3, ap0))
    if st != OK:
        return st
    base = (a0, a1, a2)
    for k in range(3):
        y[k] = base[k][0]
        yd[k] = base[k][1]
        f[k] = base[k][2]
    # Output accelerations are affine in p3_ddot: gradient from unit perturbations (as in io.ll_io).
    r0 = ll_outputs_jet_t(J1, J2, (p3, v3, (ap0[0] + 1.0, ap0[1], ap0[2])))
    r1 = ll_outputs_jet_t(J1, J2, (p3, v3, (ap0[0], ap0[1] + 1.0, ap0[2])))
    r2 = ll_outputs_jet_t(J1, J2, (p3, v3, (ap0[0], ap0[1], ap0[2] + 1.0)))
    g0 = (r0[0], r0[1], r0[2])
    g1 = (r1[0], r1[1], r1[2])
    g2 = (r2[0], r2[1], r2[2])
    cols = (Bp0, Bp1, Bp2, Bp3)
    for k in range(3):
        gk0 = g0[k][2] - base[k][2]
        gk1 = g1[k][2] - base[k][2]
        gk2 = g2[k][2] - base[k][2]
        for j in range(4):
            Bj = cols[j]
            b[k, j] = gk0 * Bj[0] + gk1 * Bj[1] + gk2 * Bj[2]
    y[3] = x[8]
    yd[3] = euler_rates(x[6], x[7], (x[9], x[10], x[11]))[2]
    f[3] = psidd0
    for j in range(4):
        b[3, j] = bpsi[j]
    return OK


@njit
def solve4_into(A: np.ndarray, v: np.ndarray, M: np.ndarray, r: np.ndarray, u: np.ndarray) -> int:
    """:func:`heliform_core.smc.solve4` into ``u`` using scratch M (4, 4), r (4,); SINGULAR_B if singular."""
    n = 4
    for i in range(n):
        r[i] = v[i]
        for j in range(n):
            M[i, j] = A[i, j]
    for c in range(n):
        piv = c
        best = abs(M[c, c])
        for i in range(c + 1, n):
            if abs(M[i, c]) > best:
                best = abs(M[i, c])
                piv = i
        if not (best >= 1e-12):
            return SINGULAR_B
        if piv != c:
            for j in range(n):
                tmp = M[c, j]
                M[c, j] = M[piv, j]
                M[piv, j] = tmp
            tmp = r[c]
            r[c] = r[piv]
            r[piv] = tmp
        for i in range(c + 1, n):
            fac = M[i, c] / M[c, c]
            for j in range(c, n):
                M[i, j] -= fac * M[c, j]
            r[i] -= fac * r[c]
    for i in range(n - 1, -1, -1):
        acc = r[i]
        for j in range(i + 1, n):
            acc -= M[i, j] * u[j]
        u[i] = acc / M[i, i]
    return OK


@njit
def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit
def smc_into(
    y: np.ndarray,
    yd: np.ndarray,
    f: np.ndarray,
    b: np.ndarray,
    ref: np.ndarray,
    gains: np.ndarray,
    angle_mask: np.ndarray,
    e: np.ndarray,
    v: np.ndarray,
    M: np.ndarray,
    r: np.ndarray,
    u: np.ndarray,
) -> int:
    """:func:`heliform_core.smc.smc_law` into ``u`` and ``e``; ``v``, ``M``, ``r`` are scratch."""
    for i in range(4):
        ei = y[i] - ref[0, i]
        if angle_mask[i] != 0.0:
            ei = _wrap(ei)
        e[i] = ei
        edi = yd[i] - ref[1, i]
        lam = gains[0, i]
        s = edi + lam * ei
        z = s / gains[2, i]
        if z > 1.0:
            z = 1.0
        elif z < -1.0:
            z = -1.0
        v[i] = -f[i] + ref[2, i] - lam * edi - gains[1, i] * z
    return solve4_into(b, v, M, r, u)
