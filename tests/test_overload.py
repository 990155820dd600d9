"""The fleet's load watch: the rule over CPU-time samples, and its /proc readers."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from gcs.overload import (
    OverloadConfig,
    OverloadWatch,
    Sample,
    cpu_s_of,
    machine_times_s,
    process_cpu_s,
)


def _feed(watch: OverloadWatch, shares: list[float], fleet_of_busy: float = 0.8) -> list[str | None]:
    """Windows of 5 s on ``watch.cores`` cores, each ``share`` busy (the fleet ``fleet_of_busy`` of it)."""
    out = [watch.sample(Sample(0.0, 0.0, {7: 0.0}))]
    busy = fleet = 0.0
    for k, share in enumerate(shares, start=1):
        busy += share * 5.0 * watch.cores
        fleet += share * fleet_of_busy * 5.0 * watch.cores
        out.append(watch.sample(Sample(5.0 * k, busy, {7: fleet})))
    return out


def test_the_warning_names_the_speed_the_capacity_estimate_fits() -> None:
    watch = OverloadWatch(2, speed=1.0, helicopters=32)
    out = _feed(watch, [0.98, 0.98, 0.98])
    assert "--speed 0.3" in out[2]  # gcs.capacity.fitting_speed(32, 2)


def test_it_warns_once_after_two_saturated_windows_in_a_row() -> None:
    watch = OverloadWatch(2, speed=1.0)
    out = _feed(watch, [0.99, 0.5, 0.97, 0.98, 0.99, 1.0])
    assert out[:4] == [None, None, None, None]  # one saturated window, then a quiet one: a transient
    assert out[4] is not None and out[5:] == [None, None]
    assert "98% of its 2 cores busy" in out[4] and "78% by this fleet" in out[4] and "--speed 0.5" in out[4]
    assert watch.warned and watch.peak_busy_share == pytest.approx(1.0)
    assert watch.peak_fleet_share == pytest.approx(0.8)


def test_a_fleet_that_fits_is_left_alone() -> None:
    watch = OverloadWatch(2, speed=0.5, cfg=OverloadConfig(busy_share=0.9))
    assert _feed(watch, [0.85, 0.89, 0.7, 0.89]) == [None] * 5
    assert not watch.warned and watch.peak_busy_share == pytest.approx(0.89)


def test_a_process_that_exits_does_not_make_the_fleet_share_negative() -> None:
    watch = OverloadWatch(2)
    watch.sample(Sample(0.0, 0.0, {1: 60.0, 2: 40.0}))
    watch.sample(Sample(5.0, 5.0, {2: 40.0}))
    assert watch.peak_fleet_share == 0.0 and watch.peak_busy_share == pytest.approx(0.5)


def test_a_process_started_between_samples_counts_all_its_cpu() -> None:
    """An agent restarted in flight is a new pid: its CPU time since its start is this window's, and the
    exited one's last partial window is lost (counted as nothing, never negative)."""
    watch = OverloadWatch(2)
    watch.sample(Sample(0.0, 0.0, {1: 10.0, 2: 50.0}))
    watch.sample(Sample(5.0, 8.0, {1: 12.0, 3: 2.0}))  # 2 exited, 3 (its restart) started
    assert watch.peak_fleet_share == pytest.approx(4.0 / 10.0)


def test_machine_busy_counts_everything_but_idle_and_iowait(tmp_path: Path) -> None:
    tck = os.sysconf("SC_CLK_TCK")
    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text(f"cpu  {tck} {tck} {tck} {100 * tck} {tck} {tck} {tck} {tck} {tck} 0\ncpu0 1 2 3 4\n")
    # busy: guest is already inside user; steal: the 8th field
    assert machine_times_s(stat) == pytest.approx((6.0, 1.0))
    assert machine_times_s()[0] > 0.0  # this machine's


def test_process_cpu_counts_live_processes_and_skips_gone_ones() -> None:
    burn = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass",
        ]
    )
    burn.wait(timeout=30)
    gone = burn.pid  # reaped: no /proc entry any more
    assert cpu_s_of(gone) is None
    own = cpu_s_of(os.getpid())
    assert own is not None and own > 0.0
    assert process_cpu_s([os.getpid(), gone]).keys() == {os.getpid()}
    assert process_cpu_s([os.getpid(), gone])[os.getpid()] >= own


def test_the_hypervisor_s_share_is_named_when_it_is_large() -> None:
    watch = OverloadWatch(2)
    watch.sample(Sample(0.0, 0.0, {1: 0.0}, 0.0))
    first = watch.sample(Sample(5.0, 9.9, {1: 4.0}, 4.0))  # 40 % stolen: warned of at once, on its own
    assert first is not None and first.startswith("the hypervisor took 40%")
    warning = watch.sample(Sample(10.0, 19.8, {1: 8.0}, 8.0))
    assert warning is not None and "40% taken by the hypervisor (steal)" in warning
    assert watch.peak_steal_share == pytest.approx(0.4)
    quiet = OverloadWatch(2)
    quiet.sample(Sample(0.0, 0.0, {1: 0.0}, 0.0))
    quiet.sample(Sample(5.0, 9.9, {1: 9.0}, 0.1))
    text = quiet.sample(Sample(10.0, 19.8, {1: 18.0}, 0.2))
    assert text is not None and "steal" not in text  # 1 % stolen: not worth a mention


def _steal_windows(watch: OverloadWatch, windows: list[tuple[float, float]]) -> list[str | None]:
    """5 s windows on ``watch.cores`` cores, each (busy, stolen share); the fleet uses 30 % of the cores."""
    out = [watch.sample(Sample(0.0, 0.0, {1: 0.0}, 0.0))]
    busy = steal = fleet = 0.0
    for k, (b, st) in enumerate(windows, start=1):
        span = 5.0 * watch.cores
        busy, steal, fleet = busy + b * span, steal + st * span, fleet + 0.3 * span
        out.append(watch.sample(Sample(5.0 * k, busy, {1: fleet}, steal)))
    return out


def test_a_host_that_takes_a_quarter_of_the_cores_is_warned_of_once_busy_or_not() -> None:
    watch = OverloadWatch(2, speed=1.0)
    out = _steal_windows(watch, [(0.5, 0.1), (0.87, 0.42), (0.9, 0.6), (0.6, 0.3)])
    assert out[:2] == [None, None] and out[3:] == [None, None]  # 10 % is noise; then once only
    assert out[2] is not None and "the hypervisor took 42% of this machine's 2 cores" in out[2]
    assert "this fleet's processes used 30%" in out[2] and "--speed 0.5" in out[2]
    assert watch.steal_warned and not watch.warned


def test_a_saturation_warning_that_names_the_steal_is_not_repeated_as_a_steal_warning() -> None:
    watch = OverloadWatch(2, speed=1.0)
    out = _steal_windows(watch, [(0.97, 0.3), (0.98, 0.3), (0.99, 0.5)])
    assert out[2] is not None and "saturated" in out[2] and "30% taken by the hypervisor" in out[2]
    assert out[3] is None and watch.warned and watch.steal_warned
