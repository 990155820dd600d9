"""What an agent publishes for its followers while its vehicle flies on its own controller.

Before the first OFFBOARD grant every vehicle of a fleet cruises in HOLD on its built-in controller and
ignores the agents' commands, while the agents already run the law and publish records. A record's
accelerations come from the agent's command: published as they are, they describe a flight that is
not happening, and down a chain of l-alpha followers each one fed its leader's commanded acceleration
forward and passed its own on, until the third follower in a row commanded free fall (zero thrust)
while all cruised level. At the OFFBOARD grant the vehicles applied those commands, and in
16-helicopter benchmark fleets the deep followers crashed (``heliform fleet bench``: one helicopter
~10 m off its slot, lying on the ground). In-process here: the real controllers, the real records.
"""

from __future__ import annotations

import pytest

from agent.control import FormationController
from agent.plan import plan_from_mission
from agent.runner import (
    FEEDFORWARD_TAU_S,
    MODE_ARMED_IDLE,
    MODE_FAILSAFE,
    MODE_TAKEOFF,
    record_for_followers,
)
from heliform_core.neighbour import FLAG_FAILSAFE, NeighbourState, decode, encode
from heliform_core.params import NOMINAL
from heliform_core.trim import trim
from mission.load import loads

ROW = (1, 2, 3, 4)
"""A lead and three l-alpha followers in a chain, 6 m apart (the fleet bench's first row, until it flew
its wingmen on the lead)."""
CHAIN = """
format_version: 1
name: chain-4
fleet:
  - {sysid: 1, start_m: [0, 0, -10]}
  - {sysid: 2, start_m: [0, 6, -10]}
  - {sysid: 3, start_m: [0, 12, -10]}
  - {sysid: 4, start_m: [0, 18, -10]}
topology:
  - {sysid: 1, scheme: leader}
  - {sysid: 2, scheme: l-alpha, leaders: [1]}
  - {sysid: 3, scheme: l-alpha, leaders: [2]}
  - {sysid: 4, scheme: l-alpha, leaders: [3]}
formations:
  tight:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 6, alpha_deg: 90}
      - {sysid: 3, l_m: 6, alpha_deg: 90}
      - {sysid: 4, l_m: 6, alpha_deg: 90}
initial_formation: tight
path: {velocity_mps: [1, 0, 0]}
control: {rate_hz: 100, gains: rate}
"""


def _row_thrusts(publish_as_is: bool) -> list[float]:
    """Thrust [N] each helicopter of the row commands after 0.3 s of ticks while all cruise level in HOLD
    (their commands not applied), its records published as the agent does (or as the law made them)."""
    plan = plan_from_mission(loads(CHAIN))
    x_trim, _u = trim(NOMINAL, (1.0, 0.0, 0.0))
    ctl = {i: FormationController(i, plan, feedforward_tau_s=FEEDFORWARD_TAU_S) for i in ROW}
    for c in ctl.values():
        c.start(0)
    published: dict[int, NeighbourState] = {}
    thrust: dict[int, float] = {}
    for k in range(30):
        t_s = 0.5 + 0.01 * k
        for i in ROW:
            x = x_trim.copy()
            x[0:3] = (t_s, 6.0 * (i - 1), -10.0)  # each vehicle holds its start slot, cruising at 1 m/s
            step = ctl[i].step(int(t_s * 1e9), x, published)
            assert step.u is not None and step.record is not None, step.status
            rec = step.record if publish_as_is else record_for_followers(step.record, MODE_ARMED_IDLE)
            published[i] = decode(encode(rec))  # over the wire, as a follower receives it
            thrust[i] = float(step.u[0])
    return [thrust[i] for i in ROW]


def test_commands_do_not_grow_down_a_chain_before_the_offboard_grant() -> None:
    lead, *followers = _row_thrusts(publish_as_is=False)
    assert lead == pytest.approx(13.34, abs=0.01)  # the lead flies its path: trim
    # Each follower sees its leader, rolled by the cruise trim, 17 cm off in z (the leader's body frame):
    # the same correction at every depth of the chain.
    assert followers[1] == pytest.approx(followers[0], abs=0.05)
    assert followers[2] == pytest.approx(followers[0], abs=0.05)
    assert followers[2] > 5.0


def test_records_of_commands_not_applied_drive_the_chain_into_free_fall() -> None:
    """The mechanism the rule above removes (records published as the law made them)."""
    lead, first, second, third = _row_thrusts(publish_as_is=True)
    assert second < first - 3.0
    assert third == pytest.approx(0.0, abs=0.1)  # saturated: free fall commanded


@pytest.mark.parametrize("mode", [None, MODE_ARMED_IDLE, MODE_TAKEOFF, MODE_FAILSAFE])
def test_a_record_without_our_command_keeps_the_motion_and_drops_the_accelerations(mode: int | None) -> None:
    state = tuple(float(v) for v in range(1, 19))
    rec = NeighbourState(7, 42, 123_456_789, state, flags=0)
    out = record_for_followers(rec, mode)
    assert (out.sysid, out.seq, out.stamp_ns) == (7, 42, 123_456_789)
    assert (
        out.state[0:6] == state[0:6] and out.state[9:15] == state[9:15]
    )  # position, velocity, attitude, rates
    assert out.state[6:9] == (0.0, 0.0, 0.0) and out.state[15:18] == (0.0, 0.0, 0.0)
    assert bool(out.flags & FLAG_FAILSAFE) == (mode == MODE_FAILSAFE)  # followers fly around a failsafe only
    assert decode(encode(out)) == out
