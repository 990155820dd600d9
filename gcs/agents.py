"""The agents' side of the ground station: their Zenoh status (``heliform/<fleet>/*/status``).

Each onboard agent publishes a JSON status at ~2 Hz (:mod:`agent.runner`): ``sysid``, ``status``,
``vehicle_mode``, ``mission_id``, ``formation``, ``started``, and once it has a controller ``role``
(``leader`` / ``l-alpha`` / ``l-l``), ``leaders`` and ``error`` (output name -> error; names in the
paper's notation, see :func:`heliform_core.mesh.output_names`: ``l12`` [m], ``alpha12`` [rad],
``z12`` [m], ``psi2`` [rad], ``beta123`` [rad]; a leader's ``x1 y1 z1`` [m] / ``psi1`` [rad] are its
path-tracking errors).

:class:`AgentStatusTable` is pure (documents in, newest per sysid, formation check); :class:`AgentStatusFeed`
is the Zenoh edge: its callback only appends bytes to a deque the caller drains.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from heliform_core import jsondoc

log = logging.getLogger("heliform.gcs.agents")

ANGLE_PREFIXES = ("alpha", "beta", "psi")


def is_angle(name: str) -> bool:
    """Whether a formation-error output is an angle [rad] (else a length [m])."""
    return name.startswith(ANGLE_PREFIXES)


@dataclass(frozen=True)
class AgentStatus:
    """One agent's newest status document and when it arrived (monotonic seconds)."""

    sysid: int
    doc: dict[str, Any]
    received_s: float

    @property
    def role(self) -> str | None:
        return self.doc.get("role")

    @property
    def errors(self) -> dict[str, float] | None:
        e = self.doc.get("error")
        return {str(k): jsondoc.num(v) for k, v in e.items()} if isinstance(e, dict) else None


@dataclass
class AgentStatusTable:
    """Newest status per sysid, fed (key, payload, time) triples."""

    agents: dict[int, AgentStatus] = field(default_factory=dict)
    bad: int = 0

    def on_sample(self, key: str, payload: bytes, now_s: float) -> AgentStatus | None:
        try:
            sysid = int(key.split("/")[2])
            doc = json.loads(payload)
            if not isinstance(doc, dict):
                raise ValueError("not an object")
        except (IndexError, ValueError, UnicodeDecodeError):
            self.bad += 1
            return None
        st = self.agents[sysid] = AgentStatus(sysid, doc, now_s)
        return st

    def formation_problems(
        self,
        sysids: Iterable[int],
        tolerance_m: float,
        tolerance_rad: float,
        now_s: float,
        max_age_s: float = 2.0,
        formation: str | None = None,
    ) -> dict[int, str]:
        """Why each follower in ``sysids`` is not (yet) in formation; empty: all are, within tolerance.

        Leaders count as in formation (their errors are path tracking, not formation keeping).
        """
        out: dict[int, str] = {}
        for s in sysids:
            st = self.agents.get(s)
            if st is None:
                out[s] = "no agent status"
                continue
            if now_s - st.received_s > max_age_s:
                out[s] = f"agent status {now_s - st.received_s:.1f} s old"
                continue
            if formation is not None and st.doc.get("formation") != formation:
                out[s] = f"in formation {st.doc.get('formation')!r}, not {formation!r}"
                continue
            if not st.doc.get("started"):
                out[s] = f"not started ({st.doc.get('status')})"
                continue
            if st.role == "leader":
                continue
            errs = st.errors
            if not errs:
                out[s] = "no formation errors yet"
                continue
            bad = [
                f"{n}={v:+.3f}"
                for n, v in errs.items()
                if not math.isfinite(v) or abs(v) > (tolerance_rad if is_angle(n) else tolerance_m)
            ]
            if bad:
                out[s] = "errors " + ", ".join(bad)
        return out


def zenoh_peers(leaders: Mapping[int, Sequence[int]]) -> dict[int, list[int]]:
    """Whom each agent of a fleet links to in Zenoh peer mode, from the mission topology (sysid ->
    its leaders): its ancestors (their records, and the fallbacks when a leader is lost), its
    descendants (who hear its records) and the clock reference (the lowest-sysid helicopter without
    leaders, whose clock every agent asks). Peers do not relay for each other, so this is exactly the
    set an agent must reach directly; the relation is symmetric. Linking everyone to everyone costs
    each agent a link (keep-alives, declarations) per member: N - 1 instead of its mesh's size.

    Raises ``ValueError`` naming the helicopter whose leader is not in the fleet.
    """
    for s, ls in leaders.items():
        for lead in ls:
            if lead not in leaders:
                raise ValueError(f"helicopter {s}: leader {lead} is not in the fleet")
    roots = sorted(s for s, ls in leaders.items() if not ls)
    out: dict[int, set[int]] = {s: set() for s in leaders}
    for s in leaders:
        seen: set[int] = set()
        queue = list(leaders[s])
        while queue:
            a = queue.pop()
            if a not in seen and a != s:
                seen.add(a)
                queue += leaders[a]
        for a in seen:  # an ancestor-descendant pair links both ways
            out[s].add(a)
            out[a].add(s)
        if roots and roots[0] != s:
            out[s].add(roots[0])
            out[roots[0]].add(s)
    return {s: sorted(p) for s, p in out.items()}


class AgentStatusFeed:
    """A Zenoh session subscribed to ``heliform/<fleet>/*/status`` (peer or client, explicit endpoints)."""

    def __init__(self, fleet: str, connect: Sequence[str], mode: str = "peer") -> None:
        import zenoh

        from agent.zenoh_link import ZenohConfig

        listen = ("tcp/127.0.0.1:0",) if mode == "peer" else ()
        cfg = ZenohConfig(mode=mode, listen=listen, connect=tuple(connect))
        self.table = AgentStatusTable()
        self._inbox: deque[tuple[str, bytes, float]] = deque(maxlen=4096)
        self.session = zenoh.open(cfg.build())
        self._sub = self.session.declare_subscriber(f"heliform/{fleet}/*/status", self._on_sample)

    def _on_sample(self, sample: Any) -> None:  # Zenoh's thread: hand over and return
        self._inbox.append((str(sample.key_expr), bytes(sample.payload.to_bytes()), time.monotonic()))

    def drain(self) -> AgentStatusTable:
        while self._inbox:
            self.table.on_sample(*self._inbox.popleft())
        return self.table

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def zenoh_connects(peers: Mapping[int, Sequence[int]]) -> dict[int, list[int]]:
    """Whom each agent *connects to* among its :func:`zenoh_peers` (all of them listen): the peers with a
    lower sysid, so that every pair is linked by one connection. Two peers that both connect to each
    other open two transports at once, which Zenoh resolves by closing one (its duplicate-link
    handling), and an endpoint retried while its peer's session already exists costs a refused handshake
    every retry period (measured: a TIME-WAIT socket every few seconds per such pair, for the whole
    flight). A connector retries its endpoints until they are up (``agent.zenoh_link``), and a peer
    that restarts is connected to again by the other side, so the start order does not matter."""
    return {s: [p for p in ps if p < s] for s, ps in peers.items()}
