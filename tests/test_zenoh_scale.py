"""How a fleet's Zenoh side is laid out for scale: links only within the formation mesh (gossip off),
the low-latency transport, Zenoh's runtimes on one thread (opt-in) — real sessions, real processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from conftest import free_port as _port
from conftest import neighbour_record as _rec
from conftest import wait_until as _wait

from agent.zenoh_link import RUNTIME_AGENT, RUNTIME_ONE_THREAD, NeighbourLink, ZenohConfig
from gcs.agents import zenoh_connects, zenoh_peers
from gcs.fleet_bench import mission_text
from gcs.fleet_run import FleetRun
from mission.load import loads

REPO = Path(__file__).resolve().parents[1]


# --- whom an agent links to ---------------------------------------------------------------------------
def test_peers_are_ancestors_descendants_and_the_reference() -> None:
    # 1 leads; 2 follows 1; 3 follows 2 and 1 (l-l); 4 follows 3; 5 leads too (a second leader slot).
    peers = zenoh_peers({1: [], 2: [1], 3: [2, 1], 4: [3], 5: []})
    assert peers == {1: [2, 3, 4, 5], 2: [1, 3, 4], 3: [1, 2, 4], 4: [1, 2, 3], 5: [1]}
    assert all(a in peers[b] for a, ps in peers.items() for b in ps)  # symmetric


def test_each_linked_pair_is_connected_once_by_its_higher_sysid() -> None:
    peers = zenoh_peers({1: [], 2: [1], 3: [2, 1], 4: [3], 5: []})
    connects = zenoh_connects(peers)
    assert connects == {1: [], 2: [1], 3: [1, 2], 4: [1, 2, 3], 5: [1]}
    linked = {frozenset((a, b)) for a, bs in peers.items() for b in bs}
    pairs = [frozenset((a, b)) for a, bs in connects.items() for b in bs]
    assert len(pairs) == len(linked) and set(pairs) == linked  # every linked pair, each by one connection


def test_peers_of_the_bench_fleet_grow_with_the_mesh_not_the_fleet() -> None:
    mission = loads(mission_text(32, 10.0))
    leaders = {t.sysid: list(t.leaders) for t in mission.topology}
    peers = zenoh_peers(leaders)
    links = sum(len(p) for p in peers.values()) // 2
    assert links < 32 * 31 // 2 // 2  # under half the full mesh's 496
    assert peers[1] == list(range(2, 33))  # the lead is everyone's ancestor and the clock reference
    assert peers[32] == [1, 8, 16, 24]  # its column and the lead its column's wingman flies on


def test_a_leader_outside_the_fleet_is_named() -> None:
    with pytest.raises(ValueError, match="helicopter 2: leader 7"):
        zenoh_peers({1: [], 2: [7]})


def test_fleet_up_links_each_agent_to_its_mesh_only(tmp_path: Path) -> None:
    run = FleetRun(loads(mission_text(8, 10.0)), tmp_path)
    for m in run.members.values():
        m.zenoh_listen = f"tcp/127.0.0.1:{20000 + m.sysid}"
        m.onboard_url = "udpin:127.0.0.1:1"
    args = run.agent_args(run.members[6])  # row 1, column 2: follows 2, which follows 1
    connects = [args[i + 1] for i, a in enumerate(args) if a == "--zenoh-connect"]
    assert connects == [f"tcp/127.0.0.1:{20000 + s}" for s in (1, 2)]
    assert args[args.index("--zenoh-gossip") + 1] == "off"


# --- real sessions ------------------------------------------------------------------------------------
def _links(gossip: bool) -> tuple[NeighbourLink, NeighbourLink, NeighbourLink]:
    """A hub (1) and two peers (2, 3) that connect only to the hub; 3 follows 2."""
    hub_ep = f"tcp/127.0.0.1:{_port()}"
    made: list[NeighbourLink] = []
    try:
        made.append(NeighbourLink(ZenohConfig(listen=(hub_ep,), gossip=gossip), "g", 1, []))
        for sysid, leaders in ((2, [1]), (3, [2])):
            cfg = ZenohConfig(listen=(f"tcp/127.0.0.1:{_port()}",), connect=(hub_ep,), gossip=gossip)
            made.append(NeighbourLink(cfg, "g", sysid, leaders))
    except Exception:
        for link in made:
            link.close()
        raise
    return made[0], made[1], made[2]


def _peer_count(link: NeighbourLink) -> int:
    return len(list(link.session.info.peers_zid()))


def _publish_until_heard(
    sender: NeighbourLink, sysid: int, receiver: NeighbourLink, timeout_s: float, what: str
) -> None:
    """Publish ``sender``'s records (as helicopter ``sysid``) until ``receiver`` has one; fail naming
    ``what`` after ``timeout_s``."""
    seq = 0

    def heard() -> bool:
        nonlocal seq
        seq += 1
        sender.publish(_rec(sysid, seq))
        return len(receiver.inbox) > 0

    _wait(heard, timeout_s, what)


def test_without_gossip_peers_link_only_where_told() -> None:
    hub, two, three = _links(gossip=False)
    try:
        _wait(lambda: _peer_count(hub) == 2, 10.0, "both peers linked to the hub")
        _publish_until_heard(hub, 1, two, 10.0, "the hub's record at 2")
        for seq in range(50):  # 2 and 3 share no link, and peers do not relay for each other
            two.publish(_rec(2, seq))
            time.sleep(0.01)
        assert not three.inbox
        assert _peer_count(two) == 1 and _peer_count(three) == 1
    finally:
        for link in (three, two, hub):
            link.close()


def _gossip_linked(two: NeighbourLink, three: NeighbourLink, timeout_s: float) -> bool:
    """Whether 2's records reach 3 (linked only through gossip) within ``timeout_s``."""
    try:
        _publish_until_heard(two, 2, three, timeout_s, "2's record at 3 over the link gossip made")
    except AssertionError:
        return False
    return True


