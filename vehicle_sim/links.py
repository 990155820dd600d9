"""UDP links named by pymavlink-style URLs (the only module here that touches sockets).

* ``udpin:HOST:PORT`` binds HOST:PORT (port 0: OS-assigned, see :attr:`UdpLink.url`) and sends to the
  peers it heard from within the last :data:`PEER_TIMEOUT_S` seconds (streams) or to the peer that asked
  (replies).
* ``udpout:HOST:PORT`` sends to HOST:PORT from an ephemeral port and receives replies on it.

``udp:`` is accepted as ``udpin:`` and ``udpin://HOST:PORT`` style (MAVSDK's) as well. Every datagram is
parsed on its own (MAVLink frames never span UDP datagrams), with one parser per peer, so a truncated
or corrupt frame cannot swallow the next sender's good one.

On Linux every datagram carries the kernel's receive time (``SO_TIMESTAMPNS``, in
:attr:`UdpLink.rx_realtime_ns` after :meth:`UdpLink.recv_one`), so the runner can apply a setpoint at
the simulated instant it arrived however late the loop reads it.

The hot paths skip pymavlink (:mod:`heliform_core.mavfast`, byte-identical): on a link without a
signing key an unsigned SET_ACTUATOR_CONTROL_TARGET datagram is decoded by hand, and the state streams
arrive here as :class:`~heliform_core.mavfast.Payload` (or ODOMETRY's compiled framer) and are framed
(and signed, with a key) by hand. (The runner's fast path reads the onboard socket itself, decodes in
:func:`vehicle_sim.kernels.offboard_wake` and records here what :meth:`UdpLink.accept` would; a
datagram it does not take is passed to :meth:`UdpLink.accept`.)
"""

from __future__ import annotations

import errno
import logging
import math
import select
import socket
import struct
import sys
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from heliform_core import signing
from heliform_core.mavfast import ActuatorTarget, FrameError, decode_actuator_target
from heliform_core.mavframes import parse_datagram

log = logging.getLogger(__name__)

PEER_TIMEOUT_S = 10.0
MAX_PEERS = 16
MAX_DATAGRAMS_PER_POLL = 512
RECV_BUFFER_BYTES = 65536

Address = tuple[str, int]

#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS); the socket module does not name it.
SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")
TIMESPEC_SIZE = _TIMESPEC.size
unpack_timespec = _TIMESPEC.unpack_from
"""(seconds, nanoseconds) of an SO_TIMESTAMPNS control message's data."""
_SOL_SOCKET = socket.SOL_SOCKET
ANCILLARY_BYTES = 64
"""Room for the control messages of one ``recvmsg`` (the receive time)."""


class Framed(Protocol):
    """A message that frames itself (hand-made MAVLink 2, byte-identical to pymavlink's)."""

    def frame(self, seq: int, sysid: int, compid: int, signing: Any = None) -> bytes: ...


class LinkUrlError(ValueError):
    """A link URL that cannot be parsed."""


@dataclass(frozen=True)
class LinkUrl:
    """A parsed link URL: ``mode`` is ``"udpin"`` or ``"udpout"``."""

    mode: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_url(text: str) -> LinkUrl:
    """Parse ``udpin:HOST:PORT`` / ``udpout:HOST:PORT`` (also ``udp:``, ``udpin://HOST:PORT``)."""
    s = text.strip()
    scheme, sep, rest = s.partition(":")
    if not sep:
        raise LinkUrlError(f"link URL {text!r}: expected udpin:HOST:PORT or udpout:HOST:PORT")
    rest = rest.removeprefix("//")
    scheme = scheme.lower()
    if scheme == "udp":
        scheme = "udpin"
    if scheme not in ("udpin", "udpout"):
        raise LinkUrlError(f"link URL {text!r}: unsupported scheme {scheme!r} (udpin, udpout)")
    host, sep, port_s = rest.rpartition(":")
    if not sep or not host:
        raise LinkUrlError(f"link URL {text!r}: expected HOST:PORT after {scheme}:")
    try:
        port = int(port_s)
    except ValueError as exc:
        raise LinkUrlError(f"link URL {text!r}: port {port_s!r} is not a number") from exc
    if not (0 <= port <= 65535) or (scheme == "udpout" and port == 0):
        raise LinkUrlError(f"link URL {text!r}: bad port {port}")
    return LinkUrl(scheme, host, port)


