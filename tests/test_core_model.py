"""The plant: trim values the paper reports, drag calibration, RK4, batch form, saturation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from heliform_core import model
from heliform_core.params import DEFAULT_LIMITS, NOMINAL, k_m_from_steady_roll
from heliform_core.trim import trim


def test_k_m_derivation_gives_the_reported_magnitude_and_sign() -> None:
    assert NOMINAL.k_m_m == pytest.approx(-0.0177, abs=5e-5)
    assert k_m_from_steady_roll(0.635, math.radians(1.6)) == NOMINAL.k_m_m


def test_steady_roll_without_and_with_wind() -> None:
    x, u = trim(NOMINAL, (1.0, 0.0, 0.0))
    assert math.degrees(x[6]) == pytest.approx(1.6, abs=0.01)
    xw, uw = trim(NOMINAL, (1.0, 0.0, 0.0), wind_mps=(0.0, -10.0, 0.0))
    assert math.degrees(xw[6]) == pytest.approx(16.7, abs=0.1)
    assert uw[0] > u[0]  # more thrust in wind (paper Fig. 10)
    assert uw[3] > u[3]  # and more tail thrust


def test_wind_force_matches_the_paper() -> None:
    x = np.zeros(12)
    w = np.array([0.0, -10.0, 0.0])
    u = np.array([NOMINAL.mass_kg * NOMINAL.g_mps2, 0, 0, 0])
    xd = model.derivatives(x, u, NOMINAL.packed(), w)
    force_y = xd[4] * NOMINAL.mass_kg
    assert force_y == pytest.approx(-3.6, rel=1e-9)


def test_trimmed_state_is_an_equilibrium() -> None:
    x, u = trim(NOMINAL, (1.0, 0.0, 0.0))
    xd = model.derivatives(x, u, NOMINAL.packed(), np.zeros(3))
    np.testing.assert_allclose(xd[3:], 0.0, atol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_trim_converges_over_the_flight_envelope(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(50):
        params = NOMINAL.scaled(float(rng.uniform(0.6, 1.8)))
        v, w = rng.uniform(-8.0, 8.0, 3), rng.uniform(-20.0, 20.0, 3)
        x, u = trim(params, tuple(v), float(rng.uniform(-3.0, 3.0)), tuple(w))
        xd = model.derivatives(x, u, params.packed(), w)
        np.testing.assert_allclose(xd[3:6], 0.0, atol=1e-11)
        np.testing.assert_allclose(x[3:6], v)


def test_trim_needs_no_scipy_optimize() -> None:
    """A vehicle process trims its start state; scipy.optimize would add ~35 MiB to each one."""
    import subprocess
    import sys

    code = "import sys, heliform_core.trim; sys.exit('scipy.optimize' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


def test_zero_dynamics_pendulum_is_damped_by_rotor_lag() -> None:
    # The tracker holds the control point still; the CoM hangs d below it as a pendulum (period ~2 s)
    # that the controller cannot see. With the rotor-lag damping the swing dies out, without it not.
    from dataclasses import replace

    from heliform_core.mesh import Formation, Slot
    from heliform_core.scenario import Scenario, StraightPath, Vehicle, run

    def swing_deg(tau: float) -> float:
        params = replace(NOMINAL, tau_flap_s=tau)
        x, u = trim(params)
        x[9] = x[10] = 0.3  # roll- and pitch-rate kick
        p, _ = model.control_point(x, params.packed())
        sc = Scenario(
            name="hover",
            vehicles=(Vehicle("1", tuple(x), tuple(u)),),
            formation=Formation("hover", (Slot("1", "leader"),)),
            path=StraightPath(tuple(p), (0.0, 0.0, 0.0)),
            duration_s=20.0,
            params=params,
        )
        res = run(sc)
        last = res.t > 15.0
        pitch = np.degrees(res.X[last, 0, 7])
        return float(pitch.max() - pitch.min())

    damped, undamped = swing_deg(NOMINAL.tau_flap_s), swing_deg(0.0)
    assert undamped > 0.1  # degrees: still swinging 15 s later
    assert damped < 0.05 * undamped


def test_rk4_is_deterministic_and_batch_equals_single() -> None:
    rng = np.random.default_rng(7)
    X = rng.normal(0, 0.3, (5, 12))
    U = np.tile([14.0, 0.1, -1.3, 0.4], (5, 1))
    Pb = np.tile(NOMINAL.packed(), (5, 1))
    W = rng.normal(0, 3, (5, 3))
    batch = model.rk4_batch(X, U, 1e-3, Pb, W)
    for i in range(5):
        np.testing.assert_array_equal(batch[i], model.rk4_step(X[i], U[i], 1e-3, Pb[i], W[i]))
    np.testing.assert_array_equal(batch, model.rk4_batch(X, U, 1e-3, Pb, W))


def test_mass_scale_scales_mass_and_inertia_only() -> None:
    s = NOMINAL.scaled(1.2)
    assert s.mass_kg == pytest.approx(1.632)
    assert s.izz_kgm2 == pytest.approx(0.0323 * 1.2)
    assert s.l_t_m == NOMINAL.l_t_m
    with pytest.raises(ValueError, match="mass_scale"):
        NOMINAL.scaled(-1.0)


def test_saturation_clips_and_never_passes_nan() -> None:
    lo, hi = DEFAULT_LIMITS.lower(), DEFAULT_LIMITS.upper()
    out = model.saturate(np.array([45.0, -9.0, np.nan, 0.3]), lo, hi)
    assert out.tolist() == [30.0, -5.0, -5.0, 0.3]


@pytest.mark.parametrize(
    ("velocity", "yaw", "wind"),
    [((0.0, 0.0, 0.0), 0.0, (0.0, 0.0, 0.0)), ((1.0, 0.0, 0.0), 0.0, (0.0, -10.0, 0.0)),
     ((3.0, -2.0, 0.5), 1.2, (2.0, 1.0, 0.0)), ((0.0, 5.0, 0.0), -2.5, (0.0, 0.0, 0.0))],
)  # fmt: skip
def test_trim_finds_scipys_root(
    velocity: tuple[float, float, float], yaw: float, wind: tuple[float, float, float]
) -> None:
    from scipy.optimize import fsolve  # the reference only: heliform itself no longer needs SciPy

    x, u = trim(NOMINAL, velocity, yaw, wind)
    P, w = NOMINAL.packed(), np.array(wind)
    np.testing.assert_allclose(model.derivatives(x, u, P, w)[0:9], [*velocity, 0, 0, 0, 0, 0, 0], atol=1e-10)

    def residual(z: np.ndarray) -> np.ndarray:
        xx = x.copy()
        xx[6:8] = z[0:2]
        uu = np.array([z[2], 0.0, -z[2] * NOMINAL.l_r_m, -NOMINAL.k_m_m * z[2] / NOMINAL.l_t_m])
        return np.asarray(model.derivatives(xx, uu, P, w)[3:6])

    ref = fsolve(residual, np.array([0.0, 0.0, NOMINAL.mass_kg * NOMINAL.g_mps2]), xtol=1e-13)
    np.testing.assert_allclose([x[6], x[7], u[0]], ref, rtol=1e-11, atol=1e-13)
