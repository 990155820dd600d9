"""heliform_core.law.law_tail is exactly smc_law + saturate + kinematics, in one call."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from heliform_core import law
from heliform_core.model import kinematics, saturate
from heliform_core.params import DEFAULT_LIMITS, NOMINAL
from heliform_core.smc import ANGLE_MASK, PRESET_100HZ, smc_law

P, W = NOMINAL.packed(), np.zeros(3)
LO, HI = DEFAULT_LIMITS.lower(), DEFAULT_LIMITS.upper()


@settings(max_examples=200, deadline=None)  # the first example compiles the kernel
@given(
    seed=st.integers(0, 2**32 - 1),
    scheme=st.sampled_from(["leader", "l-alpha", "l-l"]),
    scale=st.sampled_from([0.1, 1.0, 100.0]),
)
def test_law_tail_is_the_separate_kernels(seed: int, scheme: str, scale: float) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=12) * [5, 5, 5, 1, 1, 1, 0.3, 0.3, 3, 0.5, 0.5, 0.5]
    y, yd, f = (rng.normal(size=4) * scale for _ in range(3))
    b = rng.normal(size=(4, 4)) + 4 * np.eye(4)
    ref = rng.normal(size=(3, 4))
    gains = PRESET_100HZ[scheme].packed()
    mask = ANGLE_MASK[scheme]
    out = np.full(law.OUT_SIZE, np.nan)
    code = law.law_tail(y, yd, f, b, ref, gains, mask, LO, HI, x, P, W, out)
    u_cmd, _s, e = smc_law(y, yd, f, b, ref, gains, mask)
    u = saturate(u_cmd, LO, HI)
    assert np.array_equal(out[law.U_CMD], u_cmd) and np.array_equal(out[law.ERROR], e)
    assert np.array_equal(out[law.U], u)
    assert np.array_equal(out[law.RECORD], kinematics(x, u, P, W))
    assert code == (law.SATURATED if np.any(u != u_cmd) else law.OK)


def test_a_non_finite_command_is_flagged_and_not_saturated_into_use() -> None:
    y = np.array([np.nan, 0.0, 0.0, 0.0])
    out = np.full(law.OUT_SIZE, -1.0)
    z = np.zeros(4)
    gains = PRESET_100HZ["leader"].packed()
    code = law.law_tail(
        y, z, z, np.eye(4), np.zeros((3, 4)), gains, ANGLE_MASK["leader"], LO, HI, np.zeros(12), P, W, out
    )
    assert code == law.NON_FINITE
    assert np.all(out[law.U] == -1.0) and np.all(out[law.RECORD] == -1.0)  # untouched
