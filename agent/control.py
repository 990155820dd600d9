"""The onboard formation controller: one helicopter's control law, pure (no I/O, time passed in).

It imports only heliform_core, so it runs unchanged against a real autopilot that speaks the same
MAVLink. Every control instant the caller hands in the helicopter's own state and the newest neighbour
records; the controller extrapolates each leader's record to the control instant (delay
compensation), evaluates its scheme's input-output description, applies Eq. (74) with the plan's
gains, saturates to the actuator limits and returns the input plus its own neighbour record (computed
from the *applied* input and the nominal model, as followers need it).

Formation changes never step the references: the desired outputs blend (quintic, minimum jerk) from
wherever they are at the switch instant to the new formation's values over the change's duration. When
a change alters this helicopter's scheme or leaders, the blend starts from the outputs measured under
the new scheme at the switch instant.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from heliform_core import law, lawstep
from heliform_core.fleetsim import smooth_blend
from heliform_core.io import LALPHA_FRAMES, lalpha_io, lalpha_leader, ll_io, tracker_io
from heliform_core.lawstep import extrapolated
from heliform_core.mesh import Formation, Slot, formation_shape, mesh_levels, params_from_positions
from heliform_core.neighbour import FLAG_AWAY, FLAG_REJOINING, MAX_EXTRAPOLATION_S, NeighbourState
from heliform_core.params import DEFAULT_LIMITS, NOMINAL, ActuatorLimits, HelicopterParams
from heliform_core.smc import ANGLE_MASK, Gains

#: Least horizontal distance [m] to an ancestor a leader-loss fallback flies an l-alpha link to.
FALLBACK_MIN_L_M = 1.0


class Path(Protocol):
    def sample(self, t: np.ndarray) -> np.ndarray:
        """(n, 3, 4) [value; rate; acceleration] of the virtual leader's [x, y, z, psi] at times t [s]."""
        ...


@dataclass(frozen=True)
class TimelineEntry:
    """Switch to ``formation`` at mission time ``t_s`` (None: on command) over ``duration_s``."""

    formation: str
    t_s: float | None
    duration_s: float


@dataclass(frozen=True)
class Plan:
    """What the fleet flies: formations, timeline, virtual-leader path, gains and control rate."""

    formations: Mapping[str, Formation]
    initial: str
    path: Path
    gains: Mapping[str, Gains]
    rate_hz: float = 100.0
    timeline: tuple[TimelineEntry, ...] = ()
    stale_after_s: float = 0.5
    """A leader record older than this is stale (the follower reports it and holds its last command)."""
    lalpha_frame: str = "body"
    """Frame of the l-alpha outputs: ``body`` (the paper's: the leader's body frame) or ``heading`` (its
    yaw alone), see :mod:`heliform_core.io`."""

    def __post_init__(self) -> None:
        if self.lalpha_frame not in LALPHA_FRAMES:
            raise ValueError(f"lalpha_frame {self.lalpha_frame!r} is not one of {', '.join(LALPHA_FRAMES)}")
        if self.initial not in self.formations:
            raise ValueError(f"initial formation {self.initial!r} is not among {sorted(self.formations)}")
        for e in self.timeline:
            if e.formation not in self.formations:
                raise ValueError(f"timeline names unknown formation {e.formation!r}")
        for scheme, g in self.gains.items():
            g.check_rate(self.rate_hz, tuple(f"{scheme}[{i}]" for i in range(4)))


@dataclass
class Step:
    """The result of one control instant."""

    u: np.ndarray | None
    """Applied (saturated) input [T, M_phi, M_theta, T_T], or None when no command can be computed."""
    status: str
    u_cmd: np.ndarray | None = None
    saturated: bool = False
    y: np.ndarray | None = None
    error: np.ndarray | None = None
    record: NeighbourState | None = None
    stale_leaders: tuple[int, ...] = ()


