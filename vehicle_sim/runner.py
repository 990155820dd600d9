"""The real-time loop: wall clock, sockets and the pure core (the only place with time and I/O).

Every ``1 / wake_hz`` seconds of wall time the loop wakes once: it reads every waiting datagram from
the (non-blocking) link sockets and handles it, advances the physics by whole steps to
``(wall - wall0) * speed`` and sends what is due. Setpoints therefore reach the plant at the next
batch of physics steps, exactly as if they had been handled on arrival (the physics only advances at
wake-ups), and replies leave within one period (5 ms at the default 200 Hz). One wake-up per period
keeps the CPU cost low: on a VM each wake-up costs tens of microseconds.
If the simulation falls more than :data:`MAX_LAG_S` behind (a stalled process, a slow machine), the
clock slips instead of running a burst of catch-up steps, and a warning is logged.
"""

from __future__ import annotations

import json
import logging
import os
import select
import time
from collections.abc import Callable
from pathlib import Path

from heliform_core import signing

from .autopilot import COMP_ID, Outgoing, VehicleCore
from .config import VehicleConfig
from .links import UdpLink

log = logging.getLogger(__name__)

MAX_LAG_S = 0.25
"""Largest simulated-time backlog [s] the loop catches up on; beyond it the clock slips."""
MAX_DATAGRAMS_PER_WAKE = 512
"""Datagrams read per link and wake-up at most (the rest waits for the next one)."""


class SimClock:
    """Maps wall time to the simulated time the physics should have reached (pure)."""

    def __init__(self, speed: float, wall0_s: float, sim0_s: float = 0.0) -> None:
        self.speed = speed
        self.wall0_s = wall0_s
        self.sim0_s = sim0_s
        self.slips = 0

    def target(self, wall_s: float) -> float:
        return self.sim0_s + (wall_s - self.wall0_s) * self.speed

    def slip_to(self, wall_s: float, sim_s: float) -> None:
        """Re-anchor so that ``sim_s`` is the target at ``wall_s``."""
        self.wall0_s, self.sim0_s = wall_s, sim_s
        self.slips += 1


class VehicleRunner:
    """Opens the links, runs the loop until ``should_stop()`` is true, closes everything."""

    def __init__(self, cfg: VehicleConfig, uid: int, ready_file: str | Path | None = None) -> None:
        self.cfg = cfg
        self.ready_file = Path(ready_file) if ready_file else None
        self.links: list[UdpLink] = []
        key = signing.load_key(cfg.signing_key) if cfg.signing_key else None
        try:
            self.links.append(UdpLink(cfg.gcs, cfg.sysid, COMP_ID, key, link_id=0))
            self.links.append(UdpLink(cfg.onboard_url, cfg.sysid, COMP_ID, key, link_id=1))
        except OSError:
            self.close()
            raise
        self.core = VehicleCore(cfg, uid, ["gcs", "onboard"])
        self.messages_out = 0
        self._poller = select.poll()
        self._link_of_fd: dict[int, int] = {}
        for idx, link in enumerate(self.links):  # registration order = link order in poll()'s answer
            self._poller.register(link.fileno(), select.POLLIN)
            self._link_of_fd[link.fileno()] = idx

    def close(self) -> None:
        for link in self.links:
            link.close()

    def _write_ready(self) -> None:
        info = {
            "sysid": self.cfg.sysid,
            "pid": os.getpid(),
            "gcs": self.links[0].url,
            "onboard": self.links[1].url,
        }
        log.info("vehicle %d ready: gcs %s, onboard %s", self.cfg.sysid, info["gcs"], info["onboard"])
        if self.ready_file is not None:
            tmp = self.ready_file.with_name(self.ready_file.name + ".tmp")
            tmp.write_text(json.dumps(info), encoding="utf-8")
            os.replace(tmp, self.ready_file)

    def _send(self, outs: list[Outgoing], now_s: float) -> None:
        links = self.links
        for o in outs:
            link = links[o.link]
            addrs = [o.peer] if o.peer is not None else link.stream_targets(now_s)  # type: ignore[list-item]
            if not addrs:
                continue
            data = o.raw if o.raw is not None else link.pack(o.msg)  # type: ignore[arg-type]
            link.send_bytes(data, addrs)
            self.messages_out += 1

    def _receive_all(self, now_s: float) -> None:
        # One poll for every link, then one datagram per ready link and poll again: no system call
        # ends in the exception of an empty socket.
        ready = self._poller.poll(0)
        if not ready:
            return
        core, links, link_of_fd = self.core, self.links, self._link_of_fd
        for _ in range(MAX_DATAGRAMS_PER_WAKE):
            for fd, _events in ready:
                idx = link_of_fd[fd]
                for addr, msg in links[idx].recv_one(now_s) or ():
                    outs = core.handle(idx, addr, msg, now_s)
                    if outs:
                        self._send(outs, now_s)
            ready = self._poller.poll(0)
            if not ready:
                break
        core.bad_frames = sum(lk.bad_frames for lk in links)

    def run(self, should_stop: Callable[[], bool]) -> None:
        cfg, core = self.cfg, self.core
        t0 = time.perf_counter()
        core.sim.warm_up()
        log.info("physics kernels ready in %.1f s", time.perf_counter() - t0)
        try:
            self._write_ready()
            period = 1.0 / cfg.wake_hz
            now = time.monotonic()
            clock = SimClock(cfg.speed, now, core.sim.t_s)
            next_wake = now
            load_wall0, load_cpu0 = now, time.process_time()
            # Per-phase wall time of the work (the benchmark reads the summary from the log).
            wakes, t_rx, t_tick, t_tx = 0, 0.0, 0.0, 0.0
            max_lag_s = MAX_LAG_S * max(1.0, cfg.speed)
            sim, monotonic, perf_counter = core.sim, time.monotonic, time.perf_counter
            while not should_stop():
                delay = next_wake - monotonic()
                if delay > 0:
                    # One wake-up per period: datagrams wait in the socket buffers until then. The
                    # physics only advances at wake-ups, so handling them earlier would not change it.
                    time.sleep(delay)
                now = monotonic()
                p0 = perf_counter()
                self._receive_all(now)
                p1 = perf_counter()
                target = clock.target(now)
                if target - sim.t_s > max_lag_s:
                    log.warning("simulation %.3f s behind the clock: slipping", target - sim.t_s)
                    target = sim.t_s + period * cfg.speed
                    clock.slip_to(now, target)
                outs = core.tick(now, target)
                p2 = perf_counter()
                if outs:
                    self._send(outs, now)
                p3 = perf_counter()
                wakes += 1
                t_rx += p1 - p0
                t_tick += p2 - p1
                t_tx += p3 - p2
                next_wake += period
                if next_wake < now:
                    next_wake = now + period
                if now - load_wall0 >= 1.0:
                    cpu = time.process_time()
                    core.load_permille = int(1000.0 * (cpu - load_cpu0) / (now - load_wall0))
                    load_wall0, load_cpu0 = now, cpu
            n = max(1, wakes)
            log.info(
                "loop: %d wake-ups, per wake-up %.1f us receive, %.1f us tick, %.1f us send; %d messages out",
                wakes,
                t_rx / n * 1e6,
                t_tick / n * 1e6,
                t_tx / n * 1e6,
                self.messages_out,
            )
        finally:
            self.close()
            log.info("vehicle %d stopped at t_sim = %.2f s", cfg.sysid, core.sim.t_s)
