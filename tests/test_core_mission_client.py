"""The sans-IO mission client against the vehicle's mission server, over real MAVLink 2 bytes."""

from __future__ import annotations

import dataclasses
import math
import random

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from agent.runner import DOWNLOAD_RETRIES
from heliform_core.mission_client import MissionDownload, MissionUpload
from heliform_core.mission_item import MissionItem
from vehicle_sim.mission_server import MissionServer

GCS_SYSID = 255


class Wire:
    """Packs every message to bytes and parses it back, as a UDP link would."""

    def __init__(self) -> None:
        self.gcs = mavlink2.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=190)
        self.veh = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
        self.rx_gcs = mavlink2.MAVLink(None)
        self.rx_veh = mavlink2.MAVLink(None)
        self.dropped_to_vehicle = 0

    def to_vehicle(self, msg: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
        return self.rx_veh.parse_buffer(msg.pack(self.gcs))[0]

    def to_gcs(self, msg: mavlink2.MAVLink_message) -> mavlink2.MAVLink_message:
        return self.rx_gcs.parse_buffer(msg.pack(self.veh))[0]


def _items(n: int) -> list[MissionItem]:
    return [
        MissionItem(
            i, mavlink2.MAV_FRAME_MISSION, 31010 + i % 5, 0, 1, float(i), math.nan, -2.5, 1e6, i * 7, -i, 0.5
        )
        for i in range(n)
    ]


def run_transfer(xfer, server: MissionServer, wire: Wire, drop_every: int = 0, t_end: float = 30.0):
    now = 0.0
    outbox = list(xfer.start(now))
    sent = 0
    while not xfer.finished and now < t_end:
        replies = []
        for m in outbox:
            sent += 1
            if drop_every and sent % drop_every == 0:
                continue  # lost on the way to the vehicle
            for _origin, r in server.handle(wire.to_vehicle(m), "gcs", now):
                replies.append(wire.to_gcs(r))
        outbox = []
        for r in replies:
            outbox += xfer.handle(r, now)
        now += 0.05
        for _origin, r in server.tick(now):
            outbox += xfer.handle(wire.to_gcs(r), now)
        outbox += xfer.poll(now)
    return now


def test_upload_then_download_round_trips_exactly() -> None:
    server, wire = MissionServer(7), Wire()
    items = _items(12)
    up = MissionUpload(target_system=7, items=items)
    run_transfer(up, server, wire)
    assert up.done and up.error is None
    down = MissionDownload(target_system=7)
    run_transfer(down, server, wire)
    assert down.done and down.count == 12
    for a, b in zip(items, down.items, strict=True):
        assert a.packed() == b.packed()  # every field, NaN for NaN
        assert math.isnan(b.param2)


def test_transfers_survive_lost_messages() -> None:
    server, wire = MissionServer(7), Wire()
    up = MissionUpload(target_system=7, items=_items(9))
    run_transfer(up, server, wire, drop_every=3)
    assert up.done, up.error
    down = MissionDownload(target_system=7)
    run_transfer(down, server, wire, drop_every=4)
    assert down.done and len(down.items) == 9


def test_silent_vehicle_ends_in_a_timeout_error() -> None:
    down = MissionDownload(target_system=9, timeout_s=0.5, retries=3)
    assert len(down.start(0.0)) == 1
    resent = sum(len(down.poll(t / 10)) for t in range(1, 40))
    assert resent == 3 and down.error is not None and "sysid 9" in down.error


def test_empty_and_misnumbered_uploads_are_refused() -> None:
    with pytest.raises(ValueError, match="empty upload"):
        MissionUpload(target_system=1, items=[]).start(0.0)
    bad = _items(3)
    bad[1] = dataclasses.replace(bad[1], seq=5)
    with pytest.raises(ValueError, match="item 1 has seq 5"):
        MissionUpload(target_system=1, items=bad).start(0.0)


def test_messages_from_other_systems_are_ignored() -> None:
    down = MissionDownload(target_system=7)
    down.start(0.0)
    other = mavlink2.MAVLink(None, srcSystem=8, srcComponent=1)
    count = mavlink2.MAVLink_mission_count_message(255, 190, 4, 0)
    parsed = mavlink2.MAVLink(None).parse_buffer(count.pack(other))[0]
    assert down.handle(parsed, 0.1) == [] and down.count is None


def _lossy_download(
    server: MissionServer, wire: Wire, loss: float, seed: int, **client: float
) -> tuple[bool, float]:
    """One download through a link losing ``loss`` of the messages each way (a round trip of 50 ms):
    whether it completed, and when it ended [s]."""
    rng = random.Random(seed)
    down = MissionDownload(target_system=7, **client)  # type: ignore[arg-type]
    now = 0.0
    outbox = list(down.start(now))
    while not down.finished and now < 120.0:
        inbox = []
        for m in outbox:
            if rng.random() >= loss:
                inbox += [wire.to_gcs(r) for _o, r in server.handle(wire.to_vehicle(m), "agent", now)]
        now += 0.05
        inbox += [wire.to_gcs(r) for _o, r in server.tick(now)]
        outbox = [out for r in inbox if rng.random() >= loss for out in down.handle(r, now)]
        outbox += down.poll(now)
    return down.done and len(down.items) == len(server.items), now


def test_the_agents_download_outlasts_a_link_losing_30_percent_each_way() -> None:
    server, wire = MissionServer(7), Wire()
    run_transfer(MissionUpload(target_system=7, items=_items(25)), server, wire)
    seeds = range(200)
    ours = [_lossy_download(server, wire, 0.3, s, retries=DOWNLOAD_RETRIES) for s in seeds]
    assert sum(ok for ok, _t in ours) >= 198, "downloads failed with the agent's retries"
    # The link is lossy enough to matter: the patience before (5 re-sends, a fixed 0.5 s) lost many.
    fixed = [_lossy_download(server, wire, 0.3, s, retries=5, min_timeout_s=0.5) for s in seeds]
    assert sum(ok for ok, _t in fixed) < 170
    # Re-sent after the link's own round trip, a lost exchange costs a fraction of the fixed wait.
    fixed_long = [_lossy_download(server, wire, 0.3, s, retries=50, min_timeout_s=0.5) for s in seeds]
    ours_s = sorted(t for ok, t in ours if ok)[len(ours) // 2]
    fixed_s = sorted(t for ok, t in fixed_long if ok)[len(fixed_long) // 2]
    assert ours_s < 0.5 * fixed_s, (ours_s, fixed_s)


def test_the_wait_before_a_re_send_follows_the_link_and_backs_off() -> None:
    server, wire = MissionServer(7), Wire()
    run_transfer(MissionUpload(target_system=7, items=_items(6)), server, wire)
    down = MissionDownload(target_system=7, timeout_s=0.5, retries=2)
    assert down.wait_s() == 0.5  # nothing measured yet: the full wait
    run_transfer(down, server, wire)  # answers within the harness's 50 ms step: a round trip of ~0
    assert down.done and 0.05 <= down.wait_s() < 0.2
    # A vehicle gone silent: quick re-sends first, each wait twice the last up to 0.5 s, then the
    # ``retries`` re-sends at 0.5 s; given up on no sooner than with a fixed 0.5 s wait.
    silent = MissionDownload(target_system=7, timeout_s=0.5, retries=2)
    silent._sample_rtt(0.05)
    sends = list(silent.start(0.0))
    t, times = 0.0, []
    while not silent.finished and t < 10:
        t = round(t + 0.01, 2)
        if silent.poll(t):
            times.append(t)
    gaps = [round(b - a, 2) for a, b in zip([0.0, *times], times, strict=False)]  # (polled every 10 ms)
    assert len(sends) == 1 and len(gaps) == 4 and gaps[0] < 0.2
    assert gaps[1] == pytest.approx(2 * gaps[0], abs=0.025)  # doubled (to the 10 ms poll)
    assert gaps[2:] == pytest.approx([0.5, 0.5], abs=0.011)  # capped: the two counted re-sends
    assert silent.error is not None and t >= 1.5  # given up one full wait after the last
