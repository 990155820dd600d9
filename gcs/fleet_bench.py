"""Fleet scale on one machine: ``heliform fleet bench`` and ``benchmarks/bench_fleet.py``.

Brings up fleets of growing size with ``heliform fleet up``'s machinery (one vehicle and one agent process
per helicopter), flies a short mission with a formation change, and reports per size: the real-time
factor (the slowest vehicle's simulated clock against the wall clock, from the GCS .tlog), control
deadline misses, neighbour-state age at use and transport latency (p50/p99), CPU (share of one core
during the flight) and RSS per process, and the largest size that ran in real time (factor >= 0.99 and
deadline misses < 1 %: ``"max_realtime_fleet"``), and the Zenoh links per agent (``zenoh_links_per_agent``:
``fleet up`` links each agent to its formation mesh only, see :func:`gcs.agents.zenoh_peers`).

Run directories (``fleet up``'s: ``fleet.json``, per-process logs, ``agent-<N>.json``, ``summary.json``,
``gcs.tlog``): with ``keep_runs`` every size's lies in ``<keep_runs>/fleet-<N>``; without it each size
flies in a temporary directory that is deleted if the size passed and kept otherwise (not real time, a
helicopter's final error over :data:`FINAL_ERROR_TOL_M` / :data:`FINAL_ERROR_TOL_RAD`, or a flight that
did not finish), under ``runs/fleet-bench-<time>/fleet-<N>``. The document's ``kept_runs`` names the kept
directories per size and ``failed`` each failed size's reasons.

``repeat`` > 1 flies each size that many times (directories ``fleet-<N>-<k>``, keys ``"<N>-<k>"`` in
``kept_runs`` and ``failed``): the size's row is its median run (:func:`median_run`) and ``repeats`` holds
every run's row. On a shared machine one size's deadline misses vary by several times from run to run.
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from pymavlink import mavutil

from gcs import stoppable
from gcs.agents import is_angle, zenoh_peers
from gcs.capacity import fleet_cores
from gcs.fleet_run import ProcessExit, fleet_up
from gcs.overload import machine_times_s
from heliform_core.jsondoc import num
from mission.load import loads

log = logging.getLogger("heliform.fleet.bench")

#: A follower's final length error [m] above which its size failed (as gcs.chaos and the fleet tests judge).
FINAL_ERROR_TOL_M = 0.1
#: A follower's final angle error [rad] above which its size failed.
FINAL_ERROR_TOL_RAD = 0.1


def mission_text(n: int, flight_s: float) -> str:
    """n helicopters in at most four rows: row 0 a lead and l-alpha wingmen flying on it, each later row
    trailing the one ahead, column by column (max(4, ceil(n / 4)) columns).

    The rows stay at four so that no chain of followers is deeper than four: the formation change's
    transient grows down a chain of l-alpha followers, and with columns of four under a chained first row
    (ten deep at 32 helicopters) the tails of the 16- and 32-helicopter fleets crashed in the loop model
    (``heliform.loopsim``) at the change; this layout flies 64 within 2 cm there."""
    cols = max(4, math.ceil(n / 4))
    fleet, topo, f1, f2 = [], [], [], []
    for i in range(n):
        sysid = i + 1
        row, col = divmod(i, cols)
        fleet.append(f"  - {{sysid: {sysid}, start_m: [{-6 * row}, {6 * col}, -10]}}")
        if i == 0:
            topo.append("  - {sysid: 1, scheme: leader}")
            f1.append("      - {sysid: 1}")
            f2.append("      - {sysid: 1}")
        elif row == 0:
            topo.append(f"  - {{sysid: {sysid}, scheme: l-alpha, leaders: [1]}}")
            f1.append(f"      - {{sysid: {sysid}, l_m: {6 * col}, alpha_deg: 90}}")
            f2.append(f"      - {{sysid: {sysid}, l_m: {7 * col}, alpha_deg: 90}}")
        else:
            topo.append(f"  - {{sysid: {sysid}, scheme: l-alpha, leaders: [{sysid - cols}]}}")
            f1.append(f"      - {{sysid: {sysid}, l_m: 6, alpha_deg: 180}}")
            f2.append(f"      - {{sysid: {sysid}, l_m: 7, alpha_deg: 180}}")
    return "\n".join(
        [
            "format_version: 1",
            f"name: bench-{n}",
            "fleet:",
            *fleet,
            "topology:",
            *topo,
            "formations:",
            "  tight:",
            "    slots:",
            *f1,
            "  wide:",
            "    slots:",
            *f2,
            "initial_formation: tight",
            "timeline:",
            "  - {at_s: 3, formation: wide, transition_s: 5}",
            "path: {velocity_mps: [1, 0, 0]}",
            "control: {rate_hz: 100, gains: rate}",
            f"simulation: {{duration_s: {flight_s}}}",
            "",
        ]
    )


def realtime_factors(tlog: Path) -> list[float]:
    log = mavutil.mavlink_connection(str(tlog))
    first: dict[int, tuple[float, float]] = {}
    last: dict[int, tuple[float, float]] = {}
    while (m := log.recv_match(type="ATTITUDE")) is not None:
        s = m.get_srcSystem()
        sample = (m.time_boot_ms * 1e-3, m._timestamp)
        first.setdefault(s, sample)
        last[s] = sample
    return [(last[s][0] - first[s][0]) / max(1e-9, last[s][1] - first[s][1]) for s in last]


def pct(xs: list[float], q: float) -> float:
    xs = sorted(x for x in xs if x == x)
    return xs[min(len(xs) - 1, int(q / 100 * len(xs)))] if xs else float("nan")


#: Before each size's bring-up the machine's busy share is measured for this long [s], nothing of the bench
#: running: the other processes' load, set beside the size's figures (``background_busy_pct``).
BACKGROUND_S = 1.0


def background_busy_pct(window_s: float = BACKGROUND_S) -> float:
    """The share of all cores [%] busy over the next ``window_s`` seconds (what else runs on the machine)."""
    busy0, _steal = machine_times_s()
    t0 = time.monotonic()
    time.sleep(window_s)  # a measurement window, not a wait for a condition
    busy1, _steal = machine_times_s()
    return 100 * (busy1 - busy0) / ((time.monotonic() - t0) * (os.cpu_count() or 1))


def run_size(
    n: int, flight_s: float, run_dir: Path, fork_server: bool = False, speed: float = 1.0
) -> tuple[dict[str, float], dict[str, Any]]:
    """Fly an ``n``-helicopter fleet for ``flight_s`` simulated seconds at ``speed`` in ``run_dir`` and
    measure it: the size's row and the flight's summary (``summary.json``). ``fork_server``: as ``fleet up
    --fork-server``. The row's real-time factor is relative to ``speed`` (1: the vehicles kept it)."""
    mission = loads(mission_text(n, flight_s))
    background_pct = background_busy_pct()
    doc = stoppable.run(
        fleet_up(mission, run_dir, flight_s, speed=speed, status=False, fork_server=fork_server)
    )
    rtf = [f / speed for f in realtime_factors(run_dir / "gcs.tlog")]
    agents = [json.loads((run_dir / f"agent-{i}.json").read_text()) for i in range(1, n + 1)]
    vs = doc["vehicles"].values()
    errs = [abs(e) for v in vs for k, e in v["final_error"].items() if not is_angle(k)]
    misses = {int(a["sysid"]): num(a["deadline_miss_fraction"]) for a in agents}
    worst = max(misses, key=misses.__getitem__)  # (max keeps the first, the lowest sysid, of equals)
    agent_cpu = {int(s): _flight_cpu_pct(v, "agent", flight_s) for s, v in doc["vehicles"].items()}
    busiest = max(agent_cpu, key=agent_cpu.__getitem__)
    row = {
        "helicopters": n,
        "speed": speed,
        "realtime_factor_min": min(rtf),
        "deadline_miss_pct": 100 * misses[worst],
        # Whose misses those are, and the median agent's: one hot spot (in the bench's mission the lead,
        # whom every follower watches and asks the time) or the whole fleet.
        "deadline_miss_sysid": worst,
        "deadline_miss_median_pct": 100 * statistics.median(misses.values()),
        # The same from the mission start on (the start-up's mission download and kernel loading left out).
        "flight_miss_pct": 100 * max(num(a.get("flight_deadline_miss_fraction")) for a in agents),
        "age_p50_ms": statistics.median(num(a["neighbour_age_p50_ms"]) for a in agents[1:]),
        "age_p99_ms": max(num(a["neighbour_age_p99_ms"]) for a in agents[1:]),
        "latency_p50_ms": statistics.median(num(a["neighbour_latency_p50_ms"]) for a in agents[1:]),
        "latency_p99_ms": max(num(a["neighbour_latency_p99_ms"]) for a in agents[1:]),
        # During the flight only: start-up (imports, compiled kernels, the mission download) is ~1 s of
        # CPU per process, a sizeable share of a short flight that a long one would not pay. (Shares of
        # a core per wall second, whatever the speed.)
        "vehicle_cpu_pct": statistics.mean(_flight_cpu_pct(v, "vehicle", flight_s) for v in vs),
        "agent_cpu_pct": statistics.mean(agent_cpu.values()),
        "agent_cpu_max_pct": agent_cpu[busiest],
        "agent_cpu_max_sysid": busiest,
        # The ground station's process (its MAVLink link to every vehicle, the agents' status, the tlog).
        "gcs_cpu_pct": float(doc.get("gcs_cpu_pct_flight") or math.nan),
        "vehicle_rss_mb": statistics.mean(v["processes"]["vehicle"].get("rss_mb", 0) for v in vs),
        "agent_rss_mb": statistics.mean(a["rss_mb"] for a in agents),
        "max_final_error_m": max(errs) if errs else 0.0,
        # The load watch's peak over 5 s windows of the flight: all the machine's cores busy, in %.
        "machine_busy_pct": 100 * float(doc.get("machine_busy_share_peak") or math.nan),
        # What fleet up's pre-flight estimate (gcs.capacity) expects of the fleet's processes alone, in % of
        # all cores: set beside the measured peak, how far this machine is from the reference one.
        "estimated_busy_pct": 100 * fleet_cores(n, speed) / (os.cpu_count() or 1),
        # Of all cores, the most the hypervisor took from this VM in one window (a shared host's noise).
        "machine_steal_pct": 100 * float(doc.get("machine_steal_share_peak") or 0.0),
        # Of all cores, busy in the second before the bring-up: other processes sharing the machine (an
        # earlier fleet left running once took a real-time 16 to 1.9 % misses at 94 % busy).
        "background_busy_pct": background_pct,
        # Zenoh links per agent as fleet up lays them out (its mesh only; N - 1 for a full mesh).
        "zenoh_links_per_agent": statistics.mean(
            len(p) for p in zenoh_peers({t.sysid: list(t.leaders) for t in mission.topology}).values()
        ),
    }
    return row, doc


