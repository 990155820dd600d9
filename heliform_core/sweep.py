"""Monte Carlo robustness envelope: wind speed x mass scale x initial offsets x neighbour-state delay.

Pure logic (no files, no clock): draw samples from a ``numpy.random.Generator``, run them as batches of
copies of a base scenario (:func:`heliform_core.batchsim.simulate_copies`), judge convergence and bin
the outcomes. The CLI (:mod:`heliform.sweep`) adds progress, printing, JSON and the plot.

A sample *converges* when its copy ran to the end without failing (no singular geometry, no non-finite
state, attitude within :data:`heliform_core.batchsim.MAX_TILT_RAD`) and every follower's formation error
stayed below the tolerance (lengths ``tol_m``, angles ``tol_rad``) over the final ``window_s`` seconds.
It is *stable* when it ran to the end without failing, whatever its final error (a boundary-layer
sliding-mode controller holds a steady error proportional to the model error it rejects).

Wind in a sweep is a lateral wind along -y (the paper's direction) on the helicopters the paper exposes
(l-alpha: the follower; cube: all eight, so the leader has to reject it too); it ramps from calm to the
sampled speed over ``wind_ramp_s`` (a step of 15 m/s at t = 0 flips the helicopters within half a
second, which says nothing about steady robustness).
The leaders' own tracking error is reported separately (``err_lead_m``); it does not decide convergence.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from . import paper
from .batchsim import BatchResult, simulate_copies
from .scenario import Scenario, WindProfile
from .smc import ANGLE_MASK, preset_for_rate

SCENARIOS = ("l-alpha", "cube")


@dataclass(frozen=True)
class SweepConfig:
    """What to sweep and how to judge it (SI units)."""

    scenario: str = "l-alpha"
    samples: int = 400
    wind_mps: tuple[float, float] = (0.0, 25.0)
    mass_scale: tuple[float, float] = (0.6, 1.8)
    delays_s: tuple[float, ...] = (0.0, 0.02, 0.05, 0.1)
    offset_m: float = 0.5
    """Initial CoM offsets are uniform in [-offset_m, offset_m] per axis and helicopter."""
    rate_hz: float = 100.0
    substeps: int = 2
    """RK4 steps per control period (2 at 100 Hz: 5 ms steps; results agree with 16 to < 1e-5 m)."""
    duration_s: float | None = None
    """Simulated time per sample (None: 30 s for l-alpha, 35 s for the cube)."""
    tol_m: float = 0.05
    tol_rad: float = 0.02
    window_s: float = 1.0
    wind_ramp_s: float = 5.0
    """The wind rises linearly from calm to the sampled speed over this time (0: a step at t = 0)."""
    wind_bin_mps: float = 5.0
    mass_bin: float = 0.2

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario must be one of {SCENARIOS}, got {self.scenario!r}")
        if self.samples < 1:
            raise ValueError(f"samples must be >= 1, got {self.samples}")
        if not self.delays_s or any(d < 0 for d in self.delays_s):
            raise ValueError(f"delays_s must be non-empty and >= 0, got {self.delays_s}")
        if not (self.wind_mps[0] >= 0 and self.wind_mps[1] >= self.wind_mps[0]):
            raise ValueError(f"wind_mps must be 0 <= lo <= hi, got {self.wind_mps}")
        if not (0 < self.mass_scale[0] <= self.mass_scale[1]):
            raise ValueError(f"mass_scale must be 0 < lo <= hi, got {self.mass_scale}")

    @property
    def duration(self) -> float:
        if self.duration_s is not None:
            return self.duration_s
        return 30.0 if self.scenario == "l-alpha" else 35.0


@dataclass(frozen=True)
class Samples:
    """The sampled conditions, one row per sample."""

    wind_mps: np.ndarray
    mass_scale: np.ndarray
    delay_s: np.ndarray
    offset_m: np.ndarray
    """(N, n_helicopters, 3) initial CoM offsets [m; {0}]."""

    def __len__(self) -> int:
        return int(self.wind_mps.shape[0])

    def take(self, idx: np.ndarray | slice) -> Samples:
        return Samples(self.wind_mps[idx], self.mass_scale[idx], self.delay_s[idx], self.offset_m[idx])


def base_scenario(cfg: SweepConfig) -> Scenario:
    """The scenario every sample copies: rate-appropriate gains, unit lateral wind on every helicopter."""
    gains = {s: preset_for_rate(cfg.rate_hz, s) for s in ("l-alpha", "l-l", "leader")}
    maker = paper.l_alpha if cfg.scenario == "l-alpha" else paper.cube
    sc = maker(rate_hz=cfg.rate_hz, gains=gains, duration_s=cfg.duration)
    # Keep the paper's exposure: l-alpha's leader is sheltered (wind on the follower only, Sec. 5.1; with
    # the same wind on both, the relative outputs see no disturbance at all), the cube's are all exposed.
    vehicles = tuple(replace(v, wind_gain=1.0 if v.wind_gain else 0.0, mass_scale=1.0) for v in sc.vehicles)
    if cfg.wind_ramp_s > 0.0:
        wind = WindProfile(((0.0, 0.0, 0.0, 0.0), (cfg.wind_ramp_s, 0.0, -1.0, 0.0)))
    else:
        wind = WindProfile.constant((0.0, -1.0, 0.0))
    return replace(sc, vehicles=vehicles, wind=wind, substeps=cfg.substeps)


def draw_samples(cfg: SweepConfig, n_helicopters: int, rng: np.random.Generator) -> Samples:
    """Uniform wind and mass scale, uniform offsets, delay drawn from ``cfg.delays_s`` in equal shares."""
    n = cfg.samples
    delays = np.resize(np.asarray(cfg.delays_s, dtype=float), n)
    rng.shuffle(delays)
    return Samples(
        wind_mps=rng.uniform(cfg.wind_mps[0], cfg.wind_mps[1], n),
        mass_scale=rng.uniform(cfg.mass_scale[0], cfg.mass_scale[1], n),
        delay_s=delays,
        offset_m=rng.uniform(-cfg.offset_m, cfg.offset_m, (n, n_helicopters, 3)),
    )


@dataclass(frozen=True)
class SweepResult:
    config: SweepConfig
    samples: Samples
    ids: tuple[str, ...]
    schemes: tuple[str, ...]
    err_len_m: np.ndarray
    """Worst follower length error over the final window, per sample (N,) [m] (inf: failed)."""
    err_ang_rad: np.ndarray
    """Worst follower angle error over the final window, per sample (N,) [rad] (inf: failed)."""
    err_lead_m: np.ndarray
    """Worst leader tracking error (position) over the final window (N,) [m]."""
    min_separation_m: np.ndarray
    max_thrust_n: np.ndarray
    status: np.ndarray
    converged: np.ndarray
    stable: np.ndarray

    fail_time_s: np.ndarray
    """When a failed sample was frozen (nan if it ran to the end) (N,) [s]."""

    @property
    def helicopter_seconds(self) -> float:
        """Helicopter-seconds actually simulated (failed samples stop at their failure)."""
        t = np.where(np.isnan(self.fail_time_s), self.config.duration, self.fail_time_s)
        return float(t.sum() * len(self.ids))


def judge(cfg: SweepConfig, schemes: Sequence[str], res: BatchResult) -> dict[str, np.ndarray]:
    """Per-sample worst errors and the converged/stable verdicts of a batch."""
    follower = np.array([s != "leader" for s in schemes])
    ang = np.stack([ANGLE_MASK[s] for s in schemes]).astype(bool)  # (n, 4)
    ew = res.err_window[:, follower, :]
    ang_f = ang[follower]
    err_len = np.where(~ang_f[None], ew, 0.0).max(axis=(1, 2))
    err_ang = np.where(ang_f[None], ew, 0.0).max(axis=(1, 2))
    lead = ~follower
    err_lead = res.err_window[:, lead, :3].max(axis=(1, 2)) if lead.any() else np.zeros(len(ew))
    stable = res.status == 0
    converged = stable & (err_len <= cfg.tol_m) & (err_ang <= cfg.tol_rad)
    return {
        "err_len_m": err_len,
        "err_ang_rad": err_ang,
        "err_lead_m": err_lead,
        "min_separation_m": res.min_separation_m,
        "max_thrust_n": res.max_thrust_n.max(axis=1),
        "status": res.status,
        "converged": converged,
        "stable": stable,
        "fail_time_s": res.fail_time_s,
    }


def run_sweep(
    cfg: SweepConfig,
    rng: np.random.Generator,
    chunk: int = 256,
    progress: Callable[[int, int], None] | None = None,
) -> SweepResult:
    """Draw ``cfg.samples`` samples and simulate them in batches of ``chunk`` copies."""
    base = base_scenario(cfg)
    samples = draw_samples(cfg, len(base.vehicles), rng)
    return run_samples(cfg, base, samples, chunk=chunk, progress=progress)


def run_samples(
    cfg: SweepConfig,
    base: Scenario,
    samples: Samples,
    chunk: int = 256,
    progress: Callable[[int, int], None] | None = None,
) -> SweepResult:
    """Simulate given samples (copies of ``base``) and judge them."""
    schemes = tuple(base.formation.slot(v.helicopter).scheme for v in base.vehicles)
    parts: list[dict[str, np.ndarray]] = []
    n = len(samples)
    for start in range(0, n, chunk):
        sl = slice(start, min(n, start + chunk))
        s = samples.take(sl)
        res = simulate_copies(
            base,
            mass_scale=s.mass_scale,
            wind_scale=s.wind_mps,
            pos_offset_m=s.offset_m,
            delay_ticks=np.round(s.delay_s * cfg.rate_hz).astype(np.int64),
            window_s=cfg.window_s,
        )
        parts.append(judge(cfg, schemes, res))
        if progress is not None:
            progress(sl.stop, n)
    cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return SweepResult(
        config=cfg,
        samples=samples,
        ids=tuple(v.helicopter for v in base.vehicles),
        schemes=schemes,
        **cat,
    )


@dataclass(frozen=True)
class BinStats:
    """Outcome of the samples in one (delay, wind, mass) cell."""

    delay_s: float
    wind_lo_mps: float
    wind_hi_mps: float
    mass_lo: float
    mass_hi: float
    n: int
    converged_frac: float
    stable_frac: float
    worst_err_m: float
    worst_err_rad: float
    worst_lead_err_m: float
    min_separation_m: float
    max_thrust_n: float


def _edges(lo: float, hi: float, step: float) -> np.ndarray:
    k = max(1, int(math.ceil((hi - lo) / step - 1e-9)))
    return lo + step * np.arange(k + 1)


def bin_edges(cfg: SweepConfig) -> tuple[np.ndarray, np.ndarray]:
    return (
        _edges(cfg.wind_mps[0], cfg.wind_mps[1], cfg.wind_bin_mps),
        _edges(cfg.mass_scale[0], cfg.mass_scale[1], cfg.mass_bin),
    )


def bins(res: SweepResult) -> list[BinStats]:
    """Per (delay, wind bin, mass bin) statistics; empty cells are left out."""
    cfg = res.config
    we, me = bin_edges(cfg)
    s = res.samples
    wi = np.clip(np.searchsorted(we, s.wind_mps, side="right") - 1, 0, len(we) - 2)
    mi = np.clip(np.searchsorted(me, s.mass_scale, side="right") - 1, 0, len(me) - 2)
    out = []
    for d in sorted(set(float(v) for v in s.delay_s)):
        for a in range(len(we) - 1):
            for c in range(len(me) - 1):
                sel = (s.delay_s == d) & (wi == a) & (mi == c)
                if not sel.any():
                    continue
                out.append(
                    BinStats(
                        delay_s=d,
                        wind_lo_mps=float(we[a]),
                        wind_hi_mps=float(we[a + 1]),
                        mass_lo=float(me[c]),
                        mass_hi=float(me[c + 1]),
                        n=int(sel.sum()),
                        converged_frac=float(res.converged[sel].mean()),
                        stable_frac=float(res.stable[sel].mean()),
                        worst_err_m=float(res.err_len_m[sel].max()),
                        worst_err_rad=float(res.err_ang_rad[sel].max()),
                        worst_lead_err_m=float(res.err_lead_m[sel].max()),
                        min_separation_m=float(res.min_separation_m[sel].min()),
                        max_thrust_n=float(res.max_thrust_n[sel].max()),
                    )
                )
    return out


def convergence_grid(res: SweepResult, delay_s: float) -> np.ndarray:
    """(n_wind_bins, n_mass_bins) fraction converged for one delay (nan where no sample fell)."""
    we, me = bin_edges(res.config)
    grid = np.full((len(we) - 1, len(me) - 1), np.nan)
    for b in bins(res):
        if b.delay_s == delay_s:
            a = int(np.argmin(np.abs(we[:-1] - b.wind_lo_mps)))
            c = int(np.argmin(np.abs(me[:-1] - b.mass_lo)))
            grid[a, c] = b.converged_frac
    return grid


def envelope(res: SweepResult, min_frac: float = 1.0) -> dict[float, dict[str, float]]:
    """Per delay and mass bin: the highest wind [m/s] up to which every bin converged in ``min_frac``.

    Keys of the inner dict are mass-bin labels ``"lo-hi"``; a value of 0 means even the calmest bin fails.
    """
    we, me = bin_edges(res.config)
    out: dict[float, dict[str, float]] = {}
    for d in sorted(set(float(v) for v in res.samples.delay_s)):
        grid = convergence_grid(res, d)
        row: dict[str, float] = {}
        for c in range(len(me) - 1):
            reach = float(we[0])
            for a in range(len(we) - 1):
                frac = grid[a, c]
                if np.isnan(frac):
                    continue  # no sample fell in this cell: no evidence either way
                if frac < min_frac:
                    break
                reach = float(we[a + 1])
            row[f"{me[c]:.2f}-{me[c + 1]:.2f}"] = reach
        out[d] = row
    return out
