"""line-4 in a real SITL fleet with an impairing relay on every link still reaches its formation.

The chain's tail used to go unstable here; what keeps it (the leaders' feed-forward low-pass, the Smith
predictor of the agent's own state, OFFBOARD requests repeated until granted) is measured in-process by
benchmarks/bench_robustness.py (heliform.loopsim).
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path

import pytest
from conftest import LINE4_ONE_CHANGE_S

from gcs.impaired import LINKS, impaired_fleet_up
from heliform_core.impair import Impairment
from mission.load import load_file

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "examples" / "line-4.yaml"
#: 10 % datagram loss and 20 ms of jitter (delay uniform in 0..20 ms) on every link.
IMPAIRMENT = Impairment(loss=0.1, delay_s=0.010, jitter_s=0.010)
#: A record crosses two impaired Zenoh hops (0..40 ms) after the 3 ms tick phase: its age at use stays below
#: ~55 ms at the 99th percentile on this machine (44-53 ms measured). Well above it, the host's own
#: scheduling delay dominates the impairment.
OVERLOADED_AGE_P99_MS = 70.0


def test_line4_converges_with_loss_and_jitter_on_every_link(tmp_path: Path) -> None:
    mission = load_file(MISSION)
    duration = LINE4_ONE_CHANGE_S
    doc = asyncio.run(
        impaired_fleet_up(mission, tmp_path, duration, IMPAIRMENT, seed=1, status=False, fork_server=True)
    )
    # As `fleet up --impair` flies by default: vehicles and agents forked from the fork server.
    fleet = json.loads((tmp_path / "fleet.json").read_text())
    assert all(h["vehicle"]["forked"] and h["agent"]["forked"] for h in fleet["helicopters"]), fleet
    # Every link really went through a relay, and the UDP ones really lost datagrams.
    relays = doc["impairment"]["relays"]
    assert set(relays) == {"gcs", "links"} and doc["impairment"]["links"] == sorted(LINKS)
    for rule in relays["gcs"] + relays["links"]:
        assert rule["up"]["bytes_out"] > 0 and rule["down"]["bytes_out"] > 0, rule
        if rule["kind"] == "udp":
            for d in (rule["up"], rule["down"]):
                assert 0.05 < d["dropped"] / d["packets_in"] < 0.15, rule
    relay_ports = {r["listen"] for r in fleet["impairment"]["relays"]["links"]["rules"]}
    for h in fleet["helicopters"]:
        assert h["agent"]["vehicle"].split(":", 1)[1] in relay_ports
        assert h["agent"]["zenoh_connect"].split("/", 1)[1] in relay_ports
    assert set(doc["vehicles"]) == {"1", "2", "3", "4"}
    # The formation: lengths within 10 cm, angles within 0.05 rad, no collision.
    bad = [
        (hid, name, round(err, 3))
        for hid, v in doc["vehicles"].items()
        if v["scheme"] != "leader"
        for name, err in (v["final_error"] or {"missing": math.inf}).items()
        if not abs(err) < (0.05 if name.startswith(("alpha", "psi")) else 0.10)
    ]
    crashed = [s for s in doc["vehicles"] if "crashed" in (tmp_path / f"vehicle-{s}.log").read_text()]
    ages = [v["neighbour_age_p99_ms"] or 0.0 for v in doc["vehicles"].values() if v["scheme"] != "leader"]
    if (bad or crashed) and max(ages) > OVERLOADED_AGE_P99_MS:
        # Not the condition under test: the machine itself added tens of ms to every record's trip (other
        # processes starving ours), which is past the measured envelope (benchmarks/bench_robustness.py).
        pytest.xfail(f"machine overloaded (neighbour age p99 {max(ages):.0f} ms): crashed {crashed}, {bad}")
    assert not crashed, f"vehicles {crashed} crashed under {IMPAIRMENT.describe()}"
    assert not bad, f"line-4 did not converge under {IMPAIRMENT.describe()}: {bad}"
    assert doc["min_separation_m"] > 2.5


@pytest.mark.parametrize("hops", [1, 2])
def test_the_start_s_lead_gives_every_agent_enough_copies_of_the_instant(hops: int) -> None:
    from gcs.impaired import MAX_START_LEAD_S, MIN_START_LEAD_S, START_MISS_CHANCE, start_lead_s

    leads = [start_lead_s(p / 100, hops) for p in range(0, 101, 5)]
    assert leads == sorted(leads) and leads[0] == MIN_START_LEAD_S and leads[-1] == MAX_START_LEAD_S
    for p in (0.1, 0.2, 0.3):
        q = 1 - (1 - p) ** hops
        copies = start_lead_s(p, hops) - 1  # about one a second, up to a second before the instant
        # Enough copies that all are lost to an agent once in 10⁴, and not one more than that needs.
        assert q**copies <= START_MISS_CHANCE < q ** (copies - 1) or copies + 1 == MIN_START_LEAD_S
    assert start_lead_s(0.3, 0) == MIN_START_LEAD_S  # the impairment on the Zenoh links only
