"""Column missions: N helicopters in one l-α chain, for studies of how deep a chain flies.

:func:`column` writes the mission text: helicopter 1 leads, each next one follows the one ahead 5 m behind
(``trail``), and a timeline entry at 3 s swings every link to ``swung`` (``l_to_m``, ``alpha_to_deg``) over
``transition_s``. By default the virtual leader flies straight at 1 m/s; with ``corner_blend_s`` it flies
15 m ahead, turns 90° right through a quintic corner of that duration and flies 40 m on (the swing then
comes at 40 s, after the corner). Used by ``tests/test_mission_advice.py`` and ``benchmarks/bench_chain.py``.
"""

from __future__ import annotations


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
