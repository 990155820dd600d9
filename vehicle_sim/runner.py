"""The real-time loop: wall clock, sockets and the pure core (the only place with time and I/O).

Every ``1 / wake_hz`` seconds of wall time (10 ms at the default 100 Hz; faster if a stream needs it)
the loop wakes once: it reads every waiting datagram from the (non-blocking) link sockets and handles
it, advances the physics by whole steps to ``(wall - wall0) * speed`` and sends what is due. A setpoint
takes effect at the simulated instant the kernel received it (``SO_TIMESTAMPNS`` on Linux; to the
physics step, inside the same batch of steps), however long it waited in the socket buffer; without
a receive time, at the previous wake-up's instant as if it had arrived then. Replies leave within one
period. One wake-up per period keeps the CPU cost low: on a VM every wake-up finds the caches cold and
costs a few hundred microseconds, so the loop never wakes per datagram.
If the simulation falls more than :data:`MAX_LAG_S` behind (a stalled process, a slow machine), the
clock slips instead of running a burst of catch-up steps, and a warning is logged.

The ordinary wake-up in OFFBOARD_FORMATION (at most one datagram, on an unsigned onboard link, from a
known peer; nothing due but ODOMETRY) takes a fast path with the same semantics: the datagram is read
into a buffer and handed with the physics to one compiled call (:meth:`VehicleCore.fast_tick`, which
decodes and applies a setpoint at its arrival instant, steps and frames ODOMETRY), then ODOMETRY is
sent: about 20 Python-level calls instead of about 60. Anything else (another message, a second
datagram, signing, a stream or the heartbeat due, a mode or mission change, the setpoint timeout, a
crash) goes the general way, :meth:`VehicleRunner._receive_all` and :meth:`VehicleCore.tick`, which
stays the reference (``tests/test_vehicle_fastpath.py`` checks that both give the same state and bytes).
Runs of ordinary wake-ups, sleep included, go through one compiled call (:mod:`vehicle_sim.steady`)
that hands back the first wake-up it cannot serve; :meth:`VehicleRunner._steady_run` writes back what
it changed (``tests/test_vehicle_steady.py``).
"""

from __future__ import annotations

import heapq
import json
import logging
import math
import os
import select
import socket
import struct
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from heliform_core import signing
from heliform_core.jit import JIT_ENABLED
from heliform_core.mavjit import CRC_TABLE

from . import kernels as K
from . import steady
from . import streamjit as SJ
from . import telemetry as tm
from .autopilot import _ODOMETRY_ID, COMP_ID, FAST_REFUSED, Outgoing, VehicleCore
from .config import VehicleConfig
from .links import (
    ANCILLARY_BYTES,
    MAX_PEERS,
    PEER_TIMEOUT_S,
    RECV_BUFFER_BYTES,
    SO_TIMESTAMPNS,
    TIMESPEC_SIZE,
    UdpLink,
    unpack_timespec,
)
from .steady import R_DONE, R_GENERAL, R_SIGNAL, R_STASH, R_WAKE
from .sysjit import address_of, sockaddr_in

log = logging.getLogger(__name__)
_SOL_SOCKET = socket.SOL_SOCKET

MAX_LAG_S = 0.25
"""Largest simulated-time backlog [s] the loop catches up on; beyond it the clock slips."""
STEADY_MAX_WAKES = 50
"""Wake-ups one compiled steady run does at most (0.5 s at 100 Hz: the stop flag is read between runs)."""
MAX_DATAGRAMS_PER_WAKE = 512
"""Datagrams read per link and wake-up at most (the rest waits for the next one)."""
#: The GCS link (the runner's first, the steady loop's LINK_GCS) and the most bytes of frames it sends in
#: one datagram: several whole frames below a typical MTU, so that a GCS on another host gets no IP
#: fragments.
GCS_LINK = steady.LINK_GCS
GCS_DATAGRAM_BYTES = 1200
PHASE_GUARD = 0.25
"""How close [fraction of a period] the onboard link's last arrival may fall to a wake-up, either side,
before the wake-ups move half a period away from the arrivals (:func:`wake_phase_shift`)."""
PHASE_HITS = 3
"""Once-a-second checks in a row that must find the last arrival that close before the wake-ups move:
arrivals that jitter by a period (an impaired link, a loaded host) fall there half the time, and moving
then gains nothing."""


