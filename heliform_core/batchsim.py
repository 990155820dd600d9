"""Many independent copies of one scenario in one parallel kernel (the engine of ``heliform sweep``).

A copy ("sample") is the base scenario with its own plant mass/inertia scale, wind scale, initial
position offsets and neighbour-state delay. All copies share the topology, the gains, the virtual-leader
path, the formation changes and the wind *profile* (scaled per copy), so the per-vehicle tables are
built once and the state is a (G, n, 12) array. Copies run in parallel (``numba.prange``) and use the
allocation-free kernels of :mod:`heliform_core.fastio`, with the same formulas as
:func:`heliform_core.fleetsim.simulate_kernel` (``tests/test_sweep.py`` checks the two agree).

Nothing raises inside the kernel: a copy whose geometry becomes singular, whose input matrix cannot be
inverted, whose state turns non-finite or which tilts beyond ``max_tilt_rad`` is frozen at that tick and
reported through its status code (:data:`STATUS_NAMES`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import fleetsim
from .fastio import (
    OK,
    kinematics_into,
    lalpha_into,
    ll_into,
    rk4_inplace,
    smc_into,
    tracker_into,
)
from .fleetsim import SCHEME_LALPHA, SCHEME_LEADER, smooth_blend
from .io import LALPHA_FRAMES, LALPHA_HEADING, heading_record_into
from .jit import njit_ieee, njit_parallel, prange
from .mesh import topological_order, validate
from .scenario import Scenario, _pairs
from .smc import ANGLE_MASK

DIVERGED = 3
STATUS_NAMES = {0: "ok", 1: "singular geometry", 2: "singular input matrix", DIVERGED: "diverged"}
#: Default attitude beyond which a helicopter counts as lost (the Euler description is singular at pi/2).
MAX_TILT_RAD = 1.4


@njit_ieee
def _follower_ref_into(
    t: float,
    i: int,
    tr_t0: np.ndarray,
    tr_dur: np.ndarray,
    tr_from: np.ndarray,
    tr_to: np.ndarray,
    ref: np.ndarray,
) -> None:
    m_act = 0
    for m in range(tr_t0.shape[1]):
        if t >= tr_t0[i, m]:
            m_act = m
    for j in range(4):
        t0, dur = tr_t0[i, m_act], tr_dur[i, m_act]
        v, dv, ddv = smooth_blend(tr_from[i, m_act, j], tr_to[i, m_act, j], t, t0, dur)
        ref[0, j] = v
        ref[1, j] = dv
        ref[2, j] = ddv


@njit_parallel
def batch_kernel(
    X0: np.ndarray,
    U0: np.ndarray,
    Ptrue: np.ndarray,
    Pnom: np.ndarray,
    scheme: np.ndarray,
    leaders: np.ndarray,
    order: np.ndarray,
    gains: np.ndarray,
    amask: np.ndarray,
    vl_ref: np.ndarray,
    lead_offset: np.ndarray,
    tr_t0: np.ndarray,
    tr_dur: np.ndarray,
    tr_from: np.ndarray,
    tr_to: np.ndarray,
    wind: np.ndarray,
    wind_gain: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    dt: float,
    substeps: int,
    delay_ticks: np.ndarray,
    pairs: np.ndarray,
    window_tick: int,
    max_tilt_rad: float,
    lalpha_frame: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Run G copies of an n-helicopter mesh for ``vl_ref.shape[0]`` ticks.

    Per copy g: ``X0[g]`` (n, 12), ``U0[g]`` (n, 4), ``Ptrue[g]`` (n, n_params), ``wind_gain[g]`` (n,),
    ``delay_ticks[g]``. Shared, indexed by local vehicle: scheme, leaders (local indices), order, gains,
    amask, lead_offset, the transition tables and ``lalpha_frame`` (as in :func:`fleetsim.simulate_kernel`).

    Returns ``(err_window, err_final, max_thrust, sat_ticks, min_sep, status, fail_tick)``:
    max |e| over ticks >= ``window_tick`` (G, n, 4) and |e| at the last tick (inf where the copy failed),
    peak applied thrust after 1 s (G, n) [N], ticks with a saturated input (G, n), minimum CoM distance
    per pair (G, n_pairs) [m], status code (G,), tick of the failure (-1 if none) (G,).
    """
    G = X0.shape[0]
    n = X0.shape[1]
    n_ticks = vl_ref.shape[0]
    err_window = np.zeros((G, n, 4))
    err_final = np.zeros((G, n, 4))
    max_thrust = np.zeros((G, n))
    sat_ticks = np.zeros((G, n), dtype=np.int64)
    min_sep = np.full((G, pairs.shape[0]), np.inf)
    status = np.zeros(G, dtype=np.int64)
    fail_tick = np.full(G, -1, dtype=np.int64)
    h = dt / substeps
    zero3 = (0.0, 0.0, 0.0)
    for g in prange(G):
        X = X0[g].copy()
        U = U0[g].copy()
        dl = delay_ticks[g]
        depth = dl + 1
        hist = np.empty((depth, n, 18))
        work = np.empty((5, 12))
        xd = np.empty(12)
        y = np.empty(4)
        yd = np.empty(4)
        f = np.empty(4)
        e = np.empty(4)
        v = np.empty(4)
        r = np.empty(4)
        u = np.empty(4)
        b = np.empty((4, 4))
        M = np.empty((4, 4))
        ref = np.empty((3, 4))
        heading_rec = np.empty(18)
        for i in range(n):
            kinematics_into(X[i], U0[g, i], Pnom, zero3, hist[0, i], xd)
            for kd in range(1, depth):
                hist[kd, i] = hist[0, i]
        st = OK
        k_end = n_ticks
        for k in range(n_ticks + 1):
            t = k * dt
            cur = k % depth
            src = cur if dl == 0 else (k + 1) % depth
            for oi in range(n):
                i = order[oi]
                sc = scheme[i]
                if sc == SCHEME_LEADER:
                    kk = min(k, n_ticks - 1)
                    for a in range(3):
                        for j in range(4):
                            ref[a, j] = vl_ref[kk, a, j]
                    for j in range(4):
                        ref[0, j] += lead_offset[i, j]
                    st = tracker_into(X[i], Pnom, y, yd, f, b)
                else:
                    _follower_ref_into(t, i, tr_t0, tr_dur, tr_from, tr_to, ref)
                    if sc == SCHEME_LALPHA:
                        lead = hist[src, leaders[i, 0]]
                        if lalpha_frame == LALPHA_HEADING:
                            heading_record_into(lead, heading_rec)
                            lead = heading_rec
                        st = lalpha_into(X[i], lead, Pnom, y, yd, f, b)
                    else:
                        rec_a = hist[src, leaders[i, 0]]
                        st = ll_into(X[i], rec_a, hist[src, leaders[i, 1]], Pnom, y, yd, f, b)
                if st != OK:
                    break
                st = smc_into(y, yd, f, b, ref, gains[i], amask[i], e, v, M, r, u)
                if st != OK:
                    break
                saturated = False
                for j in range(4):
                    uj = u[j]
                    if not (uj >= lo[j]):
                        uj = lo[j]
                        saturated = True
                    elif uj > hi[j]:
                        uj = hi[j]
                        saturated = True
                    U[i, j] = uj
                if saturated:
                    sat_ticks[g, i] += 1
                if t >= 1.0 and U[i, 0] > max_thrust[g, i]:
                    max_thrust[g, i] = U[i, 0]
                kinematics_into(X[i], U[i], Pnom, zero3, hist[cur, i], xd)
                if k >= window_tick:
                    for j in range(4):
                        ae = abs(e[j])
                        if not (ae <= err_window[g, i, j]):
                            err_window[g, i, j] = ae
                if k == n_ticks:
                    for j in range(4):
                        err_final[g, i, j] = abs(e[j])
            if st != OK:
                k_end = k
                break
            for pi in range(pairs.shape[0]):
                a = pairs[pi, 0]
                c = pairs[pi, 1]
                dx = X[a, 0] - X[c, 0]
                dy = X[a, 1] - X[c, 1]
                dz = X[a, 2] - X[c, 2]
                dd = math.sqrt(dx * dx + dy * dy + dz * dz)
                if dd < min_sep[g, pi]:
                    min_sep[g, pi] = dd
            if k == n_ticks:
                break
            for i in range(n):
                gw = wind_gain[g, i]
                w = (wind[k, 0] * gw, wind[k, 1] * gw, wind[k, 2] * gw)
                xi = X[i]
                for _ in range(substeps):
                    rk4_inplace(xi, U[i], h, Ptrue[g, i], w, work)
                for j in range(12):
                    if not math.isfinite(xi[j]):
                        st = DIVERGED
                if not (abs(xi[6]) <= max_tilt_rad and abs(xi[7]) <= max_tilt_rad):
                    st = DIVERGED
            if st != OK:
                k_end = k
                break
        status[g] = st
        if st != OK:
            fail_tick[g] = k_end
            for i in range(n):
                for j in range(4):
                    err_window[g, i, j] = np.inf
                    err_final[g, i, j] = np.inf
    return err_window, err_final, max_thrust, sat_ticks, min_sep, status, fail_tick