def test_with_gossip_peers_find_each_other() -> None:
    """Gossip makes the 2-3 link. Zenoh 1.10 sometimes never makes a gossip-learnt link (about one trio in
    ten here, whatever the start order or autoconnect strategy: the README's Zenoh section), so up to
    three fresh trios are tried; with gossip off (the test above) none ever links."""
    for _attempt in range(3):
        hub, two, three = _links(gossip=True)
        try:
            if _gossip_linked(two, three, 10.0):
                assert _peer_count(three) == 2
                return
        finally:
            for link in (three, two, hub):
                link.close()
    pytest.fail("three trios of peers: 2's records never reached 3 over a link made by gossip")


@pytest.mark.parametrize("lowlatency", [(True, False), (False, True)])
def test_a_low_latency_peer_and_a_normal_one_still_talk(lowlatency: tuple[bool, bool]) -> None:
    """The low-latency transport is the default; a tool or router configured without it still links."""
    ep = f"tcp/127.0.0.1:{_port()}"
    a = zenoh.open(ZenohConfig(listen=(ep,), lowlatency=lowlatency[0]).build())
    try:
        b = NeighbourLink(ZenohConfig(connect=(ep,), lowlatency=lowlatency[1]), "ll", 2, [1])
        try:
            pub = a.declare_publisher("heliform/ll/1/state")
            seq = 0

            def heard() -> bool:
                nonlocal seq
                seq += 1
                pub.put(_rec(1, seq))
                return len(b.inbox) > 0

            _wait(heard, 10.0, "a record across the mixed link")
            pub.undeclare()
        finally:
            b.close()
    finally:
        a.close()


