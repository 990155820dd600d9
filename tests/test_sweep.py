"""The sweep batch: agreement with the reference simulator, convergence verdicts, no crash on divergence."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from heliform import sweep as sweep_cli
from heliform_core import sweep
from heliform_core.batchsim import DIVERGED, simulate_copies
from heliform_core.scenario import WindProfile, run

CFG = sweep.SweepConfig(scenario="l-alpha", samples=4, duration_s=20.0, delays_s=(0.0,))


@pytest.mark.parametrize("frame", ["body", "heading"])
def test_batch_matches_reference_simulator(frame: str) -> None:
    base = replace(sweep.base_scenario(CFG), lalpha_frame=frame)
    sc = replace(
        base, wind=WindProfile(tuple((t, vx * 7.0, vy * 7.0, vz * 7.0) for t, vx, vy, vz in base.wind.knots))
    )
    ref = run(sc)
    res = simulate_copies(base, np.ones(2), np.array([7.0, 7.0]), np.zeros((2, 2, 3)), np.zeros(2, int))
    for g in range(2):
        np.testing.assert_allclose(res.err_final[g], np.abs(ref.E[-1]), atol=1e-9)
        np.testing.assert_allclose(res.max_thrust_n[g], ref.max_thrust_after_1s, atol=1e-9)
        assert abs(res.min_separation_m[g] - ref.min_separation_m) < 1e-9
    # The frame reaches both simulators: the wind tilts the leader, and the two frames read it apart.
    other = run(replace(sc, lalpha_frame="heading" if frame == "body" else "body"))
    assert np.max(np.abs(other.Y[-1] - ref.Y[-1])) > 1e-6


def test_a_scenario_refuses_an_unknown_l_alpha_frame() -> None:
    with pytest.raises(ValueError, match="lalpha_frame 'world' is not one of body, heading"):
        replace(sweep.base_scenario(CFG), lalpha_frame="world")


def test_delay_is_per_copy() -> None:
    base = sweep.base_scenario(CFG)
    res = simulate_copies(base, np.ones(2), np.ones(2), np.zeros((2, 2, 3)), np.array([0, 5]))
    assert np.all(res.status == 0)
    d0 = replace(base, delay_ticks=5)
    ref = run(d0)
    np.testing.assert_allclose(res.err_final[1], np.abs(ref.E[-1]), atol=1e-9)


def test_nominal_converges_and_absurd_wind_does_not_crash() -> None:
    base = sweep.base_scenario(CFG)
    samples = sweep.Samples(
        wind_mps=np.array([0.0, 40.0, 0.0]),
        mass_scale=np.array([1.0, 1.0, 5.0]),
        delay_s=np.zeros(3),
        offset_m=np.zeros((3, 2, 3)),
    )
    cfg = replace(CFG, wind_ramp_s=0.0)  # a 40 m/s step
    res = sweep.run_samples(cfg, replace(base, wind=WindProfile.constant((0.0, -1.0, 0.0))), samples)
    assert res.converged[0] and res.stable[0]
    assert res.err_len_m[0] < cfg.tol_m
    assert not res.converged[1] and not res.stable[1]
    assert res.status[1] == DIVERGED
    assert not res.converged[2]
    stats = sweep.bins(res)
    assert sum(b.n for b in stats) == 3


def test_sweep_cli_writes_json_and_plot(tmp_path: Path, capsys) -> None:  # type: ignore[no-untyped-def]
    out_json, out_png = tmp_path / "s.json", tmp_path / "s.png"
    rc = sweep_cli.main(
        [
            "--samples",
            "6",
            "--duration",
            "4",
            "--seed",
            "3",
            "--delays-ms",
            "0",
            "50",
            "--json",
            str(out_json),
            "--plot",
            str(out_png),
        ]
    )
    assert rc == 0
    doc = json.loads(out_json.read_text())
    assert len(doc["samples"]["wind_mps"]) == 6
    assert out_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "envelope" in capsys.readouterr().out


def test_sweep_cli_bad_config_exits_2(capsys) -> None:  # type: ignore[no-untyped-def]
    assert sweep_cli.main(["--samples", "0"]) == 2
    assert "samples" in capsys.readouterr().err