@dataclass(frozen=True)
class BatchResult:
    """Per-copy outcome of :func:`simulate_copies` (arrays indexed [copy, helicopter, output])."""

    ids: tuple[str, ...]
    schemes: tuple[str, ...]
    err_window: np.ndarray
    """max |e| over the final window [m or rad] (G, n, 4); inf for a failed copy."""
    err_final: np.ndarray
    max_thrust_n: np.ndarray
    sat_time_s: np.ndarray
    min_separation_m: np.ndarray
    """Minimum CoM distance over all pairs (G,) [m]."""
    status: np.ndarray
    fail_time_s: np.ndarray
    """Time of the failure (nan if none) (G,) [s]."""


def _vehicle_tables(sc: Scenario) -> dict[str, np.ndarray]:
    """The shared per-vehicle tables of a scenario, laid out as :func:`fleetsim.simulate_kernel` has them."""
    ids = [v.helicopter for v in sc.vehicles]
    validate(sc.formation, ids)
    for ch in sc.changes:
        validate(ch.formation, ids)
    for scheme, gn in sc.gains.items():
        gn.check_rate(sc.rate_hz, tuple(f"{scheme}[{i}]" for i in range(4)))
    n = len(ids)
    idx = {h: i for i, h in enumerate(ids)}
    slots = [sc.formation.slot(h) for h in ids]
    leaders = np.full((n, 2), -1, dtype=np.int64)
    for i, s in enumerate(slots):
        for j, lead in enumerate(s.leaders):
            leaders[i, j] = idx[lead]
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
    return {
        "scheme": np.array([fleetsim.SCHEME_CODES[s.scheme] for s in slots], dtype=np.int64),
        "leaders": leaders,
        "order": np.array([idx[h] for h in topological_order(sc.formation)], dtype=np.int64),
        "gains": np.stack([sc.gains[s.scheme].packed() for s in slots]),
        "amask": np.stack([ANGLE_MASK[s.scheme] for s in slots]),
        "lead_offset": lead_offset,
        "tr_t0": tr_t0,
        "tr_dur": tr_dur,
        "tr_from": tr_from,
        "tr_to": tr_to,
    }


