"""Mission -> in-process :class:`heliform_core.scenario.Scenario` (and a per-change report of a run).

``to_scenario`` is what ``heliform mission check --simulate`` flies and what the fleet runner compares
SITL runs against:

* fleet start positions -> trimmed states (:func:`heliform_core.trim.trim`) at the path's initial
  velocity and each helicopter's start yaw, centre of mass at ``start_m``;
* formations -> :class:`~heliform_core.mesh.Formation` (ids ``str(sysid)``, angles in rad);
* timeline -> :class:`~heliform_core.scenario.FormationChange`: entries with ``at_s``, and on-command
  entries whose command has a time in ``simulation.commands`` (others are not simulated, see
  :func:`unsimulated_entries`);
* path -> ``StraightPath`` or :class:`mission.path.WaypointPath`; without ``path.start_m`` the virtual
  leader starts where the first leader's control point is, minus that leader's slot offset;
* simulation section -> wind knots, mass scale (global and per helicopter), wind gain, delay, substeps.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import cast

import numpy as np

from heliform_core.mesh import Formation, Slot, error_gains
from heliform_core.model import control_point
from heliform_core.params import NOMINAL
from heliform_core.scenario import FormationChange, Scenario, SimResult, StraightPath, Vehicle, WindProfile
from heliform_core.smc import PAPER_PRESET, Gains, preset_for_rate
from heliform_core.trim import trim

from .model import ControlSpec, FormationSpec, Mission, SimulationSpec, TimelineEntry
from .path import WaypointPath

#: Which slot parameters are angles (deg in the file, rad in the controller).
_ANGLES = {
    "leader": (False, False, False, True),
    "l-alpha": (False, True, False, True),
    "l-l": (False, False, True, True),
}


def to_formation(spec: FormationSpec, default_min_separation_m: float) -> Formation:
    """The controller's formation: helicopter ids are ``str(sysid)``, angles converted to rad."""
    slots = []
    for s in spec.slots:
        params = tuple(
            math.radians(v) if ang else v for v, ang in zip(s.params, _ANGLES[s.scheme], strict=True)
        )
        slots.append(Slot(str(s.sysid), s.scheme, tuple(str(x) for x in s.leaders), params))  # type: ignore[arg-type]
    sep = spec.min_separation_m if spec.min_separation_m is not None else default_min_separation_m
    return Formation(spec.name, tuple(slots), sep)


def mission_error_gains(mission: Mission) -> dict[str, tuple[float, str]]:
    """Per helicopter the largest :func:`heliform_core.mesh.error_gains` over the mission's formations
    (the gain and the helicopter it comes from)."""
    out: dict[str, tuple[float, str]] = {}
    for spec in mission.formations:
        for hid, g in error_gains(to_formation(spec, mission.min_separation_m)).items():
            if g[0] > out.get(hid, (0.0, ""))[0]:
                out[hid] = g
    return out


def gains_for(control: ControlSpec, schemes: Iterable[str]) -> dict[str, Gains]:
    """Gains of each scheme: the preset at the control rate, then the file's overrides."""
    out: dict[str, Gains] = {}
    override = {g.scheme: g for g in control.gains}
    for scheme in schemes:
        if scheme in override:
            g = override[scheme]
            out[scheme] = Gains(g.lam, g.k, g.delta)
        elif control.gains_preset == "paper":
            out[scheme] = PAPER_PRESET[scheme]
        else:
            out[scheme] = preset_for_rate(control.rate_hz, scheme)
    return out


def _rz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def initial_velocity_mps(mission: Mission) -> tuple[float, float, float]:
    p = mission.path
    if p.velocity_mps is not None:
        return p.velocity_mps
    assert p.start_m is not None
    return _waypoint_path(mission, p.start_m).initial_velocity_mps


def _waypoint_path(mission: Mission, start: tuple[float, float, float]) -> WaypointPath:
    p = mission.path
    return WaypointPath(
        start,
        tuple(w.to_m for w in p.waypoints),
        tuple(w.speed_mps for w in p.waypoints),
        math.radians(p.psi_deg),
        p.blend_s,
    )


def scheduled_changes(mission: Mission) -> list[tuple[float, TimelineEntry]]:
    """(time, entry) of every timeline entry the simulation flies, in time order."""
    sim = mission.simulation or SimulationSpec()
    cmd_t = {c.command: c.t_s for c in sim.commands}
    out = []
    for e in mission.timeline:
        if e.at_s is not None:
            out.append((e.at_s, e))
        elif e.on_command in cmd_t:
            out.append((cmd_t[e.on_command], e))
    return sorted(out, key=lambda x: x[0])


def unsimulated_entries(mission: Mission) -> list[TimelineEntry]:
    """On-command entries without a time in ``simulation.commands``."""
    flown = {id(e) for _, e in scheduled_changes(mission)}
    return [e for e in mission.timeline if id(e) not in flown]


