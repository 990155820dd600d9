"""Which followed leaders' full-rate streams went silent while their slow copies still arrive (pure).

A follower hears each followed leader twice: the full-rate record stream (a ring subscriber the loop reads
every tick) and its 10 Hz slow copies (the transport-latency probe), both from the same publisher over the
same Zenoh link. Silence on the first while the second flows is no lost leader — the leader, its process
and the link are alive — but a subscription of ours that receives nothing: seen once in a 9-helicopter
SITL fleet on a loaded host, where one follower never heard its leader's full-rate stream for a whole
flight and stayed on the ground (its probes kept arriving). :class:`StreamWatch` names such leaders so
that the loop declares the subscription again (``agent.zenoh_link.NeighbourLink.refresh``); a leader whose
slow copies stop too is left to the leader-loss logic. Times are the caller's (wall) clock [ns].
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping


class StreamWatch:
    """Feed it the followed leaders and their slow copies; :meth:`due` (given when each leader's last
    full-rate record arrived) answers the leaders whose full-rate subscription to declare again."""

    def __init__(self, silent_after_s: float = 1.5) -> None:
        self.silent_after_ns = round(silent_after_s * 1e9)
        """A full-rate stream silent this long while a slow copy arrived within it counts as broken [ns]
        (also the wait between two refreshes of one leader)."""
        self._since: dict[int, int] = {}
        """Per followed leader, when the follow began or the last refresh was made [ns]."""
        self._probed: dict[int, int] = {}
        self.refreshes = 0
        """Subscriptions named for a refresh so far."""

    def following(self, leaders: Iterable[int], now_ns: int) -> None:
        """The full-rate streams followed now; a new one is given ``silent_after_ns`` from ``now_ns``."""
        want = set(leaders)
        for lead in list(self._since):
            if lead not in want:
                del self._since[lead]
                self._probed.pop(lead, None)
        for lead in want:
            self._since.setdefault(lead, now_ns)

    def probed(self, lead: int, now_ns: int) -> None:
        """A slow copy of ``lead``'s records arrived."""
        self._probed[lead] = now_ns

    def due(self, now_ns: int, heard_ns: Mapping[int, int]) -> list[int]:
        """Leaders whose full stream has been silent for ``silent_after_ns`` while their slow copies came
        (``heard_ns``: per leader, when its last full-rate record arrived, e.g. the neighbour table's
        ``arrived_at_ns``); each is then given ``silent_after_ns`` again before it can be named anew."""
        quiet = self.silent_after_ns
        out = []
        for lead, since in self._since.items():
            quiet_since = max(since, heard_ns.get(lead, since))
            if now_ns - quiet_since >= quiet and now_ns - self._probed.get(lead, now_ns - quiet) < quiet:
                out.append(lead)
        for lead in out:
            self._since[lead] = now_ns
        self.refreshes += len(out)
        return sorted(out)
