"""What an overloaded host's starved agents do to a formation, in the SITL loop model; prints a table.

.venv/bin/python benchmarks/bench_starvation.py [--seeds 3] [--mission examples/line-4.yaml]
                                                [--bridge-ms 30,60,150]

On a saturated machine an agent loses its core for tens of milliseconds at a time: its ticks in such a
gap are missed, and meanwhile its vehicle applies the last setpoint it received (``vehicle_sim``, as
PX4: held until the setpoint timeout, 0.5 s). Each row flies the mission in :func:`heliform.loopsim.run`
with :class:`heliform.loopsim.Starvation` (at each tick, with chance ``chance``, a gap of ``gap``) on every
agent or on the last one, two ways on the vehicle side: ``hold`` (what ``vehicle_sim`` does) and
``br N`` (a study: a setpoint N ms old is replaced by the built-in controller holding the velocity of
that moment until the next setpoint arrives; :attr:`heliform.loopsim.LoopConfig.bridge_after_s`). Per
row, over the seeds: flights that converged, helicopters crashed, the followers' largest length error
over the flight (the formation change's transient included; 10 Hz samples), at the end and over the last
second, failsafes, bridged setpoints and the share of a starved agent's ticks lost.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from heliform import loopsim  # noqa: E402
from mission.load import load_file  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
#: (who, chance per tick, gap [s]); who: "all" or "tail" (the mission's highest sysid).
CASES = [
    ("none", 0.0, 0.0),
    ("all", 0.01, 0.05),
    ("all", 0.01, 0.1),
    ("all", 0.05, 0.1),
    ("all", 0.1, 0.1),
    ("all", 0.01, 0.2),
    ("tail", 0.1, 0.1),
    ("tail", 0.02, 0.3),
]
#: The bridge variants' thresholds [ms] (``--bridge-ms``): from three control periods at 100 Hz up.
BRIDGE_AFTER_MS = (30, 60, 150)


#: Output names of angles (rad); the rest are lengths (m).
ANGLES = ("alpha", "psi", "beta")


def _size(v: float) -> float:
    """|v|, a non-finite error counted as infinite."""
    return abs(v) if math.isfinite(v) else math.inf


def _lost_pct(chance: float, gap_s: float, period_s: float) -> float:
    """Expected share of a starved agent's ticks lost [%]: each gap costs ``gap/period - 1`` ticks."""
    lost = chance * max(0.0, gap_s / period_s - 1.0)
    return 100.0 * lost / (1.0 + lost)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--mission", type=Path, default=ROOT / "examples" / "line-4.yaml")
    ap.add_argument(
        "--bridge-ms",
        default=",".join(map(str, BRIDGE_AFTER_MS)),
        help="the bridge variants' setpoint ages [ms], comma-separated (default %(default)s)",
    )
    args = ap.parse_args()
    mission = load_file(args.mission)
    tail = max(f.sysid for f in mission.fleet)
    period_s = 1.0 / mission.control.rate_hz
    print(f"mission {args.mission.name}, {len(mission.fleet)} helicopters, {args.seeds} seeds per row")
    print(
        f"{'starved':<8} {'chance':>6} {'gap ms':>6} {'lost %':>6} {'vehicle':<7} {'converged':>9} "
        f"{'crashed':>7} {'peak m':>8} {'final m':>8} {'last-s m':>8} {'failsafes':>9} {'bridges':>7}"
    )
    for who, chance, gap_s in CASES:
        starve = (
            None if who == "none" else loopsim.Starvation(chance, gap_s, None if who == "all" else (tail,))
        )
        variants = [("hold", math.inf)] + [(f"br {ms}", float(ms) * 1e-3) for ms in args.bridge_ms.split(",")]
        for variant, bridge in variants:
            ok = crashed = failsafes = bridges = 0
            final = last_s = peak = 0.0
            for seed in range(1, args.seeds + 1):
                r = loopsim.run(
                    mission, loopsim.LoopConfig(seed=seed, starvation=starve, bridge_after_s=bridge)
                )
                ok += r.converged
                final = max(final, r.worst()[0])  # the followers' largest final length error
                for h in r.helicopters.values():
                    crashed += h.crashed
                    failsafes += h.failsafes
                    bridges += h.bridges
                    if h.scheme == "leader":
                        continue
                    lengths = [i for i, n in enumerate(h.final_error) if not n.startswith(ANGLES)]
                    rows = r.series.get(h.sysid, [])  # (t, outputs in final_error's order)
                    peak = max([peak, *(_size(row[1 + i]) for row in rows for i in lengths)])
                    last = (v for n, v in h.max_error_last_s.items() if not n.startswith(ANGLES))
                    last_s = max([last_s, *(_size(v) for v in last)])
            print(
                f"{who:<8} {chance:>6.2f} {gap_s * 1e3:>6.0f} {_lost_pct(chance, gap_s, period_s):>6.1f} "
                f"{variant:<7} {ok:>5}/{args.seeds:<3} {crashed:>7} {peak:>8.3g} {final:>8.3g} "
                f"{last_s:>8.3g} {failsafes:>9} {bridges:>7}"
            )


if __name__ == "__main__":
    main()
