"""The web view's pure part: the frame builder, ghost slots, events, the token and command checks."""

from __future__ import annotations

import json
import math

import pytest

from gcs.agents import AgentStatusTable
from gcs.link import FleetView, VehicleHealth
from gcs.webview import (
    CommandError,
    WebCommand,
    WebModel,
    build_frame,
    ghost_position,
    host_allowed,
    link_quality,
    new_token,
    parse_command,
    token_ok,
)


def test_token_check_accepts_only_the_exact_token() -> None:
    tok = new_token()
    assert len(tok) >= 40 and new_token() != tok
    assert token_ok(tok, tok)
    assert not token_ok(tok, tok[:-1])
    assert not token_ok(tok, tok + "x")
    assert not token_ok(tok, None)
    assert not token_ok(tok, "")
    assert not token_ok("", "")


def test_commands_are_parsed_strictly() -> None:
    names = ("trail", "echelon")
    assert parse_command({"action": "formation", "formation": "echelon"}, names) == WebCommand(
        "formation", "echelon"
    )
    assert parse_command({"action": "hold"}, names) == WebCommand("hold")
    assert parse_command({"action": "land"}) == WebCommand("land")
    for bad, why in (
        (
            {"action": "formation", "formation": "diamond"},
            "unknown formation 'diamond'; known: echelon, trail",
        ),
        ({"action": "formation"}, "needs a formation name"),
        ({"action": "hold", "formation": "trail"}, "takes no formation"),
        ({"action": "arm"}, "action must be one of"),
        ({"action": "land", "sysids": [1]}, "unknown key(s): sysids"),
        (["land"], "JSON object"),
    ):
        with pytest.raises(CommandError, match=why.replace("(", r"\(").replace(")", r"\)")):
            parse_command(bad, names)


def test_a_loopback_server_answers_only_loopback_host_names() -> None:
    assert host_allowed("127.0.0.1:8080", "127.0.0.1")
    assert host_allowed("localhost:8080", "127.0.0.1")
    assert host_allowed("[::1]:8080", "127.0.0.1")
    assert not host_allowed("evil.example:8080", "127.0.0.1")
    assert not host_allowed(None, "127.0.0.1")
    assert host_allowed("fleet.lan:8080", "0.0.0.0")


def test_link_quality() -> None:
    assert link_quality(None, 0.0) == "none"
    assert link_quality(0.2, 0.0) == "ok"
    assert link_quality(0.2, 7.0) == "degraded"
    assert link_quality(2.0, 0.0) == "degraded"
    assert link_quality(4.0, 0.0) == "lost"


def test_ghost_of_an_l_alpha_follower_is_its_desired_slot() -> None:
    lead = (0.0, 0.0, -10.0)
    own = (-5.0, 0.0, -10.0)  # l = 5, alpha = 180 deg behind a leader heading north
    # echelon wants alpha = 135 deg: e = y - y_d = (0, pi - 3 pi / 4, 0, 0)
    errors = {"l12": 0.0, "alpha12": math.pi / 4, "z12": 0.0, "psi2": 0.0}
    g = ghost_position("l-alpha", [1], errors, own, {1: lead, 2: own}, {1: 0.0, 2: 0.0})
    assert g == pytest.approx((5 * math.cos(3 * math.pi / 4), 5 * math.sin(3 * math.pi / 4), -10.0), abs=1e-3)
    # zero error: the ghost is where the follower is; a turned leader turns the slot with it
    zero = dict.fromkeys(errors, 0.0)
    assert ghost_position("l-alpha", [1], zero, own, {1: lead}, {1: 0.0}) == pytest.approx(own)
    east = ghost_position("l-alpha", [1], errors, (0.0, -5.0, -10.0), {1: lead}, {1: math.pi / 2})
    assert east == pytest.approx(
        (-5 * math.sin(3 * math.pi / 4), 5 * math.cos(3 * math.pi / 4), -10.0), abs=1e-3
    )


def test_ghost_of_a_leader_and_unknown_cases() -> None:
    errs = {"x1": 0.5, "y1": -1.0, "z1": 0.25, "psi1": 0.0}
    assert ghost_position("leader", [], errs, (10.0, 0.0, -10.0), {}, {}) == pytest.approx((9.5, 1.0, -10.25))
    assert ghost_position("l-alpha", [1], errs, (0.0, 0.0, 0.0), {}, {}) is None  # leader unheard
    assert ghost_position(None, [], errs, (0.0, 0.0, 0.0), {}, {}) is None
    assert ghost_position("leader", [], None, (0.0, 0.0, 0.0), {}, {}) is None
    nan = {"x1": math.nan, "y1": 0.0, "z1": 0.0, "psi1": 0.0}
    assert ghost_position("leader", [], nan, (0.0, 0.0, 0.0), {}, {}) is None


def _view(now: float, modes: dict[int, int]) -> FleetView:
    view = FleetView()
    for s, mode in modes.items():
        v = VehicleHealth(s, ("127.0.0.1", 5000 + s), last_heartbeat_s=now, mode=mode, armed=True)
        v.position_ned_m = (-5.0 * (s - 1), 0.0, -10.0)
        v.received = 100
        view.vehicles[s] = v
    return view


