"""Clock agreement between agents: a four-timestamp (NTP/TIMESYNC-style) offset estimator (sans-IO).

Why: every agent stamps its neighbour records with its host's clock and a follower extrapolates its
leaders' records from those stamps to its own clock, so a clock offset ε between two hosts becomes an
extrapolation error ε (≈ v·ε of position). The fleet-wide start and formation changes are instants too.

**One exchange** (times in ns, each on the clock of the side that reads it):

* ``t1`` — the client sends a query (client clock),
* ``t2`` — the server receives it, ``t3`` — the server sends its reply (server clock),
* ``t4`` — the client receives the reply (client clock).

``offset = ((t2 - t1) + (t3 - t4)) / 2`` estimates *server clock − client clock*; ``delay = (t4 - t1) -
(t3 - t2)`` is the round trip without the server's hold time. Whatever the asymmetry of the two paths,
the true offset lies within ``offset ± delay / 2`` (causality: the query left before t2, the reply
arrived after t3). A timestamp read late (a busy thread) only widens that interval, never moves the
truth out of it. So the filter keeps the sample with the tightest bound over a sliding window — the
*min-RTT filter* — and the bound is the estimate's **uncertainty**. A sample's bound grows with its age
by :attr:`ClockSyncConfig.max_drift` (the two clocks' rate difference assumed at most), so fresh
samples win over old ones of slightly shorter delay. Samples with a bound inconsistent with the current
best one (their intervals do not intersect) can only come from a clock step: the window restarts.

**The fleet clock** (:class:`FleetClock`): every agent keeps ``fleet = local + fleet_offset``. The
*reference* — the lowest-sysid lead of the formation — has ``fleet_offset = 0``; every other agent
disciplines its fleet clock to its *clock parent* (its first live leader that is synced, else another
ancestor, else the reference), whose replies carry the parent's own fleet offset. So every agent agrees
on the reference's clock to within the sum of the uncertainties along the way, a follower agrees with its
clock parent to within its own uncertainty, and records of other leaders are converted with their own
pairwise estimates (:meth:`FleetClock.correction_ns`).

Wire format (little-endian):

* query, 20 bytes ``<2sBBHHIq``: magic ``b"HC"``, version 1, kind 1, sysid of the client, reserved 0,
  sequence number u32, ``t1`` i64 [ns, client clock];
* reply, 52 bytes ``<2sBBHBBIqqqqq``: magic, version 1, kind 2, sysid of the server, flags (bit 0: the
  server's fleet clock is synced), stratum (0: the reference, n: n hops from it), the query's sequence
  and ``t1`` echoed, ``t2``, ``t3`` [ns, server's *local* clock], the server's fleet offset [ns] and its
  uncertainty to the reference [ns].
"""

from __future__ import annotations

import math
import struct
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

MAGIC = b"HC"
VERSION = 1
KIND_QUERY = 1
KIND_REPLY = 2
FLAG_SYNCED = 0x01
_QUERY = struct.Struct("<2sBBHHIq")
_REPLY = struct.Struct("<2sBBHBBIqqqqq")
QUERY_SIZE = _QUERY.size
REPLY_SIZE = _REPLY.size
#: Stratum of a fleet clock that follows no one yet.
STRATUM_UNSYNCED = 255


class ClockDecodeError(ValueError):
    """A clock query or reply that must not be used; ``reason`` is a short machine-readable tag."""

    def __init__(self, reason: str, message: str) -> None:
        self.reason = reason
        super().__init__(message)


