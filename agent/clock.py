"""The agent's clocks: *local* (the host's wall clock, plus an injected fault offset) and *fleet*.

The fleet clock is what every time in the fleet is read on: neighbour-record stamps, the GCS's start
and formation-change instants, mission time, the tick grid. It is the lead's clock (the lowest-sysid
``leader`` slot of the initial formation — the *reference*), estimated by every other agent through its
leaders (:class:`heliform_core.clocksync.FleetClock`): a follower asks its leaders' ``clock``
queryables (direct leaders 4 Hz, further ancestors 1 Hz) and follows its first synced leader. Records of
a leader are converted from that leader's fleet clock to ours with our own estimate of it
(:meth:`AgentClock.convert`), so a follower's extrapolation error is its own pairwise uncertainty.

``sync=False`` (``heliform agent --clock-sync off``) reads every time on the local clock, as before
clock agreement: a host clock error then enters extrapolation and mission time unfiltered.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from heliform_core.clocksync import DEFAULT_CONFIG, ClockSyncConfig, FleetClock
from heliform_core.neighbour import NeighbourState

from .control import FormationController, leaders_of

if TYPE_CHECKING:
    from .zenoh_link import NeighbourLink

#: Re-choose the clock parent and recompute conversions at most this often [ns].
_UPDATE_NS = 100_000_000


def reference_of(ctl: FormationController) -> int | None:
    """The sysid whose clock is the fleet's: the lowest-sysid lead of the plan's initial formation."""
    f = ctl.plan.formations[ctl.plan.initial]
    roots = sorted(int(s.helicopter) for s in f.slots if s.scheme == "leader")
    return roots[0] if roots else None


class AgentClock:
    def __init__(
        self, sysid: int, offset_ns: int = 0, sync: bool = True, cfg: ClockSyncConfig = DEFAULT_CONFIG
    ) -> None:
        self.sysid = sysid
        self.offset_ns = offset_ns
        """Injected error of this host's clock [ns] (fault injection; 0 in service)."""
        self.sync = sync
        self.fleet = FleetClock(sysid, cfg)
        self.corrections: dict[int, int] = {}
        """Per leader: add to its record stamps to read them on our fleet clock [ns]."""
        self.instants: list[dict[str, Any]] = []
        """Fleet instants this agent acted on (start, commanded formation changes), and where they fell
        on the host's clock by its own reckoning (the injected offset taken out): fleet-wide agreement
        on these is what clock sync is for, and a test on one host can check it."""
        self._next_update = 0
        self._tracked: tuple[frozenset[int], frozenset[int]] | None = None

    def local_ns(self) -> int:
        """The host's wall clock with the injected offset [ns since the epoch]. Thread-safe."""
        return time.time_ns() + self.offset_ns

    def now_ns(self) -> int:
        """Fleet time [ns]."""
        return self.local_ns() + self.fleet.fleet_offset_ns

    def to_fleet(self, local_ns: int) -> int:
        return local_ns + self.fleet.fleet_offset_ns

    @property
    def ready(self) -> bool:
        """May this agent take part in fleet-clock instants (a start, a rejoin)?"""
        return not self.sync or self.fleet.synced

    def poll(self, link: NeighbourLink, ctl: FormationController | None) -> None:
        """Answer peers' clock queries, take in replies, send due queries, follow the clock parent."""
        while link.clock_queries:
            query, payload, t2 = link.clock_queries.popleft()
            link.answer_clock(query, self.fleet.answer(payload, t2, self.local_ns()))
        if not self.sync:
            link.clock_replies.clear()
            return
        changed = False
        while link.clock_replies:
            payload, t4, key_sysid = link.clock_replies.popleft()
            changed |= self.fleet.on_reply(payload, t4, key_sysid)
        now = self.local_ns()
        if ctl is None or not (changed or now >= self._next_update):
            return
        self._next_update = now + _UPDATE_NS
        ref = reference_of(ctl)
        direct = [lead for lead in ctl.leaders if lead not in ctl.lost]
        ancestors = sorted(leaders_of(ctl.plan, self.sysid) - set(direct))
        candidates = [*direct, *ancestors, *([ref] if ref is not None and ref != self.sysid else [])]
        tracked = (frozenset(candidates), frozenset(direct))
        if tracked != self._tracked:
            self._tracked = tracked
            self.fleet.track(candidates, fast=direct)
        self.fleet.update(now, candidates, reference=ref == self.sysid)
        self.corrections = {p: self.fleet.correction_ns(p, now) for p in self.fleet.peers}
        for peer, query in self.fleet.due_queries(now):
            link.query_clock(peer, query)

    def convert(self, neighbours: Mapping[int, NeighbourState]) -> Mapping[int, NeighbourState]:
        """The records with their stamps read on our fleet clock."""
        if not self.corrections:
            return neighbours
        out = {}
        for s, rec in neighbours.items():
            c = self.corrections.get(s, 0)
            out[s] = dataclasses.replace(rec, stamp_ns=rec.stamp_ns + c) if c else rec
        return out

    def note(self, label: str, fleet_ns: int) -> None:
        """Record that the fleet instant ``fleet_ns`` took effect here (bounded: the latest 32)."""
        host_ns = fleet_ns - self.fleet.fleet_offset_ns - self.offset_ns
        self.instants = [*self.instants[-31:], {"label": label, "fleet_ns": fleet_ns, "host_ns": host_ns}]

    def status(self) -> dict[str, Any]:
        return {
            "sync": self.sync,
            "injected_offset_ms": self.offset_ns * 1e-6,
            **self.fleet.status(self.local_ns()),
            "instants": self.instants,
        }