#: Host steal [% of the cores, peak 5 s window] from which a failed real-time verdict names it: the same
#: fleet missed 0.05 % with ≤ 0.3 % stolen and 0.9-1.3 % with 26-29 % stolen (docs/scale.md).
STEAL_NOTE_PCT = 5.0
#: Background busy share [% of the cores, the second before the bring-up] from which a failed real-time
#: verdict names it (an idle machine here: 0.5-2 %).
BACKGROUND_NOTE_PCT = 5.0


def failures(row: dict[str, float], summary: dict[str, Any], named: int = 4) -> list[str]:
    """Why a size failed (empty: it passed): not real time, a process that exited in flight, or a follower
    whose final error is missing, not finite or over the tolerance (:data:`FINAL_ERROR_TOL_M`,
    :data:`FINAL_ERROR_TOL_RAD`); one reason per helicopter, the first ``named`` helicopters named and the
    rest counted."""
    out = []
    if not is_realtime(row):
        rtf, miss = row["realtime_factor_min"], row["deadline_miss_pct"]
        steal = row.get("machine_steal_pct", 0.0)
        host = (
            f"; the hypervisor took {steal:.1f} % of the cores (steal): a shared host's verdict, fly it "
            "again when the host is quieter"
            if steal >= STEAL_NOTE_PCT
            else ""
        )
        background = row.get("background_busy_pct", 0.0)
        if background >= BACKGROUND_NOTE_PCT:
            host += (
                f"; the machine was {background:.1f} % busy before the fleet started: other processes "
                "share it, fly it again without them"
            )
        out.append(f"not real time (factor {rtf:.3f}, misses {miss:.2f} %{host})")
    out += [ProcessExit.from_doc(e).describe() for e in summary.get("process_exits", [])]
    bad = []
    for s, v in sorted(summary.get("vehicles", {}).items(), key=lambda kv: int(kv[0])):
        if v.get("scheme") == "leader":
            continue
        errors = v.get("final_error") or {}
        if not errors:
            bad.append(f"helicopter {s}: no final error (status {v.get('status')})")
            continue
        over = [
            f"{name} {e:+.3g} {'rad' if is_angle(name) else 'm'}"
            for name, e in errors.items()
            if not (
                math.isfinite(e) and abs(e) <= (FINAL_ERROR_TOL_RAD if is_angle(name) else FINAL_ERROR_TOL_M)
            )
        ]
        if over:
            bad.append(f"helicopter {s}: " + ", ".join(over))
    out += bad[:named]
    if len(bad) > named:
        out.append(f"{len(bad) - named} more helicopters over the tolerance")
    return out


