"""``gcs.forkserver``: vehicles and agents forked from one warmed interpreter are real processes of their
own, adopted by the ground station (it waits for them and reads their exit status), with their own logs,
signals and sockets."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import wait_until
from pymavlink.dialects.v20 import common as mavlink2

from gcs.forkserver import ForkedProcess, ForkServer, ForkServerError


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ForkServer]:
    # With a fleet's own mission, as fleet up opens it (its kernels besides the default mission's).
    line4 = Path(__file__).resolve().parents[1] / "examples" / "line-4.yaml"
    s = ForkServer.open(tmp_path_factory.mktemp("forkserver") / "forkserver.log", missions=[line4])
    try:
        yield s
    finally:
        s.close()


def test_a_fork_server_that_cannot_load_its_mission_says_where_to_look(tmp_path: Path) -> None:
    log = tmp_path / "forkserver.log"
    with pytest.raises(ForkServerError, match="did not get ready") as exc:
        ForkServer.open(log, missions=[tmp_path / "gone.yaml"])
    assert str(log) in str(exc.value) and "gone.yaml" in log.read_text()


def test_a_forked_agent_runs_main_with_its_log_and_exit_status(server: ForkServer, tmp_path: Path) -> None:
    log = tmp_path / "agent-9.log"
    p = server.spawn(["-m", "agent", "--sysid", "0"], log)
    assert p.wait(timeout=30) == 2  # the agent's own argument check
    assert "--sysid must be 1..254, got 0" in log.read_text()
    help_log = tmp_path / "help.log"
    assert server.spawn(["-m", "agent", "--help"], help_log).wait(timeout=30) == 0
    assert "--zenoh-listen" in help_log.read_text()


def test_a_forked_vehicle_speaks_mavlink_and_stops_on_sigint(server: ForkServer, tmp_path: Path) -> None:
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    p: ForkedProcess | None = None
    try:
        gcs.bind(("127.0.0.1", 0))
        gcs.settimeout(0.5)
        port = gcs.getsockname()[1]
        log = tmp_path / "vehicle-7.log"
        p = server.spawn(["-m", "vehicle_sim", "--sysid", "7", f"--gcs=udpout:127.0.0.1:{port}"], log)
        mav = mavlink2.MAVLink(None)
        heard: list[int] = []

        def heartbeat() -> bool:
            try:
                data = gcs.recv(4096)
            except TimeoutError:
                return False
            msgs = mav.parse_buffer(data) or []
            heard.extend(m.get_srcSystem() for m in msgs if m.get_type() == "HEARTBEAT")
            return 7 in heard

        wait_until(heartbeat, 30.0, "vehicle 7's HEARTBEAT")
        assert p.poll() is None
        # ps and pgrep -f see the command line the usual start would have, not the fork server's
        cmdline = Path(f"/proc/{p.pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        assert f"-m vehicle_sim --sysid 7 --gcs=udpout:127.0.0.1:{port}" in cmdline
        assert "forkserver" not in cmdline
        assert Path(f"/proc/{p.pid}/comm").read_text().strip() == Path(sys.executable).name[:15]
        with pytest.raises(subprocess.TimeoutExpired):
            p.wait(timeout=0.05)
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=15) == 0
        assert "stopping" in log.read_text()
        p.send_signal(signal.SIGINT)  # gone: nothing to signal, no error
    finally:
        gcs.close()
        if p is not None and p.poll() is None:
            p.kill()
            p.wait(timeout=5)


def test_a_killed_process_reports_the_signal(server: ForkServer, tmp_path: Path) -> None:
    p = server.spawn(["-m", "vehicle_sim", "--sysid", "8", "--gcs=udpout:127.0.0.1:9"], tmp_path / "v.log")
    try:
        assert (tmp_path / "v.log").exists()  # made before its pid was told: readable at once
        wait_until(lambda: "vehicle 8" in (tmp_path / "v.log").read_text(), 30.0, "vehicle 8's start")
    finally:
        p.kill()
    assert p.wait(timeout=10) == -signal.SIGKILL


def test_only_vehicles_and_agents_are_forked(server: ForkServer, tmp_path: Path) -> None:
    assert not ForkServer.handles(["-m", "heliform", "relay"]) and ForkServer.handles(["-m", "agent"])
    with pytest.raises(ForkServerError, match=r"not a forkable module: \['-m', 'heliform'\]"):
        server.spawn(["-m", "heliform", "relay"], tmp_path / "relay.log")
    still_serving = server.spawn(["-m", "agent", "--help"], tmp_path / "again.log")
    assert still_serving.wait(timeout=30) == 0


def test_a_fleet_whose_fork_server_cannot_start_starts_its_processes_afresh(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from gcs import fleet_run
    from mission.load import load_file

    # A real fork server that fails its warm-up: the fleet's mission file is not there.
    monkeypatch.setattr(fleet_run, "mission_file", lambda run_dir, _m: run_dir / "gone.yaml")
    run = fleet_run.FleetRun(load_file(Path(__file__).parent / "data" / "gcs-pair.yaml"), tmp_path)
    run.use_fork_server = True
    assert run.open_fork_server() is None
    assert "no fork server (fork server did not get ready" in caplog.text
    assert "every vehicle and agent is started afresh" in caplog.text
    p = run._spawn(["-m", "agent", "--help"], tmp_path / "agent.log")
    assert isinstance(p, subprocess.Popen) and p.wait(timeout=30) == 0


def test_a_log_path_it_cannot_write_is_the_requests_error(server: ForkServer, tmp_path: Path) -> None:
    with pytest.raises(ForkServerError, match="No such file or directory"):
        server.spawn(["-m", "vehicle_sim", "--sysid", "9"], tmp_path / "missing-dir" / "v.log")
    p = server.spawn(["-m", "vehicle_sim", "--help"], tmp_path / "help.log")  # the server serves on
    assert p.wait(timeout=30) == 0
