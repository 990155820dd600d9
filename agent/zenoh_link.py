"""Zenoh transport for neighbour states (the only module of the agent that touches Zenoh).

Key space (``<fleet>`` a name, ``<sysid>`` the MAVLink system id in decimal):

* ``heliform/<fleet>/<sysid>/state``  — neighbour-state records (binary, :mod:`heliform_core.neighbour`)
* ``heliform/<fleet>/<sysid>/state/slow`` — every :data:`SLOW_EVERY`-th of those records (10 Hz at a
  100 Hz control rate), for helicopters that only *watch* this one: ancestors beyond their direct
  leaders, kept for the leader-loss fallback (a follower switches to the full stream when it flies
  around one). A subscriber's receive costs ~1 % of a core per 100 Hz stream on the reference machine,
  and in a deep mesh most of a follower's streams are ancestors'.
* ``heliform/<fleet>/<sysid>/alive``  — liveliness token while the agent runs
* ``heliform/<fleet>/<sysid>/status`` — JSON status at ~2 Hz (mode, formation, errors, loop figures);
  an agent hears every member's until its mission starts (a restarted agent looks for the flying
  fleet), then only its mesh neighbours' (:meth:`NeighbourLink.watch_status`): all of them would cost
  every agent O(fleet size), 62 documents a second in a fleet of 32.
* ``heliform/<fleet>/<sysid>/clock``  — queryable: answers a clock query (:mod:`heliform_core.clocksync`)
  with the agent's clock; followers ask their leaders a few times a second

Defaults are the embedded set-up: peer mode, multicast scouting off, explicit endpoints only.
Subscriber callbacks run on Zenoh's threads: they only append bytes to a deque the loop drains. Every
arrival is stamped there with ``local_ns`` (the agent's local clock), so a clock exchange's receive
times do not include the wait for the loop; the loop answers clock queries on its next tick (the
server's hold time t3 - t2 does not count in the round trip).

With ``rings=True`` (the agent's choice) the full-rate record streams of the followed leaders have no
callback: Zenoh keeps their samples in a ring channel (:data:`RING_CAPACITY` each, in arrival order)
that the loop reads at its tick (:attr:`NeighbourLink.rings`). A Python callback per sample costs
Zenoh's receiving thread the GIL and a sample object 100 times a second per leader (about 1 % of a core
each on the reference machine); the loop is awake at its tick anyway. What the ring cannot give is
the arrival time, so the transport latency is measured on the slow-stream copies of the same records
(one in :data:`SLOW_EVERY`, stamped on arrival by a callback: :attr:`NeighbourLink.probes`).
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from heliform_core import jsondoc
from heliform_core.neighbour import with_put_lag

log = logging.getLogger(__name__)

#: A peer's connect endpoint that is not up is tried again after this long, doubling up to the max [ms]
#: (Zenoh's defaults, 1 s and 4 s, would leave a fleet's late agent unlinked for seconds).
CONNECT_RETRY_INIT_MS = 250
CONNECT_RETRY_MAX_MS = 1000
#: Zenoh link protocols whose address is HOST:PORT.
HOST_PORT_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})


def check_endpoint(endpoint: str, what: str, listen: bool) -> None:
    """Raise ValueError naming ``what`` (e.g. "listen endpoint") unless ``endpoint`` is a Zenoh endpoint,
    ``PROTOCOL/ADDRESS[?METADATA][#CONFIG]``, whose address is HOST:PORT for the IP protocols (port 0, the
    OS's choice, only where it listens). Zenoh's own error for a bad one is a Rust parser's traceback, and
    a bad connect endpoint is not an error at all: it is retried for ever."""
    proto, sep, rest = endpoint.partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    if not sep or not proto or not address:
        raise ValueError(f"zenoh {what} {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/127.0.0.1:7447")
    if proto not in HOST_PORT_PROTOCOLS:
        return  # unixsock-stream/PATH, serial/DEVICE, ...: Zenoh checks those
    host, colon, port = address.rpartition(":")
    low = 0 if listen else 1
    if not colon or not host or not port.isdigit() or not low <= int(port) <= 65535:
        raise ValueError(f"zenoh {what} {endpoint!r}: expected {proto}/HOST:PORT with a port {low}..65535")


@dataclass(frozen=True)
class ZenohConfig:
    mode: str = "peer"
    """"peer" (default) or "client" (of a router, e.g. ``heliform router``)."""
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    lease_ms: int = 1000
    """Link lease: a frozen peer's liveliness token disappears after about this long."""
    auth_file: str | None = None
    """Fleet credentials (Zenoh user/password authentication): lines ``user:password``; the first is this
    member's own, all of them are the members it accepts. Sessions without them are refused."""
    lowlatency: bool = True
    """Zenoh's low-latency unicast transport (no QoS priorities, no batching: a put is written to the
    link at once). Negotiated per link: with a peer or router without it, the link is a normal one."""
    gossip: bool = True
    """Peers tell each other of the peers they know and connect to those (Zenoh's gossip scouting). Off:
    a peer links only to the endpoints it is given (and to those that connect to it)."""

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(f"zenoh mode must be peer, client or router, got {self.mode!r}")
        for e in self.listen:
            check_endpoint(e, "listen endpoint", listen=True)
        for e in self.connect:
            check_endpoint(e, "connect endpoint", listen=False)

    def build(self) -> zenoh.Config:
        """The Zenoh configuration (and, for the session about to open: an empty ``ZENOH_RUNTIME`` is
        dropped from the environment, as Zenoh panics on one)."""
        if "ZENOH_RUNTIME" in os.environ and not os.environ["ZENOH_RUNTIME"].strip():
            del os.environ["ZENOH_RUNTIME"]
        c = zenoh.Config()
        c.insert_json5("mode", json.dumps(self.mode))
        c.insert_json5("scouting/multicast/enabled", "false")
        if self.listen:
            c.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            c.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        if self.mode != "client":
            # Peers start in any order: never fail on a peer that is not up yet, and keep trying it in the
            # background. Zenoh's timeout 0 means *no retry*: an endpoint down at open was never tried
            # again (measured: 20 s, no link), so a pair whose first attempts both failed stayed apart.
            # With -1 a peer's open still returns at once (0.5 s, measured) and the endpoint is retried.
            c.insert_json5("connect/exit_on_failure", "false")
            c.insert_json5("connect/timeout_ms", "-1")
            retry = {"period_init_ms": CONNECT_RETRY_INIT_MS, "period_max_ms": CONNECT_RETRY_MAX_MS}
            c.insert_json5("connect/retry", json.dumps({**retry, "period_increase_factor": 2.0}))
        c.insert_json5("transport/link/tx/lease", str(self.lease_ms))
        if self.lowlatency:
            c.insert_json5("transport/unicast/lowlatency", "true")
            c.insert_json5("transport/unicast/qos/enabled", "false")
        if not self.gossip:
            c.insert_json5("scouting/gossip/enabled", "false")
        elif self.mode == "peer":
            # Of two peers that learn of each other, only the one with the greater Zenoh id connects (one
            # connection per pair, as `fleet up` links its mesh). With both connecting, three peers joined
            # through a router left a pair unlinked in 3 of 50 runs; with this, in none of 95.
            c.insert_json5("scouting/gossip/autoconnect_strategy", '{peer: {to_peer: "greater-zid"}}')
        if self.auth_file is not None:
            user, password = read_credentials(self.auth_file)
            c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
            c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
            c.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(self.auth_file)))
        return c


