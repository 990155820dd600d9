"""Advice on valid missions: the transition-pace rule, against the quintic and the loop model."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from heliform import loopsim
from heliform_core.transition import QUINTIC_PEAK_ACCEL, QUINTIC_PEAK_RATE
from mission.advice import PACE_MAX_MPS, advise, corner_accels_mps2, slot_pace
from mission.columns import column as chain
from mission.load import load_file_advised, loads, parse
from mission.scenario import to_formation

ROOT = Path(__file__).resolve().parent.parent


def test_a_single_link_paces_as_the_quintic() -> None:
    m = loads(chain(2, 4.0, alpha_to_deg=180.0, l_to_m=10.0))  # l 5 -> 10 m straight behind
    a, b = (to_formation(f, m.min_separation_m) for f in m.formations)
    speed, accel = slot_pace(a, b, 4.0)["2"]
    assert speed == pytest.approx(QUINTIC_PEAK_RATE * 5.0 / 4.0, rel=1e-2)
    assert accel == pytest.approx(QUINTIC_PEAK_ACCEL * 5.0 / 16.0, rel=2e-2)
    assert slot_pace(a, b, 4.0)["1"] == (0.0, 0.0)  # the lead's slot is the virtual leader's


def test_the_examples_get_no_advice() -> None:
    for path in sorted((ROOT / "examples").glob("*.yaml")):
        assert load_file_advised(path)[1] == [], path.name


def test_the_tail_of_a_long_column_is_named_where_its_change_is_too_fast() -> None:
    text = chain(9, 6.0)
    mission, source = parse(text, "chain.yaml")
    found = advise(mission, source)
    assert len(found) == 1
    p = found[0]
    assert (p.rule, p.path, p.helicopter, p.file) == (
        "transition pace",
        "timeline[0].transition_s",
        9,
        "chain.yaml",
    )
    assert p.line == text.splitlines().index("  - {at_s: 3, formation: swung, transition_s: 6.0}") + 1
    assert "helicopter 9's slot moves at up to 9.8 m/s" in p.message and "'trail' -> 'swung'" in p.message
    # The paces add up down the column: the shorter one is fine at the same transition.
    assert advise(loads(chain(7, 6.0))) == []


def test_the_loop_model_loses_what_the_advice_flags_and_flies_its_suggestion() -> None:
    fast = loads(chain(9, 6.0))
    (p,) = advise(fast)
    suggested = float(p.message.split("a transition_s of ")[1].split(" s")[0])
    assert 6.0 < suggested < 9.0
    lost = loopsim.run(fast)
    assert lost.helicopters[9].crashed and not lost.converged
    assert all(not h.crashed for s, h in lost.helicopters.items() if s < 9)  # only the tail
    slower = loads(chain(9, suggested))
    assert advise(slower) == []
    assert max(
        v for v, _ in slot_pace(*(to_formation(f, 3.0) for f in slower.formations), suggested).values()
    ) <= (PACE_MAX_MPS)
    flown = loopsim.run(slower)
    assert flown.converged and not any(h.crashed for h in flown.helicopters.values())


def test_mission_check_prints_the_advice_and_still_passes(tmp_path: Path) -> None:
    f = tmp_path / "chain.yaml"
    f.write_text(chain(9, 6.0))
    r = subprocess.run(
        [sys.executable, "-m", "heliform", "mission", "check", str(f)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr
    assert f"warning: {f}:" in r.stderr and "[rule: transition pace]" in r.stderr


def test_gcs_upload_prints_the_advice_before_it_opens_anything(tmp_path: Path) -> None:
    f = tmp_path / "chain.yaml"
    f.write_text(chain(9, 6.0))
    r = subprocess.run(
        [sys.executable, "-m", "heliform", "gcs", "upload", str(f), "--port", "0", "--listen-s", "0.2"],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert r.returncode == 2  # nobody listening: no vehicle heard
    first, second = r.stderr.splitlines()[:2]
    assert first.startswith(f"warning: {f}:") and "[rule: transition pace]" in first
    assert "no vehicle heard" in second


def test_a_cornering_column_loads_with_its_corner_and_a_late_swing() -> None:
    m = loads(chain(5, 30.0, corner_blend_s=2.0))
    assert [t.sysid for t in m.topology] == [1, 2, 3, 4, 5]
    assert m.path.blend_s == 2.0 and len(m.path.waypoints) == 2
    assert m.timeline[0].at_s == 40.0 and m.simulation is not None and m.simulation.duration_s == 30.0
    assert [a.rule for a in advise(m)] == ["corner pace"]  # the swing is slow; the corner is not
    with pytest.raises(ValueError, match="at least 2"):
        chain(1, 6.0)


def test_a_corner_too_sharp_for_the_column_s_depth_is_named_and_its_suggestion_flies() -> None:
    sharp = loads(chain(5, 30.0, corner_blend_s=2.0))  # 4 followers deep, 1.33 m/s^2 in the corner
    (p,) = advise(sharp)
    assert (p.rule, p.path, p.helicopter) == ("corner pace", "path.waypoints[0]", 5)
    assert "accelerates at up to 1.33 m/s^2" in p.message and "4 followers deep" in p.message
    blend = float(p.message.split("a blend_s of ")[1].split(" s")[0])
    assert 2.0 < blend < 4.0
    assert corner_accels_mps2(sharp.path)[0] == pytest.approx(QUINTIC_PEAK_RATE * math.sqrt(2.0) / 2.0)
    lost = loopsim.run(sharp)
    assert lost.helicopters[5].crashed and not any(h.crashed for s, h in lost.helicopters.items() if s < 5)
    gentler = loads(chain(5, 30.0, corner_blend_s=blend))
    assert advise(gentler) == []
    flown = loopsim.run(gentler)
    assert not any(h.crashed for h in flown.helicopters.values())
    peak = max(abs(x) for s in range(2, 6) for row in flown.series[s] for x in row[1:])
    assert peak < 0.03  # every follower within 3 cm through the corner
    # A shallower column takes the sharp corner: 2 deep x 1.33^2 is within the limit.
    assert advise(loads(chain(3, 30.0, corner_blend_s=2.0))) == []


def test_the_heading_frame_flies_what_the_body_frame_loses_and_has_its_own_swing_limit() -> None:
    """control.lalpha_frame: heading — the 8-deep swing over 6 s and the 4-deep corner over 2 s that lose
    the tail in the body frame (the two tests above) fly, and the advice is quiet about them; a swing twice
    as fast is past the heading frame's own limit, and the warning gives the transition that fits it."""
    swing = loads(chain(9, 6.0, lalpha_frame="heading"))
    corner = loads(chain(5, 30.0, corner_blend_s=2.0, lalpha_frame="heading"))
    assert advise(swing) == [] and advise(corner) == []
    for mission in (swing, corner):
        flown = loopsim.run(mission)
        assert not any(h.crashed for h in flown.helicopters.values())
        n = len(mission.fleet)
        assert max(abs(x) for s in range(2, n + 1) for row in flown.series[s] for x in row[1:]) < 0.03
    (p,) = advise(loads(chain(9, 3.0, lalpha_frame="heading")))
    assert p.rule == "transition pace" and p.helicopter == 9 and "frame heading" in p.message
    assert "10 m/s^2" in p.message and "lalpha_frame: heading (" not in p.message
    assert 3.0 < float(p.message.split("a transition_s of ")[1].split(" s")[0]) < 4.5
    (body,) = advise(loads(chain(9, 6.0)))
    assert "or control.lalpha_frame: heading" in body.message
