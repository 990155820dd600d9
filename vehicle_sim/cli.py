"""``heliform vehicle``: one simulated helicopter speaking MAVLink 2 over UDP, in real time.

Examples::

    heliform vehicle --sysid 1                      # GCS on udpout:127.0.0.1:14550, agent on udpin :14541
    heliform vehicle --sysid 2 --init-pos=0,5,-10 --init-vel 2,0,0 --wind 0,-5,0 --mass-scale 1.1
    heliform vehicle --sysid 3 --onboard udpin:127.0.0.1:0 --ready-file /tmp/v3.json   # OS-assigned port
    heliform vehicle --config vehicle3.yaml --speed 2

Values with a leading minus sign need ``=`` (``--init-pos=-5,0,-10``). Frames: local NED (z down) with
its origin at --home-lat/--home-lon/--home-alt on the ground; units SI (m, m/s, rad).
"""

from __future__ import annotations

import argparse
import hashlib
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from typing import Any

from .config import ConfigError, VehicleConfig, config_from_mapping, load_config_file
from .links import LinkUrlError, parse_url

log = logging.getLogger("vehicle_sim")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="heliform vehicle",
        description="Simulate one helicopter in real time and speak MAVLink 2 over UDP like an autopilot.",
        epilog="Values with a leading minus need '=': --init-pos=-5,0,-10. Modes, params and messages: "
        "see the vehicle_sim package documentation (README 'Vehicle simulator').",
    )
    a = p.add_argument
    a("--sysid", type=int, help="MAVLink system id, 1..254 (required unless the config file sets it)")
    a("--config", metavar="FILE", help="JSON or YAML file with any of these settings (keys like the options)")
    a("--gcs", metavar="URL", help="ground-station link (default udpout:127.0.0.1:14550)")
    a(
        "--onboard",
        metavar="URL",
        help="onboard-agent link (default udpin:127.0.0.1:<14540+sysid>; port 0: OS-assigned)",
    )
    a(
        "--ready-file",
        metavar="PATH",
        help='write {"sysid","pid","gcs","onboard"} as JSON here once listening',
    )
    a("--physics-hz", type=float, help="physics step rate [Hz], >= 500 (default 1000)")
    a("--wake-hz", type=float, help="real-time loop wake-ups per second, at least (default 100)")
    a("--speed", type=float, help="simulated seconds per wall second (default 1)")
    a(
        "--init-pos",
        metavar="X,Y,Z",
        help="initial CoM position [m, NED]; z < 0 starts in flight (default 0,0,0)",
    )
    a("--init-vel", metavar="VX,VY,VZ", help="initial velocity [m/s, NED] when starting in flight")
    a("--init-yaw", type=float, metavar="RAD", help="initial yaw [rad]")
    a(
        "--init-epoch",
        type=float,
        metavar="UNIX_S",
        help="wall-clock instant [s since the Unix epoch] the vehicle was at --init-pos, cruising at "
        "--init-vel: physics beginning later begins that far along (a fleet given one epoch starts in "
        "formation)",
    )
    a("--wind", metavar="VX,VY,VZ", help="constant wind [m/s, NED] (ramps: config file 'wind' mapping)")
    a("--drag-area", type=float, metavar="M2", help="plant fuselage C_D*A [m^2] (default 0.06)")
    a("--mass-scale", type=float, help="plant mass/inertia scale; the controller is not told (default 1)")
    a("--home-lat", type=float, metavar="DEG", help="latitude of the local origin (default 47.397742)")
    a("--home-lon", type=float, metavar="DEG", help="longitude of the local origin (default 8.545594)")
    a(
        "--home-alt",
        type=float,
        metavar="M",
        help="altitude AMSL of the local origin, ground level (default 488)",
    )
    a("--odom-hz", type=float, help="ODOMETRY rate on the onboard link [Hz] (default 100)")
    a("--sp-timeout", type=float, metavar="S", help="setpoint timeout before FAILSAFE_HOLD [s] (default 0.5)")
    a("--fs-action", type=int, choices=(0, 1), help="failsafe action: 0 hold, 1 land (default 0)")
    a("--takeoff-alt", type=float, metavar="M", help="default takeoff altitude above home [m] (default 5)")
    a(
        "--uid",
        help="AUTOPILOT_VERSION uid (64-bit, decimal or 0x hex); default derived from sysid, pid, time",
    )
    a(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing key (64 hex digits): sign everything, refuse unsigned commands",
    )
    a("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING", "ERROR"), help="logging level")
    return p


_KEYS = (
    "sysid",
    "gcs",
    "onboard",
    "physics_hz",
    "wake_hz",
    "speed",
    "init_pos",
    "init_vel",
    "init_yaw",
    "init_epoch",
    "wind",
    "drag_area",
    "mass_scale",
    "home_lat",
    "home_lon",
    "home_alt",
    "odom_hz",
    "sp_timeout",
    "fs_action",
    "takeoff_alt",
    "uid",
    "signing_key",
)


def config_from_args(ns: argparse.Namespace) -> VehicleConfig:
    """Defaults < config file < explicit flags; raises :class:`ConfigError`."""
    values: dict[str, Any] = {}
    if ns.config:
        values.update({str(k).replace("-", "_"): v for k, v in load_config_file(ns.config).items()})
    for key in _KEYS:
        v = getattr(ns, key)
        if v is None:
            continue
        if key == "wind" and isinstance(values.get("wind"), dict):
            values["wind"] = {**values["wind"], "base": v}  # --wind sets the base, the file keeps its ramp
        else:
            values[key] = v
    if "sysid" not in values:
        raise ConfigError("--sysid is required (or 'sysid' in the config file)")
    cfg = config_from_mapping(values)
    for name, url in (("gcs", cfg.gcs), ("onboard", cfg.onboard_url)):
        try:
            parse_url(url)
        except LinkUrlError as exc:
            raise ConfigError(f"--{name}: {exc}") from exc
    return cfg


def derive_uid(sysid: int) -> int:
    """A random-looking 64-bit uid from sysid, pid and the time (unique per vehicle process)."""
    seed = f"heliform:{sysid}:{os.getpid()}:{time.time_ns()}".encode()
    return int.from_bytes(hashlib.blake2b(seed, digest_size=8).digest(), "little") or 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run one vehicle until SIGINT/SIGTERM; 0 on a clean stop, 2 on a configuration error."""
    parser = build_parser()
    ns = parser.parse_args(argv)
    logging.basicConfig(
        level=getattr(logging, ns.log_level),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        cfg = config_from_args(ns)
    except ConfigError as exc:
        log.error("configuration error: %s", exc)
        return 2
    uid = cfg.uid if cfg.uid is not None else derive_uid(cfg.sysid)

    from heliform_core.signing import SigningKeyError

    from .runner import VehicleRunner  # imports numba kernels: after argument checking

    stop = {"flag": False}

    def _on_signal(signum: int, _frame: object) -> None:
        log.info("signal %d: stopping", signum)
        stop["flag"] = True

    in_main = threading.current_thread() is threading.main_thread()
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)} if in_main else {}
    try:
        try:
            runner = VehicleRunner(cfg, uid, ns.ready_file)
        except SigningKeyError as exc:
            log.error("configuration error: %s", exc)
            return 2
        except OSError as exc:
            log.error("cannot open links: %s", exc)
            return 1
        runner.run(lambda: stop["flag"])
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0