@dataclass
class _Blend:
    """Quintic from (start, start_rate, 0) at t0 to (target, 0, 0) at t0 + duration, per output."""

    t0_s: float
    duration_s: float
    start: np.ndarray
    target: np.ndarray
    start_rate: np.ndarray | None = None
    _rest: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    def ref(self, t_s: float) -> np.ndarray:
        """(3, 4) [value; rate; acceleration] of the desired outputs at ``t_s``. Once the blend is over
        (every tick in steady flight) the same array every call, at rest on the target: callers read it
        and never change it. (Not flagged read-only: numba compiles a kernel anew for read-only arrays.)"""
        if t_s >= self.t0_s + self.duration_s:
            rest = self._rest
            if rest is None:
                rest = np.zeros((3, 4))
                rest[0] = self.target
                self._rest = rest
            return rest
        out = np.zeros((3, 4))
        if self.start_rate is None or self.duration_s <= 0.0:
            for j in range(4):
                out[:, j] = smooth_blend(
                    float(self.start[j]), float(self.target[j]), t_s, self.t0_s, self.duration_s
                )
            return out
        T = self.duration_s
        tau = min(max(t_s - self.t0_s, 0.0), T)
        if tau >= T:
            out[0] = self.target
            return out
        v0 = self.start_rate
        h = self.target - self.start - v0 * T
        # y0 + v0 tau + c3 tau^3 + c4 tau^4 + c5 tau^5 with y(T) = target, y'(T) = y''(T) = y''(0) = 0
        c3 = (10.0 * h + 4.0 * v0 * T) / T**3
        c4 = (-15.0 * h - 7.0 * v0 * T) / T**4
        c5 = (6.0 * h + 3.0 * v0 * T) / T**5
        out[0] = self.start + v0 * tau + c3 * tau**3 + c4 * tau**4 + c5 * tau**5
        out[1] = v0 + 3.0 * c3 * tau**2 + 4.0 * c4 * tau**3 + 5.0 * c5 * tau**4
        out[2] = 6.0 * c3 * tau + 12.0 * c4 * tau**2 + 20.0 * c5 * tau**3
        return out


def _unwrapped(start: np.ndarray, target: np.ndarray, angle_mask: np.ndarray) -> np.ndarray:
    """``start`` with its angles moved by whole turns to within pi of ``target`` (no needless spins)."""
    out = np.array(start, dtype=float)
    for j in range(4):
        if angle_mask[j]:
            out[j] = target[j] + (out[j] - target[j] + math.pi) % (2.0 * math.pi) - math.pi
    return out