def _flight_cpu_pct(vehicle: dict[str, Any], kind: str, flight_s: float) -> float:
    proc = vehicle["processes"][kind]
    if "cpu_pct_flight" in proc:
        return float(proc["cpu_pct_flight"])
    return 100.0 * float(proc.get("cpu_s") or 0.0) / flight_s  # no start snapshot: whole life


def is_realtime(row: dict[str, float]) -> bool:
    return row["realtime_factor_min"] >= 0.99 and row["deadline_miss_pct"] < 1.0


def _largest(rows: list[dict[str, float]]) -> str:
    speed = rows[0].get("speed", 1.0) if rows else 1.0
    return "largest real-time fleet" if speed == 1.0 else f"largest fleet keeping up with speed {speed:g}"


def table(rows: list[dict[str, float]]) -> str:
    """The sizes' figures, one line per figure (its JSON key) and one column per size: two dozen figures
    across would not fit a terminal."""
    keys = list(rows[0])
    width = max(map(len, keys))
    lines = [f"{k:<{width}}" + "".join(f"{r[k]:>10.3g}" for r in rows) for k in keys]
    ok = [int(r["helicopters"]) for r in rows if is_realtime(r)]
    lines.append(
        f"{_largest(rows)}: {max(ok) if ok else 0} helicopters (CPU % of one core per process "
        "during the flight)"
    )
    return "\n".join(lines)


