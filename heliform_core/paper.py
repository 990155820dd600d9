"""The paper's simulation set-ups (Secs. 5.1, 5.2, 5.3) as :class:`Scenario` objects."""

from __future__ import annotations

import math

import numpy as np

from .mesh import Formation, Slot, params_from_positions
from .model import control_point
from .params import NOMINAL, HelicopterParams
from .scenario import FormationChange, Scenario, StraightPath, Vehicle, WindProfile
from .smc import PAPER_PRESET, Gains
from .trim import trim

#: The paper's lateral wind: 10 m/s along -y.
PAPER_WIND_MPS = (0.0, -10.0, 0.0)
FORWARD_MPS = (1.0, 0.0, 0.0)


def _flying(params: HelicopterParams, com: tuple[float, float, float], hid: str, **kw: float) -> Vehicle:
    x, u = trim(params, FORWARD_MPS)
    x[0:3] = com
    return Vehicle(hid, tuple(x), (float(u[0]), float(u[1]), float(u[2]), float(u[3])), **kw)


def _at_rest(params: HelicopterParams, com: tuple[float, float, float], hid: str, **kw: float) -> Vehicle:
    x = np.zeros(12)
    x[0:3] = com
    w = params.mass_kg * params.g_mps2
    u = (w, 0.0, -w * params.l_r_m, -params.k_m_m * w / params.l_t_m)
    return Vehicle(hid, tuple(x), u, **kw)


def _cp(v: Vehicle, params: HelicopterParams) -> np.ndarray:
    p, _ = control_point(np.array(v.x0), params.packed())
    return np.asarray(p)


def l_alpha(
    wind: bool = False,
    mass_scale: float = 1.0,
    duration_s: float = 30.0,
    rate_hz: float = 1000.0,
    gains: dict[str, Gains] | None = None,
    params: HelicopterParams = NOMINAL,
) -> Scenario:
    """Sec. 5.1: leader in steady 1 m/s flight along +x, follower at rest 10 m to its right."""
    leader = _flying(params, (0.0, 0.0, 5.0), "1", mass_scale=mass_scale, wind_gain=0.0)
    follower = _at_rest(params, (0.0, 10.0, 5.0), "2", mass_scale=mass_scale, wind_gain=1.0)
    formation = Formation(
        "l-alpha",
        (Slot("1", "leader"), Slot("2", "l-alpha", ("1",), (10.0, math.pi / 2, 0.0, 0.0))),
    )
    start = _cp(leader, params)
    return Scenario(
        name="l-alpha",
        vehicles=(leader, follower),
        formation=formation,
        path=StraightPath((float(start[0]), float(start[1]), float(start[2])), FORWARD_MPS),
        duration_s=duration_s,
        rate_hz=rate_hz,
        wind=WindProfile.constant(PAPER_WIND_MPS) if wind else WindProfile(),
        gains=gains or dict(PAPER_PRESET),
        params=params,
    )


def l_l(
    wind: bool = False,
    mass_scale: float = 1.0,
    duration_s: float = 30.0,
    rate_hz: float = 1000.0,
    gains: dict[str, Gains] | None = None,
    params: HelicopterParams = NOMINAL,
) -> Scenario:
    """Sec. 5.2: two leaders 5 m apart in steady flight, follower at rest 5 m behind their midpoint."""
    l1 = _flying(params, (0.0, 2.5, 5.0), "1", mass_scale=mass_scale, wind_gain=0.0)
    l2 = _flying(params, (0.0, -2.5, 5.0), "2", mass_scale=mass_scale, wind_gain=0.0)
    f3 = _at_rest(params, (-5.0, 0.0, 5.0), "3", mass_scale=mass_scale, wind_gain=1.0)
    p1, p2 = _cp(l1, params), _cp(l2, params)
    mid = 0.5 * (p1 + p2)
    formation = Formation(
        "l-l",
        (
            Slot("1", "leader", (), (0.0, 2.5, 0.0, 0.0)),
            Slot("2", "leader", (), (0.0, -2.5, 0.0, 0.0)),
            Slot("3", "l-l", ("1", "2"), (5.0, 5.0, math.pi / 2, 0.0)),
        ),
    )
    return Scenario(
        name="l-l",
        vehicles=(l1, l2, f3),
        formation=formation,
        path=StraightPath((float(mid[0]), float(mid[1]), float(mid[2])), FORWARD_MPS),
        duration_s=duration_s,
        rate_hz=rate_hz,
        wind=WindProfile.constant(PAPER_WIND_MPS) if wind else WindProfile(),
        gains=gains or dict(PAPER_PRESET),
        params=params,
    )