def _agent(table: AgentStatusTable, sysid: int, now: float, **doc: object) -> None:
    base = {"sysid": sysid, "status": "flying", "formation": "trail", "started": True}
    table.on_sample(f"heliform/sitl/{sysid}/status", json.dumps({**base, **doc}).encode(), now)


def test_frame_has_every_vehicle_with_ghost_trail_history_and_events() -> None:
    model = WebModel()
    agents = AgentStatusTable()
    t = 100.0
    view = _view(t, {1: 2, 2: 2})
    model.on_attitude(1, 0.0)
    model.on_attitude(2, 0.1)
    for k in range(5):  # 5 updates, 0.25 s apart: 5 trail points, 5 error samples
        now = t + 0.25 * k
        for v in view.vehicles.values():
            v.last_heartbeat_s = now
            v.position_ned_m = (v.position_ned_m[0] + 0.25, 0.0, -10.0)
        _agent(
            agents,
            1,
            now,
            role="leader",
            leaders=[],
            lost_leaders=[],
            error={"x1": 0, "y1": 0, "z1": 0, "psi1": 0},
        )
        err2 = {"l12": 0.1, "alpha12": math.pi / 4, "z12": 0.0, "psi2": math.nan}
        _agent(agents, 2, now, role="l-alpha", leaders=[1], lost_leaders=[], error=err2)
        assert model.update(view, agents, now) == []
    frame = build_frame(view, agents, model, now, seq=7, fleet="sitl", gcs_port=14550, formations=["trail"])
    text = json.dumps(frame, allow_nan=False)  # NaN-free: the page's JSON.parse must take it
    assert json.loads(text)["seq"] == 7
    rows = {r["sysid"]: r for r in frame["vehicles"]}
    assert sorted(rows) == [1, 2]
    assert rows[1]["role"] == "leader" and rows[2]["leaders"] == [1]
    assert rows[1]["link"] == "ok" and rows[2]["yaw_rad"] == 0.1
    assert len(rows[2]["trail_ned_m"]) == 5 and rows[2]["trail_ned_m"][-1] == [-5.0 + 1.25, 0.0, -10.0]
    assert len(rows[2]["error_history"]) == 5 and "psi2" not in rows[2]["error_history"][0][1]
    assert rows[2]["errors"]["psi2"] is None and rows[2]["errors"]["l12"] == 0.1
    assert rows[1]["ghost_ned_m"] == rows[1]["position_ned_m"]
    assert rows[2]["ghost_ned_m"] is None  # psi2 is NaN: no ghost rather than a wrong one
    assert frame["formations"] == ["trail"] and frame["events"] == []


def test_events_for_failsafe_leader_loss_and_link_loss() -> None:
    model = WebModel()
    agents = AgentStatusTable()
    view = _view(0.0, {1: 2, 2: 2})
    _agent(agents, 2, 0.0, role="l-alpha", leaders=[1], lost_leaders=[])
    assert model.update(view, agents, 0.0) == []
    view.vehicles[2].mode = 3
    _agent(agents, 2, 0.5, role="l-alpha", leaders=[1], lost_leaders=[1])
    view.vehicles[2].last_heartbeat_s = 0.5
    evs = model.update(view, agents, 0.5)
    assert [(e.kind, e.text) for e in evs] == [
        ("failsafe", "vehicle 2: FAILSAFE_HOLD"),
        ("leader_lost", "agent 2: lost leader 1"),
    ]
    assert model.update(view, agents, 0.6) == []  # nothing new, nothing logged
    evs = model.update(view, agents, 3.4)  # vehicle 1's heartbeat is 3.4 s old, vehicle 2's 2.9 s
    assert [(e.kind, e.sysid) for e in evs] == [("link_lost", 1)]
    view.vehicles[2].mode = 1
    view.vehicles[2].last_heartbeat_s = 4.0
    _agent(agents, 2, 4.0, role="l-alpha", leaders=[1], lost_leaders=[])
    kinds = [e.kind for e in model.update(view, agents, 4.0)]
    assert kinds == ["failsafe", "leader_back"]
    frame = build_frame(view, agents, model, 4.0, seq=1, fleet="sitl", gcs_port=1)
    assert [e["id"] for e in frame["events"]] == [1, 2, 3, 4, 5]
    assert frame["events"][-1]["text"] == "agent 2: leader 1 back"


def test_the_web_views_pure_part_imports_no_io() -> None:
    import ast
    from pathlib import Path

    import gcs.webview

    tree = ast.parse(Path(gcs.webview.__file__).read_text())
    names = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    names |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    forbidden = ("aiohttp", "asyncio", "socket", "zenoh", "time", "threading")
    assert not {m for m in names if m.split(".")[0] in forbidden}, names


def test_the_page_marks_late_agents_at_the_tables_threshold() -> None:
    import re
    from pathlib import Path

    from gcs.status import LATE_SHOWN_PCT

    js = (Path(__file__).resolve().parents[1] / "gcs" / "web_static" / "app.js").read_text()
    (value,) = re.findall(r"const LATE_SHOWN_PCT = ([0-9.]+);", js)
    assert float(value) == LATE_SHOWN_PCT  # the page and the text tables flag the same agents
