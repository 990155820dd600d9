"""Column and l-l chain missions: N helicopters in one chain, for studies of how deep a chain flies.

:func:`column` writes the mission text: helicopter 1 leads, each next one follows the one ahead 5 m behind
(``trail``), and a timeline entry at 3 s swings every link to ``swung`` (``l_to_m``, ``alpha_to_deg``) over
``transition_s``. By default the virtual leader flies straight at 1 m/s; with ``corner_blend_s`` it flies
15 m ahead, turns 90° right through a quintic corner of that duration and flies 40 m on (the swing then
comes at 40 s, after the corner). Used by ``tests/test_mission_advice.py`` and ``benchmarks/bench_chain.py``.

:func:`ladder` and :func:`strip` write chains of l-l followers, each on the two helicopters before it
(``benchmarks/bench_ll_depth.py``): a ladder's two columns ``width_m`` apart in rows ``row_m`` apart,
or a strip of equilateral triangles. Both fly straight at 1 m/s, widen by 40 % over 8 s at 3 s and meet
a 5 m/s side wind peaking at 15 s.
"""

from __future__ import annotations

import math

import numpy as np

from heliform_core.mesh import Formation, FormationError, Slot, formation_shape


def column(
    n: int,
    transition_s: float,
    alpha_to_deg: float = 135.0,
    l_to_m: float = 5.0,
    corner_blend_s: float | None = None,
    duration_s: float | None = None,
    lalpha_frame: str = "body",
) -> str:
    """The mission text of an ``n``-helicopter column (see the module docstring); ``lalpha_frame`` is the
    mission's ``control.lalpha_frame``."""
    if n < 2:
        raise ValueError(f"a column needs at least 2 helicopters, got {n}")
    swing_at_s = 3.0 if corner_blend_s is None else 40.0
    lines = ["format_version: 1", "name: column", "fleet:"]
    lines += [f"  - {{sysid: {i}, start_m: [{-5 * (i - 1)}, 0, -10]}}" for i in range(1, n + 1)]
    lines += ["topology:", "  - {sysid: 1, scheme: leader}"]
    lines += [f"  - {{sysid: {i}, scheme: l-alpha, leaders: [{i - 1}]}}" for i in range(2, n + 1)]
    lines += ["formations:", "  trail:", "    slots:", "      - {sysid: 1}"]
    lines += [f"      - {{sysid: {i}, l_m: 5, alpha_deg: 180}}" for i in range(2, n + 1)]
    lines += ["  swung:", "    slots:", "      - {sysid: 1}"]
    lines += [f"      - {{sysid: {i}, l_m: {l_to_m}, alpha_deg: {alpha_to_deg}}}" for i in range(2, n + 1)]
    lines += ["initial_formation: trail", "timeline:"]
    lines += [f"  - {{at_s: {swing_at_s:g}, formation: swung, transition_s: {transition_s}}}"]
    if corner_blend_s is None:
        lines += ["path:", "  velocity_mps: [1, 0, 0]"]
    else:
        lines += ["path:", "  start_m: [0, 0, -10]", f"  blend_s: {corner_blend_s}", "  waypoints:"]
        lines += ["    - {to_m: [15, 0, -10], speed_mps: 1}", "    - {to_m: [15, 40, -10], speed_mps: 1}"]
    lines += ["control:", "  rate_hz: 100", "  gains: rate"]
    if lalpha_frame != "body":
        lines += [f"  lalpha_frame: {lalpha_frame}"]
    flown_s = (
        duration_s
        if duration_s is not None
        else (swing_at_s + transition_s + 8 if corner_blend_s is None else 30.0)
    )
    lines += ["simulation:", f"  duration_s: {flown_s:g}"]
    return "\n".join(lines) + "\n"


def ladder(n: int, width_m: float = 5.0, row_m: float = 5.0) -> str:
    """The mission text of an ``n``-helicopter l-l ladder (module docstring): helicopters 1 and 2 side by
    side (2 an l-α follower ``width_m`` to the right), every next one in the next row back, alternating
    sides so that each stands at ``row_m`` behind or ``width_m`` beside the two it follows."""
    pos = {1: (0.0, 0.0), 2: (0.0, width_m)}
    for k in range(3, n + 1):
        row = (k - 1) // 2
        pos[k] = (-row_m * row, width_m if (k % 2 == 1) == (row % 2 == 1) else 0.0)
    return _ll_chain(f"ladder-{n}", pos)


