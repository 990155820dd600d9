"""Throughput of the sweep batch kernel: simulated helicopter-seconds per wall second.

Run: ``PYTHONPATH=. python benchmarks/bench_sweep.py`` (the first call compiles the kernels; the table is
taken after a warm-up). Every sample is the nominal, calm case so that none stops early.
"""

from __future__ import annotations

import time

import numba
import numpy as np

from heliform_core import sweep
from heliform_core.batchsim import simulate_copies


def measure(scenario: str, copies: int, substeps: int, threads: int) -> tuple[float, float]:
    numba.set_num_threads(threads)
    cfg = sweep.SweepConfig(scenario=scenario, samples=copies, substeps=substeps)
    base = sweep.base_scenario(cfg)
    n = len(base.vehicles)
    t0 = time.perf_counter()
    res = simulate_copies(
        base, np.ones(copies), np.zeros(copies), np.zeros((copies, n, 3)), np.zeros(copies, int)
    )
    wall = time.perf_counter() - t0
    assert np.all(res.status == 0)
    return copies * n * cfg.duration, wall


def main() -> None:
    measure("l-alpha", 2, 2, numba.config.NUMBA_NUM_THREADS)  # compile / load the cache
    print(
        f"{'scenario':<9}{'threads':>8}{'substeps':>9}{'batch':>7}{'heli-s':>10}{'wall s':>9}{'heli-s/s':>10}"
    )
    for scenario in ("l-alpha", "cube"):
        for threads in (1, numba.config.NUMBA_NUM_THREADS):
            for substeps in (1, 2):
                for copies in (16, 128):
                    hs, wall = measure(scenario, copies, substeps, threads)
                    row = f"{scenario:<9}{threads:>8}{substeps:>9}{copies:>7}"
                    print(f"{row}{hs:>10.0f}{wall:>9.2f}{hs / wall:>10.0f}")


if __name__ == "__main__":
    main()
