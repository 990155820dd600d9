"""``heliform plot RUN_DIR``: figures of a ``heliform fleet up`` run directory, as PNG files.

* ``formation-errors.png`` — each agent's formation (or, for a leader, path-tracking) errors over mission
  time, from the 10 Hz ``series`` in ``agent-<N>.json``; lengths [m] and angles [rad] on separate axes;
* ``paths-3d.png`` — every helicopter's path (from LOCAL_POSITION_NED in ``gcs.tlog``; up is -z),
  with a helicopter marker and its sysid every ``--marker-s`` seconds;
* ``inputs.png`` — the applied inputs (ACTUATOR_OUTPUT_STATUS in ``gcs.tlog``: T [N], M_phi [N m],
  M_theta [N m], T_T [N]) over time.

Written into ``RUN_DIR/plots`` (or ``--out DIR``). Exit 2 when RUN_DIR is not a run directory
(no ``fleet.json``), 0 otherwise (a missing input only skips its figure, with a warning).
"""

from __future__ import annotations

import argparse
import json
import logging
import struct
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from heliform_core.cliargs import positive_s

log = logging.getLogger("heliform.plot")

INPUT_LABELS = ("T [N]", "M_phi [N m]", "M_theta [N m]", "T_T [N]")


class NotARunDir(ValueError):
    """The directory is not a ``heliform fleet up`` run directory."""


def read_tlog(path: Path, types: set[str]) -> Iterator[tuple[float, Any]]:
    """(receive time [s since the epoch], message) for each frame of ``types`` in a .tlog."""
    from pymavlink.dialects.v20 import common as mavlink2

    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    data = path.read_bytes()
    i, n = 0, len(data)
    while i + 9 <= n:
        (t_us,) = struct.unpack_from(">Q", data, i)
        i += 8
        b = data[i]
        if b == 0xFD and i + 10 <= n:
            size = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
        elif b == 0xFE and i + 6 <= n:
            size = 8 + data[i + 1]
        else:
            log.warning("%s: unframed bytes at offset %d; stopping there", path, i)
            return
        frame = data[i : i + size]
        i += size
        try:
            msgs = mav.parse_buffer(frame) or []
        except Exception:  # noqa: BLE001 - a bad frame in a log is skipped
            continue
        for m in msgs:
            if m.get_type() in types:
                yield t_us * 1e-6, m


def load_run(run_dir: Path) -> dict[str, Any]:
    """What the figures need: fleet.json, agents' series and the tlog's positions and inputs."""
    fleet_json = run_dir / "fleet.json"
    if not run_dir.is_dir() or not fleet_json.is_file():
        raise NotARunDir(f"{run_dir} is not a run directory (no fleet.json; made by heliform fleet up)")
    try:
        fleet = json.loads(fleet_json.read_text())
        sysids = [int(h["sysid"]) for h in fleet["helicopters"]]
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise NotARunDir(f"{fleet_json}: not a fleet description ({exc})") from None
    summary_path = run_dir / "summary.json"
    start_ns = None
    if summary_path.is_file():
        start_ns = json.loads(summary_path.read_text()).get("start_ns")
    agents: dict[int, dict[str, Any]] = {}
    for s in sysids:
        p = run_dir / f"agent-{s}.json"
        if p.is_file():
            agents[s] = json.loads(p.read_text())
    pos: dict[int, list[tuple[float, float, float, float]]] = {s: [] for s in sysids}
    act: dict[int, list[tuple[float, ...]]] = {s: [] for s in sysids}
    tlog = run_dir / "gcs.tlog"
    if tlog.is_file():
        for t, m in read_tlog(tlog, {"LOCAL_POSITION_NED", "ACTUATOR_OUTPUT_STATUS"}):
            s = m.get_srcSystem()
            if s not in pos:
                continue
            if m.get_type() == "LOCAL_POSITION_NED":
                pos[s].append((t, m.x, m.y, m.z))
            else:
                act[s].append((t, *m.actuator[:4]))
    t0 = start_ns * 1e-9 if start_ns else min((v[0][0] for v in pos.values() if v), default=0.0)
    return {"sysids": sysids, "agents": agents, "positions": pos, "inputs": act, "t0": t0}


