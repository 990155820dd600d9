"""MAVLink routing between the vehicle's links (pure), after the MAVLink routing rules PX4 follows.

A message is *for us* if it has no target, targets system 0, or targets our system with component 0
or ours. It is *forwarded* (unchanged bytes) to the other links when it is broadcast (no target or
target system 0), or to the link(s) where its target system/component was last seen; never back to
the link it came from, and never when it claims to come from ourselves (a loop or a spoof).
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2


@dataclass(frozen=True)
class Route:
    """Where a received message goes: handled locally and/or forwarded to ``forward`` link indices."""

    local: bool
    forward: tuple[int, ...]


class Router:
    """Remembers on which link each (system, component) was seen; decides local handling and forwarding."""

    def __init__(self, sysid: int, compid: int, n_links: int) -> None:
        self.sysid = sysid
        self.compid = compid
        self.n_links = n_links
        self._seen: dict[tuple[int, int], int] = {}

    def route(self, msg: mavlink2.MAVLink_message, link: int) -> Route:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.sysid, self.compid):
            return Route(False, ())
        self._seen[src] = link
        others = tuple(i for i in range(self.n_links) if i != link)
        ts = getattr(msg, "target_system", None)
        if ts is None or "target_system" not in msg.fieldnames:
            return Route(True, others)
        tc = getattr(msg, "target_component", 0) if "target_component" in msg.fieldnames else 0
        if ts == 0:
            return Route(True, others)
        if ts == self.sysid and tc in (0, self.compid):
            if tc == 0:
                # Other components of our own system (e.g. the onboard agent) may want it too.
                fwd = {lk for (s, _c), lk in self._seen.items() if s == self.sysid and lk != link}
                return Route(True, tuple(sorted(fwd)))
            return Route(True, ())
        if tc == 0:
            fwd = {lk for (s, _c), lk in self._seen.items() if s == ts and lk != link}
        else:
            lk = self._seen.get((ts, tc))
            fwd = {lk} if lk is not None and lk != link else set()
        return Route(False, tuple(sorted(fwd)))
