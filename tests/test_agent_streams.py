"""The watch over followed leaders' full-rate streams: silent while the slow copies come -> subscribe anew."""

from __future__ import annotations

from agent.streams import StreamWatch

S = 1_000_000_000  # ns per s


def test_a_stream_that_flows_is_never_named() -> None:
    w = StreamWatch(silent_after_s=1.5)
    w.following([7], 0)
    for t in range(1, 40):  # records every 0.1 s, a slow copy with each
        w.probed(7, t * S // 10)
        assert w.due(t * S // 10, {7: t * S // 10}) == []
    assert w.refreshes == 0


def test_silence_with_slow_copies_names_the_leader_once_per_period() -> None:
    w = StreamWatch(silent_after_s=1.5)
    w.following([7, 3], 0)
    named = []
    for t in range(1, 50):  # 7: no full-rate record ever, its slow copies at 10 Hz; 3: both flow
        now = t * S // 10
        w.probed(7, now)
        w.probed(3, now)
        named += [(now, lead) for lead in w.due(now, {3: now})]
    assert named == [(15 * S // 10, 7), (30 * S // 10, 7), (45 * S // 10, 7)]
    assert w.refreshes == 3


def test_a_leader_gone_silent_on_both_streams_is_left_to_the_leader_loss_logic() -> None:
    w = StreamWatch(silent_after_s=1.5)
    w.following([7], 0)
    w.probed(7, S // 10)
    assert w.due(S // 10, {7: S // 10}) == []
    assert w.due(10 * S, {7: S // 10}) == []  # neither stream for 9.9 s: not ours to repair


def test_records_after_a_refresh_or_a_new_follow_restart_the_clock() -> None:
    w = StreamWatch(silent_after_s=1.5)
    w.following([7], 0)
    w.probed(7, 14 * S // 10)
    assert w.due(14 * S // 10, {}) == []  # 1.4 s of silence: not yet
    w.following([], 14 * S // 10)  # no longer followed: forgotten
    w.following([7], 20 * S // 10)  # followed again: a fresh start
    w.probed(7, 30 * S // 10)
    assert w.due(30 * S // 10, {}) == []
    assert w.due(35 * S // 10, {}) == [7]
    assert w.due(36 * S // 10, {7: 36 * S // 10}) == []
