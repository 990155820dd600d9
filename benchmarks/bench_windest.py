"""What the agent's wind estimate costs per ODOMETRY, in-process (warm caches: a floor, not a fleet's figure).

The agent does per ODOMETRY what this times: ``WindEstimator.gap_s`` and ``offer``, and, every 40 ms
(``windest.MIN_GAP_S``), the replay of the setpoints applied since the pair's first sample
(``agent.predict.replayed_between``) and the compiled update. Prints a table: microseconds per sample, and
the share of a core that is at 100 Hz.

    python benchmarks/bench_windest.py [--samples 20000]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import deque
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from agent.predict import SETPOINT_LATENCY_S, replayed_between  # noqa: E402
from heliform_core.params import NOMINAL  # noqa: E402
from heliform_core.trim import trim  # noqa: E402
from heliform_core.windest import WindEstimator  # noqa: E402


def per_sample_us(samples: int, every: bool) -> float:
    """Mean wall time per ODOMETRY [us] of the agent's estimate steps (``every``: a pair per sample, as
    with ``MIN_GAP_S`` = 0, for comparison)."""
    x, u = trim(NOMINAL, velocity_mps=(1.0, 0.0, 0.0))
    est = WindEstimator(NOMINAL.packed(), 0.5)
    sent: deque[tuple[float, np.ndarray]] = deque(maxlen=16)
    t0 = time.perf_counter()
    for k in range(samples):
        t = k * 0.01
        sent.append((t - 0.005, u))
        if every and est.previous is not None:
            est.previous = (est.previous[0], t - 0.04)  # make every sample a pair's end
        dt = est.gap_s(t)
        pred = None
        if dt is not None and est.previous is not None:
            pred = replayed_between(est.previous[0], dt, sent, t, SETPOINT_LATENCY_S, est.wind_mps)
        est.offer(x, t, pred)
    return (time.perf_counter() - t0) / samples * 1e6


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=20000)
    args = p.parse_args(argv)
    per_sample_us(200, False)  # compile / load the kernels
    rows = [("a pair every 40 ms (the agent's)", per_sample_us(args.samples, False))]
    rows.append(("a pair every sample", per_sample_us(args.samples, True)))
    print(f"{'wind estimate, per 100 Hz ODOMETRY':<40} | {'us':>7} | {'% of a core':>11}")
    for name, us in rows:
        print(f"{name:<40} | {us:7.1f} | {us * 100 / 1e4:11.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
