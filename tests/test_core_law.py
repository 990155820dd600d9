"""heliform_core.law.law_tail is exactly smc_law + saturate + kinematics, in one call; heliform_core.lawstep
is exactly the input-output description followed by law_tail."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heliform_core import law, lawstep
from heliform_core.io import LALPHA_BODY, LALPHA_HEADING, heading_record, lalpha_io, ll_io, tracker_io
from heliform_core.model import kinematics, saturate
from heliform_core.neighbour import MAX_EXTRAPOLATION_S, extrapolate_state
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


@settings(max_examples=100, deadline=None)  # the first example compiles the kernels
@given(
    seed=st.integers(0, 2**32 - 1),
    scheme=st.sampled_from(["leader", "l-alpha", "l-alpha heading", "l-l"]),
)
def test_lawstep_is_the_description_then_law_tail(seed: int, scheme: str) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=12) * [5, 5, 5, 1, 1, 1, 0.3, 0.3, 0.5, 0.5, 0.5, 0.5]
    lead1 = rng.normal(size=18) * 0.3
    lead1[0:3] += [0.0, -5.0, 0.0]
    lead2 = rng.normal(size=18) * 0.3
    lead2[0:3] += [-5.0, 0.0, 0.0]
    ref = rng.normal(size=(3, 4))
    heading = scheme == "l-alpha heading"
    scheme = "l-alpha" if heading else scheme
    gains, mask = PRESET_100HZ[scheme].packed(), ANGLE_MASK[scheme]
    out = np.full(lawstep.OUT_SIZE, np.nan)
    want = np.full(law.OUT_SIZE, np.nan)
    if scheme == "leader":
        y, yd, f, b = tracker_io(x, P, W)
        code = lawstep.tracker_step(x, ref, gains, mask, LO, HI, P, W, out)
    elif heading:
        y, yd, f, b = lalpha_io(x, heading_record(lead1), P, W)
        code = lawstep.lalpha_step(x, lead1, ref, gains, mask, LO, HI, P, W, out, LALPHA_HEADING)
    elif scheme == "l-alpha":
        y, yd, f, b = lalpha_io(x, lead1, P, W)
        code = lawstep.lalpha_step(x, lead1, ref, gains, mask, LO, HI, P, W, out, LALPHA_BODY)
    else:
        try:
            y, yd, f, b = ll_io(x, lead1, lead2, P, W)
        except ValueError as exc:  # a singular geometry: refused the same way
            with pytest.raises(ValueError, match=re.escape(str(exc))):
                lawstep.ll_step(x, lead1, lead2, ref, gains, mask, LO, HI, P, W, out)
            return
        code = lawstep.ll_step(x, lead1, lead2, ref, gains, mask, LO, HI, P, W, out)
    assert code == law.law_tail(y, yd, f, b, ref, gains, mask, LO, HI, x, P, W, want)
    assert np.array_equal(out[: law.OUT_SIZE], want, equal_nan=True)
    assert np.array_equal(out[lawstep.Y], y)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dt_ms=st.sampled_from([0.0, 0.3, 3.0, 17.0, 600.0]))
def test_record_steps_extrapolate_as_neighbour_does(seed: int, dt_ms: float) -> None:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=12) * [5, 5, 5, 1, 1, 1, 0.3, 0.3, 0.5, 0.5, 0.5, 0.5]
    s1 = tuple(float(v) for v in rng.normal(size=18) * 0.3 + np.r_[0.0, -5.0, 0.0, [0.0] * 15])
    s2 = tuple(float(v) for v in rng.normal(size=18) * 0.3 + np.r_[-5.0, 0.0, 0.0, [0.0] * 15])
    t_ns = 10**12 + round(dt_ms * 1e6)
    tau = min(max(0.0, (t_ns - 10**12) * 1e-9), MAX_EXTRAPOLATION_S)
    e1, e2 = extrapolate_state(s1, 10**12, t_ns), extrapolate_state(s2, 10**12, t_ns)
    assert np.array_equal(lawstep.extrapolated(s1, tau), e1)
    ref = rng.normal(size=(3, 4))
    for scheme in ("l-alpha", "l-l"):
        gains, mask = PRESET_100HZ[scheme].packed(), ANGLE_MASK[scheme]
        got, want = np.full(lawstep.OUT_SIZE, np.nan), np.full(lawstep.OUT_SIZE, np.nan)
        try:
            if scheme == "l-alpha":
                fr = LALPHA_HEADING if seed % 2 else LALPHA_BODY
                code = lawstep.lalpha_step(x, e1, ref, gains, mask, LO, HI, P, W, want, fr)
                assert lawstep.lalpha_record_step(x, s1, tau, ref, gains, mask, LO, HI, P, W, got, fr) == code
            else:
                code = lawstep.ll_step(x, e1, e2, ref, gains, mask, LO, HI, P, W, want)
                assert (
                    lawstep.ll_record_step(x, s1, tau, s2, tau, ref, gains, mask, LO, HI, P, W, got) == code
                )
        except ValueError:  # a singular geometry (both raise it: the same description)
            continue
        assert np.array_equal(got, want, equal_nan=True)