#: A client's first try at its router and the longest wait between tries [s] (:func:`open_session`).
ROUTER_RETRY_INIT_S = 0.25
ROUTER_RETRY_MAX_S = 2.0
#: How often a client still waiting for its router says so [s].
ROUTER_WAIT_LOG_S = 10.0


def open_session(cfg: ZenohConfig, wait_s: float = math.inf) -> zenoh.Session:
    """``zenoh.open`` of ``cfg``. A client whose router is not up yet waits for it (Zenoh refuses to open
    a client session without one), trying again with a growing pause for up to ``wait_s``, and logs while
    it waits: agents and routers, like peers, then start in any order. Raises OSError naming the endpoints
    (a listen address in use; a router not reached within ``wait_s``)."""
    t0 = time.monotonic()
    pause_s, said_s = ROUTER_RETRY_INIT_S, -math.inf
    while True:
        try:
            return zenoh.open(cfg.build())
        except zenoh.ZError as exc:
            now = time.monotonic()
            if cfg.mode != "client" or not cfg.connect or now - t0 + pause_s > wait_s:
                if cfg.mode == "client":
                    where = f"a client of {', '.join(cfg.connect) or 'no router (give a connect endpoint)'}"
                else:
                    where = f"listening on {', '.join(cfg.listen) or 'no endpoint'}"
                raise OSError(f"zenoh: cannot open a session, {where}: {exc}") from exc
            if now - said_s >= ROUTER_WAIT_LOG_S:
                log.warning(
                    "zenoh: waiting for the router at %s (%.0f s so far)", ", ".join(cfg.connect), now - t0
                )
                said_s = now
            time.sleep(pause_s)
            pause_s = min(2.0 * pause_s, ROUTER_RETRY_MAX_S)