@dataclass(frozen=True)
class ClockSyncConfig:
    """How the offset to one peer is filtered."""

    window_s: float = 8.0
    """Samples older than this [s] leave the filter."""
    max_samples: int = 64
    min_samples: int = 3
    """Samples in the window before the estimate counts as synced."""
    max_delay_s: float = 0.5
    """Round trips longer than this [s] are refused (no information worth keeping)."""
    max_drift: float = 100e-6
    """Assumed bound on the rate difference of two clocks [s/s]: a sample's bound grows by this per second
    of age (quartz oscillators: tens of ppm; NTP-disciplined hosts: < 1 ppm)."""
    query_period_s: float = 0.25
    """Clock queries to a clock parent (direct leader) every this many seconds [s]."""
    ancestor_period_s: float = 1.0
    """Clock queries to the other peers (fallbacks) every this many seconds [s]."""
    query_timeout_s: float = 1.0
    """A query without a reply after this long [s] is forgotten (lost)."""

    def __post_init__(self) -> None:
        for name in ("window_s", "max_delay_s", "query_period_s", "ancestor_period_s", "query_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ClockSyncConfig.{name} must be a positive number of seconds, got {v!r}")
        if not 0.0 <= self.max_drift < 0.01:
            raise ValueError(f"ClockSyncConfig.max_drift must be in [0, 0.01), got {self.max_drift!r}")
        if self.min_samples < 1 or self.max_samples < self.min_samples:
            raise ValueError(
                f"ClockSyncConfig: need 1 <= min_samples <= max_samples, got {self.min_samples}, "
                f"{self.max_samples}"
            )


DEFAULT_CONFIG = ClockSyncConfig()


@dataclass(frozen=True)
class ClockSample:
    """One four-timestamp exchange [ns]; ``t1, t4`` on the client's clock, ``t2, t3`` on the server's."""

    t1_ns: int
    t2_ns: int
    t3_ns: int
    t4_ns: int

    @property
    def offset_ns(self) -> float:
        """Server clock minus client clock, assuming symmetric paths [ns]."""
        return 0.5 * ((self.t2_ns - self.t1_ns) + (self.t3_ns - self.t4_ns))

    @property
    def delay_ns(self) -> int:
        """Round trip without the server's hold time [ns]."""
        return (self.t4_ns - self.t1_ns) - (self.t3_ns - self.t2_ns)

    def bound_ns(self, now_ns: int, max_drift: float) -> float:
        """Half-width of the interval around :attr:`offset_ns` that holds the true offset at ``now_ns``:
        half the round trip, plus what the clocks may have drifted apart since the query left."""
        return 0.5 * self.delay_ns + max_drift * max(0, now_ns - self.t1_ns)


@dataclass(frozen=True)
class ClockEstimate:
    """The offset to one peer: *peer clock − own clock* [ns] within ± ``uncertainty_ns``."""

    offset_ns: int
    uncertainty_ns: float
    synced: bool
    """Enough recent samples (``min_samples`` within the window); else a holdover or nothing."""
    samples: int
    """Samples in the window."""
    delay_ns: int
    """Round trip of the sample used [ns] (-1: none)."""

    @property
    def known(self) -> bool:
        return math.isfinite(self.uncertainty_ns)


UNKNOWN = ClockEstimate(0, math.inf, False, 0, -1)


@dataclass
class OffsetFilter:
    """Min-RTT filter of one peer's offset over a sliding window (time passed in; clock-agnostic)."""

    cfg: ClockSyncConfig = DEFAULT_CONFIG
    window: deque[ClockSample] = field(default_factory=deque)
    last: ClockSample | None = None
    """The sample the latest estimate came from (kept for holdover after the window empties)."""
    refused: dict[str, int] = field(default_factory=dict)
    steps: int = 0
    """Times the window restarted on a sample inconsistent with the best one (a clock step)."""

    def _refuse(self, reason: str) -> bool:
        self.refused[reason] = self.refused.get(reason, 0) + 1
        return False

    def add(self, s: ClockSample) -> bool:
        """Offer a sample; False (and counted by reason) if it cannot be a real exchange."""
        if s.t4_ns < s.t1_ns or s.t3_ns < s.t2_ns or s.delay_ns < 0:
            return self._refuse("causality")
        if s.delay_ns > self.cfg.max_delay_s * 1e9:
            return self._refuse("delay")
        if self.window and s.t4_ns < self.window[-1].t4_ns:
            return self._refuse("out-of-order")
        best = self._best(s.t4_ns)
        if best is not None:
            gap = abs(s.offset_ns - best.offset_ns)
            if gap > best.bound_ns(s.t4_ns, self.cfg.max_drift) + s.bound_ns(s.t4_ns, self.cfg.max_drift):
                # Both intervals hold the true offset unless a clock stepped in between: trust the new one.
                self.steps += 1
                self.window.clear()
        self.window.append(s)
        while len(self.window) > self.cfg.max_samples:
            self.window.popleft()
        return True

    def _prune(self, now_ns: int) -> None:
        horizon = now_ns - int(self.cfg.window_s * 1e9)
        while self.window and self.window[0].t4_ns < horizon:
            self.window.popleft()

    def _best(self, now_ns: int) -> ClockSample | None:
        self._prune(now_ns)
        if not self.window:
            return None
        return min(self.window, key=lambda s: s.bound_ns(now_ns, self.cfg.max_drift))

    def estimate(self, now_ns: int) -> ClockEstimate:
        """The offset at ``now_ns`` (own clock). After the window empties the last estimate is held,
        its uncertainty growing with age, ``synced`` False."""
        best = self._best(now_ns)
        if best is not None:
            self.last = best
        s = self.last
        if s is None:
            return UNKNOWN
        return ClockEstimate(
            offset_ns=int(round(s.offset_ns)),
            uncertainty_ns=s.bound_ns(now_ns, self.cfg.max_drift),
            synced=len(self.window) >= self.cfg.min_samples,
            samples=len(self.window),
            delay_ns=s.delay_ns,
        )


