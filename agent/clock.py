"""The agent's clocks: *local* (the host's wall clock, plus an injected fault offset) and *fleet*.

The fleet clock is what every time in the fleet is read on: neighbour-record stamps, the GCS's start
and formation-change instants, mission time, the tick grid. It is the lead's clock (the lowest-sysid
``leader`` slot of the initial formation — the *reference*), estimated by every other agent through its
leaders (:class:`heliform_core.clocksync.FleetClock`): a follower asks its leaders' ``clock``
queryables (direct leaders 4 Hz, further ancestors 1 Hz) and follows its first synced leader. Records of
a leader are converted from that leader's fleet clock to ours with our own estimate of it
(:meth:`AgentClock.convert`), so a follower's extrapolation error is its own pairwise uncertainty.

The agent also keeps its vehicle's clock (simulated time since boot in SITL, the clock of ODOMETRY's
``time_usec``) by MAVLink TIMESYNC through the same filter, its replies stamped with the kernel's
receive time (SO_TIMESTAMPNS), so each ODOMETRY's age when read — transport, link jitter and the wait
for the tick included — is measured (:meth:`AgentClock.odometry_age`, status ``clock.vehicle``). The
own-state prediction does not use it: on a real autopilot the ODOMETRY clock is a real clock, but a
SITL vehicle that slips behind the wall clock under CPU load makes this age swing by up to seconds. It
takes the age from the ODOMETRY stamps alone instead (:class:`agent.predict.OdometryAge`: a sample's
delay beyond the quickest trip of the last second), which needs no clock agreement and follows a slip.

``sync=False`` (``heliform agent --clock-sync off``) reads every time on the local clock, as before
clock agreement: a host clock error then enters extrapolation and mission time unfiltered; no TIMESYNC.

**Speed** (``heliform agent --speed X``, a SITL fleet faster or slower than real time): fleet time is
*simulated* time, ``epoch + (wall - epoch) * X`` of the synced wall clock (:class:`heliform_core.simtime
.SimTime`), and this class is the only place in the agent where that scaling happens. Everything read on
the fleet clock — record stamps, extrapolation, stale thresholds, mission time and its timeline, start and
formation instants, the tick grid — is then in simulated seconds, and so are the loop's own state ages and
prediction horizons (:meth:`AgentClock.sim_s`). What stays on the wall clock, unscaled:

* the clock exchange between agents (its timestamps, round trips, filter window and query periods): it
  measures the *hosts'* clocks, whose offsets and network delays are wall-time quantities; the fleet
  offset it yields is a wall offset, applied before the scaling (so a wall error ε is a simulated
  error ε·X), and the status' ``fleet_offset_ms`` / ``uncertainty_ms`` are wall milliseconds;
* link housekeeping (heartbeats, parameter polls, the mission download's retries, status publication,
  OFFBOARD retries): network round trips, like the vehicle's own wall-clock streams.

TIMESYNC with the vehicle compares the vehicle's clock (simulated time since boot) with this agent's
*simulated* local clock, so at any speed the two run at the same rate and the offset is steady; its
``clock.vehicle`` figures and the ODOMETRY ages are simulated milliseconds.
"""

from __future__ import annotations

import logging
import socket
import struct
import time
from collections import deque
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from heliform_core.clocksync import DEFAULT_CONFIG, ClockSyncConfig, FleetClock, TimesyncClient
from heliform_core.neighbour import NeighbourState
from heliform_core.simtime import SimTime

from .control import FormationController, leaders_of

if TYPE_CHECKING:
    from .zenoh_link import NeighbourLink

log = logging.getLogger("heliform.agent")

#: Re-choose the clock parent and recompute conversions at most this often [ns].
_UPDATE_NS = 100_000_000
#: Linux's SO_TIMESTAMPNS (asm-generic/socket.h; Python does not export it): datagram receive times.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")
_CMSG_SPACE = socket.CMSG_SPACE(_TIMESPEC.size)


