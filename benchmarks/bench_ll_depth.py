"""How deep a chain of l-l followers flies with late neighbour records (SITL loop model); prints a table.

.venv/bin/python benchmarks/bench_ll_depth.py [--delays-ms 0 10 20 40] [--jobs 2]

Each row flies one :func:`mission.columns.ladder` or :func:`mission.columns.strip` (every follower from
the third on stands on the two before it: l-l on l-l, as deep as the chain is long) in
:func:`heliform.loopsim.run` with every Zenoh hop of a record delayed by D ± D/4 (jitter; the onboard
links not delayed, as on a companion computer). The flight: 1 m/s, widening by 40 % over 8 s at 3 s, a
5 m/s side wind peaking at 15 s, 30 s in all. Columns: the largest static error gain of the mesh
(:func:`heliform_core.mesh.error_gains`: how far a follower's slot moves per metre one helicopter above it
is off), the peak |length error| over the flight of the deepest follower and of any follower (from 1 s
on), and which helicopters crashed. README, "Deep l-l chains".
"""

from __future__ import annotations

import argparse
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from heliform import loopsim  # noqa: E402
from heliform_core.impair import Impairment  # noqa: E402
from mission.columns import ladder, strip  # noqa: E402
from mission.load import loads  # noqa: E402
from mission.scenario import mission_error_gains  # noqa: E402

#: (label, helicopters): "ladder W x 5 m" is :func:`ladder` with columns W m apart in rows 5 m apart.
CHAINS = [
    ("ladder 5 x 5 m", 4),
    ("ladder 5 x 5 m", 6),
    ("ladder 5 x 5 m", 8),
    ("ladder 5 x 5 m", 10),
    ("ladder 3 x 5 m", 8),
    ("ladder 3 x 5 m", 10),
    ("strip 5 m", 6),
    ("strip 5 m", 8),
    ("strip 5 m", 10),
]


def _text(label: str, n: int) -> str:
    if label.startswith("strip"):
        return strip(n)
    width = float(label.split()[1])
    return ladder(n, width_m=width, row_m=5.0)


def fly(label: str, n: int, delay_s: float) -> tuple[str, int, float, float, str, float, float, list[int]]:
    mission = loads(_text(label, n))
    where, (gain, _src) = max(mission_error_gains(mission).items(), key=lambda kv: kv[1][0])
    imp = Impairment(delay_s=delay_s, jitter_s=delay_s / 4.0)
    cfg = loopsim.LoopConfig(impairments=loopsim.LinkImpairments.every(imp, ("zenoh",)))
    result = loopsim.run(mission, cfg)
    peaks: dict[int, float] = {}
    for s, h in result.helicopters.items():
        if h.scheme == "leader":
            continue
        lengths = [i + 1 for i, name in enumerate(h.final_error) if name.startswith("l")]
        rows = [r for r in result.series.get(s) or [] if r[0] >= 1.0]
        vals = [abs(r[i]) if math.isfinite(r[i]) else math.inf for r in rows for i in lengths]
        peaks[s] = max(vals, default=math.nan)
    crashed = [s for s, h in result.helicopters.items() if h.crashed]
    return label, n, delay_s, gain, where, peaks[max(peaks)], max(peaks.values()), crashed


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--delays-ms", type=float, nargs="+", default=[0.0, 10.0, 20.0, 40.0])
    p.add_argument("--jobs", type=int, default=2, help="flights at once (processes)")
    args = p.parse_args(argv)
    runs = [(label, n, d / 1000.0) for label, n in CHAINS for d in args.delays_ms]
    print(
        f"{'chain':<16}{'helis':>6}{'levels':>7}  {'max gain (heli)':<17}{'Zenoh delay':<13}"
        f"{'deepest peak':>12}{'any peak':>10}  crashed"
    )
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for label, n, d, gain, where, deepest, worst, crashed in pool.map(fly, *zip(*runs, strict=True)):
            delay = f"{d * 1e3:g} ± {d * 250:g} ms"
            print(
                f"{label:<16}{n:>6}{n - 1:>7}  {f'{gain:.2f} ({where})':<17}{delay:<13}"
                f"{deepest:>10.2f} m{worst:>8.2f} m  {crashed or '-'}"
            )


if __name__ == "__main__":
    main()
