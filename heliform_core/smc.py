"""The sliding-mode law of paper Eq. (74), its gains and the bounds they must satisfy.

``u = b^-1 (-f + s_r_dot - k sat(s / delta))`` with ``s = e_dot + lambda e`` (Eq. 68),
``s_r_dot = y_ddot_d - lambda e_dot``. Inside the boundary layer the law is ``s_dot = -(k/delta) s``;
sampled with a zero-order hold at period Tc this is ``s[n+1] = (1 - Tc k/delta) s[n]``, stable only if
``Tc < 2 delta / k`` for every output. The paper's gains (k = 100, delta = 0.1 and pi/40) need
``Tc < 1.57 ms`` (>= ~640 Hz); :data:`PRESET_100HZ` keeps ``Tc k / delta = 0.5`` at 100 Hz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .jit import njit


class GainBoundError(ValueError):
    """A gain/rate pair violates the discrete-time stability bound ``Tc < 2 delta / k``."""


@dataclass(frozen=True)
class Gains:
    """Per-output sliding-mode gains.

    Surface slope lambda [1/s], gain k [output unit/s^2], boundary layer delta [output unit/s].
    """

    lam: tuple[float, float, float, float]
    k: tuple[float, float, float, float]
    delta: tuple[float, float, float, float]

    def __post_init__(self) -> None:
        for name in ("lam", "k", "delta"):
            vals = getattr(self, name)
            if len(vals) != 4:
                raise ValueError(f"gains.{name} needs 4 values (one per output), got {len(vals)}")
            for i, v in enumerate(vals):
                if not (math.isfinite(v) and v > 0.0):
                    raise ValueError(f"gains.{name}[{i}] must be positive and finite, got {v!r}")

    def packed(self) -> np.ndarray:
        """(3, 4) array [lambda; k; delta] for the kernels."""
        return np.array([self.lam, self.k, self.delta], dtype=np.float64)

    def max_period_s(self) -> float:
        """The largest control period the discrete-time bound allows, min_i 2 delta_i / k_i [s]."""
        return min(2.0 * d / k for d, k in zip(self.delta, self.k, strict=True))

    def check_rate(self, rate_hz: float, outputs: tuple[str, ...] = ("y1", "y2", "y3", "y4")) -> None:
        """Raise :class:`GainBoundError` naming the outputs whose gains the rate cannot support.

        The most demanding output is named first, with the rate it would need.
        """
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise GainBoundError(f"control rate must be positive, got {rate_hz!r} Hz")
        tc = 1.0 / rate_hz
        bad = sorted(
            (i for i, (d, k) in enumerate(zip(self.delta, self.k, strict=True)) if tc >= 2.0 * d / k),
            key=lambda i: 2.0 * self.delta[i] / self.k[i],
        )
        if bad:
            i = bad[0]
            d, k = self.delta[i], self.k[i]
            others = f"; also output(s) {', '.join(outputs[j] for j in bad[1:])}" if len(bad) > 1 else ""
            raise GainBoundError(
                f"gains for output {outputs[i]} (k={k:g}, delta={d:g}) need a control period below "
                f"2*delta/k = {2.0 * d / k * 1e3:.3g} ms (>= {k / (2.0 * d):.0f} Hz), "
                f"but the rate {rate_hz:g} Hz gives {tc * 1e3:.3g} ms{others}"
            )


def gain_condition(k_hat_terms: np.ndarray, F: np.ndarray, eta: np.ndarray, Delta: np.ndarray) -> np.ndarray:
    """Smallest gains k satisfying paper Eq. (77).

    Solves ``(1 - Delta_ii) k_i - sum_{j != i} Delta_ij k_j = F_i + eta_i + sum_j Delta_ij |-f_j + s_rj|``
    for k. (Eq. 77 prints ``+ sum Delta_ij k_j``; the sign that bounds ``|b b_hat^-1 - I| k`` from above is
    minus, as in Slotine & Li Sec. 7.3.) ``k_hat_terms`` holds ``|-f_hat_j + s_r_dot_j|`` (4,), F the model
    error bounds (4,), eta the reaching margins (4,), Delta the (4, 4) bounds on ``b b_hat^-1 - I``.
    """
    A = -np.abs(Delta).copy()
    np.fill_diagonal(A, 1.0 - np.abs(np.diag(Delta)))
    rhs = F + eta + np.abs(Delta) @ np.abs(k_hat_terms)
    k = np.linalg.solve(A, rhs)
    if np.any(k <= 0):
        raise ValueError("Eq. (77) has no positive solution: the uncertainty bounds Delta are too large")
    return np.asarray(k)


_L = 0.1
_A = math.pi / 40.0

#: The paper's gains (Sec. 5): lambda = 0.3, k = 100, delta = 0.1 (lengths), pi/40 (angles).
PAPER_LALPHA = Gains(lam=(0.3,) * 4, k=(100.0,) * 4, delta=(_L, _A, _L, _A))
PAPER_LL = Gains(lam=(0.3,) * 4, k=(100.0,) * 4, delta=(_L, _L, _A, _A))
PAPER_TRACKER = Gains(lam=(0.3,) * 4, k=(100.0,) * 4, delta=(_L, _L, _L, _A))


def preset_for_rate(rate_hz: float, scheme: str, lam: float = 0.5, tc_k_over_delta: float = 0.5) -> Gains:
    """Gains with the paper's boundary layers and k chosen so that ``Tc k / delta = tc_k_over_delta``."""
    base = {"l-alpha": PAPER_LALPHA, "l-l": PAPER_LL, "leader": PAPER_TRACKER}[scheme]
    k = tuple(tc_k_over_delta * d * rate_hz for d in base.delta)
    return Gains(lam=(lam,) * 4, k=k, delta=base.delta)  # type: ignore[arg-type]