#: Fig. 16 topology: helicopter -> (scheme, leaders).
CUBE_TOPOLOGY: dict[str, tuple[str, tuple[str, ...]]] = {
    "1": ("leader", ()),
    "2": ("l-alpha", ("1",)),
    "3": ("l-l", ("2", "1")),
    "4": ("l-l", ("3", "1")),
    "5": ("l-alpha", ("1",)),
    "6": ("l-alpha", ("2",)),
    "7": ("l-alpha", ("4",)),
    "8": ("l-alpha", ("3",)),
}
#: Planar 5 m grid relative to helicopter 1 (x forward, y right) [m].
CUBE_GRID = {
    "7": (5, 0),
    "8": (5, 5),
    "1": (0, 0),
    "2": (0, 5),
    "4": (-5, 0),
    "3": (-5, 5),
    "5": (-10, 0),
    "6": (-10, 5),
}
#: The cube: 5-8 rise 5 m above 4, 3, 1, 2 (z is down).
CUBE_TOP = {"5": "4", "6": "3", "7": "1", "8": "2"}


def formation_from_positions(name: str, positions: dict[str, np.ndarray]) -> Formation:
    """Slots of the Fig. 16 topology whose shape is ``positions`` (relative to helicopter 1)."""
    slots = []
    for hid, (scheme, leaders) in CUBE_TOPOLOGY.items():
        params = params_from_positions(Slot(hid, scheme, leaders), positions, {})
        slots.append(Slot(hid, scheme, leaders, params if scheme != "leader" else (0.0, 0.0, 0.0, 0.0)))
    return Formation(name, tuple(slots))


def cube_positions() -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    grid = {h: np.array([float(x), float(y), 0.0]) for h, (x, y) in CUBE_GRID.items()}
    cube = dict(grid)
    for top, below in CUBE_TOP.items():
        cube[top] = grid[below] + np.array([0.0, 0.0, -5.0])
    return grid, cube


def cube(
    wind: bool = True,
    mass_scale: float = 1.0,
    duration_s: float = 35.0,
    rate_hz: float = 1000.0,
    transition_s: float = 8.0,
    gains: dict[str, Gains] | None = None,
    params: HelicopterParams = NOMINAL,
) -> Scenario:
    """Sec. 5.3: eight helicopters, planar 5 m grid -> 5 m cube at t = 0, wind up to 10 m/s at 17.5 s."""
    grid, cube_pos = cube_positions()
    vehicles = tuple(
        _flying(params, (float(p[0]), float(p[1]), 5.0 + float(p[2])), h, mass_scale=mass_scale)
        for h, p in grid.items()
    )
    vehicles = tuple(sorted(vehicles, key=lambda v: int(v.helicopter)))
    start = _cp(vehicles[0], params)
    knots = (
        ((0.0, 0.0, 0.0, 0.0), (17.5, 0.0, -10.0, 0.0), (35.0, 0.0, 0.0, 0.0)) if wind else ((0.0, 0, 0, 0),)
    )
    return Scenario(
        name="cube",
        vehicles=vehicles,
        formation=formation_from_positions("grid", grid),
        changes=(FormationChange(0.0, formation_from_positions("cube", cube_pos), transition_s),),
        path=StraightPath((float(start[0]), float(start[1]), float(start[2])), FORWARD_MPS),
        duration_s=duration_s,
        rate_hz=rate_hz,
        wind=WindProfile(knots),
        gains=gains or dict(PAPER_PRESET),
        params=params,
    )
