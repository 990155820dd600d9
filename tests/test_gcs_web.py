"""``heliform gcs web`` in a real headless Chromium (Playwright) against a two-helicopter SITL fleet.

The page must show both helicopters, move their markers as they fly, change the formation from its button
(checked in the agents' own Zenoh status, not in the page), refuse a command without the token (HTTP 403,
nothing sent) and leave a screenshot in ``test-artifacts/web-view.png``.
"""

from __future__ import annotations

import asyncio
import json
import re
import shutil
import socket
import time
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest

from gcs import cli

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None)
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _post(url: str, body: dict[str, Any], token: str | None) -> tuple[int, dict[str, Any]]:
    headers = {"Content-Type": "application/json"}
    if token is not None:
        headers["X-Heliform-Token"] = token
    req = urllib.request.Request(url, data=json.dumps(body).encode(), headers=headers, method="POST")
    try:
        with urllib.request.urlopen(req, timeout=10) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as exc:
        with exc:
            return exc.code, json.loads(exc.read())


def test_cli_prints_the_url_with_the_token_and_writes_the_token_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    token_file = tmp_path / "token"
    argv = ["web", "--port", "0", "--gcs-port", "0", "--duration", "0.3", "--token-file", str(token_file)]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    m = re.search(r"http://127\.0\.0\.1:(\d+)/#token=([\w-]+)", out)
    assert m, out
    assert token_file.read_text().strip() == m.group(2)
    assert token_file.stat().st_mode & 0o077 == 0
    with pytest.raises(SystemExit) as bad:  # refused by the argument parser, before anything binds
        cli.main(["web", "--rate-hz", "0"])
    assert bad.value.code == 2 and "argument --rate-hz: must be a positive rate" in capsys.readouterr().err


async def _start_web(f: Any, token: str, **cfg: Any) -> tuple[Any, list[str]]:
    from gcs.agents import AgentStatusFeed
    from gcs.fleet import FleetClient
    from gcs.web import WebConfig, WebServer

    client = await FleetClient.open("127.0.0.1", 0)
    sent: list[str] = []
    send = client.link.send

    def spy(msg: Any, sysid: int) -> None:  # every message the web view sends, by type
        sent.append(msg.get_type())
        send(msg, sysid)

    client.link.send = spy  # type: ignore[method-assign]
    feed = None
    try:
        await f.forward_to(client.link.port)
        feed = AgentStatusFeed(f.run.fleet_name, f.zenoh_endpoints)
        config = WebConfig(port=0, fleet=f.run.fleet_name, zenoh_connect=tuple(f.zenoh_endpoints), **cfg)
        srv = await WebServer.start(client, config, token, feed)
    except BaseException:
        client.link.close()
        if feed is not None:
            feed.close()
        raise
    return srv, sent


async def _stop_web(srv: Any) -> None:
    await srv.close()
    srv.client.link.close()
    srv.feed.close()


