"""Mission -> Scenario mapping and the waypoint path (smooth corners, exact schedule)."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from heliform_core import paper
from heliform_core.scenario import StraightPath
from mission import load_file, loads, to_scenario
from mission.path import WaypointPath

ROOT = Path(__file__).resolve().parent.parent


def test_cube_mission_matches_the_papers_scenario() -> None:
    sc = to_scenario(load_file(ROOT / "examples" / "paper-cube.yaml"))
    ref = paper.cube()
    assert [v.helicopter for v in sc.vehicles] == [v.helicopter for v in ref.vehicles]
    for mine, theirs in zip(sc.vehicles, ref.vehicles, strict=True):
        # Same trimmed attitude and input; the mission flies 15 m higher (z = -10 instead of +5).
        np.testing.assert_allclose(mine.x0[3:], theirs.x0[3:], atol=1e-9)
        np.testing.assert_allclose(mine.u0, theirs.u0, atol=1e-9)
        assert mine.x0[2] - theirs.x0[2] == -15.0
    for a, b in ((sc.formation, ref.formation), (sc.changes[0].formation, ref.changes[0].formation)):
        for s in b.slots:
            np.testing.assert_allclose(a.slot(s.helicopter).params, s.params, atol=1e-5)
    assert sc.changes[0].t_s == 0.0 and sc.changes[0].duration_s == 8.0
    assert sc.wind.knots == ref.wind.knots and sc.rate_hz == 100.0 and sc.duration_s == 35.0
    assert isinstance(sc.path, StraightPath)
    np.testing.assert_allclose(np.array(sc.path.start_m) - ref.path.start_m, [0.0, 0.0, -15.0], atol=1e-9)


def test_commands_scheduled_from_the_simulation_section() -> None:
    m = load_file(ROOT / "examples" / "line-4.yaml")
    sc = to_scenario(m)
    assert [(c.t_s, c.formation.name) for c in sc.changes] == [(5.0, "echelon"), (20.0, "trail")]
    assert math.isclose(sc.changes[0].formation.slot("2").params[1], math.radians(135.0))
    no_cmd = replace(m, simulation=replace(m.simulation, commands=()))  # type: ignore[arg-type]
    assert [c.t_s for c in to_scenario(no_cmd).changes] == [5.0]


def test_mass_scale_and_wind_gain_per_helicopter() -> None:
    text = (
        (ROOT / "examples" / "line-4.yaml")
        .read_text()
        .replace(
            "  duration_s: 35\n",
            "  duration_s: 35\n  mass_scale: 1.2\n  vehicles:\n"
            "    - {sysid: 3, mass_scale: 0.9, wind_gain: 0}\n",
        )
    )
    sc = to_scenario(loads(text))
    assert [v.mass_scale for v in sc.vehicles] == [1.2, 1.2, 0.9, 1.2]
    assert [v.wind_gain for v in sc.vehicles] == [1.0, 1.0, 0.0, 1.0]


def _path() -> WaypointPath:
    return WaypointPath(
        (0.0, 0.0, -10.0),
        ((20.0, 0.0, -10.0), (20.0, 15.0, -12.0), (0.0, 15.0, -12.0)),
        (2.0, 1.5, 2.5),
        0.0,
        3.0,
    )


def test_waypoint_path_is_smooth_and_on_schedule() -> None:
    p = _path()
    dt = 1e-3
    t = np.arange(0.0, p.end_time_s + 5.0, dt)
    s = p.sample(t)
    # Derivatives are consistent (value' = rate, rate' = accel), and nothing jumps.
    np.testing.assert_allclose(np.gradient(s[:, 0, :3], dt, axis=0)[1:-1], s[1:-1, 1, :3], atol=2e-4)
    np.testing.assert_allclose(np.gradient(s[:, 1, :3], dt, axis=0)[1:-1], s[1:-1, 2, :3], atol=2e-3)
    assert np.abs(np.diff(s[:, 1, :3], axis=0)).max() < 0.01
    # Starts at speed along leg 1, rests exactly at the last waypoint.
    np.testing.assert_allclose(s[0, 1, :3], [2.0, 0.0, 0.0])
    np.testing.assert_allclose(s[-1, 0, :3], [0.0, 15.0, -12.0], atol=1e-12)
    np.testing.assert_allclose(s[-1, 1, :3], 0.0, atol=1e-12)
    # Back on the nominal schedule between blends: mid-leg 2 is exactly where constant speed puts it.
    t1, t2 = 10.0, 10.0 + math.hypot(15.0, 2.0) / 1.5
    mid = p.sample(np.array([(t1 + t2) / 2]))[0, 0, :3]
    np.testing.assert_allclose(mid, [20.0, 7.5, -11.0], atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.integers(-50, 50), st.integers(-50, 50), st.integers(1, 5)), min_size=1, max_size=4)
)
def test_waypoint_path_speed_never_exceeds_the_legs(legs: list[tuple[int, int, int]]) -> None:
    pts, speeds = [], []
    prev = (0.0, 0.0, -10.0)
    for dx, dy, v in legs:
        nxt = (prev[0] + dx + 10.0, prev[1] + dy, -10.0)
        pts.append(nxt)
        speeds.append(float(v))
        prev = nxt
    durs = [math.dist(a, b) / v for a, b, v in zip([(0.0, 0.0, -10.0), *pts], pts, speeds, strict=False)]
    assume(min(durs) > 0.0)  # a repeated waypoint is refused by the mission's validation (a zero-length leg)
    p = WaypointPath((0.0, 0.0, -10.0), tuple(pts), tuple(speeds), 0.0, min(2.0, min(durs)))
    s = p.sample(np.linspace(0.0, p.end_time_s + 1.0, 4000))
    speed = np.linalg.norm(s[:, 1, :3], axis=1)
    assert speed.max() <= max(speeds) + 1e-9
    np.testing.assert_allclose(s[-1, 0, :3], pts[-1], atol=1e-9)


def test_waypoint_mission_simulates() -> None:
    from heliform_core.scenario import run

    text = (
        (ROOT / "examples" / "line-4.yaml")
        .read_text()
        .replace(
            "velocity_mps: [1, 0, 0]",
            "start_m: [0.0024, 0.0279, -11]\n  waypoints:\n    - {to_m: [30, 0, -11], speed_mps: 1}\n"
            "    - {to_m: [30, 20, -11], speed_mps: 1}\n  blend_s: 4",
        )
        .replace("duration_s: 35", "duration_s: 25")
    )
    sc = to_scenario(loads(text))
    assert isinstance(sc.path, WaypointPath)
    res = run(sc)
    assert np.isfinite(res.X).all() and res.min_separation_m > 4.0


def test_the_mission_s_l_alpha_frames_are_the_kernels() -> None:
    """The file's vocabulary (mission.model, which imports nothing) names exactly the frames the kernels
    know, and a mission's frame reaches the simulated scenario."""
    from heliform_core.io import LALPHA_FRAMES as KERNEL_FRAMES
    from mission.model import LALPHA_FRAMES

    assert LALPHA_FRAMES == KERNEL_FRAMES
    m = load_file(ROOT / "examples" / "column-9.yaml")
    assert m.control.lalpha_frame == "heading" and to_scenario(m).lalpha_frame == "heading"