#: ``ZENOH_RUNTIME`` folding Zenoh's runtimes (app, acc, rx, tx, net) onto one worker thread. Opt-in:
#: it saves an agent 1-2.5 % of a core, but on an oversubscribed machine one preempted thread (a callback
#: waiting for the GIL) stalls all of Zenoh's work in the process, and SITL fleets of 16 missed far more
#: deadlines with it (docs/scale.md).
RUNTIME_ONE_THREAD = (
    "(app: (worker_threads: 1, max_blocking_threads: 1), acc: (handover: app), rx: (handover: app), "
    "tx: (handover: app), net: (handover: app))"
)


#: The agent's layout (``heliform agent`` sets it unless ``ZENOH_RUNTIME`` is set): Zenoh's receive
#: runtime on one worker instead of two, the rest as Zenoh has it. A record's arrival then always wakes
#: the same thread (warm) and the callbacks it runs are the 10 Hz slow copies, status and clock queries:
#: the 100 Hz streams are rings. SITL fleets of 8 (`bench_fleet.py --sizes 8 16`, 4 alternating rounds):
#: transport latency p99 1.51-2.49 ms (median 2.14) against 2.35-4.45 (3.31), the agent 5.7 against
#: 6.2 % of a core; 16 alike (docs/scale.md).
RUNTIME_AGENT = "(rx: (worker_threads: 1))"


def configure_runtime(spec: str = RUNTIME_ONE_THREAD) -> None:
    """Set Zenoh's runtime layout for this process unless ``ZENOH_RUNTIME`` is set already (the user's
    wins; set but empty counts as unset: Zenoh panics on an empty one). Zenoh reads the variable when it
    first starts a runtime, so call this before the first session opens."""
    if not os.environ.get("ZENOH_RUNTIME", "").strip():
        os.environ["ZENOH_RUNTIME"] = spec


def read_credentials(path: str) -> tuple[str, str]:
    """This member's ``user:password`` (the first non-empty line of the fleet credentials file)."""
    try:
        lines = [ln.strip() for ln in Path(path).read_text(encoding="utf-8").splitlines() if ln.strip()]
    except OSError as exc:
        raise ValueError(f"zenoh credentials file {path}: {exc}") from None
    if not lines or ":" not in lines[0]:
        raise ValueError(f"zenoh credentials file {path}: expected lines 'user:password'")
    user, _, password = lines[0].partition(":")
    return user, password


#: One record in this many also goes to the slow stream.
SLOW_EVERY = 10


def state_key(fleet: str, sysid: int) -> str:
    return f"heliform/{fleet}/{sysid}/state"


def slow_state_key(fleet: str, sysid: int) -> str:
    return f"heliform/{fleet}/{sysid}/state/slow"


def alive_key(fleet: str, sysid: int) -> str:
    return f"heliform/{fleet}/{sysid}/alive"


def status_key(fleet: str, sysid: int) -> str:
    return f"heliform/{fleet}/{sysid}/status"


def clock_key(fleet: str, sysid: int) -> str:
    return f"heliform/{fleet}/{sysid}/clock"


def _key_sysid(key: Any) -> int:
    try:
        return int(str(key).split("/")[2])
    except (IndexError, ValueError):
        return -1


#: Records go out at once rather than waiting to be batched with others (one per tick anyway).
EXPRESS = True

#: Run the link's callbacks on Zenoh's receiving thread (they only stamp and append to a deque) rather
#: than hand each sample to a Python thread of its own, one per subscriber, woken per sample.
DIRECT_CALLBACKS = True


def _direct(fn: Callable[[Any], None]) -> Any:
    return zenoh.handlers.Callback(fn, indirect=False) if DIRECT_CALLBACKS else fn


#: Samples a full-rate stream's ring channel holds between two reads (2.5 s at 100 Hz; the oldest go
#: first when a stalled loop lets it fill, as the inbox's bound does).
RING_CAPACITY = 256


