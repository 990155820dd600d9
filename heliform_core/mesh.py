"""Formation meshes: who follows whom with which parameters, their validation and their shape.

A formation is a directed acyclic graph. Its roots are *leader* slots, each tracking the virtual leader
(the planned trajectory) with a fixed offset; every other helicopter follows one neighbour (l-alpha:
``[l, alpha, z, psi]`` in the leader's body frame) or two (l-l: ``[l1, l2, beta, psi]``, distances to
leaders a and b and the formation-plane angle). Angles in rad, lengths in m.

Shape convention (what :func:`formation_shape` computes and the validation checks): leaders fly level
at their desired yaw; for l-l the follower lies on the ``n_r = n1 x k0`` side of the baseline a -> b
when beta = pi/2 (beta -> pi lifts it above the baseline, beta -> 0 lowers it below).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

SCHEMES = ("leader", "l-alpha", "l-l")
N_LEADERS = {"leader": 0, "l-alpha": 1, "l-l": 2}
#: Below this sine the l-l geometry is treated as singular (collinear leaders/follower, beta at 0 or pi).
MIN_SINE = 1e-3
DEFAULT_MIN_SEPARATION_M = 2.5


class FormationError(ValueError):
    """A formation breaks a mesh rule. ``helicopter`` and ``rule`` say which and what."""

    def __init__(self, helicopter: str | None, rule: str, message: str) -> None:
        self.helicopter = helicopter
        self.rule = rule
        where = f"helicopter {helicopter}: " if helicopter is not None else ""
        super().__init__(f"{where}{message} [rule: {rule}]")


@dataclass(frozen=True)
class Slot:
    """One helicopter's place in a formation.

    ``params``: leader: offset ``(dx, dy, dz)`` [m] from the virtual leader in its heading frame and yaw
    offset [rad]; l-alpha: ``(l, alpha, z, psi)``; l-l: ``(l1, l2, beta, psi)`` with l1 to
    ``leaders[0]`` and l2 to ``leaders[1]``. ``psi`` is the helicopter's own desired yaw [rad].
    """

    helicopter: str
    scheme: str
    leaders: tuple[str, ...] = ()
    params: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Formation:
    name: str
    slots: tuple[Slot, ...]
    min_separation_m: float = DEFAULT_MIN_SEPARATION_M
    _by_id: dict[str, Slot] = field(default_factory=dict, compare=False, repr=False)
    _ids: tuple[str, ...] = field(default=(), compare=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_by_id", {s.helicopter: s for s in self.slots})
        object.__setattr__(self, "_ids", tuple(s.helicopter for s in self.slots))

    def slot(self, helicopter: str) -> Slot:
        return self._by_id[helicopter]

    @property
    def ids(self) -> tuple[str, ...]:
        return self._ids  # computed once: agents ask every control tick


def topological_order(formation: Formation) -> list[str]:
    """Helicopters ordered so that every leader comes before its followers (raises on a cycle)."""
    by_id = {s.helicopter: s for s in formation.slots}
    state: dict[str, int] = {}
    out: list[str] = []

    def visit(hid: str, path: list[str]) -> None:
        st = state.get(hid, 0)
        if st == 2:
            return
        if st == 1:
            cyc = path[path.index(hid) :] + [hid]
            raise FormationError(hid, "acyclic", "follows itself through the cycle " + " -> ".join(cyc))
        state[hid] = 1
        for lead in by_id[hid].leaders:
            visit(lead, path + [hid])
        state[hid] = 2
        out.append(hid)

    for s in formation.slots:
        visit(s.helicopter, [])
    return out


def mesh_levels(formation: Formation) -> dict[str, int]:
    """Mesh level of every helicopter: 0 for a lead, one more than its deepest leader otherwise."""
    level: dict[str, int] = {}
    for hid in topological_order(formation):
        level[hid] = 1 + max((level[x] for x in formation.slot(hid).leaders), default=-1)
    return level


def _rz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def ll_slot_position(pa: np.ndarray, pb: np.ndarray, l1: float, l2: float, beta: float) -> np.ndarray:
    """The point at distances l1 from pa and l2 from pb with formation-plane angle beta (shape convention)."""
    base = pb - pa
    L = float(np.linalg.norm(base))
    if L <= 0.0:
        raise ValueError("the two leaders' slots coincide")
    n1 = base / L
    nr = np.cross(n1, [0.0, 0.0, 1.0])
    nrn = float(np.linalg.norm(nr))
    if nrn < MIN_SINE:
        raise ValueError("the leaders' baseline is vertical: the reference direction n_r is undefined")
    nr /= nrn
    x1 = (l1 * l1 - l2 * l2 + L * L) / (2.0 * L)
    rho2 = l1 * l1 - x1 * x1
    if rho2 <= (MIN_SINE * l1) ** 2:
        raise ValueError(
            f"no follower position at l1={l1:g} m, l2={l2:g} m from leaders {L:.3g} m apart "
            "(triangle inequality fails or the three points are collinear)"
        )
    n3 = math.cos(beta) * nr + math.sin(beta) * np.cross(n1, nr)
    n2 = np.cross(n3, n1)
    return pa + x1 * n1 + math.sqrt(rho2) * n2


def formation_shape(formation: Formation, virtual_leader_yaw_rad: float = 0.0) -> dict[str, np.ndarray]:
    """Desired control-point position [m; {0}] of every helicopter, relative to the virtual leader.

    Leaders are assumed level at their desired yaw (the shape of a steady, unaccelerated formation).
    Raises :class:`FormationError` for a geometry no helicopter can take.
    """
    pos: dict[str, np.ndarray] = {}
    yaw: dict[str, float] = {}
    for hid in topological_order(formation):
        s = formation.slot(hid)
        a, b_, c, psi = s.params
        if s.scheme == "leader":
            pos[hid] = _rz(virtual_leader_yaw_rad) @ np.array([a, b_, c])
            yaw[hid] = virtual_leader_yaw_rad + psi
        elif s.scheme == "l-alpha":
            lead = s.leaders[0]
            r = np.array([a * math.cos(b_), a * math.sin(b_), c])
            pos[hid] = pos[lead] + _rz(yaw[lead]) @ r
            yaw[hid] = psi
        else:
            try:
                pos[hid] = ll_slot_position(pos[s.leaders[0]], pos[s.leaders[1]], a, b_, c)
            except ValueError as exc:
                raise FormationError(hid, "l-l geometry", str(exc)) from None
            yaw[hid] = psi
    return pos


def validate(formation: Formation, fleet: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """Check every mesh rule; return the formation's shape. Raises :class:`FormationError`."""
    seen: set[str] = set()
    for s in formation.slots:
        if s.helicopter in seen:
            raise FormationError(s.helicopter, "unique ids", "appears twice in the formation")
        seen.add(s.helicopter)
    if fleet is not None:
        fleet_set = set(fleet)
        for s in formation.slots:
            if s.helicopter not in fleet_set:
                raise FormationError(s.helicopter, "known ids", "is not a member of the fleet")
        for hid in sorted(fleet_set - seen):
            raise FormationError(hid, "connected", "has no slot in the formation (not connected to a leader)")
    if not any(s.scheme == "leader" for s in formation.slots):
        raise FormationError(None, "one leader", "no helicopter tracks the virtual leader (scheme 'leader')")
    for s in formation.slots:
        if s.scheme not in SCHEMES:
            raise FormationError(
                s.helicopter, "scheme", f"unknown scheme {s.scheme!r} (use one of {SCHEMES})"
            )
        need = N_LEADERS[s.scheme]
        if len(s.leaders) > 2:
            raise FormationError(s.helicopter, "at most two leaders", f"has {len(s.leaders)} leaders")
        if len(s.leaders) != need:
            raise FormationError(
                s.helicopter,
                "leader count",
                f"scheme {s.scheme} needs {need} leader(s), got {len(s.leaders)}",
            )
        for lead in s.leaders:
            if lead == s.helicopter:
                raise FormationError(s.helicopter, "acyclic", "follows itself")
            if lead not in seen:
                raise FormationError(s.helicopter, "known ids", f"follows unknown helicopter {lead!r}")
        if len(set(s.leaders)) != len(s.leaders):
            raise FormationError(s.helicopter, "distinct leaders", "follows the same helicopter twice")
        if not all(math.isfinite(v) for v in s.params):
            raise FormationError(s.helicopter, "finite parameters", f"parameters {s.params} are not finite")
        if s.scheme == "l-alpha" and s.params[0] <= 0.0:
            raise FormationError(s.helicopter, "l > 0", f"l = {s.params[0]:g} m must be positive")
        if s.scheme == "l-l":
            l1, l2, beta, _ = s.params
            if l1 <= 0.0 or l2 <= 0.0:
                raise FormationError(
                    s.helicopter, "l > 0", f"l1 = {l1:g} m and l2 = {l2:g} m must be positive"
                )
            if math.sin(beta) < MIN_SINE or not (0.0 < beta < math.pi):
                raise FormationError(
                    s.helicopter, "beta in (0, pi)", f"beta = {beta:g} rad is at or beyond 0/pi (singular)"
                )
    topological_order(formation)
    shape = formation_shape(formation)
    ids = formation.ids
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            dist = float(np.linalg.norm(shape[a] - shape[b]))
            if dist < formation.min_separation_m:
                raise FormationError(
                    b,
                    "minimum separation",
                    f"slot is {dist:.3g} m from helicopter {a}'s, below {formation.min_separation_m:g} m",
                )
    # l-l slots whose follower ends up collinear with its leaders (gamma = 0) were refused in the shape.
    return shape