@pytest.mark.timeout(180)
def test_formation_commands_at_the_vehicles_speed_are_flown_and_at_another_refused(tmp_path: Path) -> None:
    from gcs.sitl import SitlFleet
    from gcs.webview import new_token

    token = new_token()
    mission = ROOT / "tests" / "data" / "gcs-pair.yaml"
    echelon = {"action": "formation", "formation": "echelon"}

    async def post_at(f: Any, speed: float | None) -> tuple[int, dict[str, Any]]:
        srv, _sent = await _start_web(f, token, speed=speed, mission=mission)
        try:
            await srv.client.wait_for_vehicles(f.sysids, timeout_s=15)
            return await asyncio.to_thread(_post, f"http://127.0.0.1:{srv.port}/api/command", echelon, token)
        finally:
            await _stop_web(srv)

    async def main() -> None:
        async with await SitlFleet.up(mission, tmp_path / "fleet", speed=0.5) as f:
            await f.upload()
            await f.start(lead_s=1.0)
            await f.wait_for_formation(tolerance_m=1.0, tolerance_rad=0.3, timeout_s=60, formation="trail")
            # A view at speed 1 sends the wall clock as the instant: months ahead of this fleet's clock.
            status, doc = await post_at(f, 1.0)
            assert status == 200 and doc["ok"] is False, doc
            why = "the sender's --speed or clock is not the fleet's"
            assert all(why in text for text in doc["failed"].values()), doc
            assert set(doc["failed"]) == {"1", "2"}, doc
            assert f.agents().agents[2].doc.get("formation") == "trail"
            # Without a speed the view reads the vehicles' HF_SIM_SPEED (0.5).
            status, doc = await post_at(f, None)
            assert status == 200 and doc["ok"] is True, doc
            await f.wait_for_formation(tolerance_m=1.0, tolerance_rad=0.3, timeout_s=60, formation="echelon")
            # So does `heliform gcs formation` (its own event loop: in a thread).
            port = _free_udp_port()
            await f.forward_to(port)
            argv = ["formation", "trail", "--port", str(port), "--sysids", "1", "2", "--lead-s", "1"]
            assert await asyncio.to_thread(cli.main, argv) == 0
            await f.wait_for_formation(tolerance_m=1.0, tolerance_rad=0.3, timeout_s=60, formation="trail")

    asyncio.run(main())


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium (apt-get install chromium)")
@pytest.mark.sitl_mission("tests/data/gcs-pair.yaml")
@pytest.mark.timeout(240)
def test_web_view_in_chromium_shows_moves_and_commands_the_fleet(sitl_fleet: Any, tmp_path: Path) -> None:
    playwright_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    from gcs.webview import new_token

    sitl_fleet.upload()
    sitl_fleet.start(lead_s=1.0)
    token = new_token()
    srv, sent = sitl_fleet.call(lambda f: _start_web(f, token))
    base = f"http://127.0.0.1:{srv.port}"
    try:
        # commands without the right token: 403 over plain HTTP, and nothing sent to any vehicle
        for bad in (None, "", token[:-2] + "xx"):
            status, doc = _post(f"{base}/api/command", {"action": "land"}, bad)
            assert status == 403 and doc["ok"] is False, (status, doc)
        assert not [t for t in sent if t.startswith("COMMAND")] and srv.commands_sent == 0
        state = json.loads(urllib.request.urlopen(f"{base}/api/state", timeout=10).read())
        assert state["schema"] == 1 and state["commands"] is True and "token" not in json.dumps(state)

        sitl_fleet.wait_for_formation(tolerance_m=1.0, tolerance_rad=0.3, timeout_s=60, formation="trail")
        with playwright_api.sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"),
                executable_path=CHROMIUM,
                args=CHROMIUM_ARGS,
                headless=True,
                bypass_csp=True,  # the page's CSP forbids eval, which the test's own probes use
                viewport={"width": 1280, "height": 1000},
            )
            try:
                _drive_the_page(ctx, base, token, sitl_fleet, sent, tmp_path)
            finally:
                ctx.close()
    finally:
        sitl_fleet.call(lambda f: _stop_web(srv))