@dataclass
class FormationController:
    sysid: int
    plan: Plan
    params: HelicopterParams = NOMINAL
    limits: ActuatorLimits = DEFAULT_LIMITS
    t0_ns: int | None = None
    formation: str = ""
    seq: int = 0
    _slot: Slot | None = field(default=None, repr=False)
    _blend: _Blend | None = field(default=None, repr=False)
    _measure_start: bool = False
    leader_fallback: bool = True
    """Fly around a stale leader (see :meth:`fallback_slot`) instead of stopping the command."""
    anchor_path: bool = True
    """A lead re-anchors the virtual-leader path on its own position at the first step after the start."""
    _path_offset: np.ndarray | None = field(default=None, repr=False)
    fallback_s: float = 3.0
    """Transition time into and out of a leader-loss fallback [s]."""
    rejoin_until_s: float = -math.inf
    """Mission time until which this helicopter rejoins after a restart (:meth:`rejoin`): its records say
    so (``FLAG_REJOINING``) and its followers fly around it meanwhile."""
    lost: tuple[int, ...] = ()
    """Leaders this helicopter has lost and flies around (empty: flying its formation slot)."""
    _recovered_since_ns: int | None = field(default=None, repr=False)
    _next_timeline: int = 0
    _P: np.ndarray = field(default_factory=lambda: NOMINAL.packed(), repr=False)
    feedforward_tau_s: float = 0.0
    """Time constant of a first-order low-pass on each leader's acceleration and angular acceleration, over
    its records' timestamps [s] (0: used raw). They are feed-forward terms of the law, computed by the leader
    from its own command: on lossy, jittery links that command is noisy, and each follower of a follower
    would pass the noise on, amplified, down the chain."""
    _ff: dict[int, tuple[int, tuple[float, ...]]] = field(default_factory=dict, repr=False)
    wind_mps: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)
    """The wind the law's model flies in [m/s; {0}]: zero (the paper's still air), or an estimate's array
    that its owner updates in place (:class:`heliform_core.windest.WindEstimator`)."""
    _leaders_cache: tuple[Slot | None, tuple[int, ...]] = field(default=(None, ()), init=False, repr=False)
    _formation_cache: tuple[str, Slot | None, tuple[int, ...]] = field(
        default=("", None, ()), init=False, repr=False
    )

    def __post_init__(self) -> None:
        self._P = self.params.packed()
        self._lalpha_frame = LALPHA_FRAMES.index(self.plan.lalpha_frame)
        self._lo, self._hi = self.limits.lower(), self.limits.upper()
        self._gains_packed = {k: g.packed() for k, g in self.plan.gains.items()}
        self.formation = self.plan.initial
        self._slot = self._slot_in(self.plan.initial)
        p = np.array(self._slot.params, dtype=float)
        self._blend = _Blend(-math.inf, 0.0, p, p)

    def _slot_in(self, name: str) -> Slot:
        f = self.plan.formations[name]
        hid = str(self.sysid)
        if hid not in f.ids:
            raise ValueError(f"helicopter {hid} has no slot in formation {name!r}")
        return f.slot(hid)

    @property
    def slot(self) -> Slot:
        assert self._slot is not None
        return self._slot

    @property
    def leaders(self) -> tuple[int, ...]:
        """The sysids this helicopter flies on now (its slot's leaders; computed once per slot)."""
        slot, ids = self._leaders_cache
        if slot is not self._slot:
            ids = tuple(int(h) for h in self.slot.leaders)
            self._leaders_cache = (self._slot, ids)
        return ids

    def _formation_slot(self) -> tuple[Slot, tuple[int, ...]]:
        """This helicopter's slot in the current formation and its leaders (once per formation)."""
        name, slot, ids = self._formation_cache
        if slot is None or name != self.formation:
            slot = self._slot_in(self.formation)
            ids = tuple(int(h) for h in slot.leaders)
            self._formation_cache = (self.formation, slot, ids)
        return slot, ids

    @property
    def depth(self) -> int:
        """Mesh level of this helicopter in its current formation (0 for a lead)."""
        return mesh_levels(self.plan.formations[self.formation])[str(self.sysid)]

    def mission_time_s(self, t_ns: int) -> float:
        return math.nan if self.t0_ns is None else (t_ns - self.t0_ns) * 1e-9

    def start(self, t0_ns: int) -> None:
        """Mission time 0 is fleet-clock ``t0_ns`` (the same instant for every agent)."""
        self.t0_ns = t0_ns
        self._next_timeline = 0
        self._path_offset = None

    @property
    def path_offset(self) -> np.ndarray | None:
        """The lead's virtual-leader anchor offset [m, m, m, rad] (None until the lead has flown)."""
        return None if self._path_offset is None else self._path_offset.copy()

    def set_path_offset(self, offset: np.ndarray) -> None:
        self._path_offset = np.array(offset, dtype=float)

    def rejoin(self, t0_ns: int, formation: str, t_ns: int, duration_s: float = 5.0) -> None:
        """Join a mission already under way (an agent restarted mid-flight): adopt the fleet's start and
        formation, and blend from where this helicopter is, at the rate it moves, so the first command
        continues what the vehicle was doing rather than jumping to the slot."""
        self.start(t0_ns)
        tl = self.plan.timeline
        t_s = self.mission_time_s(t_ns)
        self._next_timeline = sum(1 for e in tl if e.t_s is not None and e.t_s <= t_s)
        self.formation = formation
        self.lost = ()
        self._slot = self._slot_in(formation)
        p = np.array(self._slot.params, dtype=float)
        self._blend = _Blend(t_s, duration_s, p, p)
        self._measure_start = True
        self._path_offset = None
        self.rejoin_until_s = t_s + duration_s

    def switch(self, name: str, t_ns: int, duration_s: float) -> None:
        """Change to formation ``name`` at ``t_ns``, blending the references over ``duration_s``."""
        new = self._slot_in(name)
        self.formation = name
        self.lost = ()
        self._recovered_since_ns = None
        self._fly_slot(new, t_ns, duration_s)

    def _fly_slot(self, new: Slot, t_ns: int, duration_s: float) -> None:
        t_s = self.mission_time_s(t_ns) if self.t0_ns is not None else 0.0
        assert self._blend is not None
        same_topology = (new.scheme, new.leaders) == (self.slot.scheme, self.slot.leaders)
        start = self._blend.ref(t_s)[0] if same_topology else np.array(new.params, dtype=float)
        self._blend = _Blend(t_s, max(0.0, duration_s), start, np.array(new.params, dtype=float))
        self._measure_start = not same_topology
        self._slot = new

    def warm_up(self) -> Step:
        """One step of this helicopter's law, and a formation blend, on a scratch controller of the same
        plan, at its slot of the initial formation with its leaders at theirs (level, at rest): compiles
        the law's kernels, or loads them from numba's cache, leaving this controller untouched.

        A kernel's first call in a process costs ~0.1-0.5 s even from the cache (numba's start-up, the
        cache load): made by the agent when the mission loads, not at the first control step after the
        start (returns the scratch step)."""
        scratch = FormationController(
            self.sysid, self.plan, self.params, self.limits, feedforward_tau_s=self.feedforward_tau_s
        )
        shape = formation_shape(self.plan.formations[self.plan.initial])
        d = float(self.params.packed()[6])  # the control point lies d above the centre of mass
        x = np.zeros(12)
        x[0:3] = shape[str(self.sysid)] + np.array([0.0, 0.0, d])
        leaders = {
            int(h): NeighbourState(int(h), 0, 490_000_000, (*map(float, shape[h]), *(0.0,) * 15))
            for h in scratch.slot.leaders
        }
        scratch.start(0)
        scratch.switch(self.plan.initial, 0, 1.0)  # a blend under way: its quintic's kernel too
        return scratch.step(500_000_000, x, leaders)

    # --- leader loss ------------------------------------------------------------------------------
    def _fresh(self, lead: int, neighbours: Mapping[int, NeighbourState], t_ns: int) -> bool:
        rec = neighbours.get(lead)
        return (
            rec is not None
            and (t_ns - rec.stamp_ns) * 1e-9 <= self.plan.stale_after_s
            and not rec.flags & FLAG_AWAY
        )

    def fallback_slot(
        self, lost: set[int], neighbours: Mapping[int, NeighbourState], t_ns: int
    ) -> tuple[Slot, np.ndarray | None]:
        """The slot to fly while ``lost`` leaders are gone: an l-alpha link to the nearest live ancestor
        with the composed offset of the formation's shape, or, with no live ancestor, the virtual leader
        itself at this helicopter's offset (the second value is then the path offset, from the lost
        lead's last record)."""
        f = self.plan.formations[self.formation]
        shape = formation_shape(f)
        yaws = {s.helicopter: s.params[3] for s in f.slots}
        me = str(self.sysid)
        queue = list(f.slot(me).leaders)
        seen: set[str] = set()
        while queue:
            h = queue.pop(0)
            if h in seen:
                continue
            seen.add(h)
            if int(h) not in lost and self._fresh(int(h), neighbours, t_ns):
                params = params_from_positions(Slot(me, "l-alpha", (h,)), shape, yaws)
                # An ancestor (nearly) straight above or below is no l-alpha leader: alpha is undefined at
                # l = 0 and the law's gain on it grows as 1/l (the cube's 8 sits 5 m above 2).
                if params[0] >= FALLBACK_MIN_L_M:
                    return Slot(me, "l-alpha", (h,), params), None
            queue += list(f.slot(h).leaders)
        offset = shape[me]
        slot = Slot(me, "leader", (), (float(offset[0]), float(offset[1]), float(offset[2]), yaws[me]))
        # Where the virtual leader is, from the last record of a lost lead (if any is known).
        for s in f.slots:
            rec = neighbours.get(int(s.helicopter))
            if s.scheme == "leader" and rec is not None:
                t_rec = self.mission_time_s(rec.stamp_ns)
                vl = np.array(rec.state[0:3]) - shape[s.helicopter]
                planned = self.plan.path.sample(np.array([t_rec]))[0][0, 0:3]
                path_offset = np.zeros(4)
                path_offset[0:3] = vl - planned
                return slot, path_offset
        return slot, None

    def _check_leaders(self, neighbours: Mapping[int, NeighbourState], t_ns: int) -> None:
        formation_slot, formation_leaders = self._formation_slot()
        if not self.lost:  # the usual case, every tick in steady flight: flying the slot, nobody gone
            stale_s = self.plan.stale_after_s
            for h in formation_leaders:
                rec = neighbours.get(h)
                if rec is not None and ((t_ns - rec.stamp_ns) * 1e-9 > stale_s or rec.flags & FLAG_AWAY):
                    break
            else:
                self._recovered_since_ns = None
                return
        # Only a leader once heard can be lost: one not heard yet (start-up) is waited for, not flown around.
        gone = {
            int(h)
            for h in formation_slot.leaders
            if int(h) in neighbours and not self._fresh(int(h), neighbours, t_ns)
        }
        if gone and not self.lost:
            slot, path_offset = self.fallback_slot(gone, neighbours, t_ns)
            self.lost = tuple(sorted(gone))
            self._fly_slot(slot, t_ns, self.fallback_s)
            if slot.scheme == "leader":
                self._path_offset = path_offset
        elif self.lost and not gone:
            # Back only after the leaders have been fresh for a second (no flapping on a lossy link).
            if self._recovered_since_ns is None:
                self._recovered_since_ns = t_ns
            elif t_ns - self._recovered_since_ns >= 1_000_000_000:
                self.lost = ()
                self._recovered_since_ns = None
                self._fly_slot(formation_slot, t_ns, self.fallback_s)
        else:
            self._recovered_since_ns = None

    def _filtered(self, rec: NeighbourState) -> NeighbourState:
        """``rec`` with its accelerations low-passed over the sender's records (see ``feedforward_tau_s``)."""
        if self.feedforward_tau_s <= 0.0:
            return rec
        return NeighbourState(rec.sysid, rec.seq, rec.stamp_ns, self._filtered_state(rec), rec.flags)

    def _filtered_state(self, rec: NeighbourState) -> tuple[float, ...]:
        """The state of :meth:`_filtered` (plain floats, no record built: this runs per leader every tick)."""
        tau = self.feedforward_tau_s
        s = rec.state
        if tau <= 0.0:
            return s
        stamp = rec.stamp_ns
        old = self._ff.get(rec.sysid)
        if old is None or stamp < old[0] or (stamp - old[0]) * 1e-9 > 4.0 * tau + 0.5:
            filt = s[6:9] + s[15:18]  # first record, or after a gap: start from it
        elif stamp == old[0]:
            filt = old[1]
        else:
            a = 1.0 - math.exp(-(stamp - old[0]) * 1e-9 / tau)
            f0, f1, f2, f3, f4, f5 = old[1]
            filt = (
                f0 + a * (s[6] - f0), f1 + a * (s[7] - f1), f2 + a * (s[8] - f2),
                f3 + a * (s[15] - f3), f4 + a * (s[16] - f4), f5 + a * (s[17] - f5),
            )  # fmt: skip
        self._ff[rec.sysid] = (stamp, filt)
        return s[0:6] + filt[0:3] + s[9:15] + filt[3:6]

    def _run_timeline(self, t_ns: int) -> None:
        t_s = self.mission_time_s(t_ns)
        tl = self.plan.timeline
        while self._next_timeline < len(tl):
            e = tl[self._next_timeline]
            if e.t_s is None or e.t_s > t_s:
                break
            self._next_timeline += 1
            self.switch(e.formation, self.t0_ns + int(e.t_s * 1e9), e.duration_s)  # type: ignore[operator]

    def step(self, t_ns: int, x: np.ndarray, neighbours: Mapping[int, NeighbourState]) -> Step:
        """One control instant at fleet time ``t_ns`` with own state ``x`` (12,)."""
        t0_ns = self.t0_ns
        if t0_ns is None:
            return Step(None, "waiting for the mission start")
        if self._next_timeline < len(self.plan.timeline):
            self._run_timeline(t_ns)
        if self.leader_fallback:
            self._check_leaders(neighbours, t_ns)
        t_s = (t_ns - t0_ns) * 1e-9
        slot = self.slot
        states: list[tuple[float, ...]] = []
        taus: list[float] = []
        stale: list[int] = []
        stale_s = self.plan.stale_after_s
        for lead in self.leaders:
            rec = neighbours.get(lead)
            if rec is None or (t_ns - rec.stamp_ns) * 1e-9 > stale_s or rec.flags & FLAG_AWAY:
                stale.append(lead)
            else:
                # Filtered here, extrapolated to t_ns by the compiled step (extrapolate_state's horizon).
                states.append(self._filtered_state(rec))
                taus.append(min(max(0.0, (t_ns - rec.stamp_ns) * 1e-9), MAX_EXTRAPOLATION_S))
        if stale:
            return Step(
                None,
                "leader(s) " + ", ".join(map(str, stale)) + " stale or missing",
                stale_leaders=tuple(stale),
            )
        scheme = slot.scheme
        blend = self._blend
        assert blend is not None
        y: np.ndarray | None = None
        yd: np.ndarray | None = None
        if self._measure_start or (scheme == "leader" and self._path_offset is None):
            # Where the outputs are is needed before the reference (a blend's start, the path's anchor):
            # evaluated here, and once more by the compiled step below (same kernel, same numbers).
            recs = [extrapolated(st, tau) for st, tau in zip(states, taus, strict=True)]
            try:
                if scheme == "leader":
                    y, yd, _f, _b = tracker_io(x, self._P, self.wind_mps)
                elif scheme == "l-alpha":
                    leader = lalpha_leader(recs[0], self._lalpha_frame)
                    y, yd, _f, _b = lalpha_io(x, leader, self._P, self.wind_mps)
                else:
                    y, yd, _f, _b = ll_io(x, recs[0], recs[1], self._P, self.wind_mps)
            except ValueError as exc:
                return Step(None, f"singular geometry: {exc}")
        if scheme == "leader":
            ref = self.plan.path.sample(np.array([t_s]))[0]
            if self._path_offset is None:
                # The fleet has flown on since the mission was planned: start the path where the lead is.
                assert y is not None
                self._path_offset = np.zeros(4)
                if self.anchor_path:
                    self._path_offset[0:3] = y[0:3] - ref[0, 0:3] - np.asarray(slot.params[0:3])
            ref[0] += self._path_offset
            if self._measure_start:
                assert y is not None and yd is not None
                start = _unwrapped(np.array(y, dtype=float) - ref[0], blend.target, ANGLE_MASK["leader"])
                rate = np.array(yd, dtype=float) - ref[1]
                self._blend = blend = _Blend(t_s, blend.duration_s, start, blend.target, rate)
                self._measure_start = False
            ref[0] += blend.ref(t_s)[0]
        else:
            if self._measure_start:
                # Start the blend where the outputs are and as fast as they move: s = 0, no command jump.
                assert y is not None and yd is not None
                start = _unwrapped(np.array(y, dtype=float), blend.target, ANGLE_MASK[scheme])
                rate = np.array(yd, dtype=float)
                self._blend = blend = _Blend(t_s, blend.duration_s, start, blend.target, rate)
                self._measure_start = False
            ref = blend.ref(t_s)
        # Extrapolation, description, Eq. (74), saturation and the own record in one compiled call
        # (heliform_core.lawstep).
        out = np.empty(lawstep.OUT_SIZE)
        mask, gains = ANGLE_MASK[scheme], self._gains_packed[scheme]
        try:
            if scheme == "leader":
                code = lawstep.tracker_step(
                    x, ref, gains, mask, self._lo, self._hi, self._P, self.wind_mps, out
                )
            elif scheme == "l-alpha":
                code = lawstep.lalpha_record_step(
                    x, states[0], taus[0], ref, gains, mask, self._lo, self._hi, self._P, self.wind_mps,
                    out, self._lalpha_frame,
                )  # fmt: skip
            else:
                code = lawstep.ll_record_step(
                    x, states[0], taus[0], states[1], taus[1], ref, gains, mask, self._lo, self._hi, self._P,
                    self.wind_mps, out,
                )  # fmt: skip
        except ValueError as exc:
            return Step(None, f"singular geometry: {exc}")
        if code == law.NON_FINITE:
            return Step(None, "non-finite command refused")
        self.seq = (self.seq + 1) & 0xFFFFFFFF
        flags = FLAG_REJOINING if t_s < self.rejoin_until_s else 0
        record = NeighbourState(self.sysid, self.seq, t_ns, tuple(out[law.RECORD].tolist()), flags)
        return Step(
            u=out[law.U],
            status="ok",
            u_cmd=out[law.U_CMD],
            saturated=code == law.SATURATED,
            y=out[lawstep.Y],
            error=out[law.ERROR],
            record=record,
        )


def leaders_of(plan: Plan, sysid: int) -> set[int]:
    """Every helicopter ``sysid`` follows, directly or through its leaders, in any of the plan's
    formations: what to subscribe to (ancestors are the leader-loss fallbacks)."""
    out: set[int] = set()
    for f in plan.formations.values():
        if str(sysid) not in f.ids:
            continue
        queue = list(f.slot(str(sysid)).leaders)
        while queue:
            h = queue.pop()
            if int(h) not in out:
                out.add(int(h))
                queue += list(f.slot(h).leaders)
    return out


def direct_leaders_of(plan: Plan, sysid: int) -> set[int]:
    """The helicopters ``sysid`` follows directly in any of the plan's formations (the records its
    law uses; :func:`leaders_of` adds the ancestors it only watches for the leader-loss fallback)."""
    return {
        int(h) for f in plan.formations.values() if str(sysid) in f.ids for h in f.slot(str(sysid)).leaders
    }


def direct_followers_of(plan: Plan, sysid: int) -> set[int]:
    """The helicopters that follow ``sysid`` directly in any of the plan's formations."""
    me = str(sysid)
    return {int(s.helicopter) for f in plan.formations.values() for s in f.slots if me in s.leaders}