def output_names(slot: Slot) -> tuple[str, str, str, str]:
    """Names of a slot's controlled outputs, e.g. ``l12, alpha12, z12, psi2`` (paper notation)."""
    i = slot.helicopter
    if slot.scheme == "leader":
        return (f"x{i}", f"y{i}", f"z{i}", f"psi{i}")
    if slot.scheme == "l-alpha":
        j = slot.leaders[0]
        return (f"l{j}{i}", f"alpha{j}{i}", f"z{j}{i}", f"psi{i}")
    a, b = slot.leaders
    return (f"l{a}{i}", f"l{b}{i}", f"beta{a}{b}{i}", f"psi{i}")


def params_from_positions(
    slot: Slot, positions: Mapping[str, np.ndarray], yaws: Mapping[str, float]
) -> tuple[float, float, float, float]:
    """The slot parameters that put ``slot.helicopter`` at ``positions[...]`` (shape convention)."""
    p = positions[slot.helicopter]
    psi = yaws.get(slot.helicopter, 0.0)
    if slot.scheme == "l-alpha":
        lead = slot.leaders[0]
        r = _rz(yaws.get(lead, 0.0)).T @ (p - positions[lead])
        return (math.hypot(r[0], r[1]), math.atan2(r[1], r[0]), float(r[2]), psi)
    if slot.scheme == "l-l":
        pa, pb = positions[slot.leaders[0]], positions[slot.leaders[1]]
        l12 = pb - pa
        l13 = p - pa
        n3 = np.cross(l12, l13)
        n3 /= np.linalg.norm(n3)
        nr = np.cross(l12, [0.0, 0.0, 1.0])
        nr /= np.linalg.norm(nr)
        beta = math.acos(max(-1.0, min(1.0, float(nr @ n3))))
        return (float(np.linalg.norm(l13)), float(np.linalg.norm(p - pb)), beta, psi)
    return (float(p[0]), float(p[1]), float(p[2]), psi)