def enable_rx_timestamps(sock: socket.socket) -> bool:
    """Ask the kernel to stamp every datagram's arrival (CLOCK_REALTIME); False where unsupported."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


def odometry_time_usec(frame: bytes) -> int:
    """``time_usec`` of a datagram holding one MAVLink 2 ODOMETRY frame: its first payload field (uint64,
    right after the 10-byte header; MAVLink 2 truncates only trailing zeros). The agent's fast path
    decodes ODOMETRY without pymavlink objects and hands over only the state."""
    return int.from_bytes(frame[10:18], "little")


#: Ancillary buffer size for :func:`recv_stamped`'s ``recvmsg`` (one timespec).
CMSG_SPACE = _CMSG_SPACE


def kernel_stamp(cdata: bytes) -> int | None:
    """The receive time [ns since the epoch] in an SO_TIMESTAMPNS control message's data (None if short)."""
    if len(cdata) < _TIMESPEC.size:
        return None
    sec, nsec = _TIMESPEC.unpack_from(cdata)
    return int(sec * 1_000_000_000 + nsec)


def recv_stamped(sock: socket.socket) -> tuple[bytes, Any, int | None]:
    """(datagram, address, kernel receive time [ns since the epoch] or None)."""
    data, anc, _flags, addr = sock.recvmsg(65535, _CMSG_SPACE)
    for level, kind, cdata in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(cdata) >= _TIMESPEC.size:
            return data, addr, kernel_stamp(cdata)
    return data, addr, None


def reference_of(ctl: FormationController) -> int | None:
    """The sysid whose clock is the fleet's: the lowest-sysid lead of the plan's initial formation."""
    f = ctl.plan.formations[ctl.plan.initial]
    roots = sorted(int(s.helicopter) for s in f.slots if s.scheme == "leader")
    return roots[0] if roots else None


