"""Link impairment as pure logic: when (if at all) does a packet offered to a link leave it.

:class:`ImpairmentScheduler` is the whole model; the relay (:mod:`heliform.relay`) only reads sockets,
asks :meth:`ImpairmentScheduler.offer` for release times and sends at those times. Time is passed in
(seconds on any monotonic clock), randomness comes from a passed-in :class:`numpy.random.Generator`.

Per offered packet, in this order:

1. **loss** — dropped with probability ``loss`` (independent per packet).
2. **duplication** — with probability ``duplicate`` a second copy follows the first.
3. **bandwidth cap** — a token bucket of depth ``burst`` bytes filled at ``rate_bps`` / 8 bytes per
   second; a packet that finds too few tokens waits (serialisation delay). The waiting backlog is
   capped at ``queue_limit_s`` of transmission time: beyond it, packets are tail-dropped.
4. **delay + jitter** — a propagation delay drawn uniformly from
   ``[delay_s - jitter_s, delay_s + jitter_s]`` (clipped at 0), like netem's default ``delay D J``.
5. **ordering** — packets leave in the order offered (a packet never overtakes an earlier one, so a
   short draw waits for the one before it) except that with probability ``reorder`` a packet gets
   ``reorder_gap_s`` of extra delay and leaves out of order: later packets overtake it.

A byte stream (TCP) is scheduled per chunk with ``stream=True``: only the bandwidth cap and
delay/jitter apply, order is always preserved and nothing is ever dropped (the stream's own
retransmission would hide a loss anyway, and dropping bytes would corrupt the stream). Loss,
duplication and reordering therefore apply to UDP datagrams only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np


class ImpairmentError(ValueError):
    """An impairment parameter is out of range."""


@dataclass(frozen=True)
class Impairment:
    loss: float = 0.0
    """Probability that a datagram is dropped [0..1] (UDP only)."""
    delay_s: float = 0.0
    """Mean one-way delay added to every packet or chunk [s]."""
    jitter_s: float = 0.0
    """Half-width of the uniform delay spread around ``delay_s`` [s]."""
    duplicate: float = 0.0
    """Probability that a datagram is sent twice [0..1] (UDP only)."""
    reorder: float = 0.0
    """Probability that a datagram is held back by ``reorder_gap_s`` and overtaken [0..1] (UDP only)."""
    reorder_gap_s: float = 0.010
    """Extra delay of a reordered datagram [s]."""
    rate_bps: float | None = None
    """Bandwidth cap [bit/s]; None: unlimited."""
    burst: int = 16_384
    """Token-bucket depth [bytes]: what may pass at once at full rate after an idle spell."""
    queue_limit_s: float = 1.0
    """Longest backlog waiting for the bandwidth cap [s of transmission]; datagrams beyond it are dropped."""

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ImpairmentError(f"{name} must be in 0..1, got {v}")
        for name in ("delay_s", "jitter_s", "reorder_gap_s", "queue_limit_s"):
            v = getattr(self, name)
            if not (v >= 0.0 and math.isfinite(v)):
                raise ImpairmentError(f"{name} must be a finite number >= 0, got {v}")
        if self.rate_bps is not None and not self.rate_bps > 0.0:
            raise ImpairmentError(f"rate_bps must be > 0 or None, got {self.rate_bps}")
        if self.burst < 1:
            raise ImpairmentError(f"burst must be >= 1 byte, got {self.burst}")

    @property
    def is_null(self) -> bool:
        """True when the impairment changes nothing."""
        return (
            self.loss == 0.0
            and self.delay_s == 0.0
            and self.jitter_s == 0.0
            and self.duplicate == 0.0
            and self.reorder == 0.0
            and self.rate_bps is None
        )

    def on_wire(self, speed: float) -> Impairment:
        """The wall-time impairment a relay must apply so that a fleet running ``speed`` simulated
        seconds per wall second meets *this* impairment in simulated time: delays, jitter, reorder gap
        and backlog limit divided by ``speed``, the rate cap multiplied by it (the fleet sends ``speed``
        times the bytes per wall second); probabilities and the burst size are unchanged."""
        if not (speed > 0.0 and math.isfinite(speed)):
            raise ImpairmentError(f"speed must be a positive number, got {speed!r}")
        if speed == 1.0:
            return self
        return replace(
            self,
            delay_s=self.delay_s / speed,
            jitter_s=self.jitter_s / speed,
            reorder_gap_s=self.reorder_gap_s / speed,
            queue_limit_s=self.queue_limit_s / speed,
            rate_bps=None if self.rate_bps is None else self.rate_bps * speed,
        )

    def describe(self) -> str:
        parts = []
        if self.loss:
            parts.append(f"loss {100 * self.loss:g} %")
        if self.delay_s or self.jitter_s:
            parts.append(f"delay {1e3 * self.delay_s:g}±{1e3 * self.jitter_s:g} ms")
        if self.duplicate:
            parts.append(f"duplicate {100 * self.duplicate:g} %")
        if self.reorder:
            parts.append(f"reorder {100 * self.reorder:g} %")
        if self.rate_bps is not None:
            parts.append(f"rate {self.rate_bps / 1e3:g} kbit/s")
        return ", ".join(parts) or "none"


@dataclass
class SchedulerCounters:
    offered: int = 0
    """Packets (or chunks) offered."""
    released: int = 0
    """Release times handed out (duplicates count twice)."""
    lost: int = 0
    """Dropped by the loss draw."""
    queue_drops: int = 0
    """Dropped because the bandwidth backlog was full."""
    duplicated: int = 0
    reordered: int = 0
    bytes_offered: int = 0
    bytes_released: int = 0


class ImpairmentScheduler:
    """Release times for the packets of one direction of one link (see the module docstring)."""

    def __init__(self, imp: Impairment, rng: np.random.Generator, stream: bool = False) -> None:
        self.imp = imp
        self.rng = rng
        self.stream = stream
        self.counters = SchedulerCounters()
        self._tokens = float(imp.burst)
        self._tokens_at: float | None = None
        self._last_release = -math.inf

    def _serialise(self, now_s: float, nbytes: int) -> float | None:
        """When the bucket lets ``nbytes`` go (now or later); None: the backlog is full."""
        rate = self.imp.rate_bps
        if rate is None:
            return now_s
        bps = rate / 8.0
        if self._tokens_at is not None:
            self._tokens = min(float(self.imp.burst), self._tokens + (now_s - self._tokens_at) * bps)
        self._tokens_at = now_s
        after = self._tokens - nbytes
        wait = -after / bps if after < 0 else 0.0
        if wait > self.imp.queue_limit_s and not self.stream:
            return None
        self._tokens = after  # may go negative: the debt is the backlog in front of the next packet
        return now_s + wait

    def _delay(self) -> float:
        imp = self.imp
        if imp.jitter_s == 0.0:
            return imp.delay_s
        return max(0.0, imp.delay_s + float(self.rng.uniform(-imp.jitter_s, imp.jitter_s)))

    def offer(self, now_s: float, packet_len: int) -> list[float]:
        """Release times [s, on ``now_s``'s clock] for a packet of ``packet_len`` bytes: 0, 1 or 2 of them."""
        imp = self.imp
        c = self.counters
        c.offered += 1
        c.bytes_offered += packet_len
        copies = 1
        if not self.stream:
            if imp.loss and self.rng.random() < imp.loss:
                c.lost += 1
                return []
            if imp.duplicate and self.rng.random() < imp.duplicate:
                copies = 2
        out: list[float] = []
        for _ in range(copies):
            sent = self._serialise(now_s, packet_len)
            if sent is None:
                c.queue_drops += 1
                continue
            t = sent + self._delay()
            if not self.stream and imp.reorder and self.rng.random() < imp.reorder:
                c.reordered += 1
                out.append(t + imp.reorder_gap_s)  # held back; does not hold back the ones after it
                continue
            t = max(t, self._last_release)
            self._last_release = t
            out.append(t)
        if len(out) == 2:
            c.duplicated += 1
        c.released += len(out)
        c.bytes_released += packet_len * len(out)
        return out


def parse_impairment_spec(text: str) -> Impairment:
    """``LOSS,DELAY_MS,JITTER_MS`` (e.g. ``0.1,20,10``; trailing fields may be left out) as an Impairment."""
    fields = [f.strip() for f in text.split(",")]
    if not 1 <= len(fields) <= 3 or any(not f for f in fields):
        raise ImpairmentError(f"impairment {text!r}: expected LOSS[,DELAY_MS[,JITTER_MS]], e.g. 0.1,20,10")
    try:
        vals = [float(f) for f in fields] + [0.0] * (3 - len(fields))
    except ValueError as exc:
        raise ImpairmentError(f"impairment {text!r}: {exc}") from None
    return Impairment(loss=vals[0], delay_s=vals[1] / 1e3, jitter_s=vals[2] / 1e3)
