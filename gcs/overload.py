"""A live warning when a SITL fleet saturates its machine, or the host takes the machine's CPU from it
(hypervisor steal): the agents then miss their deadlines.

A fleet that does not fit the machine's cores in real time still flies — the vehicles' compiled loops keep
their real-time factor near 1 — but the agents fall behind, and a formation can break up without any
other sign until the summary (a 32-helicopter fleet on 2 cores: 77 % of the agents' ticks late, errors up
to 14 m). :class:`OverloadWatch` is the pure rule over CPU-time samples (fed by ``fleet up`` every
:attr:`OverloadConfig.window_s`); :func:`machine_times_s` and :func:`process_cpu_s` read Linux's /proc.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from .capacity import fitting_speed


@dataclass(frozen=True)
class OverloadConfig:
    window_s: float = 5.0
    """Wall seconds between two samples."""
    busy_share: float = 0.95
    """Share of all cores busy over a window that counts as saturated."""
    windows: int = 2
    """Consecutive saturated windows before the warning (one can be a start-up transient)."""
    steal_share: float = 0.25
    """Share of all cores the hypervisor takes over one window that is warned of on its own, busy or not: it
    starves the agents (a 4-helicopter fleet, under a third of the cores, crashed two followers at 42-78 %
    stolen, the machine never 95 % busy two windows running). Idle hosts here steal under 1 %."""


@dataclass(frozen=True)
class Sample:
    wall_s: float
    """Monotonic wall time of the sample [s]."""
    machine_busy_s: float
    """CPU seconds the machine's cores have been busy since boot (all processes)."""
    fleet_cpu_s: Mapping[int, float] = field(default_factory=dict)
    """CPU seconds each live process of the fleet has used since it started, by pid. Per process, so that
    the fleet's share stays right when its processes change: one started since the last sample (an agent
    restarted in flight) counts all its CPU time, one gone counts nothing."""
    machine_steal_s: float = 0.0
    """CPU seconds since boot that the hypervisor gave to other guests while this one wanted to run
    (``steal`` in /proc/stat; part of ``machine_busy_s``): a shared host's share of the variance."""


class OverloadWatch:
    """Feed it a :class:`Sample` per window; it answers a warning once, after ``windows`` saturated ones."""

    def __init__(
        self,
        cores: int,
        speed: float = 1.0,
        cfg: OverloadConfig = OverloadConfig(),
        helicopters: int | None = None,
    ) -> None:
        self.cores = max(1, cores)
        self.speed = speed
        self.helicopters = helicopters
        """The fleet's size, if known: the warning then names the speed ``gcs.capacity`` estimates to fit."""
        self.cfg = cfg
        self._last: Sample | None = None
        self._run = 0
        self.warned = False
        """Warned of saturation (summary ``machine_saturated``)."""
        self.steal_warned = False
        """Warned of the hypervisor's share (:attr:`OverloadConfig.steal_share`; ``machine_stolen``)."""
        self.peak_busy_share = 0.0
        """Highest share of all cores busy over one window so far."""
        self.peak_fleet_share = 0.0
        """Highest share of all cores the fleet's processes used over one window so far."""
        self.peak_steal_share = 0.0
        """Highest share of all cores stolen by the hypervisor over one window so far."""

    def sample(self, s: Sample) -> str | None:
        last, self._last = self._last, s
        if last is None or s.wall_s <= last.wall_s:
            return None
        span = (s.wall_s - last.wall_s) * self.cores
        busy = (s.machine_busy_s - last.machine_busy_s) / span
        fleet = sum(max(0.0, c - last.fleet_cpu_s.get(pid, 0.0)) for pid, c in s.fleet_cpu_s.items()) / span
        self.peak_busy_share = max(self.peak_busy_share, busy)
        steal = max(0.0, (s.machine_steal_s - last.machine_steal_s) / span)
        self.peak_fleet_share = max(self.peak_fleet_share, fleet)
        self.peak_steal_share = max(self.peak_steal_share, steal)
        self._run = self._run + 1 if busy >= self.cfg.busy_share else 0
        if not self.warned and self._run >= self.cfg.windows:
            self.warned = True
            self.steal_warned = self.steal_warned or steal >= self.cfg.steal_share  # said here too
            stolen = f", {steal:.0%} taken by the hypervisor (steal)" if steal >= 0.05 else ""
            return (
                f"this machine is saturated: {busy:.0%} of its {self.cores} cores busy over the last "
                f"{self.cfg.window_s * self.cfg.windows:g} s, {fleet:.0%} by this fleet's processes{stolen}; "
                f"the agents miss control deadlines and the formation may break up — fly it slower "
                f"(--speed {self._slower():g}) or on more cores"
            )
        if not self.steal_warned and steal >= self.cfg.steal_share:
            self.steal_warned = True
            return (
                f"the hypervisor took {steal:.0%} of this machine's {self.cores} cores over the last "
                f"{self.cfg.window_s:g} s (steal; this fleet's processes used {fleet:.0%}): the agents get "
                f"less CPU than they need, miss control deadlines and the formation may break up — fly it "
                f"slower (--speed {self._slower():g}) or on a quieter host"
            )
        return None

    def _slower(self) -> float:
        """The speed a warning suggests: what ``gcs.capacity`` estimates to fit if slower, else half."""
        if self.helicopters:
            fit = fitting_speed(self.helicopters, self.cores)
            if fit is not None and fit < self.speed:
                return fit
        return self.speed / 2


def machine_times_s(stat: Path = Path("/proc/stat")) -> tuple[float, float]:
    """(busy, steal): CPU seconds since boot that all cores have been busy (everything but idle and iowait;
    steal included) and that the hypervisor stole."""
    fields = [int(x) for x in stat.read_text().splitlines()[0].split()[1:]]
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)
    steal = fields[7] if len(fields) > 7 else 0
    tck = os.sysconf("SC_CLK_TCK")
    return (sum(fields[:8]) - idle) / tck, steal / tck  # guest time is inside user already


def _stat_cpu_s(stat: str) -> float:
    """utime + stime [s] of a /proc ``stat`` line (a process's or a thread's; the name may hold spaces)."""
    fields = stat.rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def cpu_s_of(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) process ``pid`` has used; None when it is gone."""
    try:
        return _stat_cpu_s(Path(f"/proc/{pid}/stat").read_text())
    except (OSError, IndexError, ValueError):
        return None


def thread_cpu_s(pid: int) -> dict[str, float]:
    """CPU seconds (user + system) per thread group of a live process: "main" (its first thread: a
    heliform process's loop) and the others by name, pools summed (Zenoh's ``rx-0``, ``rx-1`` -> ``rx``)."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            text = (task / "stat").read_text()
        except OSError:
            continue  # the thread ended meanwhile
        name = text[text.index("(") + 1 : text.rindex(")")]
        group = "main" if int(task.name) == pid else name.rstrip("0123456789").rstrip("-") or name
        out[group] = out.get(group, 0.0) + _stat_cpu_s(text)
    return out


def process_cpu_s(pids: Iterable[int]) -> dict[int, float]:
    """CPU seconds each live process of ``pids`` has used, by pid (gone ones are left out)."""
    return {pid: c for pid in pids if (c := cpu_s_of(pid)) is not None}
