"""The paper's Secs. 5.1-5.3 reproduced: the acceptance figures of the issues."""

from __future__ import annotations

import math

import numpy as np
import pytest

from heliform_core import paper
from heliform_core.scenario import SimResult, run, summary

_cache: dict[tuple, tuple[SimResult, dict]] = {}


def _run(kind: str, **kw: object) -> tuple[SimResult, dict]:
    key = (kind, tuple(sorted(kw.items())))
    if key not in _cache:
        res = run(getattr(paper, kind)(**kw))
        _cache[key] = (res, summary(res))
    return _cache[key]


@pytest.mark.parametrize("wind, roll", [(False, 1.6), (True, 16.7)])
def test_l_alpha_steady_roll_and_final_errors(wind: bool, roll: float) -> None:
    _res, doc = _run("l_alpha", wind=wind)
    v = doc["vehicles"]["2"]
    assert v["scheme"] == "l-alpha"
    assert v["steady_roll_deg"] == pytest.approx(roll, abs=0.3 if not wind else 0.5)
    assert v["roll_pp_last10s_deg"] < 2.0
    err = v["final_error"]
    assert set(err) == {"l12", "alpha12", "z12", "psi2"}
    assert abs(err["l12"]) < 0.02 and abs(err["z12"]) < 0.02
    assert abs(err["alpha12"]) < 0.01 and abs(err["psi2"]) < 0.01
    assert doc["vehicles"]["1"]["final_error"] == {}


@pytest.mark.parametrize("wind", [False, True])
def test_l_alpha_errors_decay_exponentially_on_the_surface(wind: bool) -> None:
    res, _doc = _run("l_alpha", wind=wind)
    i = res.index("2")
    e = res.E[:, i, 2]  # z12
    assert e[0] == pytest.approx(-0.28, abs=0.005)
    for t in (5.0, 10.0):
        k = int(np.searchsorted(res.t, t))
        assert abs(e[k] - e[0] * math.exp(-0.3 * res.t[k])) < 0.005


@pytest.mark.parametrize("wind, roll", [(False, 1.6), (True, 16.7)])
def test_l_l_final_errors_and_roll(wind: bool, roll: float) -> None:
    _res, doc = _run("l_l", wind=wind)
    v = doc["vehicles"]["3"]
    assert v["scheme"] == "l-l"
    assert set(v["final_error"]) == {"l13", "l23", "beta123", "psi3"}
    assert all(abs(x) < 0.01 for x in v["final_error"].values())
    assert v["steady_roll_deg"] == pytest.approx(roll, abs=0.3 if not wind else 0.5)


def test_l_l_distance_decays_as_exp_lambda_t() -> None:
    res, _doc = _run("l_l", wind=False)
    i = res.index("3")
    k = int(np.searchsorted(res.t, 5.0))
    assert res.Y[k, i, 0] == pytest.approx(5.136, abs=0.01)


@pytest.mark.parametrize("mass_scale", [1.0, 1.2])
def test_cube_formation_change_with_wind(mass_scale: float) -> None:
    res, doc = _run("cube", wind=True, mass_scale=mass_scale)
    assert doc["min_separation_m"] > 2.5
    for hid, v in doc["vehicles"].items():
        assert v["max_abs_roll_deg"] < 60 and v["max_abs_pitch_deg"] < 60, hid
        assert v["max_thrust_after_1s_N"] <= 30.0 + 1e-9, hid
        if v["scheme"] != "leader":
            assert all(abs(x) < 0.05 for x in v["final_error"].values()), (hid, v["final_error"])
    # The cube was actually formed: 5-8 ended about 5 m above 4, 3, 1, 2.
    for top, below in paper.CUBE_TOP.items():
        dz = res.X[-1, res.index(below), 2] - res.X[-1, res.index(top), 2]
        assert dz == pytest.approx(5.0, abs=0.3)


def test_sim_json_layout() -> None:
    _res, doc = _run("l_alpha", wind=True)
    assert {"scenario", "wind", "rate_hz", "duration_s", "vehicles", "series"} <= set(doc)
    assert doc["scenario"] == "l-alpha" and doc["wind"] is True
    series = doc["series"]
    assert series["t"][0] == 0.0 and series["t"][1] == pytest.approx(0.1)
    assert len(series["2"]["l12"]) == len(series["t"]) == len(series["2"]["roll_deg"])
    for v in doc["vehicles"].values():
        assert {"scheme", "final_error", "steady_roll_deg", "roll_pp_last10s_deg", "max_thrust_N"} <= set(v)