@dataclass
class TimesyncClient:
    """MAVLink TIMESYNC with one peer (the agent's vehicle), through the same filter (sans-IO).

    A request carries ``tc1 = 0, ts1 = t1`` (our clock); the peer answers ``tc1`` = its clock when it
    handled the request (so t2 = t3) and ``ts1`` echoed. The vehicle's clock is the one of its
    ODOMETRY ``time_usec``, so :meth:`to_local_ns` gives a measurement's instant on our clock: the
    ODOMETRY's transport age, link jitter included.
    """

    cfg: ClockSyncConfig = DEFAULT_CONFIG
    filt: OffsetFilter = field(default_factory=OffsetFilter)
    _outstanding: deque[int] = field(default_factory=lambda: deque(maxlen=8))
    _next_ns: int = 0
    replies: int = 0
    dropped: int = 0
    _cache: tuple[int, ClockEstimate] | None = None

    def due(self, now_ns: int) -> int | None:
        """``ts1`` of a request to send now, or None (every ``query_period_s``)."""
        if now_ns < self._next_ns:
            return None
        self._next_ns = now_ns + int(self.cfg.query_period_s * 1e9)
        self._outstanding.append(now_ns)
        return now_ns

    def on_reply(self, tc1_ns: int, ts1_ns: int, t4_ns: int) -> bool:
        """A reply (``tc1`` the peer's clock, ``ts1`` our echoed request time) received at ``t4_ns``."""
        if ts1_ns not in self._outstanding:
            self.dropped += 1  # someone else's exchange, a duplicate, or a forged one
            return False
        self._outstanding.remove(ts1_ns)
        ok = self.filt.add(ClockSample(ts1_ns, tc1_ns, tc1_ns, t4_ns))
        self._cache = None
        self.replies += ok
        self.dropped += not ok
        return ok

    def estimate(self, now_ns: int) -> ClockEstimate:
        """Peer's clock minus ours [ns]."""
        return self.filt.estimate(now_ns)

    def to_local_ns(self, remote_ns: int, now_ns: int) -> int | None:
        """A peer-clock instant on our clock; None until synced. The estimate is refreshed on each
        reply and at least every 0.1 s (this runs per ODOMETRY, the filter's choice far less often)."""
        if self._cache is None or now_ns - self._cache[0] > 100_000_000 or self._cache[0] > now_ns:
            self._cache = (now_ns, self.filt.estimate(now_ns))
        est = self._cache[1]
        return remote_ns - est.offset_ns if est.synced else None


# --- codec --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ClockQuery:
    sysid: int
    seq: int
    t1_ns: int