def simulate_copies(
    base: Scenario,
    mass_scale: np.ndarray,
    wind_scale: np.ndarray,
    pos_offset_m: np.ndarray,
    delay_ticks: np.ndarray,
    window_s: float = 1.0,
    max_tilt_rad: float = MAX_TILT_RAD,
) -> BatchResult:
    """Simulate G copies of ``base`` in one parallel kernel call.

    ``mass_scale`` (G,): plant mass/inertia scale of every helicopter of a copy (the controllers keep the
    nominal model); ``wind_scale`` (G,): multiplies the scenario wind (every vehicle's ``wind_gain``);
    ``pos_offset_m`` (G, n, 3): added to each helicopter's initial CoM position [m; {0}];
    ``delay_ticks`` (G,): age in control ticks of the neighbour states a follower uses. ``window_s``: the
    final window over which the reported error is the maximum |e|.
    """
    tabs = _vehicle_tables(base)
    n = len(base.vehicles)
    mass_scale = np.asarray(mass_scale, dtype=float)
    G = mass_scale.shape[0]
    wind_scale = np.broadcast_to(np.asarray(wind_scale, dtype=float), (G,))
    pos_offset_m = np.broadcast_to(np.asarray(pos_offset_m, dtype=float), (G, n, 3))
    delay = np.broadcast_to(np.asarray(delay_ticks, dtype=np.int64), (G,)).copy()
    if np.any(delay < 0):
        raise ValueError("delay_ticks must be >= 0")
    X0 = np.tile(np.array([v.x0 for v in base.vehicles], dtype=float), (G, 1, 1))
    X0[:, :, 0:3] += pos_offset_m
    U0 = np.tile(np.array([v.u0 for v in base.vehicles], dtype=float), (G, 1, 1))
    base_gain = np.array([v.wind_gain for v in base.vehicles], dtype=float)
    wind_gain = wind_scale[:, None] * base_gain[None, :]
    vm = np.array([v.mass_scale for v in base.vehicles], dtype=float)
    packed = {}
    Ptrue = np.empty((G, n, base.params.packed().shape[0]))
    for g in range(G):
        for i in range(n):
            s = float(mass_scale[g] * vm[i])
            if s not in packed:
                packed[s] = base.params.scaled(s).packed()
            Ptrue[g, i] = packed[s]
    dt = 1.0 / base.rate_hz
    n_ticks = int(round(base.duration_s * base.rate_hz))
    t_ticks = np.arange(n_ticks) * dt
    window_tick = max(0, n_ticks - int(round(window_s * base.rate_hz)))
    ew, ef, maxT, sat, sep, status, fail = batch_kernel(
        X0,
        U0,
        Ptrue,
        base.params.packed(),
        tabs["scheme"],
        tabs["leaders"],
        tabs["order"],
        tabs["gains"],
        tabs["amask"],
        base.path.sample(t_ticks),
        tabs["lead_offset"],
        tabs["tr_t0"],
        tabs["tr_dur"],
        tabs["tr_from"],
        tabs["tr_to"],
        base.wind.sample(t_ticks),
        wind_gain,
        base.limits.lower(),
        base.limits.upper(),
        dt,
        base.substeps,
        delay,
        _pairs(n),
        window_tick,
        max_tilt_rad,
        LALPHA_FRAMES.index(base.lalpha_frame),
    )
    return BatchResult(
        ids=tuple(v.helicopter for v in base.vehicles),
        schemes=tuple(base.formation.slot(v.helicopter).scheme for v in base.vehicles),
        err_window=ew,
        err_final=ef,
        max_thrust_n=maxT,
        sat_time_s=sat * dt,
        min_separation_m=sep.min(axis=1) if sep.shape[1] else np.full(G, math.inf),
        status=status,
        fail_time_s=np.where(fail >= 0, fail * dt, np.nan),
    )
