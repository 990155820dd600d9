"""The allocation-free kernels (fastio) compute what the reference kernels compute."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from heliform_core import fastio as F
from heliform_core import io, model, smc
from heliform_core.params import NOMINAL

P = NOMINAL.packed()
Z3 = np.zeros(3)


def _state(rng: np.random.Generator, pos: tuple[float, float, float]) -> np.ndarray:
    x = rng.normal(size=12) * 0.3
    x[0:3] += pos
    return x


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_fast_kernels_match_reference(seed: int) -> None:
    rng = np.random.default_rng(seed)
    u = rng.normal(size=4) + np.array([13.0, 0.0, 0.0, 0.0])
    x = _state(rng, (0.0, 0.0, 0.0))
    w = rng.normal(size=3)
    out = np.empty(12)
    F.derivatives_into(x, u, P, (w[0], w[1], w[2]), out)
    np.testing.assert_allclose(out, model.derivatives(x, u, P, w), rtol=1e-13, atol=1e-13)
    xx = x.copy()
    F.rk4_inplace(xx, u, 0.01, P, (w[0], w[1], w[2]), np.empty((5, 12)))
    np.testing.assert_allclose(xx, model.rk4_step(x, u, 0.01, P, w), rtol=1e-13, atol=1e-13)
    rec = np.empty(18)
    F.kinematics_into(x, u, P, (0.0, 0.0, 0.0), rec, np.empty(12))
    np.testing.assert_allclose(rec, model.kinematics(x, u, P, Z3), rtol=1e-13, atol=1e-13)

    lead1 = model.kinematics(_state(rng, (0.0, 0.0, 0.0)), u, P, Z3)
    lead2 = model.kinematics(_state(rng, (5.0, 3.0, 0.0)), u, P, Z3)
    fol = _state(rng, (0.0, 6.0, -2.0))
    y, yd, f, b = np.empty(4), np.empty(4), np.empty(4), np.empty((4, 4))
    checks = (
        (lambda: F.tracker_into(fol, P, y, yd, f, b), lambda: io.tracker_io(fol, P, Z3)),
        (lambda: F.lalpha_into(fol, lead1, P, y, yd, f, b), lambda: io.lalpha_io(fol, lead1, P, Z3)),
        (lambda: F.ll_into(fol, lead1, lead2, P, y, yd, f, b), lambda: io.ll_io(fol, lead1, lead2, P, Z3)),
    )
    for fast, reference in checks:
        assert fast() == F.OK
        for got, want in zip((y, yd, f, b), reference(), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)
    ref_traj = rng.normal(size=(3, 4))
    g = smc.PRESET_100HZ["l-l"].packed()
    mask = smc.ANGLE_MASK["l-alpha"]
    e, uu = np.empty(4), np.empty(4)
    scratch = (np.empty(4), np.empty((4, 4)), np.empty(4))
    assert F.smc_into(y, yd, f, b, ref_traj, g, mask, e, *scratch, uu) == F.OK
    u2, _s, e2 = smc.smc_law(y, yd, f, b, ref_traj, g, mask)
    np.testing.assert_allclose(uu, u2, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(e, e2, rtol=1e-12, atol=1e-12)


def test_singular_geometry_is_a_status_not_an_exception() -> None:
    rng = np.random.default_rng(0)
    u = np.array([13.0, 0.0, -1.3, 0.3])
    lead1 = model.kinematics(np.zeros(12), u, P, Z3)
    x2 = np.zeros(12)
    x2[0] = 5.0
    lead2 = model.kinematics(x2, u, P, Z3)
    fol = np.zeros(12)
    fol[0] = 10.0  # on the leaders' line: gamma = 0
    y, yd, f, b = np.empty(4), np.empty(4), np.empty(4), np.empty((4, 4))
    assert F.ll_into(fol, lead1, lead2, P, y, yd, f, b) == F.SINGULAR_GEOMETRY
    above = model.kinematics(np.zeros(12), u, P, Z3)
    assert F.lalpha_into(np.zeros(12), above, P, y, yd, f, b) == F.SINGULAR_GEOMETRY
    nan_state = _state(rng, (0.0, 6.0, 0.0))
    nan_state[3] = np.nan
    st_nan = F.ll_into(nan_state, lead1, lead2, P, y, yd, f, b)  # must not raise
    assert st_nan != F.OK or not np.all(np.isfinite(f))
    zeros = np.zeros((4, 4))
    assert F.solve4_into(zeros, np.ones(4), np.empty((4, 4)), np.empty(4), np.empty(4)) == F.SINGULAR_B
