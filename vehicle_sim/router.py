"""MAVLink routing between the vehicle's links (pure), after the MAVLink routing rules PX4 follows.

A message is *for us* if it has no target, targets system 0, or targets our system with component 0
or ours. It is *forwarded* (unchanged bytes) to the other links when it is broadcast (no target or
target system 0), or to the link(s) where its target system/component was last seen; never back to
the link it came from, and never when it claims to come from ourselves (a loop or a spoof). On a link
with several peers (a UDP port hears anyone) a targeted message goes to the peer(s) its target was heard
from, as MAVLink's routing sends it to the channel its target is on: a second ground station on another
port of the GCS link gets the agent's replies to it, not the link's configured target.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink2


class Route(NamedTuple):
    """Where a received message goes: handled locally and/or forwarded to ``forward`` link indices."""

    local: bool
    forward: tuple[int, ...]
    peers: tuple[tuple[Hashable, ...] | None, ...] = ()
    """Per link of ``forward``, the peers its target was heard from there; None (or ``peers`` empty):
    the link's usual targets (a broadcast, or a target heard only through the setpoint fast path)."""


_LOCAL_ONLY = Route(True, ())
_NOWHERE = Route(False, ())


class Router:
    """Remembers on which link each (system, component) was seen; decides local handling and forwarding."""

    def __init__(self, sysid: int, compid: int, n_links: int) -> None:
        self.sysid = sysid
        self.compid = compid
        self.n_links = n_links
        self._seen: dict[tuple[int, int], int] = {}
        # (system, component) -> (link, peer) it was last heard from, where the caller told the peer.
        self._heard: dict[tuple[int, int], tuple[int, Hashable]] = {}
        self._others = [tuple(i for i in range(n_links) if i != link) for link in range(n_links)]

    def route(self, msg: mavlink2.MAVLink_message, link: int, peer: Hashable | None = None) -> Route:
        """Where ``msg``, received on ``link`` from ``peer`` (its address, if known), goes."""
        ts = getattr(msg, "target_system", None)
        tc = 0
        if ts is None or "target_system" not in msg.fieldnames:
            ts = None
        elif "target_component" in msg.fieldnames:
            tc = getattr(msg, "target_component", 0)
        return self.route_ids(msg.get_srcSystem(), msg.get_srcComponent(), ts, tc, link, peer)

    def route_ids(
        self,
        src_system: int,
        src_component: int,
        target_system: int | None,
        target_component: int,
        link: int,
        peer: Hashable | None = None,
    ) -> Route:
        """:meth:`route` from the header and target fields (``target_system`` None: the message has none)."""
        if src_system == self.sysid and src_component == self.compid:
            return _NOWHERE
        self._seen[(src_system, src_component)] = link
        if peer is not None:
            self._heard[(src_system, src_component)] = (link, peer)
        ts, tc = target_system, target_component
        if ts is None or ts == 0:
            return Route(True, self._others[link])
        if ts == self.sysid and tc in (0, self.compid):
            if tc == 0:
                # Other components of our own system (e.g. the onboard agent) may want it too.
                fwd = {lk for (s, _c), lk in self._seen.items() if s == self.sysid and lk != link}
                return self._targeted(True, fwd, ts, tc)
            return _LOCAL_ONLY
        if tc == 0:
            fwd = {lk for (s, _c), lk in self._seen.items() if s == ts and lk != link}
        else:
            lk = self._seen.get((ts, tc))
            fwd = {lk} if lk is not None and lk != link else set()
        return self._targeted(False, fwd, ts, tc)

    def _targeted(self, local: bool, links: set[int], ts: int, tc: int) -> Route:
        """The route of a message for system ``ts`` (component ``tc``, 0: any) to ``links``, with the
        peers on each link that its target was heard from."""
        fwd = tuple(sorted(links))
        if not fwd:
            return Route(local, fwd)
        heard = [(lk, p) for (s, c), (lk, p) in self._heard.items() if s == ts and (tc == 0 or c == tc)]
        peers = tuple(tuple(sorted({p for lk2, p in heard if lk2 == lk}, key=repr)) or None for lk in fwd)
        return Route(local, fwd, peers)