def _drive_the_page(
    ctx: Any, base: str, token: str, sitl_fleet: Any, sent: list[str], tmp_path: Path
) -> None:
    page = ctx.new_page()
    page.set_default_timeout(20_000)
    dialogs: list[str] = []
    page.on("dialog", lambda d: (dialogs.append(d.message), d.accept()))
    page.goto(f"{base}/#token={token}")
    # every helicopter on both views and in the table
    page.wait_for_function("window.heliform.frame && window.heliform.frame.vehicles.length === 2")
    for view in ("top", "side"):
        for s in (1, 2):
            page.wait_for_selector(f"#{view}-marker-{s}", state="attached")
    assert page.locator("#status tbody tr").count() == 2
    assert page.locator("#status tbody tr[data-sysid='2'] td").nth(5).inner_text() == "l-alpha"
    # An agent late on its ticks is marked in its mode cell (drawn and read in one go: frames keep coming).
    cells = page.evaluate(
        "() => { const f = window.heliform.frame;"
        " drawTable({...f, vehicles: f.vehicles.map(r => ({...r, late_pct: r.sysid === 2 ? 34 : 0.4}))});"
        " const mode = (s) => document.querySelector(`#status tbody tr[data-sysid='${s}'] td:nth-child(2)`);"
        " return [1, 2].map(mode).map(td => [td.textContent, td.className]); }"
    )
    assert cells[1][0].endswith(" · late 34 %") and cells[1][1] == "late", cells
    assert "late" not in cells[0][0] and cells[0][1] == "", cells

    # live: >= 10 Hz frames, and the markers move as the helicopters fly (1 m/s north)
    f0, t0 = page.evaluate("[window.heliform.frames, performance.now()]")
    page.wait_for_function(f"window.heliform.frames >= {f0 + 20}", timeout=5_000)
    f1, t1 = page.evaluate("[window.heliform.frames, performance.now()]")
    rate_hz = (f1 - f0) / ((t1 - t0) / 1000.0)
    assert rate_hz >= 8.0, rate_hz  # 10 Hz pushed; a little slack for a busy 2-core machine

    def north() -> list[float]:
        return [float(page.get_attribute(f"#top-marker-{s}", "data-north-m") or "nan") for s in (1, 2)]

    before = north()
    page.wait_for_function(
        "([a, b]) => [1, 2].every((s, i) => Math.abs(Number(document.getElementById(`top-marker-${s}`)"
        ".dataset.northM) - [a, b][i]) > 1.0)",
        arg=before,
        timeout=15_000,
    )
    after = north()
    assert all(a - b > 1.0 for a, b in zip(after, before, strict=True)), (before, after)

    # a formation change from the page, with confirmation, seen in the agents' own status
    button = page.locator("button[data-formation='echelon']")
    button.wait_for(timeout=20_000)
    assert button.is_enabled()
    button.click()
    page.wait_for_function(
        "document.getElementById('cmd-result').textContent.startsWith('ok for vehicle(s) 1, 2')",
        timeout=15_000,
    )
    assert dialogs == ['Change every helicopter to formation "echelon"?']
    assert sent.count("COMMAND_INT") >= 2  # one heliform fleet command per agent
    deadline = time.monotonic() + 15
    while True:
        agents = sitl_fleet.agents().agents
        if all(agents[s].doc.get("formation") == "echelon" for s in (1, 2)):
            break
        assert time.monotonic() < deadline, {s: a.doc.get("formation") for s, a in agents.items()}
        time.sleep(0.1)  # polling the agents' status; the deadline bounds it
    page.wait_for_function(
        "window.heliform.frame.vehicles.every(v => v.formation === 'echelon')"
        " && window.heliform.frame.vehicles.some(v => v.ghost_ned_m)",
        timeout=10_000,
    )
    page.wait_for_selector("#events li.command")
    # ... and flown, over MAVLink: echelon puts the follower 5 m at 135 deg, 3.5 m abeam of the leader
    deadline = time.monotonic() + 25
    while True:
        p1, p2 = (sitl_fleet.vehicle(s).position_ned_m for s in (1, 2))
        if abs(p2[1] - p1[1]) > 3.2:
            break
        assert time.monotonic() < deadline, (p1, p2)
        time.sleep(0.1)  # polling the GCS's positions; the deadline bounds it
    page.wait_for_function(  # the page shows it too: marker 2 abeam of marker 1 in the top view
        "Math.abs(Number(document.getElementById('top-marker-2').dataset.eastM)"
        " - Number(document.getElementById('top-marker-1').dataset.eastM)) > 3.2",
        timeout=5_000,
    )
    shot = tmp_path / "web-view.png"
    page.screenshot(path=str(shot), full_page=True)
    artifacts = ROOT / "test-artifacts"
    artifacts.mkdir(exist_ok=True)
    shutil.copyfile(shot, artifacts / "web-view.png")
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000

    # the same page without the token is read-only
    ro = ctx.new_page()
    ro.goto(f"{base}/")
    ro.wait_for_selector("button[data-formation='echelon']", state="attached")
    assert ro.locator("#land").is_disabled() and ro.locator("button[data-formation='echelon']").is_disabled()
    ro.close()
