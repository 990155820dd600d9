"""Core speed: one control-law evaluation (l-alpha, l-l, tracker) and whole paper scenarios.

Prints a table. Run: ``.venv/bin/python benchmarks/bench_core.py`` (numba compile time is excluded:
every kernel is called once before timing).
"""

from __future__ import annotations

import time

import numpy as np

from heliform_core import io, model, paper, smc
from heliform_core.params import NOMINAL
from heliform_core.scenario import run
from heliform_core.trim import trim


def per_call_us(fn, n: int = 20000) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def main() -> None:
    P = NOMINAL.packed()
    z = np.zeros(3)
    xl, ul = trim(NOMINAL, (1.0, 0.0, 0.0))
    xf = xl.copy()
    xf[1] += 10.0
    rec = model.kinematics(xl, ul, P, z)
    rec2 = rec.copy()
    rec2[1] -= 5.0
    x3 = xl.copy()
    x3[0] -= 5.0
    x3[1] -= 2.5
    ref = np.zeros((3, 4))
    ref[0] = (10.0, np.pi / 2, 0.0, 0.0)
    g = smc.PAPER_LALPHA.packed()
    am = smc.ANGLE_MASK["l-alpha"]

    def lalpha() -> None:
        y, yd, f, b = io.lalpha_io(xf, rec, P, z)
        smc.smc_law(y, yd, f, b, ref, g, am)

    def ll() -> None:
        y, yd, f, b = io.ll_io(x3, rec, rec2, P, z)
        smc.smc_law(y, yd, f, b, ref, g, am)

    def tracker() -> None:
        y, yd, f, b = io.tracker_io(xl, P, z)
        smc.smc_law(y, yd, f, b, ref, g, am)

    rows = [
        ("l-alpha law evaluation (io + Eq. 74)", per_call_us(lalpha), "us", "<= 15"),
        ("l-l law evaluation (io + Eq. 74)", per_call_us(ll), "us", ""),
        ("tracker law evaluation (io + Eq. 74)", per_call_us(tracker), "us", ""),
        ("RK4 step, one helicopter", per_call_us(lambda: model.rk4_step(xl, ul, 1e-3, P, z)), "us", ""),
    ]
    for label, build, target in (
        ("sim l-alpha 30 s @ 1 kHz (2 helis)", lambda: paper.l_alpha(wind=True), "<= 1"),
        ("sim l-l 30 s @ 1 kHz (3 helis)", lambda: paper.l_l(wind=True), ""),
        ("sim cube 35 s @ 1 kHz (8 helis)", lambda: paper.cube(wind=True), "<= 3"),
    ):
        run(paper.l_alpha(duration_s=0.01))
        t0 = time.perf_counter()
        run(build())
        rows.append((label, time.perf_counter() - t0, "s wall", target))
    w = max(len(r[0]) for r in rows)
    print(f"{'benchmark':<{w}}  {'measured':>10}  {'unit':<7} target")
    for label, val, unit, target in rows:
        print(f"{label:<{w}}  {val:>10.3f}  {unit:<7} {target}")


if __name__ == "__main__":
    main()
