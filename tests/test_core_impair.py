"""The impairment scheduler on a fake clock: loss/duplication statistics, order, delay, bandwidth cap."""

from __future__ import annotations

import numpy as np
import pytest

from heliform_core.impair import (
    Impairment,
    ImpairmentError,
    ImpairmentScheduler,
    parse_impairment_spec,
)

N = 20_000


def sched(seed: int = 7, stream: bool = False, **kw: float) -> ImpairmentScheduler:
    return ImpairmentScheduler(Impairment(**kw), np.random.default_rng(seed), stream=stream)  # type: ignore[arg-type]


def releases(s: ImpairmentScheduler, n: int, dt: float, size: int = 100) -> list[list[float]]:
    return [s.offer(k * dt, size) for k in range(n)]


def test_null_impairment_releases_every_packet_at_once() -> None:
    s = sched()
    assert Impairment().is_null
    assert releases(s, 100, 0.01) == [[k * 0.01] for k in range(100)]


@pytest.mark.parametrize("loss", [0.1, 0.3])
def test_loss_rate_within_tolerance(loss: float) -> None:
    s = sched(loss=loss)
    out = releases(s, N, 0.001)
    lost = sum(1 for r in out if not r)
    sigma = (N * loss * (1 - loss)) ** 0.5
    assert abs(lost - N * loss) < 4 * sigma
    assert s.counters.lost == lost and s.counters.released == N - lost


def test_duplication_rate_within_tolerance() -> None:
    s = sched(duplicate=0.05)
    out = releases(s, N, 0.001)
    dups = sum(1 for r in out if len(r) == 2)
    assert abs(dups - N * 0.05) < 4 * (N * 0.05 * 0.95) ** 0.5
    assert s.counters.duplicated == dups


def test_same_seed_same_schedule() -> None:
    kw = dict(loss=0.2, delay_s=0.02, jitter_s=0.01, duplicate=0.1, reorder=0.1)
    assert releases(sched(3, **kw), 500, 0.001) == releases(sched(3, **kw), 500, 0.001)
    assert releases(sched(3, **kw), 500, 0.001) != releases(sched(4, **kw), 500, 0.001)


def test_order_preserved_without_reorder_even_with_jitter() -> None:
    s = sched(loss=0.1, delay_s=0.02, jitter_s=0.015, duplicate=0.05)
    flat = [t for r in releases(s, 5000, 0.001) for t in r]
    assert flat == sorted(flat)


def test_reorder_lets_later_packets_overtake() -> None:
    s = sched(delay_s=0.005, reorder=0.05, reorder_gap_s=0.01)
    out = [r[0] for r in releases(s, N, 0.001)]
    overtaken = sum(1 for k in range(len(out) - 1) if out[k] > out[k + 1])
    assert abs(s.counters.reordered - N * 0.05) < 4 * (N * 0.05 * 0.95) ** 0.5
    assert overtaken >= 0.9 * s.counters.reordered
    assert all(t >= k * 0.001 + 0.005 - 1e-12 for k, t in enumerate(out))


def test_delay_distribution_is_uniform_around_the_mean() -> None:
    # One packet a second: far apart, so ordering never stretches a delay.
    s = sched(delay_s=0.05, jitter_s=0.02)
    d = np.array([r[0] - k * 1.0 for k, r in enumerate(releases(s, N, 1.0))])
    assert d.min() >= 0.03 - 1e-9 and d.max() <= 0.07 + 1e-9
    assert abs(d.mean() - 0.05) < 0.0005
    assert abs(d.std() - 0.02 / 3**0.5) < 0.0005  # uniform on ±J: std J/sqrt(3)


def test_delay_never_negative_when_jitter_exceeds_delay() -> None:
    s = sched(delay_s=0.005, jitter_s=0.02)
    d = [r[0] - k for k, r in enumerate(releases(s, 2000, 1.0))]
    assert min(d) >= 0.0


def test_bandwidth_cap_serialises_a_burst() -> None:
    # 80 kbit/s = 10 kB/s; bucket 1000 B: the first 1000 B pass at once, then one 100 B packet per 10 ms.
    s = sched(rate_bps=80_000, burst=1000)
    out = [s.offer(0.0, 100)[0] for _ in range(60)]
    assert out[:10] == [0.0] * 10
    assert out[10:] == pytest.approx([0.01 * (k + 1) for k in range(50)])


def test_bandwidth_cap_long_run_throughput() -> None:
    # Offered 20 kB/s for 10 s into a 10 kB/s cap with a 2 s backlog limit: ~10 kB/s gets through.
    s = sched(rate_bps=80_000, burst=2000, queue_limit_s=2.0)
    out = releases(s, 2000, 0.005)
    passed = [r for r in out if r]
    assert s.counters.queue_drops > 0
    last = max(r[0] for r in passed)
    rate = len(passed) * 100 / last
    assert 9_500 < rate < 11_000
    assert max(r[0] - k * 0.005 for k, r in enumerate(out) if r) <= 2.0 + 1e-9


def test_bandwidth_idle_refills_the_bucket() -> None:
    s = sched(rate_bps=80_000, burst=1000)
    for _ in range(10):
        s.offer(0.0, 100)
    assert s.offer(0.0, 100) == [pytest.approx(0.01)]
    assert s.offer(1.0, 1000) == [1.0]  # a second idle refilled the whole bucket


def test_stream_mode_never_drops_duplicates_or_reorders() -> None:
    s = sched(stream=True, loss=0.5, duplicate=0.5, reorder=0.5, delay_s=0.02, jitter_s=0.02, rate_bps=8e5)
    out = releases(s, 3000, 0.001, size=500)
    assert all(len(r) == 1 for r in out)
    flat = [r[0] for r in out]
    assert flat == sorted(flat)
    assert s.counters.lost == s.counters.duplicated == s.counters.reordered == s.counters.queue_drops == 0


def test_parameters_are_checked() -> None:
    for bad in (
        {"loss": 1.5},
        {"delay_s": -1.0},
        {"rate_bps": 0.0},
        {"burst": 0},
        {"jitter_s": float("nan")},
    ):
        with pytest.raises(ImpairmentError):
            Impairment(**bad)  # type: ignore[arg-type]


def test_spec_parsing() -> None:
    assert parse_impairment_spec("0.1,20,10") == Impairment(loss=0.1, delay_s=0.02, jitter_s=0.01)
    assert parse_impairment_spec("0.3") == Impairment(loss=0.3)
    for bad in ("", "a,b", "0.1,,3", "0.1,2,3,4", "2,0,0"):
        with pytest.raises(ImpairmentError):
            parse_impairment_spec(bad)


def test_on_wire_gives_the_simulated_impairment_at_a_speed() -> None:
    imp = Impairment(loss=0.1, delay_s=0.010, jitter_s=0.010, reorder_gap_s=0.004, rate_bps=64_000.0)
    assert imp.on_wire(1.0) is imp
    slow = imp.on_wire(0.25)  # a quarter as fast: a simulated 10 ms is 40 wall ms
    assert slow.delay_s == pytest.approx(0.040) and slow.jitter_s == pytest.approx(0.040)
    assert slow.reorder_gap_s == pytest.approx(0.016) and slow.queue_limit_s == pytest.approx(4.0)
    assert slow.rate_bps == pytest.approx(16_000.0)  # the fleet sends a quarter of the bytes per wall s
    assert (slow.loss, slow.duplicate, slow.reorder, slow.burst) == (0.1, 0.0, 0.0, imp.burst)
    with pytest.raises(ImpairmentError, match="speed"):
        imp.on_wire(0.0)