#: Step of the central differences of :func:`error_gains` [m] (the slot map is smooth at a valid shape).
_GAIN_STEP_M = 1e-5


def error_gains(formation: Formation) -> dict[str, tuple[float, str]]:
    """How much each helicopter's slot moves when one helicopter of the mesh is off its own.

    A follower's slot is placed on its leaders' *actual* positions, so a helicopter ``j`` off by ``e``
    (wind, a transient, a late record) moves every slot downstream of it. Linearized at the formation's
    shape: ``d slot_k = sum_j G_kj e_j`` (``G_kk`` = I); an l-α slot moves with its leader (its block is I;
    a leader's yaw error, which also turns the slot, is left out), an l-l slot by the Jacobian of
    :func:`ll_slot_position` in each leader (central differences), so down a chain of l-l followers the
    blocks multiply: a follower at a distance from a short baseline swings as a lever. Returns per
    helicopter ``(g, j)``: the largest ``||G_kj||_2`` over ``j`` (1 for a leader and along l-α chains)
    and the ``j`` it comes from. Raises :class:`FormationError` as :func:`formation_shape` does.
    """
    shape = formation_shape(formation)
    blocks: dict[str, dict[str, np.ndarray]] = {}
    h = _GAIN_STEP_M
    for hid in topological_order(formation):
        s = formation.slot(hid)
        own: dict[str, np.ndarray] = {hid: np.eye(3)}
        if s.scheme == "l-alpha":
            for j, m in blocks[s.leaders[0]].items():
                own[j] = own.get(j, 0.0) + m
        elif s.scheme == "l-l":
            l1, l2, beta, _psi = s.params
            ends = [shape[s.leaders[0]], shape[s.leaders[1]]]
            for which, lead in enumerate(s.leaders):
                jac = np.empty((3, 3))
                for c in range(3):
                    plus, minus = list(ends), list(ends)
                    plus[which] = ends[which] + h * np.eye(3)[c]
                    minus[which] = ends[which] - h * np.eye(3)[c]
                    jac[:, c] = (
                        ll_slot_position(plus[0], plus[1], l1, l2, beta)
                        - ll_slot_position(minus[0], minus[1], l1, l2, beta)
                    ) / (2.0 * h)
                for j, m in blocks[lead].items():
                    own[j] = own.get(j, 0.0) + jac @ m
        blocks[hid] = own
    out: dict[str, tuple[float, str]] = {}
    for hid, chain in blocks.items():
        out[hid] = max((float(np.linalg.norm(m, 2)), j) for j, m in chain.items())
    return out
