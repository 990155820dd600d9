"""Own-state prediction over the loop's delay, and the leaders' feed-forward low-pass."""

from __future__ import annotations

import math

import numpy as np
import pytest

from agent.control import FormationController, Plan
from agent.predict import predicted_state, replayed_between, replayed_state
from heliform_core import model, paper
from heliform_core.neighbour import NeighbourState
from heliform_core.params import NOMINAL
from heliform_core.smc import PRESET_100HZ
from heliform_core.trim import trim

P = NOMINAL.packed()
W0 = np.zeros(3)


def _hover() -> tuple[np.ndarray, np.ndarray]:
    x, u = trim(NOMINAL, velocity_mps=(1.0, 0.0, 0.0), yaw_rad=0.0)
    return np.asarray(x), np.asarray(u)


def _plant(x: np.ndarray, schedule: list[tuple[float, np.ndarray]], t0: float, t1: float) -> np.ndarray:
    """The plant from t0 to t1 at 0.1 ms steps, applying each (t_apply, u) of ``schedule`` from t_apply."""
    h = 1e-4
    n = int(round((t1 - t0) / h))
    for i in range(n):
        t = t0 + i * h
        u = [uu for ta, uu in schedule if ta <= t + 1e-12][-1]
        x = np.asarray(model.rk4_step(x, u, h, P, W0))
    return x


def test_replay_applies_each_sent_setpoint_from_when_the_vehicle_gets_it() -> None:
    x0, u0 = _hover()
    u1 = u0 + np.array([1.5, 0.2, -0.3, 0.1])
    u2 = u0 + np.array([-1.0, -0.2, 0.1, 0.0])
    latency = 0.004
    # Sent at 0.990 (in force at the sample), 1.000 and 1.010; the state was sampled at 0.995, now is 1.012.
    sent = [(0.990, u0), (1.000, u1), (1.010, u2)]
    got = replayed_state(x0, 1.012 - 0.995, sent, 1.012, latency)
    schedule = [(t + latency, u) for t, u in sent]
    schedule[0] = (-math.inf, u0)
    want = _plant(x0, schedule, 0.995, 1.012 + latency)
    np.testing.assert_allclose(got, want, atol=1e-7)
    # The last-command prediction misses what u1 did meanwhile.
    naive = predicted_state(x0, u2, 1.012 - 0.995, math.nan)
    assert np.linalg.norm(naive[3:6] - want[3:6]) > 10 * np.linalg.norm(got[3:6] - want[3:6])


def test_replay_with_one_command_is_the_plain_prediction_and_without_any_the_state() -> None:
    x0, u0 = _hover()
    u = u0 + np.array([0.5, 0.1, 0.0, 0.0])
    got = replayed_state(x0, 0.006, [(0.0, u)], 1.0, 0.0025)
    np.testing.assert_allclose(got, model.rk4_step(x0, u, 0.0085, P, W0), atol=1e-9)
    np.testing.assert_array_equal(replayed_state(x0, 0.006, [], 1.0, 0.0025), x0)


def test_the_pair_prediction_replays_the_commands_between_two_samples_in_the_wind() -> None:
    # What the wind estimate compares the next ODOMETRY with: the previous sample (at 0.995) moved to this
    # one's instant (1.005) with each setpoint from its application on, in the estimate's wind; no lead.
    x0, u0 = _hover()
    u1 = u0 + np.array([1.5, 0.2, -0.3, 0.1])
    latency, wind = 0.004, np.array([0.0, -6.0, 0.0])
    sent = [(0.990, u0), (0.998, u1)]
    got = replayed_between(x0, 0.010, sent, 1.005, latency, wind)
    assert got is not None
    h = 1e-4
    x = x0
    for i in range(100):  # the plant at 0.1 ms steps: u0, then u1 from 0.998 + latency
        x = np.asarray(model.rk4_step(x, u1 if 0.995 + i * h >= 1.002 - 1e-12 else u0, h, P, wind))
    np.testing.assert_allclose(got, x, atol=1e-7)
    assert replayed_between(x0, 0.010, [], 1.005, latency, wind) is None  # no command known


def _ff_controller(tau: float) -> FormationController:
    sc = paper.l_alpha(rate_hz=100.0, gains=dict(PRESET_100HZ))
    plan = Plan({sc.formation.name: sc.formation}, sc.formation.name, sc.path, sc.gains, 100.0)
    return FormationController(2, plan, feedforward_tau_s=tau)


def _record(k: int, acc: float, wdot: float, period_ns: int = 10_000_000) -> NeighbourState:
    st = [0.0] * 18
    st[6] = acc
    st[15] = wdot
    return NeighbourState(1, k, k * period_ns, tuple(st))