@dataclass(frozen=True)
class ClockReply:
    sysid: int
    """The server (the peer whose clock this is)."""
    seq: int
    t1_ns: int
    t2_ns: int
    t3_ns: int
    fleet_offset_ns: int
    """The server's fleet clock minus its local clock [ns]."""
    uncertainty_ns: int
    """The server's fleet clock's uncertainty to the reference [ns]."""
    synced: bool
    stratum: int


def encode_query(q: ClockQuery) -> bytes:
    return _QUERY.pack(MAGIC, VERSION, KIND_QUERY, q.sysid, 0, q.seq & 0xFFFFFFFF, q.t1_ns)


def encode_reply(r: ClockReply) -> bytes:
    return _REPLY.pack(
        MAGIC,
        VERSION,
        KIND_REPLY,
        r.sysid,
        FLAG_SYNCED if r.synced else 0,
        min(max(r.stratum, 0), STRATUM_UNSYNCED),
        r.seq & 0xFFFFFFFF,
        r.t1_ns,
        r.t2_ns,
        r.t3_ns,
        r.fleet_offset_ns,
        min(max(r.uncertainty_ns, 0), 2**63 - 1),
    )


def _header(data: bytes, size: int, kind: int) -> None:
    if len(data) != size:
        raise ClockDecodeError(
            "length", f"clock {('query', 'reply')[kind - 1]} is {len(data)} bytes, expected {size}"
        )
    if data[:2] != MAGIC:
        raise ClockDecodeError("magic", f"bad magic {data[:2]!r} (expected {MAGIC!r})")
    if data[2] != VERSION:
        raise ClockDecodeError("version", f"unsupported clock message version {data[2]}")
    if data[3] != kind:
        raise ClockDecodeError("kind", f"clock message kind {data[3]}, expected {kind}")


def decode_query(payload: bytes | bytearray | memoryview) -> ClockQuery:
    data = bytes(payload)
    _header(data, QUERY_SIZE, KIND_QUERY)
    _m, _v, _k, sysid, _res, seq, t1 = _QUERY.unpack(data)
    return ClockQuery(sysid, seq, t1)


def decode_reply(payload: bytes | bytearray | memoryview) -> ClockReply:
    data = bytes(payload)
    _header(data, REPLY_SIZE, KIND_REPLY)
    _m, _v, _k, sysid, flags, stratum, seq, t1, t2, t3, fleet_off, unc = _REPLY.unpack(data)
    return ClockReply(sysid, seq, t1, t2, t3, fleet_off, unc, bool(flags & FLAG_SYNCED), stratum)


# --- the fleet clock ------------------------------------------------------------------------------------
@dataclass
class _Peer:
    filt: OffsetFilter
    fleet_offset_ns: int = 0
    uncertainty_ns: int = 0
    synced: bool = False
    stratum: int = STRATUM_UNSYNCED
    next_query_ns: int = 0
    replies: int = 0


