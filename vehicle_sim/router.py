"""MAVLink routing between the vehicle's links (pure), after the MAVLink routing rules PX4 follows.

A message is *for us* if it has no target, targets system 0, or targets our system with component 0
or ours. It is *forwarded* (unchanged bytes) to the other links when it is broadcast (no target or
target system 0), or to the link(s) where its target system/component was last seen; never back to
the link it came from, and never when it claims to come from ourselves (a loop or a spoof).
"""

from __future__ import annotations

from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink2


class Route(NamedTuple):
    """Where a received message goes: handled locally and/or forwarded to ``forward`` link indices."""

    local: bool
    forward: tuple[int, ...]


_LOCAL_ONLY = Route(True, ())
_NOWHERE = Route(False, ())


class Router:
    """Remembers on which link each (system, component) was seen; decides local handling and forwarding."""

    def __init__(self, sysid: int, compid: int, n_links: int) -> None:
        self.sysid = sysid
        self.compid = compid
        self.n_links = n_links
        self._seen: dict[tuple[int, int], int] = {}
        self._others = [tuple(i for i in range(n_links) if i != link) for link in range(n_links)]

    def route(self, msg: mavlink2.MAVLink_message, link: int) -> Route:
        ts = getattr(msg, "target_system", None)
        tc = 0
        if ts is None or "target_system" not in msg.fieldnames:
            ts = None
        elif "target_component" in msg.fieldnames:
            tc = getattr(msg, "target_component", 0)
        return self.route_ids(msg.get_srcSystem(), msg.get_srcComponent(), ts, tc, link)

    def route_ids(
        self, src_system: int, src_component: int, target_system: int | None, target_component: int, link: int
    ) -> Route:
        """:meth:`route` from the header and target fields (``target_system`` None: the message has none)."""
        if src_system == self.sysid and src_component == self.compid:
            return _NOWHERE
        self._seen[(src_system, src_component)] = link
        ts, tc = target_system, target_component
        if ts is None or ts == 0:
            return Route(True, self._others[link])
        if ts == self.sysid and tc in (0, self.compid):
            if tc == 0:
                # Other components of our own system (e.g. the onboard agent) may want it too.
                fwd = {lk for (s, _c), lk in self._seen.items() if s == self.sysid and lk != link}
                return Route(True, tuple(sorted(fwd)))
            return _LOCAL_ONLY
        if tc == 0:
            fwd = {lk for (s, _c), lk in self._seen.items() if s == ts and lk != link}
        else:
            lk = self._seen.get((ts, tc))
            fwd = {lk} if lk is not None and lk != link else set()
        return Route(False, tuple(sorted(fwd)))
