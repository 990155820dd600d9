"""f + b u of every input-output description against finite differences of the simulated outputs."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from heliform_core import io, model
from heliform_core.params import NOMINAL

P = NOMINAL.packed()
H = 2e-3


def _state(rng: np.random.Generator, offset: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    x = np.zeros(12)
    x[0:3] = rng.normal(0.0, 2.0, 3) + np.asarray(offset)
    x[3:6] = rng.normal(0.0, 1.5, 3)
    x[6:8] = rng.uniform(-0.6, 0.6, 2)
    x[8] = rng.uniform(-math.pi, math.pi)
    x[9:12] = rng.normal(0.0, 0.6, 3)
    return x


def _input(rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.uniform(2.0, 28.0), rng.normal(0, 1.5), rng.normal(0, 1.5), rng.normal(0, 1.5)])


def _wrap(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = a.copy()
    out[mask] = (out[mask] + math.pi) % (2 * math.pi) - math.pi
    return out


def _second_derivative(outputs, states, inputs, wind, mask) -> tuple[np.ndarray, np.ndarray]:
    """Richardson-extrapolated central differences of y along the simulated dynamics."""

    def y_at(h: float) -> np.ndarray:
        xs = [
            model.rk4_step(x, u, h, P, wind) if h != 0.0 else x for x, u in zip(states, inputs, strict=True)
        ]
        return outputs(*xs)[0]

    y0 = y_at(0.0)

    def d2(h: float) -> np.ndarray:
        return (_wrap(y_at(h) - y0, mask) + _wrap(y_at(-h) - y0, mask)) / (h * h)

    def d1(h: float) -> np.ndarray:
        return _wrap(y_at(h) - y_at(-h), mask) / (2 * h)

    return (4 * d2(H / 2) - d2(H)) / 3, (4 * d1(H / 2) - d1(H)) / 3


def _check(pred: np.ndarray, fd: np.ndarray, tol: float = 1e-4) -> None:
    rel = np.abs(fd - pred) / np.maximum(1.0, np.abs(pred))
    assert np.all(rel <= tol), f"f + b u = {pred}, finite differences = {fd}, relative error {rel}"


WINDS = st.sampled_from([(0.0, 0.0, 0.0), (0.0, -10.0, 0.0), (3.0, 4.0, -1.0)])
SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), wind=WINDS)
def test_tracker_matches_finite_differences(seed: int, wind: tuple[float, float, float]) -> None:
    rng = np.random.default_rng(seed)
    w = np.array(wind)
    x, u = _state(rng), _input(rng)
    mask = np.array([False, False, False, True])
    _y, yd, f, b = io.tracker_io(x, P, w)
    fd2, fd1 = _second_derivative(lambda xf: io.tracker_io(xf, P, w), [x], [u], w, mask)
    _check(f + b @ u, fd2)
    _check(yd, fd1)


@pytest.mark.parametrize("frame", [io.LALPHA_BODY, io.LALPHA_HEADING])
@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), wind=WINDS)
def test_l_alpha_matches_finite_differences(frame: int, seed: int, wind: tuple[float, float, float]) -> None:
    """In the body frame, and in the heading frame through its record (the yaw rate and acceleration
    derived from the leader's attitude, rates and angular acceleration): the same description, exact."""
    rng = np.random.default_rng(seed)
    w = np.array(wind)
    xl, ul = _state(rng), _input(rng)
    xf, uf = _state(rng, (rng.uniform(-8, 8), rng.uniform(4, 10), 0.0)), _input(rng)
    mask = np.array([False, True, False, True])

    def outputs(xf_: np.ndarray, xl_: np.ndarray):
        return io.lalpha_io(xf_, io.lalpha_leader(model.kinematics(xl_, ul, P, w), frame), P, w)

    _y, yd, f, b = outputs(xf, xl)
    fd2, fd1 = _second_derivative(outputs, [xf, xl], [uf, ul], w, mask)
    _check(f + b @ uf, fd2)
    _check(yd, fd1)


def test_l_alpha_heading_outputs_ignore_the_leader_s_roll_and_pitch() -> None:
    """Body frame: the leader's pitch tilts the slot (z12 moves by about l sin theta); heading frame: the
    same geometry reads the same outputs at any roll and pitch, and the heading's own outputs at hover."""
    rng = np.random.default_rng(7)
    xf = _state(rng, (-5.0, 0.0, 0.0))
    level = np.zeros(12)
    level[8] = 0.3
    tilted = level.copy()
    tilted[6], tilted[7] = 0.2, -0.5
    u = np.array([NOMINAL.mass_kg * 9.81, 0.0, 0.0, 0.0])
    y_level = io.lalpha_io(xf, model.kinematics(level, u, P, np.zeros(3)), P, np.zeros(3))[0]
    rec = model.kinematics(tilted, u, P, np.zeros(3))
    rec[0:3] = model.kinematics(level, u, P, np.zeros(3))[0:3]  # the same control point
    y_body = io.lalpha_io(xf, rec, P, np.zeros(3))[0]
    y_heading = io.lalpha_io(xf, io.lalpha_leader(rec, io.LALPHA_HEADING), P, np.zeros(3))[0]
    np.testing.assert_allclose(y_heading, y_level, atol=1e-12)
    assert abs(y_body[2] - y_level[2]) > 1.0  # 5 m behind a leader pitched 0.5 rad
    assert io.lalpha_leader(rec, io.LALPHA_BODY) is rec


def _ll_states(rng: np.random.Generator):
    x1 = _state(rng, (0.0, 2.5, 0.0))
    x2 = _state(rng, (0.0, -2.5, 0.0))
    x3 = _state(rng, (-rng.uniform(3, 8), 0.0, rng.uniform(-2, 2)))
    return x1, x2, x3


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), wind=WINDS)
@example(seed=2932, wind=(0.0, 0.0, 0.0))  # beta = 0.0013 rad, 0.71 rad/s: the stencil folds at 0
def test_l_l_matches_finite_differences(seed: int, wind: tuple[float, float, float]) -> None:
    rng = np.random.default_rng(seed)
    w = np.array(wind)
    x1, x2, x3 = _ll_states(rng)
    u1, u2, u3 = _input(rng), _input(rng), _input(rng)
    mask = np.array([False, False, False, True])

    def outputs(x3_: np.ndarray, x1_: np.ndarray, x2_: np.ndarray):
        return io.ll_io(x3_, model.kinematics(x1_, u1, P, w), model.kinematics(x2_, u2, P, w), P, w)

    y, yd, f, b = outputs(x3, x1, x2)
    # beta = arccos(.) lives in [0, pi]: a difference stencil that reaches across 0 or pi (within about
    # |beta_dot| * H of it) measures the fold, not the dynamics. The description itself is exact there.
    assume(min(y[2], math.pi - y[2]) > 5 * H * (abs(yd[2]) + 1.0))
    fd2, fd1 = _second_derivative(outputs, [x3, x1, x2], [u3, u1, u2], w, mask)
    _check(f + b @ u3, fd2)
    _check(yd, fd1)


