"""Command-line values (``--speed``, ``--duration``, ``--gcs-port``, ``--flight-s``, Zenoh endpoints): a bad
one is refused by name before anything starts, and a router that cannot listen says why."""

from __future__ import annotations

import argparse
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from agent.cli import main as agent_main
from agent.router import main as router_main
from agent.zenoh_link import check_endpoint
from gcs.cli import main as gcs_main
from gcs.fleet_cli import main as fleet_main
from heliform_core import cliargs

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "inf", "1e6"])
def test_fleet_up_refuses_a_bad_speed(bad: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        fleet_main(["up", str(ROOT / "examples" / "line-4.yaml"), "--speed", bad, "--run-dir", str(tmp_path)])
    assert exc.value.code == 2
    assert "argument --speed: speed must be" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing was started


@pytest.mark.parametrize("bad", ["0", "-0.5", "nan"])
def test_agent_refuses_a_bad_speed(bad: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        agent_main(["--sysid", "1", "--speed", bad])
    assert exc.value.code == 2
    assert "argument --speed: speed must be" in capsys.readouterr().err


@pytest.mark.parametrize("bad", ["-1", "nan", "inf", "soon"])
def test_agent_and_fleet_up_refuse_a_bad_wind_time_constant(
    bad: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line4 = str(ROOT / "examples" / "line-4.yaml")
    for main, argv in (
        (agent_main, ["--sysid", "1"]),
        (fleet_main, ["up", line4, "--run-dir", str(tmp_path)]),
    ):
        with pytest.raises(SystemExit) as exc:
            main([*argv, f"--wind-tau={bad}"])
        assert exc.value.code == 2
        assert "argument --wind-tau:" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing was started


@pytest.mark.parametrize("argv", [["--speed", "0"], ["--speed", "auto"], ["--max", "0"], ["--repeat", "0"]])
def test_fleet_bench_refuses_a_bad_speed_size_or_count(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:  # (auto is fleet up's: a bench flies the speed it is given)
        fleet_main(["bench", *argv])
    assert exc.value.code == 2
    assert f"argument {argv[0]}:" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("flag", "bad"),
    [
        ("--duration", "-1"),
        ("--duration", "0"),
        ("--duration", "nan"),
        ("--duration", "x"),
        ("--gcs-port", "70000"),
    ],
)
def test_fleet_up_refuses_a_bad_duration_or_port(
    flag: str, bad: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # (--duration 0 used to fly the mission's default duration; -1 brought the fleet up to fly nothing)
    with pytest.raises(SystemExit) as exc:
        fleet_main(["up", str(ROOT / "examples" / "line-4.yaml"), flag, bad, "--run-dir", str(tmp_path)])
    assert exc.value.code == 2
    assert f"argument {flag}:" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_fleet_bench_refuses_a_bad_flight_time(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        fleet_main(["bench", "--flight-s", "-5"])
    assert exc.value.code == 2
    assert "argument --flight-s: must be a positive number of seconds" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("endpoint", "listen", "ok"),
    [
        ("tcp/127.0.0.1:7447", False, True),
        ("tcp/127.0.0.1:0", True, True),  # listen: the OS picks the port
        ("tcp/127.0.0.1:0", False, False),  # connect: no such port
        ("tcp/[::1]:7447#iface=lo", False, True),
        ("udp/10.0.0.1:7447?rel=0", False, True),
        ("unixsock-stream/tmp/zenoh.sock", True, True),
        ("foo", True, False),
        ("tcp/", False, False),
        ("tcp/127.0.0.1", False, False),
        ("tcp/127.0.0.1:notaport", False, False),
        ("tcp/127.0.0.1:70000", True, False),
        ("tcp/:7447", False, False),
    ],
)
def test_zenoh_endpoints_are_checked_by_form(endpoint: str, listen: bool, ok: bool) -> None:
    if ok:
        check_endpoint(endpoint, "endpoint", listen)
    else:
        with pytest.raises(ValueError, match=re.escape(repr(endpoint))):
            check_endpoint(endpoint, "endpoint", listen)


def test_agent_and_router_refuse_a_bad_endpoint_by_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert agent_main(["--sysid", "1", "--zenoh-connect", "tcp/127.0.0.1:notaport"]) == 2
    assert "zenoh connect endpoint 'tcp/127.0.0.1:notaport'" in capsys.readouterr().err
    assert router_main(["--listen", "foo"]) == 2
    assert "zenoh listen endpoint 'foo'" in capsys.readouterr().err


def test_a_router_whose_port_is_taken_says_so_and_exits() -> None:
    held = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        proc = subprocess.run(
            [sys.executable, "-m", "heliform", "router", "--listen", f"tcp/127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=60,
            cwd=ROOT,
        )
    finally:
        held.close()
    assert proc.returncode == 2
    assert f"heliform router: cannot open the router on tcp/127.0.0.1:{port}" in proc.stderr
    assert "Address already in use" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(
    "argv",
    [
        ["status", "--port", "70000"],
        ["log", "--duration", "-1"],
        ["web", "--port", "-5"],
        ["start", "--lead-s", "-1"],
        ["start", "--speed", "0"],
        ["formation", "trail", "--speed", "1e9"],
        ["formation", "trail", "--transition-s", "nan"],
        ["upload", "x.yaml", "--sysids", "0"],
        ["status", "--count", "0"],
        ["upload", "x.yaml", "--listen-s", "-1"],
        ["status", "--zenoh-connect", "foo"],
        ["web", "--zenoh-connect", "tcp/127.0.0.1:notaport"],
    ],
)
def test_gcs_refuses_a_bad_value_by_name(
    argv: list[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)  # `gcs log` writes its .tlog into the working directory
    with pytest.raises(SystemExit) as exc:
        gcs_main(argv)
    assert exc.value.code == 2
    flag = next(a for a in argv if a.startswith("--"))
    assert f"argument {flag}:" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())  # nothing bound, nothing written


def test_argument_types_accept_the_edges_and_refuse_past_them() -> None:
    assert cliargs.port_number("0") == 0 and cliargs.port_number("65535") == 65535
    assert cliargs.sysid("1") == 1 and cliargs.sysid("254") == 254
    assert cliargs.non_negative_s("0") == 0.0 and cliargs.positive_s("1e-3") == 1e-3
    assert cliargs.positive_hz("100") == 100.0 and cliargs.positive_int("1") == 1
    assert cliargs.speed("0.25") == 0.25 and cliargs.speed_or_auto("auto") == "auto"
    for kind, bad in [
        (cliargs.port_number, "65536"),
        (cliargs.sysid, "255"),
        (cliargs.positive_s, "0"),
        (cliargs.positive_s, "inf"),
        (cliargs.non_negative_s, "-1e-9"),
        (cliargs.positive_hz, "-1"),
        (cliargs.positive_int, "1.5"),
        (cliargs.speed, "nan"),
        (cliargs.speed_or_auto, "Auto"),
    ]:
        with pytest.raises(argparse.ArgumentTypeError, match=re.escape(bad)):
            kind(bad)


@pytest.mark.parametrize(
    "argv",
    [
        ["relay", "--udp", "127.0.0.1:0=127.0.0.1:9", "--duration", "-1"],
        ["sweep", "--rate", "0"],
        ["sweep", "--duration", "-2"],
        ["sim", "l-alpha", "--substeps", "0"],
    ],
)
def test_relay_sweep_and_sim_refuse_a_bad_value_by_name(argv: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "heliform", *argv], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    flag = next(a for a in argv if a.startswith("--") and a != "--udp")
    assert proc.returncode == 2 and f"argument {flag}:" in proc.stderr, proc.stderr


def test_fleet_up_refuses_an_unusable_signing_key_or_a_taken_gcs_port_before_starting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    line4 = str(ROOT / "examples" / "line-4.yaml")
    run_dir = tmp_path / "run"
    key = tmp_path / "key"
    key.write_text("nothex\n")
    for extra, says in (
        (["--signing-key", str(tmp_path / "missing")], "--signing-key: signing key file"),
        (["--signing-key", str(key)], "not hexadecimal"),
        (["--signing-key", str(key), "--impair", "0.1,10,5"], "--signing-key and --impair together"),
    ):
        assert fleet_main(["up", line4, "--run-dir", str(run_dir), *extra]) == 2
        err = capsys.readouterr().err
        assert says in err and "Traceback" not in err
        assert not run_dir.exists()  # nothing was started
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        assert fleet_main(["up", line4, "--run-dir", str(run_dir), "--gcs-port", str(port)]) == 2
    err = capsys.readouterr().err
    assert f"--gcs-port {port}: cannot listen on udp 127.0.0.1:{port}" in err and "Traceback" not in err
    assert not run_dir.exists()


def test_gcs_formation_checks_its_mission_file_before_it_listens(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as free:
        free.bind(("127.0.0.1", 0))
        port = str(free.getsockname()[1])
    line4 = str(ROOT / "examples" / "line-4.yaml")
    listen = ["--port", port, "--listen-s", "30"]  # no fleet: a check after listening would wait 30 s
    assert gcs_main(["formation", "trail", *listen, "--mission", str(tmp_path / "missing.yaml")]) == 2
    assert "missing.yaml" in capsys.readouterr().err
    assert gcs_main(["formation", "nosuch", *listen, "--mission", line4]) == 2
    err = capsys.readouterr().err
    assert "line-4.yaml: unknown formation 'nosuch'; known: echelon, trail" in err


def test_gcs_names_the_port_it_cannot_listen_on(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        assert gcs_main(["status", "--port", str(port), "--listen-s", "0.5"]) == 2
    err = capsys.readouterr().err
    assert f"udp 127.0.0.1:{port}:" in err and "in use" in err


def test_a_router_with_an_unusable_credentials_file_says_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "creds"
    bad.write_text("no colon here\n")
    for path in (tmp_path / "missing", bad):
        assert router_main(["--listen", "tcp/127.0.0.1:0", "--auth", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"heliform router: zenoh credentials file {path}") and "Traceback" not in err


def test_a_relay_whose_listen_port_is_taken_names_it(capsys: pytest.CaptureFixture[str]) -> None:
    from heliform.relay import main as relay_main

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        rule = f"127.0.0.1:{port}=127.0.0.1:9"
        assert relay_main(["--udp", rule, "--duration", "1"]) == 2
    err = capsys.readouterr().err
    assert f"heliform relay: cannot listen on udp 127.0.0.1:{port}: Address already in use" in err


def test_plot_refuses_a_marker_interval_that_is_not_positive(capsys: pytest.CaptureFixture[str]) -> None:
    from heliform.plot_cli import main as plot_main

    for bad in ("0", "-1"):
        with pytest.raises(SystemExit) as exc:
            plot_main([str(ROOT), "--marker-s", bad])
        assert exc.value.code == 2
        assert "argument --marker-s: must be a positive number of seconds" in capsys.readouterr().err


def test_fleet_up_gives_every_agent_its_wind_time_constant(tmp_path: Path) -> None:
    from gcs.fleet_run import FleetRun
    from gcs.impaired import ImpairedFleetRun
    from heliform_core.impair import Impairment
    from mission.load import load_file

    mission = load_file(ROOT / "examples" / "line-4.yaml")
    for run in (FleetRun(mission, tmp_path), ImpairedFleetRun(mission, tmp_path, Impairment(loss=0.1))):
        run.members[2].onboard_url = "udpin:127.0.0.1:14542"
        if isinstance(run, ImpairedFleetRun):
            for s in run.members:
                run.agent_vehicle_url[s] = f"udpout:127.0.0.1:{14540 + s}"
                run.zenoh_via[s] = "tcp/127.0.0.1:7447"
        assert not any(a.startswith("--wind-tau") for a in run.agent_args(run.members[2]))  # the default
        assert run.fleet_doc(14550)["wind_tau_s"] == 0.5  # what the agents fly with, recorded
        run.wind_tau_s = 0.0
        assert "--wind-tau=0" in run.agent_args(run.members[2])
        assert run.fleet_doc(14550)["wind_tau_s"] == 0.0
        assert run.summary({}, end_s=0.0)["wind_tau_s"] == 0.0
