"""gcs.stuck: which agents refusing the fleet start get restarted (pure)."""

from __future__ import annotations

from gcs.fleet import Refusal
from gcs.stuck import StuckAgents
from heliform_core import fleet_commands as fc


def _refused(code: int) -> Refusal:
    return Refusal(f"TEMPORARILY_REJECTED ({fc.REFUSALS[code]})", reason=code)


CLOCK = _refused(fc.REFUSED_CLOCK)
NO_MISSION = _refused(fc.REFUSED_NO_MISSION)
LOST = Refusal("command failed for 1 vehicle(s): vehicle 2: no COMMAND_ACK for command 31014", lost=True)


def test_one_answered_refusal_for_the_window_while_another_is_ready_is_stuck() -> None:
    w = StuckAgents(window_s=20.0)
    assert w.observe([1, 2], {2: CLOCK}, 0.0) == []  # 1 accepted; 2's clock starts
    assert w.observe([2], {2: CLOCK}, 19.9) == []
    assert w.observe([2], {2: CLOCK}, 20.0) == [(2, 20.0, CLOCK)]
    assert w.observe([2], {2: CLOCK}, 60.0) == []  # once only


def test_lost_answers_and_the_mission_download_are_no_evidence() -> None:
    w = StuckAgents(window_s=20.0)
    w.observe([1, 2, 3], {2: CLOCK, 3: NO_MISSION}, 0.0)
    for t in range(1, 60):  # 2 is unheard from for a minute, 3 keeps downloading
        assert w.observe([2, 3], {2: LOST, 3: NO_MISSION}, float(t)) == []
    assert w.observe([2], {2: CLOCK}, 61.0) == [(2, 61.0, CLOCK)]  # the answer never changed meanwhile
    assert 3 not in w.restarted


def test_a_changed_answer_is_progress_and_a_shared_cause_restarts_nobody() -> None:
    w = StuckAgents(window_s=20.0)
    w.observe([1, 2], {1: CLOCK, 2: NO_MISSION}, 0.0)
    w.observe([1, 2], {1: CLOCK, 2: CLOCK}, 15.0)  # 2 has its mission now: its clock starts at 15
    assert w.observe([1, 2], {1: CLOCK, 2: CLOCK}, 40.0) == []  # nobody is ready: the cause is shared
    assert w.observe([1, 2], {2: CLOCK}, 41.0) == [(2, 26.0, CLOCK)]  # 1 accepted: 2's own problem