def _record(p: tuple[float, float, float]) -> np.ndarray:
    rec = np.zeros(18)
    rec[0:3] = p
    rec[3] = 1.0
    return rec


def test_l_l_collinear_raises_clear_error() -> None:
    x3 = np.zeros(12)
    x3[0:3] = (0.0, 10.0, 1.0)  # control point at (0, 10, 0): on the line through the leaders
    with pytest.raises(ValueError, match="collinear"):
        io.ll_io(x3, _record((0.0, 0.0, 0.0)), _record((0.0, 5.0, 0.0)), P, np.zeros(3))


def test_l_l_beta_fold_raises_clear_error() -> None:
    x3 = np.zeros(12)
    x3[0:3] = (0.0, 2.5, -4.0)  # control point straight above the leaders' baseline: beta = pi
    with pytest.raises(ValueError, match="beta123 is 0 or pi"):
        io.ll_io(x3, _record((0.0, 0.0, 0.0)), _record((0.0, 5.0, 0.0)), P, np.zeros(3))


def test_l_l_vertical_baseline_raises_clear_error() -> None:
    x3 = np.zeros(12)
    x3[0:3] = (-5.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="vertical"):
        io.ll_io(x3, _record((0.0, 0.0, 0.0)), _record((0.0, 0.0, -5.0)), P, np.zeros(3))


def test_l_alpha_zero_distance_raises_clear_error() -> None:
    x = np.zeros(12)
    with pytest.raises(ValueError, match="l12 is zero"):
        io.lalpha_io(x, _record((0.0, 0.0, -3.0)), P, np.zeros(3))


def test_beta_is_half_pi_for_a_horizontal_formation_behind_the_leaders() -> None:
    x3 = np.zeros(12)
    x3[0:3] = (-5.0, 0.0, 1.0)
    y, _yd, _f, _b = io.ll_io(x3, _record((0.0, 2.5, 0.0)), _record((0.0, -2.5, 0.0)), P, np.zeros(3))
    assert y[2] == pytest.approx(math.pi / 2)
    assert y[0] == pytest.approx(math.hypot(5.0, 2.5))