def strip(n: int, side_m: float = 5.0) -> str:
    """The mission text of an ``n``-helicopter strip of equilateral triangles of side ``side_m`` (module
    docstring), zig-zagging back from the leader."""
    h = side_m * math.sqrt(3.0) / 2.0
    return _ll_chain(
        f"strip-{n}", {k: (-(k - 1) * side_m / 2.0, h if k % 2 == 0 else 0.0) for k in range(1, n + 1)}
    )


def _ll_chain(name: str, pos: dict[int, tuple[float, float]]) -> str:
    """Helicopter 1 leads, 2 follows it (l-α), every k > 2 follows k - 1 and k - 2 (l-l, in the order whose
    beta = 90° puts it at ``pos[k]``, a horizontal position [m] relative to 1)."""
    n = len(pos)
    if n < 3:
        raise ValueError(f"an l-l chain needs at least 3 helicopters, got {n}")
    at = {str(k): np.array([x, y, 0.0]) for k, (x, y) in pos.items()}
    x2, y2 = pos[2]
    l_2, alpha_2 = math.hypot(x2, y2), math.degrees(math.atan2(y2, x2))
    slots = [
        Slot("1", "leader", (), (0.0, 0.0, 0.0, 0.0)),
        Slot("2", "l-alpha", ("1",), (l_2, math.radians(alpha_2), 0.0, 0.0)),
    ]
    links: list[tuple[int, int, int, float, float]] = []  # (k, leader a, leader b, l1, l2)
    for k in range(3, n + 1):
        for a, b in ((k - 1, k - 2), (k - 2, k - 1)):
            l1, l2 = (float(np.linalg.norm(at[str(k)] - at[str(x)])) for x in (a, b))
            slot = Slot(str(k), "l-l", (str(a), str(b)), (l1, l2, math.pi / 2.0, 0.0))
            try:
                placed = formation_shape(Formation(name, (*slots, slot), 0.0))[str(k)]
            except FormationError:
                continue
            if np.allclose(placed, at[str(k)], atol=1e-6):
                slots.append(slot)
                links.append((k, a, b, l1, l2))
                break
        else:
            raise ValueError(f"helicopter {k} at {pos[k]} m cannot stand on its leaders with beta = 90°")
    lines = ["format_version: 1", f"name: {name}", "fleet:"]
    lines += [f"  - {{sysid: {k}, start_m: [{x:.5f}, {y:.5f}, -10]}}" for k, (x, y) in sorted(pos.items())]
    lines += ["topology:", "  - {sysid: 1, scheme: leader}", "  - {sysid: 2, scheme: l-alpha, leaders: [1]}"]
    lines += [f"  - {{sysid: {k}, scheme: l-l, leaders: [{a}, {b}]}}" for k, a, b, _, _ in links]
    lines += ["formations:"]
    for form, scale in (("base", 1.0), ("wide", 1.4)):
        lines += [f"  {form}:", "    slots:", "      - {sysid: 1}"]
        lines += [f"      - {{sysid: 2, l_m: {l_2 * scale:.5f}, alpha_deg: {alpha_2:.5f}, z_m: 0}}"]
        lines += [
            f"      - {{sysid: {k}, l1_m: {l1 * scale:.5f}, l2_m: {l2 * scale:.5f}, beta_deg: 90}}"
            for k, _, _, l1, l2 in links
        ]
    lines += ["initial_formation: base", "timeline:", "  - {at_s: 3, formation: wide, transition_s: 8}"]
    lines += ["path:", "  velocity_mps: [1, 0, 0]", "control:", "  rate_hz: 100", "  gains: rate"]
    lines += ["simulation:", "  duration_s: 30", "  wind:", "    - {t_s: 0, velocity_mps: [0, 0, 0]}"]
    lines += ["    - {t_s: 15, velocity_mps: [0, -5, 0]}", "    - {t_s: 30, velocity_mps: [0, 0, 0]}"]
    return "\n".join(lines) + "\n"