def plot_run(run_dir: Path, out_dir: Path, marker_s: float = 5.0) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from gcs.agents import is_angle

    data = load_run(run_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    series = {s: a.get("series") for s, a in data["agents"].items() if a.get("series")}
    if series:
        fig, (ax_m, ax_r) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
        for s, ser in sorted(series.items()):
            t = ser["t"]
            for name, vals in ser.items():
                if name == "t":
                    continue
                (ax_r if is_angle(name) else ax_m).plot(t, vals, label=f"{name} (heli {s})")
        ax_m.set_ylabel("length error [m]")
        ax_r.set_ylabel("angle error [rad]")
        ax_r.set_xlabel("mission time [s]")
        for ax in (ax_m, ax_r):
            ax.grid(True)
            ax.legend(fontsize=7, ncol=2)
        fig.suptitle(f"formation errors — {run_dir.name}")
        written.append(_save(fig, out_dir / "formation-errors.png"))
    else:
        log.warning("no agent error series in %s: formation-errors.png skipped", run_dir)

    pos = {s: np.asarray(v) for s, v in data["positions"].items() if v}
    if pos:
        fig = plt.figure(figsize=(9, 7))
        ax = fig.add_subplot(projection="3d")
        for s, p in sorted(pos.items()):
            (line,) = ax.plot(p[:, 1], p[:, 2], -p[:, 3], label=f"heli {s}")
            t = p[:, 0] - data["t0"]
            marks = np.arange(max(t[0], 0.0), t[-1] + 1e-9, marker_s) if marker_s > 0 else np.empty(0)
            for tm in marks:
                k = int(np.searchsorted(t, tm))
                k = min(k, len(t) - 1)
                ax.scatter(p[k, 1], p[k, 2], -p[k, 3], marker="^", s=40, color=line.get_color())
                ax.text(p[k, 1], p[k, 2], -p[k, 3], f" {s}", fontsize=7)
        allp = np.concatenate(list(pos.values()))
        pts = np.column_stack([allp[:, 1], allp[:, 2], -allp[:, 3]])
        centre = (pts.max(axis=0) + pts.min(axis=0)) / 2.0
        half = max(float((pts.max(axis=0) - pts.min(axis=0)).max()) / 2.0, 2.0)
        ax.set_xlim(centre[0] - half, centre[0] + half)  # equal scales: the true geometry
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_zlim(centre[2] - half, centre[2] + half)
        ax.set_xlabel("x north [m]")
        ax.set_ylabel("y east [m]")
        ax.set_zlabel("up (-z) [m]")
        ax.legend()
        ax.set_title(f"paths, markers every {marker_s:g} s — {run_dir.name}")
        written.append(_save(fig, out_dir / "paths-3d.png"))
    else:
        log.warning("no LOCAL_POSITION_NED in %s/gcs.tlog: paths-3d.png skipped", run_dir)

    act = {s: np.asarray(v) for s, v in data["inputs"].items() if v}
    if act:
        fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
        for s, a in sorted(act.items()):
            for k, ax in enumerate(axes):
                ax.plot(a[:, 0] - data["t0"], a[:, k + 1], label=f"heli {s}")
        for ax, lab in zip(axes, INPUT_LABELS, strict=True):
            ax.set_ylabel(lab)
            ax.grid(True)
        axes[0].legend(fontsize=7, ncol=4)
        axes[-1].set_xlabel("mission time [s]")
        fig.suptitle(f"applied inputs (ACTUATOR_OUTPUT_STATUS) — {run_dir.name}")
        written.append(_save(fig, out_dir / "inputs.png"))
    else:
        log.warning("no ACTUATOR_OUTPUT_STATUS in %s/gcs.tlog: inputs.png skipped", run_dir)
    return written


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="heliform plot", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("run_dir", type=Path, help="a heliform fleet up run directory")
    p.add_argument("--out", type=Path, help="output directory (default RUN_DIR/plots)")
    p.add_argument(
        "--marker-s", type=positive_s, default=5.0, help="helicopter marker interval [s] (default 5)"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    try:
        written = plot_run(args.run_dir, args.out or args.run_dir / "plots", args.marker_s)
    except NotARunDir as exc:
        print(f"heliform plot: {exc}", file=sys.stderr)
        return 2
    for p in written:
        print(p)
    return 0
