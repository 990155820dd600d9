"""``heliform relay``: a user-space UDP and TCP forwarder that impairs what it carries.

Put it between any two parts of the system to see how they cope with a bad link::

    # MAVLink: the vehicle sends to :15550, the relay forwards to the GCS on :14550 (and the replies back)
    heliform relay --udp 127.0.0.1:15550=127.0.0.1:14550 --loss 0.1 --delay-ms 20 --jitter-ms 10
    # Zenoh: agents connect to :17447 instead of the router's :7447
    heliform relay --tcp 0.0.0.0:17447=10.0.0.2:7447 --delay-ms 50 --rate-kbps 512

UDP rules keep one session per client address (like a NAT): the relay forwards a client's datagrams to
the target from a socket of its own and sends the target's replies back to that client. Both directions
are impaired (each by its own scheduler with the same parameters). TCP rules accept, connect to the
target and pump both directions; only delay/jitter and the bandwidth cap apply to a byte stream (see
:mod:`heliform_core.impair`). Listening port 0 picks a free port; ``--ready-file`` reports it.

The impairment model lives in :class:`heliform_core.impair.ImpairmentScheduler`; this module is the
asyncio edge. In-process use (tests)::

    async with Relay(Impairment(loss=0.1), seed=1) as relay:
        listen = await relay.add_udp(("127.0.0.1", 0), ("127.0.0.1", target_port))
        ...
        relay.counters()   # per rule and direction: packets in/out/dropped/duplicated, bytes
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import heapq
import json
import logging
import os
import signal
import socket
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from heliform_core.cliargs import positive_s
from heliform_core.impair import Impairment, ImpairmentError, ImpairmentScheduler

log = logging.getLogger("heliform.relay")

Address = tuple[str, int]


class RelayError(ValueError):
    """A relay rule or option is malformed."""


def parse_hostport(text: str) -> Address:
    host, sep, port = text.strip().rpartition(":")
    if not sep or not host:
        raise RelayError(f"{text!r}: expected HOST:PORT")
    try:
        p = int(port)
    except ValueError:
        raise RelayError(f"{text!r}: port {port!r} is not a number") from None
    if not 0 <= p <= 65535:
        raise RelayError(f"{text!r}: port out of range")
    return host.strip("[]"), p


def parse_rule(text: str) -> tuple[Address, Address]:
    """``LISTEN_HOST:PORT=TARGET_HOST:PORT`` → (listen, target); the target port must not be 0."""
    listen, sep, target = text.partition("=")
    if not sep:
        raise RelayError(f"rule {text!r}: expected LISTEN_HOST:PORT=TARGET_HOST:PORT")
    lst, tgt = parse_hostport(listen), parse_hostport(target)
    if tgt[1] == 0:
        raise RelayError(f"rule {text!r}: the target port cannot be 0")
    return lst, tgt


@dataclass
class DirectionCounters:
    packets_in: int = 0
    packets_out: int = 0
    dropped: int = 0
    duplicated: int = 0
    reordered: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    send_errors: int = 0


@dataclass
class _Direction:
    sched: ImpairmentScheduler
    sent_packets: int = 0
    sent_bytes: int = 0
    send_errors: int = 0
    pending: list[tuple[float, int, Any]] = field(default_factory=list)
    """UDP datagrams waiting for their release time: a heap of (time, arrival number, send args)."""
    seq: int = 0
    timer: asyncio.TimerHandle | None = None

    def counters(self) -> DirectionCounters:
        c = self.sched.counters
        return DirectionCounters(
            packets_in=c.offered,
            packets_out=self.sent_packets,
            dropped=c.lost + c.queue_drops,
            duplicated=c.duplicated,
            reordered=c.reordered,
            bytes_in=c.bytes_offered,
            bytes_out=self.sent_bytes,
            send_errors=self.send_errors,
        )


@dataclass
class RuleCounters:
    kind: str
    """"udp" or "tcp"."""
    listen: str
    target: str
    up: DirectionCounters
    """Client → target."""
    down: DirectionCounters
    """Target → client."""
    sessions: int
    """UDP: client addresses seen; TCP: connections accepted."""


@dataclass
class _Rule:
    kind: str
    listen: Address
    target: Address
    up: _Direction
    down: _Direction
    sessions: int = 0
    closers: list[Any] = field(default_factory=list)

    def counters(self) -> RuleCounters:
        return RuleCounters(
            self.kind,
            f"{self.listen[0]}:{self.listen[1]}",
            f"{self.target[0]}:{self.target[1]}",
            self.up.counters(),
            self.down.counters(),
            self.sessions,
        )


def _resolve(addr: Address, kind: int) -> Address:
    info = socket.getaddrinfo(addr[0], addr[1], socket.AF_INET, kind)
    host, port = info[0][4][:2]
    return str(host), int(port)


class _UdpRule:
    """One UDP listening socket, one connected socket per client address."""

    SESSION_IDLE_S = 60.0

    def __init__(self, loop: asyncio.AbstractEventLoop, rule: _Rule) -> None:
        self.loop = loop
        self.rule = rule
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        try:
            self.sock.bind(rule.listen)
        except OSError as exc:
            self.sock.close()
            raise OSError(
                exc.errno, f"cannot listen on udp {rule.listen[0]}:{rule.listen[1]}: {exc.strerror}"
            ) from None
        rule.listen = self.sock.getsockname()[:2]
        self.sessions: dict[Address, tuple[socket.socket, list[float]]] = {}
        loop.add_reader(self.sock.fileno(), self._on_client)
        self.closed = False

    def _send(self, d: _Direction, sock: socket.socket, data: bytes, addr: Address | None) -> None:
        if self.closed:
            return
        try:
            if addr is None:
                sock.send(data)
            else:
                sock.sendto(data, addr)
        except OSError:  # a full buffer or an ICMP error from a peer that is not there (yet)
            d.send_errors += 1
            return
        d.sent_packets += 1
        d.sent_bytes += len(data)

    def _forward(self, d: _Direction, sock: socket.socket, data: bytes, addr: Address | None) -> None:
        now = self.loop.time()
        for t in d.sched.offer(now, len(data)):
            if t <= now and not d.pending:
                self._send(d, sock, data, addr)
            else:  # one heap per direction keeps equal release times in arrival order
                d.seq += 1
                heapq.heappush(d.pending, (t, d.seq, (sock, data, addr)))
        self._arm(d)

    def _arm(self, d: _Direction) -> None:
        if d.pending and d.timer is None and not self.closed:
            d.timer = self.loop.call_at(d.pending[0][0], self._release, d)

    def _release(self, d: _Direction) -> None:
        d.timer = None
        now = self.loop.time()
        while d.pending and d.pending[0][0] <= now:
            _t, _n, (sock, data, addr) = heapq.heappop(d.pending)
            self._send(d, sock, data, addr)
        self._arm(d)

    def _session(self, client: Address) -> socket.socket:
        entry = self.sessions.get(client)
        if entry is not None:
            entry[1][0] = self.loop.time()
            return entry[0]
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        s.connect(self.rule.target)
        self.sessions[client] = (s, [self.loop.time()])
        self.rule.sessions += 1
        self.loop.add_reader(s.fileno(), self._on_target, s, client)
        log.debug("udp %s: new session for %s via %s", self.rule.listen, client, s.getsockname())
        return s

    def _on_client(self) -> None:
        for _ in range(64):  # bounded per wake-up so one busy socket cannot starve the loop
            try:
                data, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                continue
            client = (str(addr[0]), int(addr[1]))
            self._forward(self.rule.up, self._session(client), data, None)

    def _on_target(self, s: socket.socket, client: Address) -> None:
        for _ in range(64):
            try:
                data = s.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable: the target is not up (yet)
                continue
            self._forward(self.rule.down, self.sock, data, client)

    def expire(self) -> None:
        now = self.loop.time()
        for client, (s, seen) in list(self.sessions.items()):
            if now - seen[0] > self.SESSION_IDLE_S:
                self.loop.remove_reader(s.fileno())
                s.close()
                del self.sessions[client]

    def close(self) -> None:
        self.closed = True
        for d in (self.rule.up, self.rule.down):
            if d.timer is not None:
                d.timer.cancel()
            d.pending.clear()
        for s, _ in self.sessions.values():
            self.loop.remove_reader(s.fileno())
            s.close()
        self.sessions.clear()
        self.loop.remove_reader(self.sock.fileno())
        self.sock.close()


class Relay:
    """Impairing UDP/TCP relay rules on the running asyncio loop; close() (or ``async with``) ends them."""

    def __init__(self, impairment: Impairment, seed: int | None = None) -> None:
        self.impairment = impairment
        self._seeds = np.random.SeedSequence(seed)
        self._rules: list[_Rule] = []
        self._udp: list[_UdpRule] = []
        self._servers: list[asyncio.Server] = []
        self._tasks: set[asyncio.Task[Any]] = set()
        self._writers: set[asyncio.StreamWriter] = set()
        self._housekeeper: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Relay:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def _direction(self, stream: bool) -> _Direction:
        rng = np.random.default_rng(self._seeds.spawn(1)[0])
        return _Direction(ImpairmentScheduler(self.impairment, rng, stream=stream))

    async def add_udp(self, listen: Address, target: Address) -> Address:
        """Relay datagrams arriving at ``listen`` to ``target``; returns the bound listening address."""
        loop = asyncio.get_running_loop()
        rule = _Rule(
            "udp", listen, _resolve(target, socket.SOCK_DGRAM), self._direction(False), self._direction(False)
        )
        u = _UdpRule(loop, rule)
        self._rules.append(rule)
        self._udp.append(u)
        if self._housekeeper is None:
            self._housekeeper = asyncio.create_task(self._housekeep())
        log.info("udp %s:%d -> %s:%d", *rule.listen, *rule.target)
        return rule.listen

    async def add_tcp(self, listen: Address, target: Address) -> Address:
        """Accept TCP connections on ``listen`` and pump each to a new connection to ``target``."""
        rule = _Rule("tcp", listen, target, self._direction(True), self._direction(True))

        async def on_client(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            task = asyncio.current_task()
            assert task is not None
            self._tasks.add(task)
            try:
                await self._tcp_session(rule, reader, writer)
            finally:
                self._tasks.discard(task)

        try:
            server = await asyncio.start_server(on_client, listen[0], listen[1])
        except OSError as exc:
            raise OSError(
                exc.errno, f"cannot listen on tcp {listen[0]}:{listen[1]}: {exc.strerror}"
            ) from None
        rule.listen = server.sockets[0].getsockname()[:2]
        self._servers.append(server)
        self._rules.append(rule)
        log.info("tcp %s:%d -> %s:%d", *rule.listen, *rule.target)
        return rule.listen

    async def _tcp_session(self, rule: _Rule, cr: asyncio.StreamReader, cw: asyncio.StreamWriter) -> None:
        rule.sessions += 1
        self._writers.add(cw)
        try:
            tr, tw = await asyncio.wait_for(asyncio.open_connection(*rule.target), 5.0)
        except (TimeoutError, OSError) as exc:
            log.debug("tcp %s: cannot reach %s: %s", rule.listen, rule.target, exc)
            self._writers.discard(cw)
            cw.close()
            return
        self._writers.add(tw)
        with contextlib.suppress(OSError):
            for w in (cw, tw):
                w.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        pumps = [
            asyncio.create_task(self._pump(cr, tw, rule.up)),
            asyncio.create_task(self._pump(tr, cw, rule.down)),
        ]
        try:
            await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for p in pumps:
                p.cancel()
            await asyncio.gather(*pumps, return_exceptions=True)
            for w in (cw, tw):
                self._writers.discard(w)
                w.close()

    async def _pump(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, d: _Direction) -> None:
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[tuple[float, bytes] | None] = asyncio.Queue(maxsize=256)

        async def sender() -> None:
            while (item := await queue.get()) is not None:
                t, data = item
                if (wait := t - loop.time()) > 0:
                    await asyncio.sleep(wait)
                writer.write(data)
                await writer.drain()
                d.sent_packets += 1
                d.sent_bytes += len(data)

        task = asyncio.create_task(sender())
        try:
            while data := await reader.read(65536):
                for t in d.sched.offer(loop.time(), len(data)):
                    await queue.put((t, data))
                if task.done():
                    break
            await queue.put(None)
            await task  # flush what is in flight before the session closes
        except (OSError, asyncio.IncompleteReadError):
            pass
        finally:
            task.cancel()
            with contextlib.suppress(BaseException):
                await task

    async def _housekeep(self) -> None:
        while True:
            await asyncio.sleep(10.0)
            for u in self._udp:
                u.expire()

    def counters(self) -> list[RuleCounters]:
        return [r.counters() for r in self._rules]

    def addresses(self) -> list[tuple[str, Address, Address]]:
        """(kind, listening address, target) per rule, in the order added."""
        return [(r.kind, r.listen, r.target) for r in self._rules]

    async def close(self) -> None:
        if self._housekeeper is not None:
            self._housekeeper.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._housekeeper
            self._housekeeper = None
        for u in self._udp:
            u.close()
        self._udp.clear()
        for s in self._servers:
            s.close()
        for w in list(self._writers):
            w.close()
        for t in list(self._tasks):
            t.cancel()
        await asyncio.gather(*self._tasks, return_exceptions=True)
        for s in self._servers:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(s.wait_closed(), 2.0)
        self._servers.clear()


def format_counters(rules: Sequence[RuleCounters]) -> str:
    lines = [
        f"{'rule':<46} {'dir':<4} {'in':>8} {'out':>8} {'dropped':>8} {'dup':>6} {'reord':>6} "
        f"{'bytes in':>11} {'bytes out':>11}"
    ]
    for r in rules:
        name = f"{r.kind} {r.listen}={r.target}"
        for label, d in (("up", r.up), ("down", r.down)):
            lines.append(
                f"{name:<46} {label:<4} {d.packets_in:>8} {d.packets_out:>8} {d.dropped:>8} "
                f"{d.duplicated:>6} {d.reordered:>6} {d.bytes_in:>11} {d.bytes_out:>11}"
            )
            name = ""
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="heliform relay",
        description="Forward UDP datagrams and TCP streams with loss, delay, jitter, duplication, "
        "reordering and a bandwidth cap (MAVLink over UDP, Zenoh over TCP).",
        epilog="Loss, duplication and reordering apply to UDP only; TCP gets delay/jitter (order kept) "
        "and the bandwidth cap. Counters are printed on exit (SIGINT/SIGTERM or --duration).",
    )
    a = p.add_argument
    a("--udp", action="append", default=[], metavar="LISTEN=TARGET", help="HOST:PORT=HOST:PORT (repeatable)")
    a("--tcp", action="append", default=[], metavar="LISTEN=TARGET", help="HOST:PORT=HOST:PORT (repeatable)")
    a("--loss", type=float, default=0.0, help="datagram loss probability 0..1 (default 0)")
    a("--delay-ms", type=float, default=0.0, help="mean one-way delay [ms] (default 0)")
    a("--jitter-ms", type=float, default=0.0, help="delay spread: uniform ±this [ms] (default 0)")
    a("--duplicate", type=float, default=0.0, help="datagram duplication probability 0..1")
    a("--reorder", type=float, default=0.0, help="probability that a datagram is held back and overtaken")
    a("--reorder-gap-ms", type=float, default=10.0, help="extra delay of a reordered datagram [ms] (10)")
    a("--rate-kbps", type=float, help="bandwidth cap per rule and direction [kbit/s] (default none)")
    a("--burst-bytes", type=int, default=16384, help="token-bucket depth of the cap [bytes] (16384)")
    a("--seed", type=int, help="random seed (default: fresh entropy)")
    a("--ready-file", type=Path, help="write the bound addresses as JSON here once listening")
    a("--stats-file", type=Path, help="write the counters as JSON here on exit")
    a("--duration", type=positive_s, help="exit after this many seconds")
    a("-v", "--verbose", action="store_true")
    return p


def impairment_from_args(ns: argparse.Namespace) -> Impairment:
    return Impairment(
        loss=ns.loss,
        delay_s=ns.delay_ms / 1e3,
        jitter_s=ns.jitter_ms / 1e3,
        duplicate=ns.duplicate,
        reorder=ns.reorder,
        reorder_gap_s=ns.reorder_gap_ms / 1e3,
        rate_bps=None if ns.rate_kbps is None else ns.rate_kbps * 1e3,
        burst=ns.burst_bytes,
    )


async def run(
    imp: Impairment,
    udp: Sequence[tuple[Address, Address]],
    tcp: Sequence[tuple[Address, Address]],
    seed: int | None,
    stop: asyncio.Event,
    ready_file: Path | None = None,
) -> list[RuleCounters]:
    async with Relay(imp, seed) as relay:
        for lst, tgt in udp:
            await relay.add_udp(lst, tgt)
        for lst, tgt in tcp:
            await relay.add_tcp(lst, tgt)
        if ready_file is not None:
            doc = {
                "pid": os.getpid(),
                "impairment": asdict(imp),
                "rules": [
                    {"kind": k, "listen": f"{lst[0]}:{lst[1]}", "target": f"{t[0]}:{t[1]}"}
                    for k, lst, t in relay.addresses()
                ],
            }
            tmp = ready_file.with_suffix(ready_file.suffix + ".tmp")
            tmp.write_text(json.dumps(doc))
            tmp.replace(ready_file)
        log.info("relay up (%s)", imp.describe())
        await stop.wait()
        return relay.counters()


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if ns.verbose else logging.INFO,
        format="%(asctime)s relay %(levelname)s %(message)s",
    )
    try:
        imp = impairment_from_args(ns)
        udp = [parse_rule(r) for r in ns.udp]
        tcp = [parse_rule(r) for r in ns.tcp]
    except (ImpairmentError, RelayError) as exc:
        print(f"heliform relay: {exc}", file=sys.stderr)
        return 2
    if not udp and not tcp:
        print("heliform relay: give at least one --udp or --tcp rule", file=sys.stderr)
        return 2

    async def amain() -> list[RuleCounters]:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for s in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(s, stop.set)
        if ns.duration is not None:
            loop.call_later(ns.duration, stop.set)
        return await run(imp, udp, tcp, ns.seed, stop, ns.ready_file)

    t0 = time.monotonic()
    try:
        counters = asyncio.run(amain())
    except OSError as exc:  # a listen address in use (named), or the network failing under it
        print(f"heliform relay: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print(f"relay ran {time.monotonic() - t0:.1f} s; {imp.describe()}")
    print(format_counters(counters), flush=True)
    if ns.stats_file is not None:
        ns.stats_file.write_text(json.dumps([asdict(c) for c in counters], indent=1))
    return 0