@dataclass
class FleetClock:
    """One agent's fleet clock: ``fleet = local + fleet_offset_ns``, disciplined to a clock parent.

    Sans-IO: the caller sends what :meth:`due_queries` returns to each peer's clock queryable, hands
    replies to :meth:`on_reply` with their arrival time, answers peers' queries with :meth:`answer`, and
    calls :meth:`update` once per loop with the clock-parent candidates in order of preference. Every
    time is the agent's *local* clock [ns] unless named ``fleet``.
    """

    sysid: int
    cfg: ClockSyncConfig = DEFAULT_CONFIG
    fleet_offset_ns: int = 0
    """Fleet clock minus local clock [ns] (0 for the reference and until first synced)."""
    uncertainty_ns: float = math.inf
    """Of the fleet clock against the reference's [ns] (0 for the reference itself)."""
    synced: bool = False
    parent: int | None = None
    stratum: int = STRATUM_UNSYNCED
    reference: bool = False
    peers: dict[int, _Peer] = field(default_factory=dict)
    _fast: frozenset[int] = frozenset()
    _outstanding: dict[tuple[int, int], int] = field(default_factory=dict)
    _seq: int = 0
    dropped: dict[str, int] = field(default_factory=dict)

    def _drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1

    def track(self, peers: Iterable[int], fast: Iterable[int] = ()) -> None:
        """Query exactly these peers; ``fast`` ones (the direct leaders) at the parent rate."""
        want = {int(p) for p in peers} - {self.sysid}
        for p in set(self.peers) - want:
            del self.peers[p]
        for p in want - set(self.peers):
            self.peers[p] = _Peer(OffsetFilter(self.cfg))
        self._fast = frozenset(int(p) for p in fast) & want

    def due_queries(self, now_ns: int) -> list[tuple[int, bytes]]:
        """(peer sysid, query payload) to send now; the query leaves at ``now_ns`` (its t1)."""
        horizon = now_ns - int(self.cfg.query_timeout_s * 1e9)
        for key in [k for k, t1 in self._outstanding.items() if t1 < horizon]:
            del self._outstanding[key]
            self._drop("timeout")
        out = []
        for p in sorted(self.peers):
            peer = self.peers[p]
            if now_ns < peer.next_query_ns:
                continue
            period = self.cfg.query_period_s if p in self._fast else self.cfg.ancestor_period_s
            peer.next_query_ns = now_ns + int(period * 1e9)
            self._seq = (self._seq + 1) & 0xFFFFFFFF
            self._outstanding[(p, self._seq)] = now_ns
            out.append((p, encode_query(ClockQuery(self.sysid, self._seq, now_ns))))
        return out

    def on_reply(
        self, payload: bytes | bytearray | memoryview, t4_ns: int, key_sysid: int | None = None
    ) -> bool:
        """A reply that arrived at ``t4_ns``; only answers to our own outstanding queries count."""
        try:
            r = decode_reply(payload)
        except ClockDecodeError as exc:
            self._drop(exc.reason)
            return False
        if key_sysid is not None and r.sysid != key_sysid:
            self._drop("sysid-mismatch")
            return False
        t1 = self._outstanding.pop((r.sysid, r.seq), None)
        if t1 is None or t1 != r.t1_ns or r.sysid not in self.peers:
            self._drop("unsolicited")  # a duplicate, a late one, or one we never asked for
            return False
        peer = self.peers[r.sysid]
        if not peer.filt.add(ClockSample(r.t1_ns, r.t2_ns, r.t3_ns, t4_ns)):
            self._drop("refused")
            return False
        peer.fleet_offset_ns = r.fleet_offset_ns
        peer.uncertainty_ns = r.uncertainty_ns
        peer.synced = r.synced
        peer.stratum = r.stratum
        peer.replies += 1
        return True

    def answer(self, payload: bytes | bytearray | memoryview, t2_ns: int, t3_ns: int) -> bytes | None:
        """The reply to a peer's query received at ``t2_ns`` and answered at ``t3_ns``; None if invalid."""
        try:
            q = decode_query(payload)
        except ClockDecodeError as exc:
            self._drop(f"query-{exc.reason}")
            return None
        unc = self.uncertainty_ns
        return encode_reply(
            ClockReply(
                self.sysid,
                q.seq,
                q.t1_ns,
                t2_ns,
                t3_ns,
                self.fleet_offset_ns,
                int(unc) if math.isfinite(unc) else 2**63 - 1,
                self.synced,
                self.stratum,
            )
        )

    def peer_estimate(self, peer: int, now_ns: int) -> ClockEstimate:
        """Peer's *local* clock minus ours [ns]."""
        p = self.peers.get(peer)
        return UNKNOWN if p is None else p.filt.estimate(now_ns)

    def peer_fleet_offset_ns(self, peer: int, now_ns: int) -> int | None:
        """Peer's *fleet* clock (what it stamps records with) minus our local clock [ns]; None if unknown."""
        est = self.peer_estimate(peer, now_ns)
        if not est.known:
            return None
        return est.offset_ns + self.peers[peer].fleet_offset_ns

    def correction_ns(self, peer: int, now_ns: int) -> int:
        """Add to a peer's fleet-clock stamp to put it on our fleet clock (0 if the offset is unknown)."""
        off = self.peer_fleet_offset_ns(peer, now_ns)
        return 0 if off is None else self.fleet_offset_ns - off

    def update(
        self, now_ns: int, candidates: Sequence[int], reference: bool, reference_id: int | None = None
    ) -> None:
        """Choose the clock parent and follow it. ``reference``: this agent *is* the fleet's clock;
        ``reference_id``: the agent that is, by our mission.

        A candidate is usable when its own fleet clock is synced and we have measured its offset; its
        bound is its own plus ours to it. The reference by our mission is usable before it says it is
        synced, while it follows no one (stratum unsynced, fleet offset 0): it then answers with its
        local clock, which is the fleet's clock once it holds the mission (so followers need not wait
        for the lead's own mission download, which over a lossy link can take tens of seconds; if its
        mission made it a follower instead, our fleet clock steps with its once it syncs).

        The parent is the usable candidate with the smallest bound (the first in ``candidates`` among equals),
        and a held parent is kept until another's bound is under half of its own: every change of parent steps
        the fleet clock by up to both bounds, and a leader back from a restart is synced again long before it
        is as certain as the ancestor its follower fell back on. (Which clock is the parent does not touch
        delay compensation: a neighbour's stamps are put on our fleet clock from our own measurement of its
        clock, :meth:`correction_ns`; it sets how well our fleet clock agrees with the reference's, i.e. the
        mission's instants.) With no usable candidate the fleet offset is held (holdover) and ``synced``
        drops."""
        self.reference = reference
        if reference:
            self.fleet_offset_ns, self.uncertainty_ns, self.synced = 0, 0.0, True
            self.parent, self.stratum = None, 0
            return
        usable: dict[int, tuple[int, float, int]] = {}  # sysid -> (its fleet offset, bound, its stratum)
        for c in candidates:
            p = self.peers.get(c)
            if p is None or c in usable:
                continue
            bare = c == reference_id and p.stratum == STRATUM_UNSYNCED and p.fleet_offset_ns == 0
            if not (p.synced or bare):
                continue
            est = p.filt.estimate(now_ns)
            if est.synced:
                usable[c] = (
                    est.offset_ns + p.fleet_offset_ns,
                    est.uncertainty_ns + (0 if bare else p.uncertainty_ns),
                    0 if bare else p.stratum,
                )
        if usable:
            best = min(usable, key=lambda c: usable[c][1])  # (min keeps the first of equals)
            held = self.parent if self.parent in usable else None
            c = held if held is not None and usable[best][1] >= 0.5 * usable[held][1] else best
            self.fleet_offset_ns, self.uncertainty_ns, stratum = usable[c]
            self.synced = True
            self.parent = c
            self.stratum = min(stratum + 1, STRATUM_UNSYNCED - 1)
            return
        self.synced = False
        if self.parent is not None:  # holdover: the last fleet offset, its bound growing
            est = self.peer_estimate(self.parent, now_ns)
            if est.known:
                self.uncertainty_ns = est.uncertainty_ns + self.peers[self.parent].uncertainty_ns

    def status(self, now_ns: int) -> dict[str, object]:
        """JSON-ready figures (ms) for the agent's status document."""
        peers: dict[str, object] = {}
        for p in sorted(self.peers):
            est = self.peer_estimate(p, now_ns)
            off = self.peer_fleet_offset_ns(p, now_ns)
            peers[str(p)] = {
                "offset_ms": est.offset_ns * 1e-6 if est.known else None,
                "fleet_offset_ms": off * 1e-6 if off is not None else None,
                "uncertainty_ms": est.uncertainty_ns * 1e-6 if est.known else None,
                "delay_ms": est.delay_ns * 1e-6 if est.known else None,
                "samples": est.samples,
                "synced": est.synced,
                "replies": self.peers[p].replies,
                "steps": self.peers[p].filt.steps,
            }
        unc = self.uncertainty_ns
        return {
            "synced": self.synced,
            "reference": self.reference,
            "parent": self.parent,
            "stratum": self.stratum,
            "fleet_offset_ms": self.fleet_offset_ns * 1e-6,
            "uncertainty_ms": unc * 1e-6 if math.isfinite(unc) else None,
            "peers": peers,
            "dropped": dict(self.dropped),
        }
