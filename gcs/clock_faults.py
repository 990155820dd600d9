"""Clock faults for a SITL fleet: ``heliform fleet up --clock-offset SYSID=MS ... --clock-sync on|off``.

Every agent of a fleet on one machine shares the host's clock; ``--clock-offset 2=50`` makes agent 2
read every time 50 ms late (``heliform agent --clock-offset-ms 50``), as if its host's clock were off,
and ``--clock-sync off`` turns clock agreement off in every agent to show what the offsets do unfiltered.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


class ClockFaultError(ValueError):
    """A malformed --clock-offset / --clock-sync value; the message names it."""


@dataclass(frozen=True)
class ClockFaults:
    offsets_ms: Mapping[int, float] = field(default_factory=dict)
    """Injected host-clock error per helicopter [ms]."""
    sync: bool = True

    def agent_args(self, sysid: int) -> list[str]:
        args = [] if self.sync else ["--clock-sync", "off"]
        off = self.offsets_ms.get(sysid, 0.0)
        return args + ([f"--clock-offset-ms={off}"] if off else [])

    def check(self, sysids: set[int]) -> None:
        unknown = sorted(set(self.offsets_ms) - sysids)
        if unknown:
            raise ClockFaultError(
                f"--clock-offset: no helicopter {unknown[0]} in the mission (sysids {sorted(sysids)})"
            )

    def doc(self) -> dict[str, Any]:
        return {
            "sync": self.sync,
            "injected_offset_ms": {str(s): v for s, v in sorted(self.offsets_ms.items())},
        }


def parse_clock_offset(spec: str) -> tuple[int, float]:
    """``"SYSID=MS"`` (e.g. ``"3=-50"``) as (sysid, ms)."""
    sysid_s, sep, ms_s = spec.partition("=")
    try:
        sysid, ms = int(sysid_s), float(ms_s)
    except ValueError:
        sysid, ms = -1, math.nan
    if not sep or not 1 <= sysid <= 254 or not math.isfinite(ms) or abs(ms) > 3.6e6:
        raise ClockFaultError(f"--clock-offset {spec!r}: expected SYSID=MS, sysid 1..254, |MS| <= 3600000")
    return sysid, ms


def add_arguments(up: argparse.ArgumentParser) -> None:
    up.add_argument(
        "--clock-offset",
        action="append",
        default=[],
        metavar="SYSID=MS",
        help="fault injection: helicopter SYSID's agent reads every clock MS ms off (repeatable), e.g. "
        "--clock-offset 2=50 --clock-offset=3=-50",
    )
    up.add_argument(
        "--clock-sync",
        choices=("on", "off"),
        default="on",
        help="the agents agree on the lead's clock over Zenoh (default on; off shows the offsets' effect)",
    )


def clock_faults_from_args(args: argparse.Namespace) -> ClockFaults:
    offsets: dict[int, float] = {}
    for spec in args.clock_offset:
        sysid, ms = parse_clock_offset(spec)
        if sysid in offsets:
            raise ClockFaultError(f"--clock-offset: helicopter {sysid} given twice")
        offsets[sysid] = ms
    return ClockFaults(offsets, args.clock_sync == "on")
