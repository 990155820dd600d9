"""How deep an l-α column flies a formation change and a path corner, in the SITL loop model; prints a table.

.venv/bin/python benchmarks/bench_chain.py

Each row flies one :func:`mission.columns.column` in :func:`heliform.loopsim.run` (the agents' control code,
100 Hz ticks, the vehicles' delays; in-process, simulated time) and gives each follower's peak formation
error over the flight, which helicopters crashed, and whether ``mission.advice`` warns. The rows are the
cases behind the advice's ``transition pace`` and ``corner pace`` limits (README, "Advice"), in the body
frame and in the heading frame (``control.lalpha_frame``).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from heliform import loopsim  # noqa: E402
from mission.advice import advise  # noqa: E402
from mission.columns import column  # noqa: E402
from mission.load import loads  # noqa: E402

#: (helicopters, transition_s, corner blend_s or None), in the body frame (the default). The corner
#: columns' swing (at 40 s, after the flown 30 s) is slow enough for the advice to pass it: a warning there
#: is the corner's (rule corner pace).
CASES = [
    (9, 6.0, None),
    (9, 7.4, None),
    (7, 4.0, None),
    (7, 6.0, None),
    (3, 2.6, None),
    (3, 3.0, None),
    (3, 4.0, None),
    (4, 30.0, 2.0),
    (5, 30.0, 2.0),
    (4, 30.0, 4.0),
    (7, 30.0, 4.0),
    (7, 30.0, 3.0),
    (9, 30.0, 4.0),
    (13, 30.0, 4.0),
    (9, 30.0, 8.0),
]
#: The same kind of flights with ``control.lalpha_frame: heading`` (behind HEADING_PACE_MAX_MPS2).
HEADING_CASES = [
    (9, 6.0, None),
    (9, 4.0, None),
    (9, 3.0, None),
    (7, 3.5, None),
    (5, 2.5, None),
    (5, 2.0, None),
    (13, 5.0, None),
    (16, 6.0, None),
    (5, 30.0, 2.0),
    (9, 30.0, 0.5),
    (13, 30.0, 1.0),
    (9, 30.0, 0.25),
    (5, 30.0, 0.2),
    (17, 30.0, 0.5),
]


def main() -> None:
    print(
        f"{'frame':<8} {'depth':>5} {'manoeuvre':<24} {'advice':<7} "
        f"{'peak error per follower [m or rad]':<58} "
        "crashed"
    )
    cases = [("body", *c) for c in CASES] + [("heading", *c) for c in HEADING_CASES]
    for frame, n, transition_s, blend in cases:
        mission = loads(column(n, transition_s, corner_blend_s=blend, lalpha_frame=frame))
        result = loopsim.run(mission)
        peaks = []
        for s in range(2, n + 1):
            rows = result.series.get(s) or []
            peak = max(
                (abs(x) if math.isfinite(x) else math.inf for r in rows for x in r[1:]), default=math.nan
            )
            peaks.append(f"{peak:.2g}")
        what = f"swing over {transition_s:g} s" if blend is None else f"90° corner, blend {blend:g} s"
        warned = "warns" if advise(mission) else "-"
        crashed = [s for s, h in result.helicopters.items() if h.crashed]
        print(f"{frame:<8} {n - 1:>5} {what:<24} {warned:<7} {' '.join(peaks):<58} {crashed or '-'}")


if __name__ == "__main__":
    main()
