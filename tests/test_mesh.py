"""Mesh validation rules and formation invariants."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heliform_core import paper
from heliform_core.mesh import (
    Formation,
    FormationError,
    Slot,
    error_gains,
    formation_shape,
    params_from_positions,
    validate,
)
from heliform_core.smc import PAPER_LALPHA, GainBoundError, preset_for_rate

L = Slot("1", "leader")


def _err(formation: Formation, fleet: list[str] | None = None) -> FormationError:
    with pytest.raises(FormationError) as info:
        validate(formation, fleet)
    return info.value


def test_valid_formations_pass() -> None:
    grid, cube = paper.cube_positions()
    shape = validate(paper.formation_from_positions("cube", cube))
    for hid, p in cube.items():
        np.testing.assert_allclose(shape[hid], p, atol=1e-9)


@pytest.mark.parametrize(
    ("formation", "fleet", "helicopter", "rule"),
    [
        (
            Formation("dup", (L, Slot("2", "l-alpha", ("1",), (5, 1.57, 0, 0)), Slot("2", "leader"))),
            None,
            "2",
            "unique ids",
        ),
        (Formation("unknown", (L, Slot("2", "l-alpha", ("9",), (5, 1.57, 0, 0)))), None, "2", "known ids"),
        (
            Formation("not in fleet", (L, Slot("2", "l-alpha", ("1",), (5, 1.57, 0, 0)))),
            ["1"],
            "2",
            "known ids",
        ),
        (
            Formation("no slot", (L, Slot("2", "l-alpha", ("1",), (5, 1.57, 0, 0)))),
            ["1", "2", "3"],
            "3",
            "connected",
        ),
        (
            Formation(
                "three",
                (
                    L,
                    Slot("2", "leader", (), (0, 5, 0, 0)),
                    Slot("4", "leader", (), (5, 0, 0, 0)),
                    Slot("3", "l-l", ("1", "2", "4"), (5, 5, 1.57, 0)),
                ),
            ),
            None,
            "3",
            "at most two leaders",
        ),
        (
            Formation(
                "cycle",
                (
                    L,
                    Slot("2", "l-alpha", ("3",), (5, 1.57, 0, 0)),
                    Slot("3", "l-alpha", ("2",), (5, 1.57, 0, 0)),
                ),
            ),
            None,
            None,
            "acyclic",
        ),
        (Formation("self", (L, Slot("2", "l-alpha", ("2",), (5, 1.57, 0, 0)))), None, "2", "acyclic"),
        (Formation("l0", (L, Slot("2", "l-alpha", ("1",), (0.0, 1.57, 0, 0)))), None, "2", "l > 0"),
        (Formation("l-neg", (L, Slot("2", "l-alpha", ("1",), (-3.0, 1.57, 0, 0)))), None, "2", "l > 0"),
        (
            Formation(
                "collinear",
                (
                    L,
                    Slot("2", "l-alpha", ("1",), (5, 0.0, 0, 0)),
                    Slot("3", "l-l", ("1", "2"), (10, 5, 1.57, 0)),
                ),
            ),
            None,
            "3",
            "l-l geometry",
        ),
        (
            Formation(
                "beta0",
                (
                    L,
                    Slot("2", "l-alpha", ("1",), (5, 0.0, 0, 0)),
                    Slot("3", "l-l", ("1", "2"), (5, 5, 0.0, 0)),
                ),
            ),
            None,
            "3",
            "beta in (0, pi)",
        ),
        (
            Formation(
                "betapi",
                (
                    L,
                    Slot("2", "l-alpha", ("1",), (5, 0.0, 0, 0)),
                    Slot("3", "l-l", ("1", "2"), (5, 5, math.pi, 0)),
                ),
            ),
            None,
            "3",
            "beta in (0, pi)",
        ),
        (
            Formation("close", (L, Slot("2", "l-alpha", ("1",), (1.0, 1.57, 0, 0)))),
            None,
            "2",
            "minimum separation",
        ),
    ],
    ids=lambda v: v.name if isinstance(v, Formation) else None,
)
def test_each_rule_names_helicopter_and_rule(
    formation: Formation, fleet: list[str] | None, helicopter: str | None, rule: str
) -> None:
    err = _err(formation, fleet)
    assert err.rule == rule
    if helicopter is not None:
        assert err.helicopter == helicopter
        assert f"helicopter {helicopter}" in str(err)
    else:
        assert err.helicopter in {"2", "3"}
    assert rule in str(err)


def test_gain_bound_names_the_output() -> None:
    PAPER_LALPHA.check_rate(1000.0)
    with pytest.raises(GainBoundError, match="alpha"):
        PAPER_LALPHA.check_rate(100.0, ("l", "alpha", "z", "psi"))
    preset_for_rate(100.0, "l-alpha").check_rate(100.0)


def _rz(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@settings(max_examples=30, deadline=None)
@given(st.floats(-math.pi, math.pi))
def test_yawing_the_virtual_leader_rotates_the_shape(yaw: float) -> None:
    _grid, cube = paper.cube_positions()
    f = paper.formation_from_positions("cube", cube)
    base = formation_shape(f, 0.0)
    # The followers' yaws are absolute (psi = 0), so rotate them with the leader for a rigid rotation.
    rotated = Formation(
        f.name,
        tuple(
            Slot(
                s.helicopter,
                s.scheme,
                s.leaders,
                s.params[:3] + (s.params[3] + (yaw if s.scheme != "leader" else 0.0),),
            )
            for s in f.slots
        ),
    )
    shape = formation_shape(rotated, yaw)
    for hid, p in base.items():
        np.testing.assert_allclose(shape[hid], _rz(yaw) @ p, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-20, 20)))
def test_translating_the_leader_slot_translates_the_shape(offset: tuple[float, float, float]) -> None:
    _grid, cube = paper.cube_positions()
    f = paper.formation_from_positions("cube", cube)
    moved = Formation(
        f.name,
        tuple(
            Slot(s.helicopter, s.scheme, s.leaders, (*offset, 0.0) if s.scheme == "leader" else s.params)
            for s in f.slots
        ),
    )
    base, shape = formation_shape(f), formation_shape(moved)
    for hid, p in base.items():
        np.testing.assert_allclose(shape[hid], p + np.array(offset), atol=1e-9)


def test_cube_params_round_trip() -> None:
    _grid, cube = paper.cube_positions()
    f = paper.formation_from_positions("cube", cube)
    shape = formation_shape(f)
    for s in f.slots:
        if s.scheme != "leader":
            np.testing.assert_allclose(params_from_positions(s, shape, {}), s.params, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    l=st.floats(3.0, 20.0),
    alpha=st.floats(-3.0, 3.0),
    z=st.floats(-5.0, 5.0),
    l1=st.floats(3.0, 15.0),
    l2=st.floats(3.0, 15.0),
    beta=st.floats(0.3, math.pi - 0.3),
)
def test_random_slots_round_trip(l: float, alpha: float, z: float, l1: float, l2: float, beta: float) -> None:
    f = Formation(
        "r",
        (
            L,
            Slot("2", "l-alpha", ("1",), (l, alpha, z, 0.0)),
            Slot("3", "l-l", ("1", "2"), (l1, l2, beta, 0.0)),
        ),
        min_separation_m=0.0,
    )
    try:
        shape = formation_shape(f)
    except FormationError:
        return  # no triangle with these sides: refused, nothing to round-trip
    lead_base = shape["2"] - shape["1"]
    if math.hypot(lead_base[0], lead_base[1]) < 0.5:
        return  # near-vertical baseline: n_r ill-conditioned
    for s in f.slots[1:]:
        got = params_from_positions(s, shape, {})
        want = list(s.params)
        if s.scheme == "l-alpha":
            assert math.isclose(got[0], want[0], rel_tol=1e-9)
            assert math.isclose(math.remainder(got[1] - want[1], 2 * math.pi), 0.0, abs_tol=1e-9)
            assert math.isclose(got[2], want[2], abs_tol=1e-9)
        else:
            np.testing.assert_allclose(got, want, atol=1e-6)


def test_error_gain_of_an_l_l_lever_is_its_arm_over_its_baseline() -> None:
    # Leaders a and b = a + w to the right; c stands r behind a. b off by d along x turns the baseline by
    # d / w about a and moves c by r d / w sideways; b off along the baseline moves c along it by d: the
    # block [[0, 0], [r / w, 1]] has norm sqrt(1 + (r / w)^2); a's is I minus b's (a shift of both is rigid).
    r, w = 8.0, 2.0
    for order in (("a", "b"), ("b", "a")):
        dist = {"a": r, "b": math.hypot(r, w)}
        f = Formation(
            "lever",
            (
                Slot("a", "leader"),
                Slot("b", "l-alpha", ("a",), (w, math.pi / 2, 0.0, 0.0)),
                Slot("c", "l-l", order, (dist[order[0]], dist[order[1]], math.pi / 2, 0.0)),
            ),
            0.5,
        )
        gains = error_gains(f)
        assert gains["a"] == (1.0, "a") and gains["b"] == (1.0, "b")
        assert gains["c"][0] == pytest.approx(math.sqrt(1.0 + (r / w) ** 2), rel=1e-8)


def test_error_gains_add_along_l_alpha_chains_and_multiply_down_l_l_ladders() -> None:
    column = Formation(
        "column",
        (L, *(Slot(str(i), "l-alpha", (str(i - 1),), (5.0, math.pi, 0.0, 0.0)) for i in range(2, 6))),
    )
    assert all(g == pytest.approx(1.0) for g, _ in error_gains(column).values())
    # A square ladder (5 m rows, 5 m apart): 3 on 2 and 1 is the lever above (sqrt 2), and every row
    # back leans on the one before: the gains grow down the chain.
    s2 = 5.0 * math.sqrt(2.0)
    slots = [
        L,
        Slot("2", "l-alpha", ("1",), (5.0, math.pi / 2, 0.0, 0.0)),
        Slot("3", "l-l", ("2", "1"), (5.0, s2, math.pi / 2, 0.0)),
        Slot("4", "l-l", ("3", "2"), (5.0, s2, math.pi / 2, 0.0)),
        Slot("5", "l-l", ("3", "4"), (s2, 5.0, math.pi / 2, 0.0)),
        Slot("6", "l-l", ("4", "5"), (s2, 5.0, math.pi / 2, 0.0)),
    ]
    gains = error_gains(Formation("ladder", tuple(slots)))
    assert gains["3"] == (pytest.approx(math.sqrt(2.0), rel=1e-8), "2")
    assert [round(gains[h][0], 2) for h in "3456"] == [1.41, 1.41, 2.41, 2.41]