def kept_lines(doc: dict[str, Any]) -> list[str]:
    """One line per kept run directory of a :func:`bench` document, with why its size failed if it did."""
    failed = doc.get("failed") or {}

    def what(label: str) -> str:
        n, _, k = label.partition("-")  # "<N>", or "<N>-<k>" for run k of a repeated size
        return f"{n} helicopters" + (f" (run {k})" if k else "")

    return [
        f"{what(label)}: run directory {path}"
        + (f" (failed: {'; '.join(failed[label])})" if label in failed else "")
        for label, path in (doc.get("kept_runs") or {}).items()
    ]


def median_run(rows: list[dict[str, float]]) -> dict[str, float]:
    """The median of a size's repeated runs, ordered real-time ones first, then by deadline misses (of an
    even number, the worse of the middle two): one lucky or unlucky run on a shared machine decides
    nothing."""
    ranked = sorted(rows, key=lambda r: (not is_realtime(r), r["deadline_miss_pct"]))
    return ranked[len(ranked) // 2]


def bench(
    sizes: list[int],
    flight_s: float,
    keep_runs: Path | None = None,
    repeat: int = 1,
    fork_server: bool = False,
    speed: float = 1.0,
) -> dict[str, Any]:
    """Fly each size ``repeat`` times in turn at ``speed`` (stopping after the first size whose median run
    does not keep up with it); see the module docstring for which run directories are kept and where."""
    if repeat < 1:
        raise ValueError(f"repeat must be at least 1, got {repeat}")
    rows: list[dict[str, float]] = []
    repeats: dict[str, list[dict[str, float]]] = {}
    kept: dict[str, str] = {}
    failed: dict[str, list[str]] = {}
    failed_root = Path("runs") / time.strftime("fleet-bench-%Y%m%d-%H%M%S")

    def fly(n: int, label: str) -> dict[str, float]:
        if keep_runs is not None:
            run_dir = keep_runs / f"fleet-{label}"
            if run_dir.exists():
                shutil.rmtree(run_dir)  # another bench's files would mix with this flight's
            run_dir.mkdir(parents=True)
        else:
            run_dir = Path(tempfile.mkdtemp(prefix=f"bench-fleet-{label}-"))
        why: list[str] = []
        try:
            row, summary = run_size(n, flight_s, run_dir, fork_server=fork_server, speed=speed)
            why = failures(row, summary)
        except BaseException as exc:
            why = [f"flight did not finish: {exc!r}"]
            raise
        finally:
            if keep_runs is None and not why:
                shutil.rmtree(run_dir, ignore_errors=True)
            else:
                if keep_runs is None:
                    failed_root.mkdir(parents=True, exist_ok=True)
                    run_dir = Path(shutil.move(str(run_dir), failed_root / f"fleet-{label}"))
                kept[label] = str(run_dir)
                if why:
                    failed[label] = why
                    log.warning(
                        "%d helicopters failed: %s; run directory kept: %s", n, "; ".join(why), run_dir
                    )
        return row

    def document(interrupted: str | None) -> dict[str, Any]:
        ok = [int(r["helicopters"]) for r in rows if is_realtime(r)]
        doc: dict[str, Any] = {"sizes": rows, "max_realtime_fleet": max(ok) if ok else 0, "speed": speed}
        if repeat > 1:
            doc["repeats"] = repeats
        doc.update(failed=failed, kept_runs=kept, interrupted=interrupted)
        return doc

    try:
        for n in sizes:
            try:
                runs = [fly(n, str(n) if repeat == 1 else f"{n}-{k}") for k in range(1, repeat + 1)]
            except (KeyboardInterrupt, stoppable.Terminated):
                raise
            except Exception:
                # A fleet this machine could not even start (a saturated 32: its start not acknowledged)
                # is a failed size like one that missed its deadlines; `failed` names why, and the
                # sizes flown before it are the result.
                break
            row = median_run(runs)
            if repeat > 1:
                repeats[str(n)] = runs
            rows.append(row)
            if not is_realtime(row):
                break  # larger fleets will not do better on the same machine
    except (KeyboardInterrupt, stoppable.Terminated) as exc:
        # Hours of flights should not be lost to a Ctrl-C in the last size: the sizes done are the result.
        why = "SIGTERM" if isinstance(exc, stoppable.Terminated) else "Ctrl-C (SIGINT)"
        raise BenchInterrupted(document(why)) from exc
    return document(None)


class BenchInterrupted(Exception):
    """The bench was stopped (Ctrl-C, SIGTERM) in a flight; :attr:`doc` is its document of the sizes
    flown to their end, its ``interrupted`` naming what stopped it (the size in flight is not in it)."""

    def __init__(self, doc: dict[str, Any]) -> None:
        super().__init__(f"fleet bench interrupted ({doc['interrupted']}) after {len(doc['sizes'])} sizes")
        self.doc = doc
