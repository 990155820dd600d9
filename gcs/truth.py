"""Formation errors as the vehicles' own telemetry has them, independent of the agents' clocks.

An agent's reported error compares its own state with its *extrapolated* leader, so a clock error
between the two hides in it (the follower holds a formation around where it wrongly believes the
leader is). This module measures the real geometry from what the ground station logged (``gcs.tlog``):
LOCAL_POSITION_NED (CoM) and ATTITUDE of every vehicle, put on one time base — each vehicle's
``time_boot_ms`` plus its boot instant on the GCS clock, estimated as the smallest receive time minus
boot time over the log (the least-delayed frame: a min-delay filter, so GCS receive jitter does not
enter) — and the l-α outputs of each follower evaluated from its and its leader's states at the same
instant with :func:`heliform_core.io.lalpha_io`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pymavlink import mavutil

from heliform_core.io import LALPHA_FRAMES, lalpha_io, lalpha_leader
from heliform_core.model import kinematics
from heliform_core.params import NOMINAL
from mission.model import Mission


def _tracks(tlog: Path) -> dict[int, np.ndarray]:
    """Per sysid, rows (t [s, GCS clock], x, y, z [m; NED], roll, pitch, yaw [rad]) at the position rate."""
    pos: dict[int, list[tuple[float, float, float, float]]] = {}
    att: dict[int, list[tuple[float, float, float, float]]] = {}
    boot: dict[int, float] = {}
    log = mavutil.mavlink_connection(str(tlog))
    try:
        while (m := log.recv_match(type=["LOCAL_POSITION_NED", "ATTITUDE"])) is not None:
            s, tb = m.get_srcSystem(), m.time_boot_ms * 1e-3
            boot[s] = min(boot.get(s, math.inf), m._timestamp - tb)
            if m.get_type() == "LOCAL_POSITION_NED":
                pos.setdefault(s, []).append((tb, m.x, m.y, m.z))
            else:
                att.setdefault(s, []).append((tb, m.roll, m.pitch, m.yaw))
    finally:
        log.close()
    out = {}
    for s, rows in pos.items():
        if s not in att:
            continue
        p = np.array(sorted(set(rows)))
        a = np.array(sorted(set(att[s])))
        yaw = np.unwrap(a[:, 3])
        cols = [np.interp(p[:, 0], a[:, 0], a[:, k]) for k in (1, 2)] + [np.interp(p[:, 0], a[:, 0], yaw)]
        out[s] = np.column_stack([p[:, 0] + boot[s], p[:, 1:4], *cols])
    return out


def _state(row: np.ndarray) -> np.ndarray:
    x = np.zeros(12)
    x[0:3] = row[1:4]
    x[6:9] = row[4:7]
    return x


def lalpha_errors(
    run_dir: Path, mission: Mission, formation: str, t_from_s: float, t_to_s: float, start_ns: int
) -> dict[str, dict[str, float]]:
    """Mean l-α output errors (``l<j><i>`` [m], ``alpha<j><i>`` [rad], ``z<j><i>`` [m]) of every l-α
    follower of ``formation`` over mission time [t_from_s, t_to_s] (GCS clock from ``start_ns``), in the
    mission's ``control.lalpha_frame``."""
    tracks = _tracks(run_dir / "gcs.tlog")
    t0 = start_ns * 1e-9
    hover = np.array([NOMINAL.mass_kg * 9.81, 0.0, 0.0, 0.0])
    frame = LALPHA_FRAMES.index(mission.control.lalpha_frame)
    out: dict[str, dict[str, float]] = {}
    for slot in mission.formation(formation).slots:
        if slot.scheme != "l-alpha":
            continue
        (lead,) = slot.leaders
        me, ld = tracks.get(slot.sysid), tracks.get(lead)
        if me is None or ld is None:
            continue
        l_d, alpha_d, z_d = slot.params[0], math.radians(slot.params[1]), slot.params[2]
        errs = []
        for row in me:
            if not t_from_s <= row[0] - t0 <= t_to_s or not ld[0, 0] <= row[0] <= ld[-1, 0]:
                continue
            lrow = np.array([row[0], *(np.interp(row[0], ld[:, 0], ld[:, k]) for k in range(1, 7))])
            rec = lalpha_leader(kinematics(_state(lrow), hover, NOMINAL.packed(), np.zeros(3)), frame)
            y = lalpha_io(_state(row), rec, NOMINAL.packed(), np.zeros(3))[0]
            e_alpha = (y[1] - alpha_d + math.pi) % (2 * math.pi) - math.pi
            errs.append((y[0] - l_d, e_alpha, y[2] - z_d))
        if errs:
            e = np.mean(np.array(errs), axis=0)
            j, i = lead, slot.sysid
            out[str(i)] = {f"l{j}{i}": float(e[0]), f"alpha{j}{i}": float(e[1]), f"z{j}{i}": float(e[2])}
    return out
