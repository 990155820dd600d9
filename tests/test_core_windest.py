"""The wind estimate (heliform_core.windest): from exact state samples of the real plant it finds the wind
the helicopter flies in, holds still air at zero, and refuses what it cannot use."""

from __future__ import annotations

import numpy as np
import pytest

from heliform_core.model import rk4_step
from heliform_core.params import NOMINAL
from heliform_core.trim import trim
from heliform_core.windest import MAX_WIND_MPS, WindEstimator, drag_accel, wind_for_drag

P = NOMINAL.packed()


def _moved(x: np.ndarray, u: np.ndarray, wind: np.ndarray, seconds: float = 0.01) -> np.ndarray:
    for _ in range(round(seconds / 0.001)):
        x = rk4_step(x, u, 0.001, P, wind)
    return x


def _fly(wind_mps: tuple[float, float, float], seconds: float, est: WindEstimator, v=(1.0, 0.0, 0.0)) -> None:
    """The plant trimmed for ``v`` in ``wind_mps``, sampled at 100 Hz (1 kHz RK4 between samples); each
    sample offered with the previous one moved by the model in the estimate's wind (as the agent does)."""
    x, u = trim(NOMINAL, velocity_mps=v, wind_mps=wind_mps)
    w = np.asarray(wind_mps, dtype=float)
    for k in range(int(seconds * 100)):
        dt, prev = est.gap_s(k * 0.01), est.previous
        pred = _moved(prev[0], u, est.wind_mps, dt) if dt is not None and prev is not None else None
        est.offer(x.copy(), k * 0.01, pred)
        x = _moved(x, u, w)


@pytest.mark.parametrize("wind", [(0.0, -8.0, 0.0), (3.0, 2.0, 0.0), (-6.0, 0.0, 0.5)])
def test_finds_the_wind_of_a_steady_flight(wind: tuple[float, float, float]) -> None:
    est = WindEstimator(P, tau_s=0.5)
    _fly(wind, 5.0, est)
    assert est.updates == 124  # a pair every 40 ms
    assert np.allclose(est.wind_mps, wind, atol=0.05), est.wind_mps
    # The estimate's drag is what the plant meets: the model in that wind agrees with the samples.
    x, _u = trim(NOMINAL, velocity_mps=(1.0, 0.0, 0.0), wind_mps=wind)
    seen, true = np.empty(3), np.empty(3)
    drag_accel(x, P, est.wind_mps, seen)
    drag_accel(x, P, np.asarray(wind), true)
    assert np.allclose(seen, true, atol=0.01)


def test_still_air_stays_still() -> None:
    est = WindEstimator(P, tau_s=0.5)
    _fly((0.0, 0.0, 0.0), 3.0, est)
    assert np.linalg.norm(est.wind_mps) < 0.01, est.wind_mps


def test_the_estimate_lags_by_its_time_constant() -> None:
    slow, fast = WindEstimator(P, tau_s=2.0), WindEstimator(P, tau_s=0.25)
    _fly((0.0, -8.0, 0.0), 1.0, slow)
    _fly((0.0, -8.0, 0.0), 1.0, fast)
    # After 1 s the 0.25 s filter is near the wind, the 2 s one well short of it.
    assert abs(fast.wind_mps[1] + 8.0) < 0.5 < abs(slow.wind_mps[1] + 8.0)


def test_wind_for_drag_inverts_the_models_drag() -> None:
    x = np.zeros(12)
    x[3:6] = (1.0, 0.5, -0.2)
    for wind in ((0.0, -10.0, 0.0), (4.0, 4.0, 1.0), (1.0, 0.5, -0.2)):
        drag, back = np.empty(3), np.empty(3)
        drag_accel(x, P, np.asarray(wind), drag)
        wind_for_drag(x[3:6], drag, P, back)
        assert np.allclose(back, wind, atol=1e-9)


def test_a_storm_is_capped() -> None:
    back = np.empty(3)
    wind_for_drag(np.zeros(3), np.array([0.0, 1e4, 0.0]), P, back)
    assert np.linalg.norm(back) == pytest.approx(MAX_WIND_MPS)


def test_what_cannot_be_used_is_skipped_and_the_estimate_held() -> None:
    est = WindEstimator(P, tau_s=0.5)
    _fly((0.0, -8.0, 0.0), 3.0, est)
    held, n = est.wind_mps.copy(), est.updates
    x, _u = trim(NOMINAL, velocity_mps=(1.0, 0.0, 0.0))
    bad = x.copy()
    bad[4] = np.nan
    est.offer(x, 10.0, x)  # a gap past MAX_GAP_S since the flight's last sample
    est.offer(bad, 10.04, x)  # a non-finite sample
    est.offer(x, 10.08, x)  # (its pair with the bad one: not finite either)
    est.offer(x, 10.12, bad)  # a non-finite prediction
    est.offer(x, 10.16, None)  # the vehicle's own controller flew meanwhile: nothing predicted
    est.offer(x, 10.16, x)  # not later than the previous sample
    est.offer(bad, 10.17, x)  # too soon after the previous sample: passed over, the pair waits
    assert est.previous is not None and est.previous[1] == 10.16
    assert est.gap_s(10.17) is None and est.gap_s(10.3) is None and est.gap_s(10.2) == pytest.approx(0.04)
    assert est.updates == n
    assert np.array_equal(est.wind_mps, held)


def test_a_time_constant_must_be_positive() -> None:
    with pytest.raises(ValueError, match="time constant"):
        WindEstimator(P, tau_s=0.0)
