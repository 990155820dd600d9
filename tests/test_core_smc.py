"""Sliding-mode gains: the discrete-time bound, presets, Eq. (77)."""

from __future__ import annotations

import numpy as np
import pytest

from heliform_core.smc import (
    PAPER_LALPHA,
    PRESET_100HZ,
    GainBoundError,
    Gains,
    gain_condition,
    smc_law,
    solve4,
)


def test_paper_gains_need_about_640_hz() -> None:
    PAPER_LALPHA.check_rate(1000.0)
    PAPER_LALPHA.check_rate(640.0)
    with pytest.raises(GainBoundError, match=r"output alpha .*k=100.*>= 637 Hz.*100 Hz"):
        PAPER_LALPHA.check_rate(100.0, ("l", "alpha", "z", "psi"))


def test_100hz_presets_satisfy_the_bound_with_margin() -> None:
    for g in PRESET_100HZ.values():
        g.check_rate(100.0)
        assert g.max_period_s() >= 2 * 0.01


def test_gains_are_validated() -> None:
    with pytest.raises(ValueError, match=r"gains.k\[2\]"):
        Gains(lam=(1, 1, 1, 1), k=(1, 1, -1, 1), delta=(1, 1, 1, 1))
    with pytest.raises(ValueError, match="4 values"):
        Gains(lam=(1, 1, 1), k=(1, 1, 1, 1), delta=(1, 1, 1, 1))  # type: ignore[arg-type]


def test_gain_condition_without_uncertainty_is_F_plus_eta() -> None:
    k = gain_condition(np.ones(4), np.array([1.0, 2, 3, 4]), np.full(4, 0.5), np.zeros((4, 4)))
    np.testing.assert_allclose(k, [1.5, 2.5, 3.5, 4.5])
    k2 = gain_condition(np.ones(4), np.ones(4), np.full(4, 0.5), np.full((4, 4), 0.05))
    assert np.all(k2 > 1.5)


def test_law_inverts_the_input_matrix_and_saturates_s() -> None:
    rng = np.random.default_rng(3)
    b = rng.normal(size=(4, 4)) + 4 * np.eye(4)
    f = rng.normal(size=4)
    ref = np.zeros((3, 4))
    gains = PAPER_LALPHA.packed()
    y = np.array([1.0, 0.0, 0.0, 0.0])  # far outside the boundary layer on output 1
    u, s, e = smc_law(y, np.zeros(4), f, b, ref, gains, np.zeros(4))
    # b u = -f + s_r_dot - k sat(s/delta): output 1 gets the full -k, the others only -f.
    np.testing.assert_allclose(b @ u, -f + np.array([-100.0, 0, 0, 0]))
    assert s[0] == pytest.approx(0.3) and e[0] == 1.0
    np.testing.assert_allclose(solve4(b, b @ np.arange(4.0)), np.arange(4.0), atol=1e-12)


def test_angle_errors_wrap() -> None:
    b = np.eye(4)
    ref = np.zeros((3, 4))
    ref[0, 3] = np.pi - 0.01
    _u, _s, e = smc_law(
        np.array([0, 0, 0, -np.pi + 0.01]),
        np.zeros(4),
        np.zeros(4),
        b,
        ref,
        PAPER_LALPHA.packed(),
        np.array([0.0, 0, 0, 1]),
    )
    assert e[3] == pytest.approx(0.02)
