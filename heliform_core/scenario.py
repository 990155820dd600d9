"""Scenarios for the in-process simulator: vehicles, formations, changes, path, wind; and their results."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from . import fleetsim
from .io import LALPHA_FRAMES
from .mesh import Formation, output_names, topological_order, validate
from .params import DEFAULT_LIMITS, NOMINAL, ActuatorLimits, HelicopterParams
from .smc import ANGLE_MASK, PAPER_PRESET, Gains


@dataclass(frozen=True)
class WindProfile:
    """Piecewise-linear wind velocity [m/s; {0}] through knots ``(t_s, vx, vy, vz)``; held outside."""

    knots: tuple[tuple[float, float, float, float], ...] = ((0.0, 0.0, 0.0, 0.0),)

    @staticmethod
    def constant(v: Sequence[float]) -> WindProfile:
        return WindProfile(((0.0, float(v[0]), float(v[1]), float(v[2])),))

    def sample(self, t: np.ndarray) -> np.ndarray:
        k = np.asarray(self.knots, dtype=float)
        return np.stack([np.interp(t, k[:, 0], k[:, j]) for j in (1, 2, 3)], axis=-1)


@dataclass(frozen=True)
class StraightPath:
    """Virtual leader: control point moving from ``start_m`` at ``velocity_mps`` with constant yaw."""

    start_m: tuple[float, float, float]
    velocity_mps: tuple[float, float, float] = (1.0, 0.0, 0.0)
    yaw_rad: float = 0.0

    def sample(self, t: np.ndarray) -> np.ndarray:
        """(n, 3, 4) [value; rate; acceleration] of [x, y, z, psi] at times t."""
        out = np.zeros((t.shape[0], 3, 4))
        for j in range(3):
            out[:, 0, j] = self.start_m[j] + self.velocity_mps[j] * t
            out[:, 1, j] = self.velocity_mps[j]
        out[:, 0, 3] = self.yaw_rad
        return out


@dataclass(frozen=True)
class Vehicle:
    helicopter: str
    x0: tuple[float, ...]
    """Initial state (12,), see :mod:`heliform_core`."""
    u0: tuple[float, float, float, float]
    """Input before t = 0 (seeds the neighbour-state accelerations)."""
    mass_scale: float = 1.0
    """Plant mass/inertia scale; the controller always uses the nominal model."""
    wind_gain: float = 1.0
    """Multiplier of the scenario wind for this vehicle (0: sheltered)."""


@dataclass(frozen=True)
class FormationChange:
    t_s: float
    formation: Formation
    duration_s: float = 0.0
    """Length of the smooth (quintic) transition of the desired outputs; 0 steps them."""


@dataclass(frozen=True)
class Scenario:
    name: str
    vehicles: tuple[Vehicle, ...]
    formation: Formation
    path: StraightPath
    duration_s: float
    rate_hz: float = 1000.0
    substeps: int = 1
    changes: tuple[FormationChange, ...] = ()
    wind: WindProfile = field(default_factory=WindProfile)
    gains: dict[str, Gains] = field(default_factory=lambda: dict(PAPER_PRESET))
    params: HelicopterParams = NOMINAL
    limits: ActuatorLimits = DEFAULT_LIMITS
    delay_ticks: int = 0
    log_hz: float = 100.0
    lalpha_frame: str = "body"
    """Frame of the l-alpha outputs, one of :data:`heliform_core.io.LALPHA_FRAMES` (``body``: the paper's)."""

    def __post_init__(self) -> None:
        if self.lalpha_frame not in LALPHA_FRAMES:
            raise ValueError(f"lalpha_frame {self.lalpha_frame!r} is not one of {', '.join(LALPHA_FRAMES)}")


@dataclass
class SimResult:
    scenario: Scenario
    ids: list[str]
    schemes: list[str]
    names: list[tuple[str, str, str, str]]
    t: np.ndarray
    X: np.ndarray
    U: np.ndarray
    Y: np.ndarray
    E: np.ndarray
    sat_time_s: np.ndarray
    max_thrust_after_1s: np.ndarray
    min_separation_m: float

    def index(self, helicopter: str) -> int:
        return self.ids.index(helicopter)

    def roll_deg(self, helicopter: str) -> np.ndarray:
        return np.degrees(self.X[:, self.index(helicopter), 6])

    def last_window(self, seconds: float = 10.0) -> np.ndarray:
        return self.t >= self.t[-1] - seconds - 1e-9


def _pairs(n: int) -> np.ndarray:
    return np.array([(a, b) for a in range(n) for b in range(a + 1, n)], dtype=np.int64).reshape(-1, 2)


def run(sc: Scenario) -> SimResult:
    """Simulate a scenario (validating its formations and gains first)."""
    ids = [v.helicopter for v in sc.vehicles]
    validate(sc.formation, ids)
    for ch in sc.changes:
        validate(ch.formation, ids)
        for s in ch.formation.slots:
            s0 = sc.formation.slot(s.helicopter)
            if (s0.scheme, s0.leaders) != (s.scheme, s.leaders):
                raise ValueError(
                    f"formation change to {ch.formation.name!r} changes helicopter {s.helicopter}'s "
                    "scheme or leaders; the in-process simulator supports parameter changes only"
                )
    for scheme, g in sc.gains.items():
        g.check_rate(sc.rate_hz, tuple(f"{scheme}[{i}]" for i in range(4)))
    n = len(ids)
    idx = {h: i for i, h in enumerate(ids)}
    slots = [sc.formation.slot(h) for h in ids]
    schemes = [s.scheme for s in slots]
    order = np.array([idx[h] for h in topological_order(sc.formation)], dtype=np.int64)
    leaders = np.full((n, 2), -1, dtype=np.int64)
    for i, s in enumerate(slots):
        for j, lead in enumerate(s.leaders):
            leaders[i, j] = idx[lead]
    scheme_code = np.array([fleetsim.SCHEME_CODES[s] for s in schemes], dtype=np.int64)
    gains = np.stack([sc.gains[s].packed() for s in schemes])
    amask = np.stack([ANGLE_MASK[s] for s in schemes])

    m_tr = 1 + len(sc.changes)
    tr_t0 = np.full((n, m_tr), np.inf)
    tr_dur = np.zeros((n, m_tr))
    tr_from = np.zeros((n, m_tr, 4))
    tr_to = np.zeros((n, m_tr, 4))
    lead_offset = np.zeros((n, 4))
    for i, s in enumerate(slots):
        tr_t0[i, 0] = -np.inf
        tr_from[i, 0] = tr_to[i, 0] = s.params
        if s.scheme == "leader":
            lead_offset[i] = s.params
        prev = np.array(s.params, dtype=float)
        for m, ch in enumerate(sorted(sc.changes, key=lambda c: c.t_s), start=1):
            new = np.array(ch.formation.slot(s.helicopter).params, dtype=float)
            tr_t0[i, m], tr_dur[i, m] = ch.t_s, ch.duration_s
            tr_from[i, m], tr_to[i, m] = prev, new
            prev = new

    dt = 1.0 / sc.rate_hz
    n_ticks = int(round(sc.duration_s * sc.rate_hz))
    t_ticks = np.arange(n_ticks) * dt
    vl = sc.path.sample(t_ticks)
    wind = sc.wind.sample(t_ticks)
    log_every = max(1, int(round(sc.rate_hz / sc.log_hz)))
    X0 = np.array([v.x0 for v in sc.vehicles], dtype=float)
    U0 = np.array([v.u0 for v in sc.vehicles], dtype=float)
    Ptrue = np.stack([sc.params.scaled(v.mass_scale).packed() for v in sc.vehicles])
    wind_gain = np.array([v.wind_gain for v in sc.vehicles], dtype=float)
    X_log, U_log, Y_log, E_log, sat, maxT, min_sep = fleetsim.simulate_kernel(
        X0,
        U0,
        Ptrue,
        sc.params.packed(),
        scheme_code,
        leaders,
        order,
        gains,
        amask,
        vl,
        lead_offset,
        tr_t0,
        tr_dur,
        tr_from,
        tr_to,
        wind,
        wind_gain,
        sc.limits.lower(),
        sc.limits.upper(),
        dt,
        sc.substeps,
        log_every,
        sc.delay_ticks,
        _pairs(n),
        LALPHA_FRAMES.index(sc.lalpha_frame),
    )
    t = np.arange(X_log.shape[0]) * dt * log_every
    return SimResult(
        scenario=sc,
        ids=ids,
        schemes=schemes,
        names=[output_names(s) for s in slots],
        t=t,
        X=X_log,
        U=U_log,
        Y=Y_log,
        E=E_log,
        sat_time_s=sat * dt,
        max_thrust_after_1s=maxT,
        min_separation_m=float(min_sep.min()) if min_sep.size else math.inf,
    )


def settling_time(t: np.ndarray, e: np.ndarray, tol: float) -> float:
    """Time after which |e| stays within tol (0 if always, inf if never)."""
    out = np.nonzero(np.abs(e) > tol)[0]
    if out.size == 0:
        return 0.0
    if out[-1] == e.shape[0] - 1:
        return math.inf
    return float(t[out[-1] + 1])


def summary(res: SimResult, series_hz: float = 10.0) -> dict:
    """The ``heliform sim --json`` document (layout documented in the README)."""
    sc = res.scenario
    win = res.last_window(10.0)
    vehicles: dict[str, dict] = {}
    step = max(1, int(round(sc.log_hz / series_hz)))
    series: dict[str, object] = {"t": [round(float(v), 6) for v in res.t[::step]]}
    for i, hid in enumerate(res.ids):
        roll = np.degrees(res.X[:, i, 6])
        entry: dict[str, object] = {
            "scheme": res.schemes[i],
            "final_error": {}
            if res.schemes[i] == "leader"
            else {name: float(res.E[-1, i, k]) for k, name in enumerate(res.names[i])},
            "steady_roll_deg": float(roll[win].mean()),
            "roll_pp_last10s_deg": float(roll[win].max() - roll[win].min()),
            "max_thrust_N": float(res.U[:, i, 0].max()),
            "max_thrust_after_1s_N": float(res.max_thrust_after_1s[i]),
            "saturation_time_s": float(res.sat_time_s[i]),
            "max_abs_roll_deg": float(np.abs(roll).max()),
            "max_abs_pitch_deg": float(np.degrees(np.abs(res.X[:, i, 7])).max()),
        }
        if res.schemes[i] == "leader":
            entry["tracking_error"] = {name: float(res.E[-1, i, k]) for k, name in enumerate(res.names[i])}
        vehicles[hid] = entry
        s = {name: [float(v) for v in res.Y[::step, i, k]] for k, name in enumerate(res.names[i])}
        s["roll_deg"] = [float(v) for v in roll[::step]]
        series[hid] = s
    return {
        "scenario": sc.name,
        "wind": bool(np.any(np.asarray(sc.wind.knots)[:, 1:] != 0.0)),
        "rate_hz": sc.rate_hz,
        "duration_s": sc.duration_s,
        "lalpha_frame": sc.lalpha_frame,
        "min_separation_m": res.min_separation_m,
        "vehicles": vehicles,
        "series": series,
    }
