"""``heliform sweep``: Monte Carlo robustness envelope over wind, mass scale, initial offsets and delay.

The pure part is :mod:`heliform_core.sweep`; this module parses arguments, shows progress, prints the
per-bin table and the envelope, and writes the JSON document and the heat-map plot.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from heliform_core import jsondoc
from heliform_core import sweep as core
from heliform_core.batchsim import STATUS_NAMES
from heliform_core.cliargs import positive_hz, positive_s
from heliform_core.smc import GainBoundError

log = logging.getLogger("heliform.sweep")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="heliform sweep",
        description=(
            "Monte Carlo robustness envelope: copies of a paper scenario with random lateral wind speed, "
            "plant mass/inertia scale (controllers keep the nominal model), initial position offsets and "
            "neighbour-state delay, simulated as one parallel batch. A sample converges when every "
            "follower's formation error stays below --tol-m / --tol-rad over the last second."
        ),
    )
    p.add_argument(
        "--scenario", choices=core.SCENARIOS, default="l-alpha", help="base scenario (default l-alpha)"
    )
    p.add_argument("--samples", type=int, default=400, help="number of samples (default 400)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument(
        "--rate", type=positive_hz, default=100.0, help="control rate [Hz] (default 100; gains follow it)"
    )
    p.add_argument(
        "--duration", type=positive_s, default=None, help="seconds per sample (default 30, cube 35)"
    )
    p.add_argument("--wind-max", type=float, default=25.0, help="largest wind speed [m/s] (default 25)")
    p.add_argument(
        "--mass",
        type=float,
        nargs=2,
        default=(0.6, 1.8),
        metavar=("LO", "HI"),
        help="mass/inertia scale range (default 0.6 1.8)",
    )
    p.add_argument(
        "--delays-ms",
        type=float,
        nargs="+",
        default=(0.0, 20.0, 50.0, 100.0),
        help="neighbour-state delays [ms], one plot panel each (default 0 20 50 100)",
    )
    p.add_argument("--offset", type=float, default=0.5, help="initial CoM offsets up to +-OFFSET m per axis")
    p.add_argument("--wind-ramp", type=float, default=5.0, help="seconds for the wind to build up (0: step)")
    p.add_argument("--tol-m", type=float, default=0.05, help="length tolerance [m] (default 0.05)")
    p.add_argument("--tol-rad", type=float, default=0.02, help="angle tolerance [rad] (default 0.02)")
    p.add_argument("--substeps", type=int, default=2, help="RK4 steps per control period (default 2)")
    p.add_argument("--chunk", type=int, default=256, help="samples per kernel call (default 256)")
    p.add_argument("--json", type=Path, help="write samples, per-bin table and envelope as JSON")
    p.add_argument("--plot", type=Path, help="write the convergence heat map (PNG)")
    return p


def config_from_args(args: argparse.Namespace) -> core.SweepConfig:
    return core.SweepConfig(
        scenario=args.scenario,
        samples=args.samples,
        wind_mps=(0.0, args.wind_max),
        mass_scale=(args.mass[0], args.mass[1]),
        delays_s=tuple(d / 1000.0 for d in args.delays_ms),
        offset_m=args.offset,
        rate_hz=args.rate,
        substeps=args.substeps,
        duration_s=args.duration,
        tol_m=args.tol_m,
        tol_rad=args.tol_rad,
        wind_ramp_s=args.wind_ramp,
    )


def _f(v: float, fmt: str) -> str:
    return format(v, fmt) if math.isfinite(v) else "inf"


def bin_table(stats: list[core.BinStats]) -> str:
    lines = [
        f"{'delay':>6} {'wind m/s':>9} {'mass':>9} {'n':>4} {'conv':>6} {'stable':>7} "
        f"{'worst e[m]':>10} {'e[rad]':>8} {'lead e[m]':>9} {'min sep':>8} {'T max':>6}"
    ]
    for b in stats:
        lines.append(
            f"{b.delay_s * 1e3:>4.0f}ms {b.wind_lo_mps:>4.0f}-{b.wind_hi_mps:<4.0f} "
            f"{b.mass_lo:>4.2f}-{b.mass_hi:<4.2f} {b.n:>4d} {b.converged_frac * 100:>5.0f}% "
            f"{b.stable_frac * 100:>6.0f}% {_f(b.worst_err_m, '10.4f'):>10} {_f(b.worst_err_rad, '8.4f'):>8} "
            f"{_f(b.worst_lead_err_m, '9.3f'):>9} {_f(b.min_separation_m, '8.2f'):>8} {b.max_thrust_n:>6.1f}"
        )
    return "\n".join(lines)


def envelope_text(res: core.SweepResult) -> str:
    env = core.envelope(res, min_frac=1.0)
    masses = list(next(iter(env.values())).keys())
    lines = ["envelope: highest wind [m/s] up to which every sample converged, per mass-scale bin", ""]
    lines.append(f"{'delay':>7} " + " ".join(f"{m:>10}" for m in masses))
    for d, row in env.items():
        lines.append(f"{d * 1e3:>5.0f}ms " + " ".join(f"{row[m]:>10.1f}" for m in masses))
    return "\n".join(lines)


def plot(res: core.SweepResult, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    we, me = core.bin_edges(res.config)
    delays = sorted(set(float(d) for d in res.samples.delay_s))
    fig, axes = plt.subplots(1, len(delays), figsize=(4.2 * len(delays) + 1, 4.2), squeeze=False)
    im = None
    for ax, d in zip(axes[0], delays, strict=True):
        grid = core.convergence_grid(res, d)
        im = ax.pcolormesh(
            me, we, np.ma.masked_invalid(grid), vmin=0.0, vmax=1.0, cmap="RdYlGn", shading="flat"
        )
        sel = res.samples.delay_s == d
        ok = sel & res.converged
        bad = sel & ~res.converged
        ax.plot(res.samples.mass_scale[ok], res.samples.wind_mps[ok], ".", color="k", ms=2)
        ax.plot(res.samples.mass_scale[bad], res.samples.wind_mps[bad], "x", color="k", ms=3)
        ax.axhline(10.0, color="b", ls=":", lw=1)
        ax.axvline(1.2, color="b", ls=":", lw=1)
        ax.set_title(f"delay {d * 1e3:.0f} ms")
        ax.set_xlabel("mass/inertia scale")
        ax.set_ylabel("wind speed [m/s]")
    assert im is not None  # (at least one delay panel)
    fig.colorbar(im, ax=axes[0].tolist(), label="fraction converged")
    fig.suptitle(
        f"{res.config.scenario}: convergence (|e| < {res.config.tol_m * 100:g} cm / "
        f"{res.config.tol_rad:g} rad); "
        "dotted: paper's 10 m/s, +20 %"
    )
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def document(res: core.SweepResult, stats: list[core.BinStats], wall_s: float) -> dict:
    def fl(a: np.ndarray) -> list:
        return [float(v) if math.isfinite(float(v)) else None for v in a]

    return {
        "config": asdict(res.config),
        "helicopters": list(res.ids),
        "helicopter_seconds": res.helicopter_seconds,
        "wall_s": wall_s,
        "bins": [asdict(b) for b in stats],
        "envelope": {f"{d:g}": row for d, row in core.envelope(res).items()},
        "samples": {
            "wind_mps": fl(res.samples.wind_mps),
            "mass_scale": fl(res.samples.mass_scale),
            "delay_s": fl(res.samples.delay_s),
            "converged": [bool(v) for v in res.converged],
            "status": [STATUS_NAMES.get(int(v), str(int(v))) for v in res.status],
            "err_m": fl(res.err_len_m),
            "err_rad": fl(res.err_ang_rad),
            "min_separation_m": fl(res.min_separation_m),
        },
    }


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        cfg = config_from_args(args)
        base = core.base_scenario(cfg)
    except (GainBoundError, ValueError) as exc:
        print(f"heliform sweep: {exc}", file=sys.stderr)
        return 2
    rng = np.random.default_rng(args.seed)
    samples = core.draw_samples(cfg, len(base.vehicles), rng)
    t0 = time.perf_counter()

    def progress(done: int, total: int) -> None:
        el = time.perf_counter() - t0
        log.info("  %d/%d samples  %.1f s", done, total, el)

    log.info(
        "sweep %s: %d samples x %d helicopters x %g s (first run compiles the kernel)",
        cfg.scenario,
        cfg.samples,
        len(base.vehicles),
        cfg.duration,
    )
    res = core.run_samples(cfg, base, samples, chunk=args.chunk, progress=progress)
    wall = time.perf_counter() - t0
    stats = core.bins(res)
    print(bin_table(stats))
    print()
    print(envelope_text(res))
    print()
    print(
        f"{len(samples)} samples, {res.converged.mean() * 100:.1f}% converged, "
        f"{res.stable.mean() * 100:.1f}% "
        f"stable; {res.helicopter_seconds:.0f} helicopter-s in {wall:.1f} s "
        f"({res.helicopter_seconds / wall:.0f} heli-s/s)"
    )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(jsondoc.dumps(document(res, stats, wall), indent=1))
        log.info("wrote %s", args.json)
    if args.plot:
        log.info("wrote %s", plot(res, args.plot))
    return 0