def wake_phase_shift(next_wake_s: float, arrival_s: float, period_s: float) -> float:
    """How much later [s] to take the next wake-up (0: leave it) so that it falls half a period after the
    onboard link's arrivals, if the last one (``arrival_s``, monotonic) came within :data:`PHASE_GUARD`
    of a period of a wake-up (``next_wake_s`` and its grid).

    The agent sends a setpoint per tick on the fleet clock; the vehicle wakes on its own 100 Hz grid,
    which starts at its own start. Where the two fall together, jitter puts two setpoints in one wake-up
    and none in the next now and then, and each such wake-up leaves the compiled steady loop for Python
    (in 4-helicopter fleets up to ~12 a second for one vehicle). The physics does not move with the
    wake-ups: setpoints apply from their arrival's step. The runner moves them after :data:`PHASE_HITS`
    such checks in a row, and only while its compiled loop flies.
    """
    d = (next_wake_s - arrival_s) % period_s
    guard = PHASE_GUARD * period_s
    if guard <= d <= period_s - guard:
        return 0.0
    return (period_s / 2 - d) % period_s


def _arrival(item: tuple[int, int, object]) -> int:
    return item[0]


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


#: ODOMETRY's place among streams due at once (vehicle_sim.telemetry's order): rows before it go first.
_ODOMETRY_ORDER = list(tm.STREAM_CLOCK).index(_ODOMETRY_ID)


def _fill_sockaddrs(table: np.ndarray, addrs: list[tuple[str, int]]) -> None:
    """The first rows of ``table`` (uint8, (n, 16)): ``addrs`` as ``struct sockaddr_in``."""
    for k, addr in enumerate(addrs):
        table[k] = np.frombuffer(sockaddr_in(addr), np.uint8)


def _by_order(entry: tuple[float, int, int]) -> int:
    return entry[1]


def steady_available() -> bool:
    """Whether :mod:`vehicle_sim.steady` can run here: compiled kernels, 64-bit Linux."""
    return JIT_ENABLED and sys.platform.startswith("linux") and struct.calcsize("P") == 8


class _SteadyBuffers:
    """What :func:`vehicle_sim.steady.steady_wakes` reads and writes, allocated once per runner."""

    def __init__(self, runner: VehicleRunner) -> None:
        self.S = S = steady
        onboard = runner.links[1]
        self.iv = np.zeros(S.IV_SIZE, np.int64)
        self.fv = np.zeros(S.FV_SIZE, np.float64)
        fds = [onboard.fileno()] + [lk.fileno() for lk in runner.links if lk is not onboard]
        self.pfd = np.zeros(2 * len(fds), np.int32)
        self.pfd[0::2] = fds
        self.rx = runner._rx
        self.name = np.zeros(16, np.uint8)
        self.ctl = np.zeros(ANCILLARY_BYTES, np.uint8)
        self.iov = np.array([self.rx.ctypes.data, len(self.rx)], np.uint64)
        self.msghdr = np.array(
            [
                self.name.ctypes.data,
                len(self.name),
                self.iov.ctypes.data,
                1,
                self.ctl.ctypes.data,
                len(self.ctl),
                0,
            ],
            np.uint64,
        )
        self.peers = np.zeros((MAX_PEERS + 1, 16), np.uint8)
        self.seen = np.zeros(MAX_PEERS + 1)
        self.targets = np.zeros((MAX_PEERS + 1, 16), np.uint8)
        self.ts = np.zeros(2, np.int64)
        self.peer_list: list[tuple[str, int]] = []
        self.target_list: list[tuple[str, int]] | None = None
        # The streams the loop sends besides ODOMETRY (at most every compiled kind on both links).
        rows = len(runner.links) * len(SJ.KINDS)
        self.st_i = np.zeros((rows, 3), np.int64)
        self.st_f = np.zeros((rows, 2), np.float64)
        self.st_ids: list[tuple[int, int]] = []
        """(link, message id) of each row filled for the run."""
        self.gcs_targets = np.zeros((MAX_PEERS + 1, 16), np.uint8)
        self.gcs_target_list: list[tuple[str, int]] | None = None
        # Where the loop frames streams and TIMESYNC answers: room for one of each kind, the GCS link's
        # frames of a wake-up going out together.
        self.sbuf = np.zeros(SJ.FRAME_BYTES * len(SJ.KINDS), np.uint8)