def test_feedforward_filter_passes_the_mean_and_damps_record_to_record_noise() -> None:
    ctl = _ff_controller(0.1)
    rng = np.random.default_rng(3)
    out = []
    for k in range(300):  # 3 s of records at 100 Hz: mean 1.0, noise ±2 record to record
        noise = float(rng.uniform(-2.0, 2.0))
        rec = ctl._filtered(_record(k, 1.0 + noise, -0.5 + noise))
        out.append((rec.state[6], rec.state[15]))
    tail = np.array(out[100:])
    assert abs(tail[:, 0].mean() - 1.0) < 0.1 and abs(tail[:, 1].mean() + 0.5) < 0.1
    assert tail[:, 0].std() < 0.25  # raw std 1.15: the 0.1 s low-pass at 100 Hz leaves ~0.2
    # The same record twice is filtered once; the other fields pass unchanged.
    again = ctl._filtered(_record(299, 50.0, 50.0))
    assert again.state[6] == out[-1][0]
    assert ctl._filtered(_record(300, 1.0, 1.0)).state[0:6] == (0.0,) * 6


def test_feedforward_filter_restarts_after_a_gap_and_is_off_at_zero() -> None:
    ctl = _ff_controller(0.1)
    for k in range(50):
        ctl._filtered(_record(k, 0.0, 0.0))
    after_gap = ctl._filtered(_record(50 + 200, 3.0, 3.0))  # 2 s without records: start from the new one
    assert after_gap.state[6] == 3.0
    raw = _record(7, 9.0, -9.0)
    assert _ff_controller(0.0)._filtered(raw) is raw


def test_odometry_age_reads_the_extra_trip_from_the_time_stamps_and_refuses_older_samples() -> None:
    from agent.predict import ODOMETRY_TRIP_S, OdometryAge

    age = OdometryAge(window_s=1.0)
    offset_s = 1234.5  # the vehicle's clock and ours disagree by anything: only differences count
    # Samples every 10 ms; the third is held up 15 ms on the way.
    for k, extra in enumerate([0.0, 0.0, 0.015, 0.0]):
        sample_s = 0.01 * k
        arrival = sample_s + 0.0002 + extra
        taken = age.offer(int(round(sample_s * 1e6)), arrival, arrival + offset_s - sample_s)
        assert taken
        if k == 2:
            assert abs(age.age_s(arrival + 0.003) - (0.003 + ODOMETRY_TRIP_S + 0.015)) < 1e-9
    assert abs(age.age_s(0.0302 + 0.004) - (0.004 + ODOMETRY_TRIP_S)) < 1e-9
    # A reordered (older) or duplicated sample does not replace the held one.
    assert not age.offer(20_000, 0.036, 0.036 + offset_s - 0.02)
    assert not age.offer(30_000, 0.037, 0.037 + offset_s - 0.03)
    assert age.refused == 2 and age.sample_us == 30_000
    # The quickest trip is forgotten after the window: a lasting slower path becomes the new base.
    for k in range(4, 300):
        sample_s = 0.01 * k
        arrival = sample_s + 0.0102
        assert age.offer(int(round(sample_s * 1e6)), arrival, arrival + offset_s - sample_s)
    assert age.extra_s < 1e-9
    # A vehicle rebooted (its time_usec counts from 0 again): taken at once, with its new clock offset.
    assert age.offer(5_000, 3.5, 3.5 + 77.0 - 0.005) and age.sample_us == 5_000 and age.extra_s == 0.0


def _replayed_step_by_step(state, sample_age_s, sent, now_s, latency_s, max_step_s=0.01, lead_s=0.0):  # type: ignore[no-untyped-def]
    """replayed_state as it was written before its spans were integrated in one compiled call."""
    t = now_s - sample_age_s
    t_end = min(now_s + latency_s + lead_s, t + 0.1)
    if not sent or t_end <= t:
        return state
    x = np.asarray(state, dtype=float)
    k = 0
    while k + 1 < len(sent) and sent[k + 1][0] + latency_s <= t:
        k += 1
    while t < t_end - 1e-9:
        t_next = sent[k + 1][0] + latency_s if k + 1 < len(sent) else t_end
        t_next = min(max(t_next, t), t_end)
        while t < t_next - 1e-9:
            h = min(max_step_s, t_next - t)
            x = np.asarray(model.rk4_step(x, sent[k][1], h, P, W0))
            t += h
        if k + 1 < len(sent):
            k += 1
        t = t_next
    return x


@pytest.mark.parametrize("seed", range(20))
def test_replay_is_exactly_the_step_by_step_integration(seed: int) -> None:
    rng = np.random.default_rng(seed)
    x0, u0 = _hover()
    x0 = x0 + rng.normal(size=12) * 0.1
    now = 5.0
    n = int(rng.integers(1, 17))
    times = np.sort(now - rng.uniform(0.0, 0.15, size=n))
    sent = [(float(t), u0 + rng.normal(size=4) * 0.3) for t in times]
    age, latency, lead = float(rng.uniform(0.0, 0.12)), float(rng.uniform(0.0, 0.005)), 0.005
    got = replayed_state(x0, age, sent, now, latency, lead_s=lead)
    want = _replayed_step_by_step(x0, age, sent, now, latency, lead_s=lead)
    assert np.array_equal(got, want)