_THREADS_PROBE = """
import json, os, sys, time
from pathlib import Path
from agent.zenoh_link import NeighbourLink, ZenohConfig, configure_runtime
configure_runtime()
a = NeighbourLink(ZenohConfig(listen=(sys.argv[1],)), "rt", 1, [])
b = NeighbourLink(ZenohConfig(connect=(sys.argv[1],)), "rt", 2, [1])
deadline = time.monotonic() + 10
seq = 0
from heliform_core.neighbour import NeighbourState, encode
while not b.inbox and time.monotonic() < deadline:
    seq += 1
    a.publish(encode(NeighbourState(1, seq, time.time_ns(), tuple(float(i) for i in range(18)))))
    time.sleep(0.01)
names = sorted((t / "comm").read_text().strip() for t in Path(f"/proc/{os.getpid()}/task").iterdir())
print(json.dumps({"heard": bool(b.inbox), "threads": names, "env": os.environ.get("ZENOH_RUNTIME")}))
b.close(); a.close()
"""


def _run_probe(script: str, user_env: str | None) -> subprocess.CompletedProcess[str]:
    """Run ``script`` in a fresh interpreter with ``ZENOH_RUNTIME`` unset, or set to ``user_env``, and a
    listen endpoint of its own as its argument."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("ZENOH_RUNTIME", None)
    if user_env is not None:
        env["ZENOH_RUNTIME"] = user_env
    return subprocess.run(
        [sys.executable, "-c", script, f"tcp/127.0.0.1:{_port()}"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs /proc")
@pytest.mark.parametrize("user_env", [None, "(app: (worker_threads: 2))"])
def test_configure_runtime_folds_zenoh_onto_one_thread_unless_the_user_chose(user_env: str | None) -> None:
    out = _run_probe(_THREADS_PROBE, user_env)
    assert out.returncode == 0, out.stderr[-2000:]
    doc = json.loads(out.stdout.strip().splitlines()[-1])
    assert doc["heard"]
    zenoh_threads = [n for n in doc["threads"] if n.split("-")[0] in ("app", "acc", "rx", "tx", "net")]
    if user_env is None:
        assert doc["env"] == RUNTIME_ONE_THREAD
        # One worker (and at most one thread for blocking work), no rx/tx/acc/net pools, and no Python
        # thread per subscriber.
        assert all(n.startswith("app-") for n in zenoh_threads) and len(zenoh_threads) <= 2, zenoh_threads
        assert len(doc["threads"]) <= 4, doc["threads"]
    else:
        assert doc["env"] == user_env  # the user's layout wins
        assert "rx-0" in zenoh_threads and "app-1" in zenoh_threads


_AGENT_RUNTIME_PROBE = """
import os, sys
from agent.cli import main
code = main(["--sysid", "9", "--zenoh-listen", sys.argv[1], "--clock-sync", "off", "--duration", "0.3"])
print(repr(os.environ.get("ZENOH_RUNTIME")), code)
"""


@pytest.mark.parametrize(
    ("user_env", "expected"),
    [(None, RUNTIME_AGENT), ("", RUNTIME_AGENT), ("(app: (worker_threads: 2))", None)],
)
def test_the_agent_runs_zenoh_with_one_receive_worker_unless_the_user_chose(
    user_env: str | None, expected: str | None
) -> None:
    out = _run_probe(_AGENT_RUNTIME_PROBE, user_env)  # ("": an empty one made Zenoh panic at the open)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == f"{expected or user_env!r} 0"


def test_an_empty_zenoh_runtime_is_dropped_before_a_session_opens(monkeypatch: pytest.MonkeyPatch) -> None:
    # (the GCS's status feed and `heliform router` open sessions too; Zenoh panics on an empty layout)
    monkeypatch.setenv("ZENOH_RUNTIME", " ")
    ZenohConfig(listen=(f"tcp/127.0.0.1:{_port()}",)).build()
    assert "ZENOH_RUNTIME" not in os.environ
    monkeypatch.setenv("ZENOH_RUNTIME", RUNTIME_AGENT)
    ZenohConfig().build()
    assert os.environ["ZENOH_RUNTIME"] == RUNTIME_AGENT  # a layout is the user's: left alone