class VehicleRunner:
    """Opens the links, runs the loop until ``should_stop()`` is true, closes everything."""

    def __init__(
        self, cfg: VehicleConfig, uid: int, ready_file: str | Path | None = None, steady: bool = True
    ) -> None:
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
        self.fast_wakes = 0
        """Wake-ups served entirely by the fast path (:meth:`_fast_wake`)."""
        # CLOCK_REALTIME - CLOCK_MONOTONIC [ns], to place kernel receive times on the loop's clock;
        # refreshed every second (a step of the realtime clock is clamped to the wake-up time).
        self._realtime_to_mono_ns = time.time_ns() - time.monotonic_ns()
        self._poller = select.poll()
        self._link_of_fd: dict[int, int] = {}
        for idx, link in enumerate(self.links):  # registration order = link order in poll()'s answer
            self._poller.register(link.fileno(), select.POLLIN)
            self._link_of_fd[link.fileno()] = idx
        # The fast path (_fast_wake) serves the onboard link when it has no signing key.
        onboard = self.links[1]
        self._fast = onboard._fast_rx
        self._fast_fd = onboard.fileno()
        self._fast_peers = onboard._peers if onboard.mode == "udpin" else None
        self._rx = np.zeros(RECV_BUFFER_BYTES, np.uint8)
        self._rx_bufs = [self._rx.data]
        self._frame = self.core.fast_frame.data
        self._frame_len = len(self._frame)
        self._stash: tuple[bytes, tuple[str, int], int] | None = None
        """A datagram the fast path read but left to the general path: (data, sender, rx_realtime_ns)."""
        self._steady = _SteadyBuffers(self) if steady and self._fast and steady_available() else None
        """The compiled loop's buffers (:mod:`vehicle_sim.steady`); None: every wake-up from Python."""
        self.steady_runs = 0
        self.phase_shifts = 0
        """Times the wake-ups moved away from the onboard arrivals (:func:`wake_phase_shift`)."""
        self.steady_returns = [0] * 6
        """How the compiled runs ended, by :mod:`vehicle_sim.steady` reason (index R_SIGNAL .. R_DONE)."""
        self.wakes = 0
        """Wake-ups of :meth:`run` so far."""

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
        """Send what the core made. On the GCS link, consecutive frames for its usual targets go out
        together, several in one datagram of at most :data:`GCS_DATAGRAM_BYTES` (as PX4 sends them): a
        tenth of a second's streams cost a GCS one wake-up, not two to five. Anything else on that link (a
        reply to one peer, a forwarded frame) ends the batch first, so that every receiver still sees the
        link's sequence numbers in order. The onboard link sends one frame per datagram (its agent reads
        ODOMETRY alone)."""
        links = self.links
        batch: list[bytes] = []
        size = 0

        def flush() -> None:
            nonlocal size
            gcs = links[GCS_LINK]
            gcs.send_bytes(b"".join(batch), gcs.stream_targets(now_s))
            batch.clear()
            size = 0

        for lk, msg, peer, raw in outs:
            link = links[lk]
            addrs = [peer] if peer is not None else link.stream_targets(now_s)
            if not addrs:
                continue
            if lk == GCS_LINK and peer is None and raw is None:
                frame = link.pack(msg)
                if size + len(frame) > GCS_DATAGRAM_BYTES and batch:
                    flush()
                batch.append(frame)
                size += len(frame)
                self.messages_out += 1
                continue
            if batch and lk == GCS_LINK:
                flush()
            link.send_bytes(raw if raw is not None else link.pack(msg), addrs)  # type: ignore[arg-type]
            self.messages_out += 1
        if batch:
            flush()

    def _wake(self, now_s: float, clock: SimClock, target_s: float) -> bool:
        """One wake-up's work at wall time ``now_s``, physics to ``target_s``; True if datagrams came.

        The ordinary wake-up in OFFBOARD_FORMATION takes :meth:`_fast_wake`; every other one the
        general path: :meth:`_receive_all`, then :meth:`VehicleCore.tick`.
        """
        core = self.core
        fast = FAST_REFUSED
        if self._fast and core.fast_ok:
            fast = self._fast_wake(now_s, clock, target_s)
            if fast >= 0:
                self.fast_wakes += 1
                return False
        if fast == FAST_REFUSED:
            return self._general_wake(now_s, clock, target_s)
        self._tick(now_s, target_s)
        return False

    def _general_wake(self, now_s: float, clock: SimClock, target_s: float) -> bool:
        """The general path: every waiting datagram handled, then :meth:`VehicleCore.tick`."""
        got = self._receive_all(now_s, clock)
        self._tick(now_s, target_s)
        return got

    def _tick(self, now_s: float, target_s: float) -> None:
        """:meth:`VehicleCore.tick` (physics to ``target_s``, what is due) and send what it made."""
        outs = self.core.tick(now_s, target_s)
        if outs:
            self._send(outs, now_s)

    def _fast_wake(self, now_s: float, clock: SimClock, target_s: float) -> int:
        """The ordinary wake-up: at most one datagram, on the onboard link, from a known peer, handed
        with the physics to :meth:`VehicleCore.fast_tick` (one compiled call), then ODOMETRY sent.

        Returns what :meth:`VehicleCore.fast_tick` did; a datagram it refused (or one read here when
        it cannot take the wake-up) waits in ``_stash`` for :meth:`_receive_all`.
        """
        ready = self._poller.poll(0)
        nrx, sim_s, addr, rx_ns = 0, None, None, 0
        link = self.links[1]
        if ready:
            if len(ready) != 1 or ready[0][0] != self._fast_fd:
                return FAST_REFUSED
            try:
                nrx, ancillary, _flags, addr = link.sock.recvmsg_into(self._rx_bufs, ANCILLARY_BYTES)
            except OSError:  # e.g. ECONNREFUSED for an earlier send: the general path looks again
                return FAST_REFUSED
            if ancillary:  # as UdpLink.recv_one
                level, kind, raw = ancillary[0]
                if level == _SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= TIMESPEC_SIZE:
                    sec, nsec = unpack_timespec(raw)
                    rx_ns = sec * 1_000_000_000 + nsec
                    # as _arrival_sim_s: clock.target of the receive time, never later than now
                    wall = (rx_ns - self._realtime_to_mono_ns) * 1e-9
                    if wall > now_s:
                        wall = now_s
                    sim_s = clock.sim0_s + (wall - clock.wall0_s) * clock.speed
            peers = self._fast_peers
            if (peers is not None and addr not in peers) or self._poller.poll(0):
                self._stash = (bytes(self._rx_bufs[0][:nrx]), addr, rx_ns)
                return FAST_REFUSED
        packer = link.packer
        n = self.core.fast_tick(self._rx, nrx, sim_s, now_s, target_s, packer.seq)
        if n == FAST_REFUSED:
            if nrx and addr is not None:
                self._stash = (bytes(self._rx_bufs[0][:nrx]), addr, rx_ns)
            return n
        if nrx:  # what UdpLink.accept records of a setpoint
            link.datagrams_in += 1
            link.rx_realtime_ns = rx_ns
            if self._fast_peers is not None:
                self._fast_peers[addr] = now_s  # type: ignore[index]
        if n > 0:
            if now_s - link._oldest_peer_s > PEER_TIMEOUT_S:
                targets = link.stream_targets(now_s)
            else:
                targets = link._targets
            if targets:  # as _send and UdpLink.pack: no targets, no frame and no sequence number
                packer.seq = (packer.seq + 1) & 0xFF
                link.send_bytes(self._frame if n == self._frame_len else self._frame[:n], targets)
                self.messages_out += 1
        return n

    def _steady_warm_up(self) -> None:
        """Load (or compile) the steady loop before the first wake-up: a call that does no wake-up."""
        b = self._steady
        assert b is not None
        sim, core = self.core.sim, self.core
        b.S.steady_wakes(
            np.zeros_like(b.iv), b.fv.copy(), b.pfd.copy(), b.msghdr.copy(), b.ctl.copy(), b.name.copy(),
            b.peers.copy(), b.seen.copy(), b.targets.copy(), b.ts.copy(), b.rx, sim.x.copy(), sim.u.copy(),
            sim.u_ext.copy(), sim._ctx.copy(), core.flight.last_setpoint_u.copy(), core._full_scale,
            tm.ODOMETRY_TEMPLATE, core.fast_frame.copy(), CRC_TABLE, b.st_i.copy(), b.st_f.copy(),
            b.gcs_targets.copy(), b.sbuf.copy(),
        )  # fmt: skip

    def _stream_rows(self) -> float:
        """Fill the steady loop's stream rows (every stream on simulated time of a kind it frames, on the
        onboard link and on an unsigned GCS link; onboard ODOMETRY is its own); returns the first instant
        [s, simulated] at which a stream on simulated time that is not a row falls due."""
        b = self._steady
        assert b is not None
        core, ob = self.core, self.core._onboard
        until = math.inf
        rows = 0
        b.st_ids.clear()
        for lk, sched in enumerate(core.schedules):
            framed_here = lk == ob or not self.links[lk].packer.signing.sign_outgoing
            for nxt, order, mid in sorted(sched._sim_heap, key=_by_order):
                if lk == ob and mid == _ODOMETRY_ID:
                    continue
                kind = SJ.KIND_OF.get(mid)
                if kind is None or not framed_here:
                    until = min(until, nxt)
                    continue
                b.st_i[rows] = (lk, kind, order < _ODOMETRY_ORDER)
                b.st_f[rows] = (sched.interval_s[mid], nxt)
                b.st_ids.append((lk, mid))
                rows += 1
        b.iv[steady.I_NSTREAMS] = rows
        return until

    def _steady_run(
        self,
        clock: SimClock,
        next_wake: float,
        period: float,
        load_until: float,
        max_lag_s: float,
        max_wakes: int = STEADY_MAX_WAKES,
    ) -> tuple[int, float, float, float]:
        """Ordinary wake-ups in one compiled call (:mod:`vehicle_sim.steady`) until one needs Python.

        Returns (reason, wall time of the pending wake-up or of the return [s], next wake-up [s], work
        time of the wake-ups done [s]); every Python object the wake-ups touched is brought up to date
        as :meth:`_fast_wake` and :meth:`VehicleCore.fast_tick` would have left it.
        """
        b = self._steady
        assert b is not None
        S, iv, fv = b.S, b.iv, b.fv
        core, sim, link = self.core, self.core.sim, self.links[1]
        ob = core._onboard
        sched = core.schedules[ob]
        peers = self._fast_peers
        if peers is None:
            iv[S.I_NPEERS] = -1
        else:
            if list(peers) != b.peer_list:
                b.peer_list = list(peers)
                for k, addr in enumerate(b.peer_list):
                    b.peers[k] = np.frombuffer(sockaddr_in(addr), np.uint8)
            iv[S.I_NPEERS] = len(b.peer_list)
            for k, addr in enumerate(b.peer_list):
                b.seen[k] = peers[addr]
        # Streams go to the peers heard within PEER_TIMEOUT_S; only UdpLink.stream_targets drops the
        # others, and only when there are several (its oldest time is a lower bound, refreshed then).
        targets_until = math.inf
        gcs = self.links[0]
        for lk in (link, gcs):
            if len(lk._peers) > 1:
                now = time.monotonic()
                if now - lk._oldest_peer_s > PEER_TIMEOUT_S:
                    lk.stream_targets(now)
                targets_until = min(targets_until, lk._oldest_peer_s + PEER_TIMEOUT_S)
        targets = link._targets
        if targets is not b.target_list:
            b.target_list = targets
            _fill_sockaddrs(b.targets, targets)
        gcs_targets = gcs._targets
        if gcs_targets is not b.gcs_target_list:
            b.gcs_target_list = gcs_targets
            _fill_sockaddrs(b.gcs_targets, gcs_targets)
        iv[S.I_GCS_FD] = gcs.fileno()
        iv[S.I_GCS_NTARGETS] = len(gcs_targets)
        iv[S.I_GCS_SEQ] = gcs.packer.seq
        until_sim = self._stream_rows()
        iv[S.I_FD] = link.fileno()
        iv[S.I_NFDS] = len(b.pfd) // 2
        iv[S.I_NTARGETS] = len(targets)
        iv[S.I_SYSID], iv[S.I_COMPID] = core.sysid, COMP_ID
        iv[S.I_MAX_WAKES] = max_wakes
        iv[S.I_RT2MONO] = self._realtime_to_mono_ns
        iv[S.I_SEQ] = link.packer.seq
        iv[S.I_STEPS] = sim.steps
        iv[S.I_REASON : S.I_NSTREAMS] = 0
        iv[S.I_STREAMS_SENT] = iv[S.I_GCS_SEND_ERRORS] = iv[S.I_TIMESYNCS] = 0
        iv[S.I_SENDER] = iv[S.I_STATUS] = -1
        odom_next = sched._next[_ODOMETRY_ID]
        fv[:] = (
            period, clock.sim0_s, clock.wall0_s, clock.speed, sim.physics_hz, sim.h_s,
            core.settings["sp_timeout_s"], sched.interval_s[_ODOMETRY_ID], until_sim,
            core._fast_until_wall_s, targets_until, load_until, max_lag_s,
            next_wake, core.flight.last_setpoint_s, odom_next, 0.0, 0.0, 0.0,
            core.origin.lat_deg, core.origin.lon_deg, core.origin.alt_m,
        )  # fmt: skip
        fl = core.flight
        S.steady_wakes(
            iv, fv, b.pfd, b.msghdr, b.ctl, b.name, b.peers, b.seen, b.targets, b.ts, b.rx, sim.x, sim.u,
            sim.u_ext, sim._ctx, fl.last_setpoint_u, core._full_scale, tm.ODOMETRY_TEMPLATE, core.fast_frame,
            CRC_TABLE, b.st_i, b.st_f, b.gcs_targets, b.sbuf,
        )  # fmt: skip
        self.steady_runs += 1
        self.steady_returns[int(iv[S.I_REASON])] += 1
        # Write back what the wake-ups changed (VehicleCore.fast_tick's and _fast_wake's records).
        steps = int(iv[S.I_STEPS])
        if steps != sim.steps:
            sim.steps = steps
            sim.t_s = steps * sim.h_s
        accepted = int(iv[S.I_ACCEPTED])
        if accepted:
            fl.last_setpoint_s = float(fv[S.F_LAST_SP])
            fl.setpoints_accepted += accepted
            sender = int(iv[S.I_SENDER])
            core.router._seen[(sender >> 8, sender & 0xFF)] = ob
        if iv[S.I_TIMESYNCS]:  # what VehicleCore.handle's routing records of the TIMESYNCs it answered
            sender = int(iv[S.I_TIMESYNC_SENDER])
            key = (sender >> 8, sender & 0xFF)
            core.router._seen[key] = ob
            core.router._heard[key] = (ob, b.peer_list[int(iv[S.I_TIMESYNC_PEER])])
        status = int(iv[S.I_STATUS])
        if status == K.CRASHED:
            sim._crash()
        elif status >= 0:
            sim.landed = status == K.LANDED
        if iv[S.I_ODOM_MOVED]:
            nxt = float(fv[S.F_ODOM_NEXT])
            sched._next[_ODOMETRY_ID] = nxt
            heap = sched._sim_heap
            for i, (_t, order, mid) in enumerate(heap):
                if mid == _ODOMETRY_ID:
                    heap[i] = (nxt, order, mid)
                    heapq.heapify(heap)
                    break
        if b.st_ids:  # the rows' next instants, back into their schedules
            st_f = b.st_f
            for r, (row_link, mid) in enumerate(b.st_ids):
                core.schedules[row_link]._next[mid] = float(st_f[r, S.ST_NEXT])
            for sch in core.schedules:
                nexts, heap = sch._next, sch._sim_heap
                heap[:] = [(nexts[mid], order, mid) for _t, order, mid in heap]
                heapq.heapify(heap)
            core._refresh_fast()  # (the fast path's horizon: the next stream due, now later)
        datagrams = int(iv[S.I_DATAGRAMS])
        if datagrams:
            link.datagrams_in += datagrams
            link.rx_realtime_ns = int(iv[S.I_RX_NS])
            if peers is not None:
                for k, addr in enumerate(b.peer_list):
                    peers[addr] = float(b.seen[k])
        link.packer.seq = int(iv[S.I_SEQ])
        link.send_errors += int(iv[S.I_SEND_ERRORS])
        gcs.packer.seq = int(iv[S.I_GCS_SEQ])
        gcs.send_errors += int(iv[S.I_GCS_SEND_ERRORS])
        self.messages_out += int(iv[S.I_SENT]) + int(iv[S.I_STREAMS_SENT])
        self.fast_wakes += int(iv[S.I_WAKES])
        reason = int(iv[S.I_REASON])
        if reason == S.R_STASH:
            n = int(iv[S.I_STASH_LEN])
            self._stash = (bytes(self._rx[:n]), address_of(bytes(b.name[:8])), int(iv[S.I_STASH_RX_NS]))
        now = float(fv[S.F_NOW]) if reason in (S.R_WAKE, S.R_STASH, S.R_GENERAL) else time.monotonic()
        return reason, now, float(fv[S.F_NEXT_WAKE]), float(fv[S.F_T_WORK])

    def _arrival_sim_s(self, rx_ns: int, now_s: float, clock: SimClock) -> float | None:
        """The simulated time of a datagram's kernel receive time ``rx_ns`` (realtime clock [ns]; 0: not
        read, None), never later than now (the realtime clock may step). :meth:`_fast_wake` has it
        inline."""
        if not rx_ns:
            return None
        return clock.target(min(now_s, (rx_ns - self._realtime_to_mono_ns) * 1e-9))

    def _receive_all(self, now_s: float, clock: SimClock) -> bool:
        """Read and handle every waiting datagram; True if there was any.

        One poll for every link, then one datagram per ready link and poll again: no system call ends
        in the exception of an empty socket. Datagrams are handled in the order they arrived, each with
        the simulated time of its arrival (a setpoint takes effect then, see :meth:`Simulator.set_external`).
        """
        ready = self._poller.poll(0)
        stash = self._stash
        if not ready and stash is None:
            return False
        core, links, link_of_fd = self.core, self.links, self._link_of_fd
        reply_sim_s = clock.target(now_s)  # when what is answered goes out (TIMESYNC's tc1)
        if stash is not None:  # read by _fast_wake, before anything ready now
            self._stash = None
            data, sender, rx_ns = stash
            links[1].rx_realtime_ns = rx_ns
            sim_s = self._arrival_sim_s(rx_ns, now_s, clock)
            for addr, msg in links[1].accept(data, sender, now_s):
                outs = core.handle(1, addr, msg, now_s, sim_s, reply_sim_s)
                if outs:
                    self._send(outs, now_s)
        for _ in range(MAX_DATAGRAMS_PER_WAKE if ready else 0):
            if len(ready) == 1:  # the usual wake-up: one datagram on one link, nothing to order
                idx = link_of_fd[ready[0][0]]
                link = links[idx]
                got = link.recv_one(now_s)
                batch = [(link.rx_realtime_ns, idx, got)] if got else ()
            else:
                batch = []
                for fd, _events in ready:
                    idx = link_of_fd[fd]
                    got = links[idx].recv_one(now_s)
                    if got:
                        batch.append((links[idx].rx_realtime_ns, idx, got))
                if len(batch) > 1:
                    batch.sort(key=_arrival)
            for rx_ns, idx, got in batch:
                sim_s = self._arrival_sim_s(rx_ns, now_s, clock)
                for addr, msg in got:
                    outs = core.handle(idx, addr, msg, now_s, sim_s, reply_sim_s)
                    if outs:
                        self._send(outs, now_s)
            ready = self._poller.poll(0)
            if not ready:
                break
        bad = 0
        for lk in links:
            bad += lk.bad_frames
        core.bad_frames = bad
        return True

    def run(self, should_stop: Callable[[], bool]) -> None:
        cfg, core = self.cfg, self.core
        t0 = time.perf_counter()
        core.warm_up()
        if self._steady is not None:
            self._steady_warm_up()
        log.info("physics kernels ready in %.1f s", time.perf_counter() - t0)
        try:
            self._write_ready()
            base_period = 1.0 / cfg.wake_hz
            period = min(base_period, core.fastest_stream_s(cfg.speed))
            stream_changes = core.stream_changes
            core.begin_at(time.time())
            now = time.monotonic()
            clock = SimClock(cfg.speed, now, core.sim.t_s)
            next_wake = now
            load_wall0, load_cpu0 = now, time.process_time()
            # The load figure on whole seconds: the wake-up that takes it also sends the 1 Hz streams.
            load_next = tm.grid_after(now, 1.0)
            runs_at_check, hits = 0, 0  # (wake_phase_shift's: compiled runs seen, checks in a row)
            # Wall time of the work per wake-up (the benchmark reads the summary from the log).
            t_work = 0.0
            max_lag_s = MAX_LAG_S * max(1.0, cfg.speed)
            sim, monotonic, sleep = core.sim, time.monotonic, time.sleep
            steady = self._steady is not None
            while not should_stop():
                t = monotonic()
                t_work += t - now  # the previous wake-up's (0 on the first pass)
                pending = 0
                if steady and core.fast_ok:
                    # Ordinary wake-ups without the interpreter, until one needs it (vehicle_sim.steady).
                    pending, now, next_wake, work = self._steady_run(
                        clock, next_wake, period, load_next, max_lag_s
                    )
                    t_work += work
                    done = int(self._steady.iv[self._steady.S.I_WAKES])  # type: ignore[union-attr]
                    self.wakes += done
                    if pending in (R_SIGNAL, R_DONE):
                        continue
                else:
                    delay = next_wake - t
                    if delay > 0:
                        # One wake-up per period: datagrams wait in the socket buffers until then and
                        # are applied at their arrival instants (see the module docstring).
                        sleep(delay)
                    now = monotonic()
                target = clock.target(now)
                if target - sim.t_s > max_lag_s:
                    log.warning("simulation %.3f s behind the clock: slipping", target - sim.t_s)
                    target = sim.t_s + period * cfg.speed
                    clock.slip_to(now, target)
                if pending == R_GENERAL:  # physics done, setpoint applied: tick() finishes the wake-up
                    self._tick(now, target)
                    woke = False
                elif pending == R_STASH:  # the datagram it read goes the general way
                    woke = self._general_wake(now, clock, target)
                else:
                    woke = self._wake(now, clock, target)
                if woke and core.stream_changes != stream_changes:
                    # A command changed a stream's rate: wake as often as it needs.
                    stream_changes = core.stream_changes
                    period = min(base_period, core.fastest_stream_s(cfg.speed))
                self.wakes += 1
                next_wake += period
                if next_wake < now:
                    next_wake = now + period
                if now >= load_next:
                    cpu = time.process_time()
                    core.load_permille = int(1000.0 * (cpu - load_cpu0) / (now - load_wall0))
                    load_wall0, load_cpu0 = now, cpu
                    load_next = tm.grid_after(now, 1.0)
                    self._realtime_to_mono_ns = time.time_ns() - time.monotonic_ns()
                    rx_ns = self.links[1].rx_realtime_ns
                    # Only where the compiled loop flies does a second datagram in a wake-up cost a
                    # return to Python (a signed link: every wake-up is Python's anyway).
                    if rx_ns and self.steady_runs != runs_at_check:
                        arrival = (rx_ns - self._realtime_to_mono_ns) * 1e-9
                        shift = wake_phase_shift(next_wake, arrival, period)
                        hits = hits + 1 if shift else 0
                        if hits >= PHASE_HITS:
                            next_wake += shift
                            self.phase_shifts += 1
                            hits = 0
                    else:
                        hits = 0
                    runs_at_check = self.steady_runs
            ret = self.steady_returns
            log.info(
                "loop: %d wake-ups (%d on the fast path, in %d compiled runs: %d ended for a stream, the"
                " clock or another link, %d for a datagram not a setpoint, %d for the general path, %d"
                " done), %.1f us of work per wake-up (receive, physics, send); %d messages out; wake-ups"
                " moved off the setpoints' arrivals %d times",
                self.wakes,
                self.fast_wakes,
                self.steady_runs,
                ret[R_WAKE],
                ret[R_STASH],
                ret[R_GENERAL],
                ret[R_DONE],
                t_work / max(1, self.wakes) * 1e6,
                self.messages_out,
                self.phase_shifts,
            )
        finally:
            self.close()
            log.info("vehicle %d stopped at t_sim = %.2f s", cfg.sysid, core.sim.t_s)
