"""Which agents refusing a fleet start are stuck, so that the ground station restarts them (pure).

The start is offered to the agents in rounds (:meth:`gcs.fleet.FleetClient.offer`); an agent refuses it
until it holds the mission and its fleet clock is synced, and on a lossy link its answer may not come
back at all. Restarting an agent costs it its mission download and clock sync, so the rule asks for
evidence that waiting will not help:

* an unanswered round (no COMMAND_ACK: :attr:`gcs.fleet.Refusal.lost`) is no evidence either way: it
  neither starts nor resets the clock (at 20 % loss per hop about one round in eight goes unanswered; a
  frozen agent is the process watch's);
* "no mission loaded" (``REFUSED_NO_MISSION``) is progress under way: the agent retries its download
  itself, and a fresh process would only start it over;
* any other answered refusal starts the clock, and a *different* answer restarts it (no mission, then
  clock not synced, is progress);
* an agent is stuck when it has given the same answer for ``window_s`` while at least one other agent
  has accepted: when nobody is ready the cause is shared (the clock reference is not up yet), and a
  restart of everyone would only begin everyone's bring-up again.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from heliform_core import fleet_commands as fc

from .fleet import Refusal


@dataclass
class StuckAgents:
    """Fed each offer round's refusals; says which agents to restart (each at most once)."""

    window_s: float
    """How long [s] one answered refusal must last, with another agent ready, to call an agent stuck."""
    accepted: set[int] = field(default_factory=set)
    restarted: set[int] = field(default_factory=set)
    _since: dict[int, tuple[str, float]] = field(default_factory=dict)

    def observe(
        self, asked: Iterable[int], refusals: dict[int, Refusal], now_s: float
    ) -> list[tuple[int, float, Refusal]]:
        """One round: ``asked`` were offered the start, ``refusals`` (sysid -> why) did not accept it, at
        monotonic ``now_s``. Returns the agents to restart now, by sysid: (sysid, seconds it has given
        that answer, the answer)."""
        for s in asked:
            if s not in refusals:
                self.accepted.add(s)
                self._since.pop(s, None)
        out = []
        for s, why in sorted(refusals.items()):
            if why.lost:
                continue
            if why.reason == fc.REFUSED_NO_MISSION:  # (the agent's own retries make progress)
                self._since.pop(s, None)
                continue
            seen = self._since.get(s)
            if seen is None or seen[0] != why:
                self._since[s] = (why, now_s)
                continue
            if s not in self.restarted and now_s - seen[1] >= self.window_s and self.accepted - {s}:
                self.restarted.add(s)
                self._since.pop(s, None)
                out.append((s, now_s - seen[1], why))
        return out
