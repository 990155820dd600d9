"""Configuration of one simulated vehicle: frozen dataclasses, loaded from CLI flags and/or a file.

A config file (JSON, or YAML by extension ``.yaml``/``.yml``) is a mapping with the same keys as the
long CLI options (dashes or underscores), e.g.::

    sysid: 2
    init_pos: [0.0, 5.0, -10.0]      # m, NED (z down: -10 is 10 m up)
    wind: {base: [0, -10, 0], ramp: [0, 0.1, 0], ramp_start_s: 5, ramp_stop_s: 50}
    mass_scale: 1.1

Unknown keys are an error naming the key. CLI flags override the file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any


class ConfigError(ValueError):
    """A configuration value or key is invalid."""


Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class WindProfile:
    """Wind the fuselage flies through [m/s; {0} NED]: ``base + ramp * clip(t - start, 0, stop - start)``."""

    base_mps: Vec3 = (0.0, 0.0, 0.0)
    """Constant wind velocity [m/s; NED]."""
    ramp_mps_per_s: Vec3 = (0.0, 0.0, 0.0)
    """Rate of change of the wind while the ramp runs [m/s^2; NED]."""
    ramp_start_s: float = 0.0
    """Simulated time the ramp starts [s]."""
    ramp_stop_s: float = math.inf
    """Simulated time the ramp stops (wind then stays constant) [s]."""
    knots: tuple[tuple[float, float, float, float], ...] = ()
    """Piecewise-linear wind ``(t_s, vx, vy, vz)`` added to base + ramp, held outside the knots; the knot
    times count from ``knots_t0_s`` (settable at run time through the HF_WIND_T0 parameter)."""
    knots_t0_s: float = 0.0
    """Simulated time that knot time 0 corresponds to [s]."""

    def __post_init__(self) -> None:
        for name in ("base_mps", "ramp_mps_per_s"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ConfigError(f"wind.{name} must be 3 finite numbers, got {v!r}")
        if not (self.ramp_stop_s >= self.ramp_start_s):
            raise ConfigError("wind.ramp_stop_s must be >= wind.ramp_start_s")
        prev = -math.inf
        for i, k in enumerate(self.knots):
            if len(k) != 4 or not all(math.isfinite(c) for c in k):
                raise ConfigError(f"wind.knots[{i}] must be [t_s, vx, vy, vz] with finite numbers, got {k!r}")
            if k[0] < prev:
                raise ConfigError(f"wind.knots[{i}]: knot times must not decrease")
            prev = k[0]

    @property
    def constant(self) -> bool:
        return all(r == 0.0 for r in self.ramp_mps_per_s) and len(self.knots) < 2

    def at(self, t_s: float) -> Vec3:
        """Wind velocity at simulated time ``t_s`` [m/s; NED]."""
        tau = min(max(t_s - self.ramp_start_s, 0.0), self.ramp_stop_s - self.ramp_start_s)
        b, r = self.base_mps, self.ramp_mps_per_s
        out = [b[0] + r[0] * tau, b[1] + r[1] * tau, b[2] + r[2] * tau]
        if self.knots:
            tk = t_s - self.knots_t0_s
            ks = self.knots
            if tk <= ks[0][0]:
                seg = ks[0][1:]
            elif tk >= ks[-1][0]:
                seg = ks[-1][1:]
            else:
                j = next(i for i in range(1, len(ks)) if ks[i][0] >= tk)
                a, c = ks[j - 1], ks[j]
                w = (tk - a[0]) / (c[0] - a[0]) if c[0] > a[0] else 1.0
                seg = (a[1] + w * (c[1] - a[1]), a[2] + w * (c[2] - a[2]), a[3] + w * (c[3] - a[3]))
            out = [out[m] + seg[m] for m in range(3)]
        return (out[0], out[1], out[2])


@dataclass(frozen=True)
class VehicleConfig:
    """Everything one vehicle process needs (SI units; positions in the local NED frame)."""

    sysid: int = 1
    gcs: str = "udpout:127.0.0.1:14550"
    """Link to the ground station (pymavlink-style URL)."""
    onboard: str = ""
    """Link to the onboard agent; empty means ``udpin:127.0.0.1:<14540 + sysid>``."""
    physics_hz: float = 1000.0
    """Fixed physics step rate [Hz] (>= 500)."""
    wake_hz: float = 100.0
    """Rate the real-time loop wakes at to run a batch of physics steps and send what is due [Hz];
    faster when a stream needs it (e.g. ODOMETRY above 100 Hz). Setpoints take effect at their
    arrival whatever the rate (see :mod:`vehicle_sim.runner`)."""
    speed: float = 1.0
    """Simulated seconds per wall-clock second."""
    init_pos: Vec3 = (0.0, 0.0, 0.0)
    """Initial centre-of-mass position [m; NED]; z < -0.05 starts in flight (armed, HOLD)."""
    init_vel: Vec3 = (0.0, 0.0, 0.0)
    """Initial velocity [m/s; NED] (in flight only); HOLD then cruises at it."""
    init_yaw: float = 0.0
    """Initial yaw [rad]."""
    init_epoch: float | None = None
    """Wall-clock instant [s since the Unix epoch] at which the vehicle was at ``init_pos`` (in flight
    only): physics that begins later begins ``init_vel * (start - init_epoch) * speed`` further along.
    A fleet given one epoch is in formation however far apart its processes got going; None: at
    ``init_pos`` whenever physics begins."""
    wind: WindProfile = field(default_factory=WindProfile)
    drag_area: float | None = None
    """Plant fuselage C_D A [m^2]; None keeps the nominal 0.06 m^2. The controller never knows."""
    mass_scale: float = 1.0
    """Plant mass and inertia scale factor. The controller never knows."""
    home_lat: float = 47.397742
    """Latitude of the local NED origin (ground level) [deg]."""
    home_lon: float = 8.545594
    """Longitude of the local NED origin [deg]."""
    home_alt: float = 488.0
    """Altitude AMSL of the local NED origin (ground level) [m]."""
    odom_hz: float = 100.0
    """ODOMETRY rate on the onboard link [Hz; simulated time]."""
    sp_timeout: float = 0.5
    """Setpoint stream timeout before FAILSAFE_HOLD [s; simulated time]."""
    fs_action: int = 0
    """What the failsafe does: 0 hold position, 1 land."""
    takeoff_alt: float = 5.0
    """Default takeoff altitude above home [m]."""
    uid: int | None = None
    """AUTOPILOT_VERSION uid (64-bit); None derives one from sysid, pid and time."""
    signing_key: str | None = None
    """Path of a MAVLink 2 signing key file (see :mod:`heliform_core.signing`); None: no signing."""

    def __post_init__(self) -> None:
        if not (1 <= self.sysid <= 254):
            raise ConfigError(f"sysid must be 1..254, got {self.sysid}")
        if not (self.physics_hz >= 500.0 and math.isfinite(self.physics_hz)):
            raise ConfigError(f"physics_hz must be >= 500, got {self.physics_hz}")
        if not (0.0 < self.wake_hz <= self.physics_hz):
            raise ConfigError(f"wake_hz must be in (0, physics_hz], got {self.wake_hz}")
        if not (self.speed > 0.0 and math.isfinite(self.speed)):
            raise ConfigError(f"speed must be positive, got {self.speed}")
        if not (self.mass_scale > 0.0 and math.isfinite(self.mass_scale)):
            raise ConfigError(f"mass_scale must be positive, got {self.mass_scale}")
        if self.drag_area is not None and not (self.drag_area >= 0.0 and math.isfinite(self.drag_area)):
            raise ConfigError(f"drag_area must be >= 0, got {self.drag_area}")
        for name in ("init_pos", "init_vel"):
            v = getattr(self, name)
            if len(v) != 3 or not all(math.isfinite(c) for c in v):
                raise ConfigError(f"{name} must be 3 finite numbers, got {v!r}")
        if self.init_epoch is not None and not (self.init_epoch >= 0.0 and math.isfinite(self.init_epoch)):
            raise ConfigError(f"init_epoch must be seconds since the Unix epoch, got {self.init_epoch}")
        if not (0.0 < self.odom_hz <= self.physics_hz):
            raise ConfigError(f"odom_hz must be in (0, physics_hz], got {self.odom_hz}")
        if not (0.05 <= self.sp_timeout <= 10.0):
            raise ConfigError(f"sp_timeout must be in [0.05, 10] s, got {self.sp_timeout}")
        if self.fs_action not in (0, 1):
            raise ConfigError(f"fs_action must be 0 (hold) or 1 (land), got {self.fs_action}")
        if not (0.5 <= self.takeoff_alt <= 500.0):
            raise ConfigError(f"takeoff_alt must be in [0.5, 500] m, got {self.takeoff_alt}")
        if self.uid is not None and not (0 <= self.uid < 2**64):
            raise ConfigError("uid must be a 64-bit unsigned integer")

    @property
    def onboard_url(self) -> str:
        return self.onboard or f"udpin:127.0.0.1:{14540 + self.sysid}"

    @property
    def airborne_start(self) -> bool:
        return self.init_pos[2] < -0.05


def _vec3(key: str, value: Any) -> Vec3:
    if isinstance(value, str):
        value = [p for p in value.replace(" ", "").split(",") if p != ""]
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{key}: expected 3 numbers, got {value!r}") from exc
    if len(out) != 3:
        raise ConfigError(f"{key}: expected 3 numbers, got {len(out)}")
    return out


_WIND_KEYS = {
    "base": "base_mps",
    "ramp": "ramp_mps_per_s",
    "ramp_start_s": "ramp_start_s",
    "ramp_stop_s": "ramp_stop_s",
    "knots": "knots",
    "knots_t0_s": "knots_t0_s",
}


def parse_wind(value: Any) -> WindProfile:
    """A wind profile from ``"vx,vy,vz"``, a 3-list, or a mapping (base, ramp, ramp_start_s, ramp_stop_s,
    knots, knots_t0_s)."""
    if isinstance(value, WindProfile):
        return value
    if isinstance(value, Mapping):
        kw: dict[str, Any] = {}
        for k, v in value.items():
            if k not in _WIND_KEYS:
                raise ConfigError(f"unknown config key 'wind.{k}' (known: {', '.join(_WIND_KEYS)})")
            name = _WIND_KEYS[k]
            if name == "knots":
                if not isinstance(v, (list, tuple)):
                    raise ConfigError(f"wind.knots must be a list of [t_s, vx, vy, vz], got {v!r}")
                try:
                    kw[name] = tuple(tuple(float(c) for c in knot) for knot in v)
                except (TypeError, ValueError):
                    raise ConfigError(f"wind.knots must be a list of [t_s, vx, vy, vz], got {v!r}") from None
            else:
                kw[name] = _vec3(f"wind.{k}", v) if name.endswith(("mps", "per_s")) else float(v)
        return WindProfile(**kw)
    return WindProfile(base_mps=_vec3("wind", value))


_CONVERT: dict[str, Any] = {
    "sysid": int,
    "gcs": str,
    "onboard": str,
    "physics_hz": float,
    "wake_hz": float,
    "speed": float,
    "init_pos": lambda v: _vec3("init_pos", v),
    "init_vel": lambda v: _vec3("init_vel", v),
    "init_yaw": float,
    "init_epoch": lambda v: None if v is None else float(v),
    "wind": parse_wind,
    "drag_area": lambda v: None if v is None else float(v),
    "mass_scale": float,
    "home_lat": float,
    "home_lon": float,
    "home_alt": float,
    "odom_hz": float,
    "sp_timeout": float,
    "fs_action": int,
    "takeoff_alt": float,
    "uid": lambda v: None if v is None else int(v, 0) if isinstance(v, str) else int(v),
    "signing_key": lambda v: None if v is None else str(v),
}
assert set(_CONVERT) == {f.name for f in fields(VehicleConfig)}


def config_from_mapping(values: Mapping[str, Any], base: VehicleConfig | None = None) -> VehicleConfig:
    """``base`` (or the defaults) with ``values`` applied; raises :class:`ConfigError` on unknown keys."""
    kw: dict[str, Any] = {}
    for raw_key, v in values.items():
        key = str(raw_key).replace("-", "_")
        if key not in _CONVERT:
            raise ConfigError(f"unknown config key '{raw_key}'")
        try:
            kw[key] = _CONVERT[key](v)
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"config key '{raw_key}': {exc}") from exc
    try:
        return replace(base, **kw) if base is not None else VehicleConfig(**kw)
    except TypeError as exc:  # pragma: no cover - keys are checked above
        raise ConfigError(str(exc)) from exc


def load_config_file(path: str | Path) -> dict[str, Any]:
    """Read a JSON or YAML config file into a mapping (not yet validated)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read config file {p}: {exc}") from exc
    try:
        if p.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            data = json.loads(text)
    except Exception as exc:
        raise ConfigError(f"cannot parse config file {p}: {exc}") from exc
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"config file {p} must hold a mapping, got {type(data).__name__}")
    return data
