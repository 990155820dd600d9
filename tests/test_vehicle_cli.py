"""``heliform vehicle`` / ``python -m vehicle_sim``: argument and config handling, clean shutdown."""

from __future__ import annotations

import argparse
import json
import logging
import signal

import pytest

from vehicle_sim.cli import build_parser, config_from_args, main
from vehicle_sim.config import ConfigError


def _cfg(argv: list[str]):
    return config_from_args(build_parser().parse_args(argv))


def test_unknown_config_key_is_an_error_naming_it(tmp_path, caplog):
    f = tmp_path / "v.json"
    f.write_text(json.dumps({"sysid": 2, "init_posn": [0, 0, 0]}))
    with caplog.at_level(logging.ERROR):
        assert main(["--config", str(f)]) == 2
    assert "init_posn" in caplog.text


def test_missing_sysid_and_bad_url(caplog):
    with caplog.at_level(logging.ERROR):
        assert main([]) == 2
        assert main(["--sysid", "1", "--gcs", "tcp:127.0.0.1:5760"]) == 2
        assert main(["--sysid", "300"]) == 2
    assert "sysid" in caplog.text and "tcp" in caplog.text


def test_yaml_config_with_wind_ramp_and_cli_override(tmp_path):
    f = tmp_path / "v.yaml"
    f.write_text(
        "sysid: 4\ninit_pos: [1, 2, -10]\nmass_scale: 1.2\n"
        "wind: {base: [0, -10, 0], ramp: [0.5, 0, 0], ramp_start_s: 1, ramp_stop_s: 3}\n"
    )
    cfg = _cfg(["--config", str(f), "--wind", "1,0,0", "--init-vel", "2,0,0", "--speed", "2"])
    assert cfg.sysid == 4 and cfg.init_pos == (1.0, 2.0, -10.0) and cfg.mass_scale == 1.2 and cfg.speed == 2.0
    assert cfg.wind.base_mps == (1.0, 0.0, 0.0) and cfg.wind.at(10.0) == (2.0, 0.0, 0.0)
    assert cfg.onboard_url == "udpin:127.0.0.1:14544" and cfg.airborne_start


def test_negative_values_and_uid():
    cfg = _cfg(["--sysid", "3", "--init-pos=-5,0,-10", "--uid", "0xff"])
    assert cfg.init_pos == (-5.0, 0.0, -10.0) and cfg.uid == 255
    with pytest.raises(ConfigError):
        _cfg(["--sysid", "3", "--init-pos", "1,2"])


def test_help_exits_cleanly(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0 and "--sysid" in capsys.readouterr().out


def test_sigint_gives_exit_code_zero(vehicle_factory):
    veh = vehicle_factory(12)
    assert veh.info["sysid"] == 12 and veh.info["pid"] == veh.proc.pid
    assert veh.info["onboard"].startswith("udpin:127.0.0.1:") and not veh.info["onboard"].endswith(":0")
    veh.proc.send_signal(signal.SIGINT)
    assert veh.proc.wait(timeout=10) == 0
    assert "stopped" in veh.log_text()


def test_config_namespace_is_complete():
    ns = build_parser().parse_args(["--sysid", "1"])
    assert isinstance(ns, argparse.Namespace) and _cfg(["--sysid", "1"]).physics_hz == 1000.0
