"""``heliform demo``: what ``make demo`` runs.

1. A real SITL fleet — eight vehicle processes and eight onboard agents, MAVLink 2 over UDP, Zenoh peers on
   loopback — flies the paper's grid-to-cube formation change in a rising and falling lateral wind
   (``examples/paper-cube.yaml``); run directory ``<run-dir>/sitl`` with logs, .tlog, summary and plots.
2. The paper's Secs. 5.1-5.3 reproduced in-process at 1 kHz (tables, JSON and figures in
   ``<run-dir>/paper/<scenario>``).
"""

from __future__ import annotations

import argparse
import importlib.util
import logging
import sys
from pathlib import Path
from typing import Any

from heliform import sim_cli

log = logging.getLogger("heliform.demo")
ROOT = Path(__file__).resolve().parent.parent


def saturation_note(summary: dict[str, Any], mission: Path) -> str | None:
    """What to make of the table when the machine was saturated in flight (``fleet up``'s load watch):
    the agents then miss control deadlines and the errors are the machine's, not the controller's. None
    when it was not."""
    saturated, starved = summary.get("machine_saturated"), summary.get("machine_stolen")
    if not (saturated or starved):
        return None
    misses = max(
        (v.get("deadline_miss_fraction") or 0.0 for v in summary.get("vehicles", {}).values()), default=0.0
    )
    busy = summary.get("machine_busy_share_peak") or 1.0
    steal = summary.get("machine_steal_share_peak") or 0.0
    stolen = f", {steal:.0%} of them taken by the hypervisor (steal)" if steal >= 0.05 else ""
    what = (
        f"saturated in flight (up to {busy:.0%} of its cores busy{stolen})"
        if saturated
        else f"starved in flight (the hypervisor took up to {steal:.0%} of its cores)"
    )
    return (
        f"  note: this machine was {what}; the "
        f"agents missed up to {misses:.0%} of their control deadlines, so these errors are the machine's, "
        "not the formation law's. Run it again on a quieter host, or slower: "
        f"heliform fleet up {mission} --speed 0.5"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="heliform demo", description=__doc__)
    p.add_argument(
        "--run-dir", type=Path, default=Path("runs/demo"), help="where results go (default runs/demo)"
    )
    p.add_argument("--mission", type=Path, default=ROOT / "examples" / "paper-cube.yaml")
    p.add_argument("--skip-paper", action="store_true", help="only the SITL fleet")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")

    from gcs import stoppable
    from gcs.fleet_run import fleet_up
    from mission.load import load_file

    mission = load_file(args.mission)
    duration = mission.simulation.duration_s if mission.simulation and mission.simulation.duration_s else 35.0
    sitl = args.run_dir / "sitl"
    try:
        doc = stoppable.run(fleet_up(mission, sitl, duration, fork_server=True))  # as `fleet up` does
    except stoppable.Terminated:
        print("heliform demo: terminated (SIGTERM); every process stopped", file=sys.stderr)
        return stoppable.TERMINATED_EXIT
    print()
    print(f"SITL fleet {doc['scenario']}: final formation errors (m / rad) after {duration:g} s")
    for hid, v in doc["vehicles"].items():
        errs = "  ".join(f"{k}={e:+.3f}" for k, e in v["final_error"].items()) or "(lead)"
        print(f"  {hid:>3} {v['scheme']:<8} {errs}")
    print(f"  minimum separation {doc['min_separation_m']:.2f} m")
    note = saturation_note(doc, args.mission)
    if note is not None:
        print(note)
    if importlib.util.find_spec("heliform.plot_cli") is not None:
        from heliform import plot_cli

        plot_cli.main([str(sitl)])
    if not args.skip_paper:
        for name, extra in (
            ("l-alpha", ["--compare-wind"]),
            ("l-l", ["--compare-wind"]),
            ("cube", ["--wind"]),
        ):
            out = args.run_dir / "paper" / name
            rc = sim_cli.main([name, *extra, "--json", str(out / "result.json"), "--plot", str(out)])
            if rc != 0:
                return rc
    log.info("demo results in %s", args.run_dir)
    return 0