def to_scenario(mission: Mission) -> Scenario:
    """The in-process scenario of a (validated) mission. See the module doc for the mapping."""
    params = NOMINAL
    sim = mission.simulation or SimulationSpec()
    topo = {t.sysid: t for t in mission.topology}
    v0 = initial_velocity_mps(mission)
    veh_cond = {v.sysid: v for v in sim.vehicles}
    vehicles = []
    for f in mission.fleet:
        x, u = trim(params, v0, math.radians(f.psi_deg))
        x[0:3] = f.start_m
        cond = veh_cond.get(f.sysid)
        ms = cond.mass_scale if cond is not None and cond.mass_scale is not None else sim.mass_scale
        wg = cond.wind_gain if cond is not None else 1.0
        vehicles.append(
            Vehicle(
                str(f.sysid),
                tuple(float(v) for v in x),
                cast(tuple[float, float, float, float], tuple(float(v) for v in u)),
                mass_scale=ms,
                wind_gain=wg,
            )
        )
    init = mission.formation(mission.initial_formation)
    yaw = math.radians(mission.path.psi_deg)
    start = mission.path.start_m
    if start is None:
        lead = next(f for f in mission.fleet if topo[f.sysid].scheme == "leader")
        vi = vehicles[[f.sysid for f in mission.fleet].index(lead.sysid)]
        cp, _ = control_point(np.array(vi.x0), params.packed())
        off = np.array(init.slot(lead.sysid).params[:3])
        s = np.asarray(cp) - _rz(yaw) @ off
        start = (float(s[0]), float(s[1]), float(s[2]))
    path: StraightPath | WaypointPath
    if mission.path.velocity_mps is not None:
        path = StraightPath(start, mission.path.velocity_mps, yaw)
    else:
        path = _waypoint_path(mission, start)
    changes = tuple(
        FormationChange(
            t, to_formation(mission.formation(e.formation), mission.min_separation_m), e.transition_s
        )
        for t, e in scheduled_changes(mission)
    )
    duration = sim.duration_s
    if duration is None:
        end = max([c.t_s + c.duration_s for c in changes] + [0.0])
        duration = max(10.0, end + 10.0)
        if isinstance(path, WaypointPath):
            duration = max(duration, path.end_time_s + 5.0)
    knots = tuple((k.t_s, *k.velocity_mps) for k in sim.wind) or ((0.0, 0.0, 0.0, 0.0),)
    schemes = sorted({t.scheme for t in mission.topology})
    return Scenario(
        name=mission.name or "mission",
        vehicles=tuple(vehicles),
        formation=to_formation(init, mission.min_separation_m),
        # The simulator only calls path.sample(t); WaypointPath has the same interface as StraightPath.
        path=cast(StraightPath, path),
        duration_s=duration,
        rate_hz=mission.control.rate_hz,
        substeps=sim.substeps,
        changes=changes,
        wind=WindProfile(cast(tuple[tuple[float, float, float, float], ...], knots)),
        gains=gains_for(mission.control, schemes),
        params=params,
        delay_ticks=sim.delay_ticks,
        log_hz=min(100.0, mission.control.rate_hz),
        lalpha_frame=mission.control.lalpha_frame,
    )


@dataclass(frozen=True)
class PhaseReport:
    """One phase of a simulated mission: the initial formation, or a change until the next one."""

    label: str
    t_start_s: float
    t_end_s: float
    peak_thrust_n: float
    peak_thrust_helicopter: str
    peak_thrust_after_1s_n: float
    """The same, ignoring the first second of the run (the start-up transient of the trimmed states)."""
    min_separation_m: float
    closest_pair: tuple[str, str]


def phase_reports(res: SimResult) -> list[PhaseReport]:
    """Peak main-rotor thrust and minimum CoM separation in each phase of a run."""
    sc = res.scenario
    changes = sorted(sc.changes, key=lambda c: c.t_s)
    bounds = [0.0] + [c.t_s for c in changes] + [float(res.t[-1]) + 1e-9]
    labels = [f"initial {sc.formation.name}"] + [
        f"-> {c.formation.name} at {c.t_s:g} s ({c.duration_s:g} s transition)" for c in changes
    ]
    pos = res.X[:, :, 0:3]
    out = []
    for k, label in enumerate(labels):
        t0, t1 = bounds[k], bounds[k + 1]
        m = (res.t >= t0) & (res.t < t1) if k + 1 < len(labels) else (res.t >= t0)
        if not np.any(m):
            continue
        thrust = res.U[m, :, 0].max(axis=0)
        i = int(np.argmax(thrust))
        best, pair = math.inf, ("", "")
        n = len(res.ids)
        for a in range(n):
            for b in range(a + 1, n):
                d = float(np.linalg.norm(pos[m, a] - pos[m, b], axis=1).min())
                if d < best:
                    best, pair = d, (res.ids[a], res.ids[b])
        late = m & (res.t >= 1.0)
        after = float(res.U[late, :, 0].max()) if np.any(late) else math.nan
        out.append(
            PhaseReport(label, t0, float(res.t[m][-1]), float(thrust[i]), res.ids[i], after, best, pair)
        )
    return out