#: Gains for a 100 Hz control loop (agents), with Tc k / delta = 0.5 (a quarter of the stability bound).
PRESET_100HZ = {s: preset_for_rate(100.0, s) for s in ("l-alpha", "l-l", "leader")}
PAPER_PRESET = {"l-alpha": PAPER_LALPHA, "l-l": PAPER_LL, "leader": PAPER_TRACKER}

#: Which outputs are angles (wrapped to [-pi, pi) in the error) for each scheme.
ANGLE_MASK = {
    "leader": np.array([0.0, 0.0, 0.0, 1.0]),
    "l-alpha": np.array([0.0, 1.0, 0.0, 1.0]),
    "l-l": np.array([0.0, 0.0, 0.0, 1.0]),
}
OUTPUT_NAMES = {
    "leader": ("x_p", "y_p", "z_p", "psi"),
    "l-alpha": ("l", "alpha", "z", "psi"),
    "l-l": ("l1", "l2", "beta", "psi"),
}


@njit
def solve4(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Solve the 4x4 system A u = v by Gaussian elimination with partial pivoting."""
    M = A.copy()
    r = v.copy()
    n = 4
    for c in range(n):
        piv = c
        best = abs(M[c, c])
        for i in range(c + 1, n):
            if abs(M[i, c]) > best:
                best = abs(M[i, c])
                piv = i
        if best < 1e-12:
            raise ValueError("sliding-mode law: the input matrix b is singular")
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
    u = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = r[i]
        for j in range(i + 1, n):
            acc -= M[i, j] * u[j]
        u[i] = acc / M[i, i]
    return u


@njit
def wrap_angle(a: float) -> float:
    """Wrap to [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@njit
def smc_law(
    y: np.ndarray,
    yd: np.ndarray,
    f: np.ndarray,
    b: np.ndarray,
    ref: np.ndarray,
    gains: np.ndarray,
    angle_mask: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (74). ``ref`` (3, 4) = desired [y; y_dot; y_ddot]; ``gains`` (3, 4) = [lambda; k; delta].

    Returns ``(u, s, e)``: the (unsaturated) input, the sliding variables and the output errors.
    """
    e = y - ref[0]
    for i in range(4):
        if angle_mask[i] != 0.0:
            e[i] = wrap_angle(e[i])
    ed = yd - ref[1]
    lam = gains[0]
    s = ed + lam * e
    v = np.empty(4)
    for i in range(4):
        z = s[i] / gains[2, i]
        if z > 1.0:
            z = 1.0
        elif z < -1.0:
            z = -1.0
        v[i] = -f[i] + ref[2, i] - lam[i] * ed[i] - gains[1, i] * z
    return solve4(b, v), s, e