class AgentClock:
    def __init__(
        self,
        sysid: int,
        offset_ns: int = 0,
        sync: bool = True,
        cfg: ClockSyncConfig = DEFAULT_CONFIG,
        speed: float = 1.0,
    ) -> None:
        self.sysid = sysid
        self.time = SimTime(speed)
        """The map from the (synced) wall clock to simulated fleet time (identity at speed 1)."""
        self.speed = self.time.speed
        self.offset_ns = offset_ns
        """Injected error of this host's clock [ns] (fault injection; 0 in service)."""
        self.sync = sync
        self.fleet = FleetClock(sysid, cfg)
        if not sync:  # its own clock is its fleet clock by declaration: answer peers as a reference
            self.fleet.update(0, (), reference=True)
        self.vehicle = TimesyncClient(cfg)
        """The vehicle's clock (ODOMETRY time_usec) minus our local clock, by TIMESYNC."""
        self.odometry_age_s: deque[float] = deque(maxlen=2000)
        """Age of each ODOMETRY when read [s] (once the vehicle clock is known)."""
        self.corrections: dict[int, int] = {}
        """Per leader: add to its record stamps to read them on our fleet clock [simulated ns]."""
        self.instants: list[dict[str, Any]] = []
        """Fleet instants this agent acted on (start, commanded formation changes), and where they fell
        on the host's clock by its own reckoning (the injected offset taken out): fleet-wide agreement
        on these is what clock sync is for, and a test on one host can check it."""
        self._next_update = 0
        self._converted: dict[int, tuple[NeighbourState, int, NeighbourState]] = {}
        """Per sender: (record, correction, converted record) of :meth:`convert`'s last conversion."""
        self._tracked: tuple[frozenset[int], frozenset[int]] | None = None

    def local_ns(self) -> int:
        """The host's wall clock with the injected offset [ns since the epoch], unscaled: the clock the
        exchange with the peers measures. Thread-safe."""
        return time.time_ns() + self.offset_ns

    def now_ns(self) -> int:
        """Fleet time [simulated ns]: the fleet's wall clock (ours plus the fleet offset), scaled."""
        return self.time.from_wall_ns(self.local_ns() + self.fleet.fleet_offset_ns)

    def to_fleet(self, local_ns: int) -> int:
        """A local wall reading (e.g. a receive stamp) as fleet time [simulated ns]."""
        return self.time.from_wall_ns(local_ns + self.fleet.fleet_offset_ns)

    def to_local_wall_ns(self, fleet_ns: int) -> int:
        """The local wall instant [ns] at which this agent's fleet clock reads ``fleet_ns``."""
        return self.time.to_wall_ns(fleet_ns) - self.fleet.fleet_offset_ns

    def sim_s(self, mono_s: float) -> float:
        """A monotonic wall reading [s] on the loop's simulated scale [s] (only differences count):
        ODOMETRY ages, the setpoints' replay and prediction horizons are durations of the physics."""
        return self.time.sim_s(mono_s)

    def local_sim_ns(self, local_ns: int | None = None) -> int:
        """The local clock (now, or the wall reading ``local_ns``) scaled [simulated ns]: what the
        vehicle's simulated clock is compared with."""
        return self.time.from_wall_ns(self.local_ns() if local_ns is None else local_ns)

    def rx_local_ns(self, kernel_ns: int | None) -> int:
        """A datagram's receive time on the local clock (now, if the kernel gave none)."""
        return (kernel_ns if kernel_ns is not None else time.time_ns()) + self.offset_ns

    def on_timesync(self, tc1_ns: int, ts1_ns: int, rx_local_ns: int) -> None:
        """A TIMESYNC from the vehicle (requests, tc1 = 0, are not ours to answer)."""
        if self.sync and tc1_ns != 0:
            self.vehicle.on_reply(tc1_ns, ts1_ns, self.local_sim_ns(rx_local_ns))

    def odometry_age(self, time_usec: int) -> float:
        """How old an ODOMETRY read now is [s], by the vehicle's clock: transport and the wait for the
        tick that reads it. 0 while the vehicle's clock is unknown (not synced yet, or sync off)."""
        if not self.sync:
            return 0.0
        local = self.local_sim_ns()
        measured = self.vehicle.to_local_ns(time_usec * 1000, local)
        if measured is None:
            return 0.0
        age_s = max(0, local - measured) * 1e-9
        self.odometry_age_s.append(age_s)
        return age_s

    @property
    def ready(self) -> bool:
        """May this agent take part in fleet-clock instants (a start, a rejoin)?"""
        return not self.sync or self.fleet.synced

    def poll(
        self,
        link: NeighbourLink,
        ctl: FormationController | None,
        send_vehicle: Callable[[mavlink2.MAVLink_message], None] | None = None,
    ) -> None:
        """Answer peers' clock queries, take in replies, send due queries (TIMESYNC to the vehicle
        too), follow the clock parent."""
        while link.clock_queries:
            query, payload, t2 = link.clock_queries.popleft()
            link.answer_clock(query, self.fleet.answer(payload, t2, self.local_ns()))
        if not self.sync:
            link.clock_replies.clear()
            return
        now = self.local_ns()  # one reading for the whole poll (it runs every tick)
        if send_vehicle is not None and (ts1 := self.vehicle.due(self.time.from_wall_ns(now))) is not None:
            send_vehicle(mavlink2.MAVLink_timesync_message(0, ts1))
        changed = False
        while link.clock_replies:
            payload, t4, key_sysid = link.clock_replies.popleft()
            changed |= self.fleet.on_reply(payload, t4, key_sysid)
        if ctl is None or not (changed or now >= self._next_update):
            return
        self._next_update = now + _UPDATE_NS
        ref = reference_of(ctl)
        direct = [lead for lead in ctl.leaders if lead not in ctl.lost]
        ancestors = sorted(leaders_of(ctl.plan, self.sysid) - set(direct))
        candidates = [*direct, *ancestors, *([ref] if ref is not None and ref != self.sysid else [])]
        # Direct leaders are asked at the fast rate; a lead other than the reference asks the reference.
        fast = direct or ([ref] if ref is not None and ref != self.sysid else [])
        tracked = (frozenset(candidates), frozenset(fast))
        if tracked != self._tracked:
            self._tracked = tracked
            self.fleet.track(candidates, fast=fast)
        was = (self.fleet.synced, self.fleet.parent)
        self.fleet.update(now, candidates, reference=ref == self.sysid, reference_id=ref)
        if (self.fleet.synced, self.fleet.parent) != was and not self.fleet.reference:
            if self.fleet.synced:
                log.info(
                    "fleet clock synced to helicopter %s (stratum %d, +-%.2f ms)",
                    self.fleet.parent,
                    self.fleet.stratum,
                    self.fleet.uncertainty_ns * 1e-6,
                )
            else:
                log.warning("fleet clock lost its parent: %s", self.unsynced_reason())
        # Wall offsets between two fleet clocks, read on the simulated scale of the records' stamps.
        speed = self.speed
        self.corrections = {p: round(self.fleet.correction_ns(p, now) * speed) for p in self.fleet.peers}
        for peer, query in self.fleet.due_queries(now):
            link.query_clock(peer, query)

    def unsynced_reason(self) -> str:
        """Why the fleet clock is not synced, for a log line: what each candidate parent has answered."""
        if not self.fleet.peers:
            return "no clock parent known yet (the mission names the peers)"
        now = self.local_ns()
        parts = []
        for p, peer in sorted(self.fleet.peers.items()):
            est = peer.filt.estimate(now)
            parts.append(
                f"helicopter {p}: {peer.replies} replies, {est.samples} recent samples"
                + ("" if peer.synced or not peer.replies else ", its own clock not synced")
            )
        dropped = ", ".join(f"{k} {v}" for k, v in sorted(self.fleet.dropped.items()))
        return "; ".join(parts) + (f"; dropped: {dropped}" if dropped else "")

    def convert(self, neighbours: Mapping[int, NeighbourState]) -> Mapping[int, NeighbourState]:
        """The records with their stamps read on our fleet clock."""
        corrections = self.corrections
        if not corrections:
            return neighbours
        out = {}
        cache = self._converted
        for s, rec in neighbours.items():
            c = corrections.get(s, 0)
            if not c:
                out[s] = rec
                continue
            # Per tick and neighbour: a record already converted with this correction is reused, and a
            # new one is built directly (dataclasses.replace costs several times as much).
            hit = cache.get(s)
            if hit is not None and hit[0] is rec and hit[1] == c:
                out[s] = hit[2]
            else:
                conv = NeighbourState(rec.sysid, rec.seq, rec.stamp_ns + c, rec.state, rec.flags)
                cache[s] = (rec, c, conv)
                out[s] = conv
        return out

    def note(self, label: str, fleet_ns: int) -> None:
        """Record that the fleet instant ``fleet_ns`` took effect here (bounded: the latest 32)."""
        host_ns = self.to_local_wall_ns(fleet_ns) - self.offset_ns
        self.instants = [*self.instants[-31:], {"label": label, "fleet_ns": fleet_ns, "host_ns": host_ns}]

    def status(self) -> dict[str, Any]:
        now = self.local_ns()
        v = self.vehicle.estimate(self.local_sim_ns(now))
        ages = np.fromiter(self.odometry_age_s, float) * 1e3
        return {
            "sync": self.sync,
            "speed": self.speed,
            "injected_offset_ms": self.offset_ns * 1e-6,
            **self.fleet.status(now),
            "instants": self.instants,
            "vehicle": {
                "synced": v.synced,
                "offset_ms": v.offset_ns * 1e-6 if v.known else None,
                "uncertainty_ms": v.uncertainty_ns * 1e-6 if v.known else None,
                "delay_ms": v.delay_ns * 1e-6 if v.known else None,
                "replies": self.vehicle.replies,
                "steps": self.vehicle.filt.steps,
                "odometry_age_p50_ms": float(np.percentile(ages, 50)) if ages.size else None,
                "odometry_age_p99_ms": float(np.percentile(ages, 99)) if ages.size else None,
            },
        }