class UdpLink:
    """One UDP link of the vehicle: non-blocking socket, packer, parsers per peer."""

    def __init__(
        self, url: LinkUrl | str, sysid: int, compid: int, signing_key: bytes | None = None, link_id: int = 0
    ) -> None:
        self.requested = parse_url(url) if isinstance(url, str) else url
        self.mode = self.requested.mode
        self.signing_key = signing_key
        self.link_id = link_id
        self.packer = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if signing_key is not None:
            signing.apply(self.packer, signing_key, link_id)
        self.sysid, self.compid = sysid, compid
        infos = socket.getaddrinfo(
            self.requested.host, self.requested.port, socket.AF_INET, socket.SOCK_DGRAM
        )
        host, port = infos[0][4][:2]  # (AF_INET: an IPv4 address and port)
        self._target: Address = (str(host), int(port))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setblocking(False)
            if self.mode == "udpin":
                self.sock.bind(self._target)
            else:
                local = "127.0.0.1" if self._target[0].startswith("127.") else ""
                self.sock.bind((local, 0))
        except OSError:
            self.sock.close()
            raise
        self.stamped = False
        """Whether datagrams carry the kernel's receive time (Linux)."""
        if sys.platform.startswith("linux"):
            try:
                self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                self.stamped = True
            except OSError:
                pass
        self.rx_realtime_ns = 0
        """Kernel receive time [ns; CLOCK_REALTIME] of the last datagram of :meth:`recv_one` (0: unknown)."""
        self._parsers: OrderedDict[Address, mavlink2.MAVLink] = OrderedDict()
        self._peers: dict[Address, float] = {}
        self._targets: list[Address] = [self._target] if self.mode == "udpout" else []
        self._oldest_peer_s = math.inf
        # Setpoints are decoded by hand only where pymavlink has no signatures to check.
        self._fast_rx = signing_key is None
        self.bad_frames = 0
        self.send_errors = 0
        self.datagrams_in = 0

    @property
    def url(self) -> str:
        """The link's URL with the actual port (udpin with port 0 gets the OS-assigned one)."""
        if self.mode == "udpin":
            host, port = self.sock.getsockname()[:2]
            return f"udpin:{host}:{port}"
        return f"udpout:{self._target[0]}:{self._target[1]}"

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()

    @property
    def signature_rejects(self) -> int:
        """Frames refused for a bad, replayed or missing signature (with a signing key)."""
        return sum(signing.rejected(m) for m in self._parsers.values())

    def _parser(self, addr: Address) -> mavlink2.MAVLink:
        mav = self._parsers.get(addr)
        if mav is None:
            mav = mavlink2.MAVLink(None, srcSystem=self.sysid, srcComponent=self.compid)
            mav.robust_parsing = True
            if self.signing_key is not None:
                signing.apply(mav, self.signing_key, self.link_id)
            self._parsers[addr] = mav
            if len(self._parsers) > MAX_PEERS:
                self._parsers.popitem(last=False)
        else:
            self._parsers.move_to_end(addr)
        return mav

    def receive(self, now_s: float) -> list[tuple[Address, mavlink2.MAVLink_message | ActuatorTarget]]:
        """Read every waiting datagram (bounded); returns (sender, message) pairs."""
        if not select.select((self.sock,), (), (), 0.0)[0]:
            return []  # cheaper than a BlockingIOError on an empty socket
        return self.drain(now_s)

    def drain(self, now_s: float) -> list[tuple[Address, mavlink2.MAVLink_message | ActuatorTarget]]:
        """:meth:`receive` for a socket known to be readable (the caller polled it)."""
        out: list[tuple[Address, mavlink2.MAVLink_message | ActuatorTarget]] = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            got = self.recv_one(now_s)
            if got is None:
                break
            out += got
        return out

    def recv_one(
        self, now_s: float
    ) -> list[tuple[Address, mavlink2.MAVLink_message | ActuatorTarget]] | None:
        """The (sender, message) pairs of one datagram; None if none was waiting.

        A caller that polls before each call never pays for the exception of an empty socket.
        """
        try:
            if self.stamped:
                data, ancillary, _flags, addr = self.sock.recvmsg(RECV_BUFFER_BYTES, ANCILLARY_BYTES)
                self.rx_realtime_ns = 0
                if ancillary:  # the only control message asked for: SO_TIMESTAMPNS
                    level, kind, raw = ancillary[0]
                    if level == _SOL_SOCKET and kind == SO_TIMESTAMPNS and len(raw) >= TIMESPEC_SIZE:
                        sec, nsec = unpack_timespec(raw)
                        self.rx_realtime_ns = sec * 1_000_000_000 + nsec
            else:
                data, addr = self.sock.recvfrom(RECV_BUFFER_BYTES)
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as exc:  # e.g. ECONNREFUSED reported for an earlier send
            if exc.errno not in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH):
                log.debug("recvfrom: %s", exc)
            return []
        # (an AF_INET socket's addresses are (host, port) already)
        return self.accept(data, addr, now_s)

    def accept(
        self, data: bytes, addr: Address, now_s: float
    ) -> list[tuple[Address, mavlink2.MAVLink_message | ActuatorTarget]]:
        """The (sender, message) pairs of datagram ``data`` from ``addr`` that the caller read itself."""
        self.datagrams_in += 1
        if self._fast_rx:
            try:
                sp = decode_actuator_target(data)
            except FrameError:
                self.bad_frames += 1
                return []
            if sp is not None:
                peers = self._peers
                if addr in peers:  # a known peer heard again (the usual setpoint; udpin only)
                    peers[addr] = now_s
                else:
                    self._note_peer(addr, now_s)
                return [(addr, sp)]
        msgs, bad = parse_datagram(self._parser(addr), data)
        self.bad_frames += bad
        if not msgs:
            return []
        self._note_peer(addr, now_s)
        return [(addr, m) for m in msgs]

    def _note_peer(self, addr: Address, now_s: float) -> None:
        if self.mode != "udpin":
            return
        peers = self._peers
        known = addr in peers
        peers[addr] = now_s
        if known:
            return
        if len(peers) > MAX_PEERS:
            oldest = min(peers, key=peers.__getitem__)
            del peers[oldest]
        self._peers_changed()

    def _peers_changed(self) -> None:
        self._targets = list(self._peers)
        self._oldest_peer_s = min(self._peers.values(), default=math.inf)

    def stream_targets(self, now_s: float) -> list[Address]:
        """Where streams go: the fixed target (udpout) or the recently heard peers (udpin).

        The list is shared; do not change it.
        """
        if now_s - self._oldest_peer_s > PEER_TIMEOUT_S and len(self._peers) > 1:
            # Some peer may be stale (the oldest time is a lower bound: peers heard again moved on).
            newest = max(self._peers.values())
            stale = [a for a, t in self._peers.items() if now_s - t > PEER_TIMEOUT_S and t != newest]
            for a in stale:
                del self._peers[a]
            self._peers_changed()
        return self._targets

    def pack(self, msg: mavlink2.MAVLink_message | Framed) -> bytes:
        """The frame of ``msg`` with this link's sysid, compid, sequence number and signing.

        ``msg`` is a pymavlink message or anything hand-framed with a ``frame(seq, sysid, compid,
        signing)`` method (:class:`~heliform_core.mavfast.Payload`, the vehicle's ODOMETRY).
        Each frame takes the link's next sequence number (pymavlink's ``pack`` does not advance it,
        only its ``send`` does), so that a receiver can count lost frames.
        """
        p = self.packer
        if isinstance(msg, mavlink2.MAVLink_message):
            data = bytes(msg.pack(p))
        else:
            signer = p.signing if p.signing.sign_outgoing else None
            data = msg.frame(p.seq, self.sysid, self.compid, signer)
        p.seq = (p.seq + 1) & 0xFF
        return data

    def send_bytes(self, data: bytes | memoryview, addrs: list[Address]) -> None:
        for a in addrs:
            try:
                self.sock.sendto(data, a)
            except OSError as exc:
                self.send_errors += 1
                if self.send_errors in (1, 10, 100, 1000) or self.send_errors % 10000 == 0:
                    log.debug("sendto %s failed (%d so far): %s", a, self.send_errors, exc)