class NeighbourLink:
    """Publishes this helicopter's records and collects its leaders' (newest-first is the table's job)."""

    def __init__(
        self,
        cfg: ZenohConfig,
        fleet: str,
        sysid: int,
        leaders: Sequence[int],
        local_ns: Callable[[], int] = time.time_ns,
        rings: bool = False,
    ) -> None:
        self.fleet = fleet
        self.sysid = sysid
        self.local_ns = local_ns
        self.use_rings = rings
        """Full-rate streams into :attr:`rings` (read by the loop) instead of callbacks into the inbox."""
        self.inbox: deque[tuple[bytes, int, int]] = deque(maxlen=1024)
        """(payload, local receive time [ns], sysid in the key) triples, stamped on arrival."""
        self.rings: dict[int, Any] = {}
        """With ``rings``: per followed leader, the subscriber of its full-rate stream, a ring channel
        (``try_recv()`` gives its oldest unread sample, None when there is none)."""
        self.probes: deque[tuple[bytes, int]] = deque(maxlen=256)
        """With ``rings``: (payload, local receive time [ns]) of the followed leaders' slow-stream copies,
        stamped on arrival: for the transport latency only (the records come through :attr:`rings`)."""
        self.clock_queries: deque[tuple[Any, bytes, int]] = deque(maxlen=256)
        """(query, payload, local receive time [ns]) of peers' clock queries, for the loop to answer."""
        self.clock_replies: deque[tuple[bytes, int, int]] = deque(maxlen=256)
        """(payload, local receive time [ns], sysid in the key) of replies to our clock queries."""
        self.liveliness: deque[tuple[int, bool]] = deque(maxlen=1024)
        self.session = open_session(cfg)
        self._pub = self.session.declare_publisher(state_key(fleet, sysid), express=EXPRESS)
        # Express too: the slow copies are where a follower reading rings measures the transport latency.
        self._slow_pub = self.session.declare_publisher(slow_state_key(fleet, sysid), express=EXPRESS)
        self._published = 0
        self._status = self.session.declare_publisher(status_key(fleet, sysid))
        self._token = self.session.liveliness().declare_token(alive_key(fleet, sysid))
        self._subs: dict[tuple[int, bool], Any] = {}
        """Subscribers by (leader sysid, slow stream)."""
        self._probes: dict[int, Any] = {}
        """With ``rings``: slow-stream subscribers of the followed leaders, for :attr:`probes`."""
        self.follow(leaders)
        self.status_inbox: deque[tuple[str, bytes]] = deque(maxlen=256)
        self._status_subs: dict[int | None, Any] = {}
        """Status subscribers by sysid; None: the whole fleet's (the wildcard)."""
        self.watch_status(None)
        self._live_sub = self.session.liveliness().declare_subscriber(
            f"heliform/{fleet}/*/alive", _direct(self._on_alive), history=True
        )
        self._clock = self.session.declare_queryable(clock_key(fleet, sysid), _direct(self._on_clock_query))

    def follow(self, leaders: Sequence[int], watched: Sequence[int] = ()) -> None:
        """Subscribe to exactly these leaders' records, and to the slow stream of the ``watched`` ones
        (not also in ``leaders``). Subscriptions that stay are kept; new ones are declared before the
        ones they replace go, so a helicopter moving from watched to followed is never unheard."""
        full = set(leaders)
        want = {(lead, False) for lead in full} | {(w, True) for w in watched if w not in full}
        for lead, slow in sorted(want - set(self._subs)):
            key = slow_state_key(self.fleet, lead) if slow else state_key(self.fleet, lead)
            if slow or not self.use_rings:
                self._subs[(lead, slow)] = self.session.declare_subscriber(key, _direct(self._on_state))
            else:
                sub = self.session.declare_subscriber(key, zenoh.handlers.RingChannel(RING_CAPACITY))
                self._subs[(lead, slow)] = sub
                self.rings[lead] = sub
                self._probes[lead] = self.session.declare_subscriber(
                    slow_state_key(self.fleet, lead), _direct(self._on_probe)
                )
        for k in set(self._subs) - want:
            self._subs.pop(k).undeclare()
            if not k[1] and k[0] in self.rings:
                del self.rings[k[0]]
                self._probes.pop(k[0]).undeclare()

    def refresh(self, lead: int) -> None:
        """Declare the full-rate subscription of followed leader ``lead`` (and its probe) again: the new one
        first, then the old one goes (``agent.streams``: one that receives nothing while the slow copies
        arrive)."""
        if lead not in self.rings:
            return
        sub = self.session.declare_subscriber(
            state_key(self.fleet, lead), zenoh.handlers.RingChannel(RING_CAPACITY)
        )
        probe = self.session.declare_subscriber(slow_state_key(self.fleet, lead), _direct(self._on_probe))
        old_sub, old_probe = self.rings[lead], self._probes[lead]
        self._subs[(lead, False)] = self.rings[lead] = sub
        self._probes[lead] = probe
        old_sub.undeclare()
        old_probe.undeclare()

    @property
    def following(self) -> tuple[set[int], set[int]]:
        """(leaders heard at the full rate, leaders heard on the slow stream)."""
        return {k for k, slow in self._subs if not slow}, {k for k, slow in self._subs if slow}

    def _on_state(self, sample: Any) -> None:
        self.inbox.append((bytes(sample.payload.to_bytes()), self.local_ns(), _key_sysid(sample.key_expr)))

    def _on_probe(self, sample: Any) -> None:
        self.probes.append((sample.payload.to_bytes(), self.local_ns()))

    def _on_clock_query(self, query: Any) -> None:
        t2 = self.local_ns()
        payload = query.payload
        self.clock_queries.append((query, bytes(payload.to_bytes()) if payload is not None else b"", t2))

    def _on_clock_reply(self, reply: Any) -> None:
        t4 = self.local_ns()
        sample = reply.ok
        if sample is not None:
            self.clock_replies.append((bytes(sample.payload.to_bytes()), t4, _key_sysid(sample.key_expr)))

    def query_clock(self, peer: int, payload: bytes, timeout_s: float = 1.0) -> None:
        """Send a clock query to ``peer``; its reply lands in :attr:`clock_replies`."""
        self.session.get(
            clock_key(self.fleet, peer), _direct(self._on_clock_reply), payload=payload, timeout=timeout_s
        )

    def answer_clock(self, query: Any, payload: bytes | None) -> None:
        """Answer a query from :attr:`clock_queries` (None: refuse it) and finish it."""
        try:
            if payload is not None:
                query.reply(clock_key(self.fleet, self.sysid), payload)
        finally:
            query.drop()

    def watch_status(self, sysids: Sequence[int] | None) -> None:
        """Hear the status of exactly these members (None: the whole fleet); kept ones stay declared,
        new ones are declared before the ones they replace go."""
        want: set[int | None] = {None} if sysids is None else {s for s in sysids if s != self.sysid}
        for s in sorted(want - set(self._status_subs), key=lambda v: -1 if v is None else v):
            key = f"heliform/{self.fleet}/*/status" if s is None else status_key(self.fleet, s)
            self._status_subs[s] = self.session.declare_subscriber(key, _direct(self._on_status))
        for s in set(self._status_subs) - want:
            self._status_subs.pop(s).undeclare()

    @property
    def status_watched(self) -> set[int] | None:
        """The members whose status this link hears (None: all)."""
        return None if None in self._status_subs else {s for s in self._status_subs if s is not None}

    def _on_status(self, sample: Any) -> None:
        self.status_inbox.append((str(sample.key_expr), bytes(sample.payload.to_bytes())))

    def _on_alive(self, sample: Any) -> None:
        try:
            sysid = int(str(sample.key_expr).split("/")[2])
        except (IndexError, ValueError):
            return
        self.liveliness.append((sysid, str(sample.kind).endswith("PUT")))

    @property
    def slow_due(self) -> bool:
        """Whether the next :meth:`publish` also puts the slow copy (then give it the put lag)."""
        return (self._published + 1) % SLOW_EVERY == 0

    def publish(self, payload: bytes, put_lag_ns: int = 0) -> None:
        """Put one record; every :data:`SLOW_EVERY`-th also on the slow stream, carrying ``put_lag_ns``
        (from the record's stamp to now, :func:`heliform_core.neighbour.with_put_lag`)."""
        self._pub.put(payload)
        self._published += 1
        if self._published % SLOW_EVERY == 0:
            self._slow_pub.put(with_put_lag(payload, put_lag_ns) if put_lag_ns else payload)

    def publish_status(self, doc: dict[str, Any]) -> None:
        self._status.put(jsondoc.dumps(doc).encode())  # strict JSON: any subscriber parses it

    def close(self) -> None:
        for s in self._subs.values():
            s.undeclare()
        for s in self._probes.values():
            s.undeclare()
        self._live_sub.undeclare()
        for s in self._status_subs.values():
            s.undeclare()
        self._clock.undeclare()
        while self.clock_queries:
            self.clock_queries.popleft()[0].drop()
        self._token.undeclare()
        self._pub.undeclare()
        self._slow_pub.undeclare()
        self._status.undeclare()
        self.session.close()
