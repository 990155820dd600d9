"""``heliform warm-up``: compile the numerical kernels once, before a fleet's processes start.

The kernels are numba functions cached on disk (:mod:`heliform_core.jit`). On a fresh checkout the
cache is empty, and a fleet whose every process compiles the same kernels at the same moment on a
2-core machine takes minutes to come up (eight vehicles and eight agents: over 90 s, the fleet's
readiness timeout) and its agents stall in flight on their first control steps. Compiled once here,
in one process, they are loaded from the cache by every fleet process in well under a second.

The warm-up flies what a fleet runs: the loop model (:mod:`heliform.loopsim`: the real formation
controllers of every scheme the mission uses, own-state prediction, the vehicles' physics) for half a
second of a mission, each agent's kernel warm-up at mission load (the law and a formation blend,
:meth:`agent.control.FormationController.warm_up`), and a real vehicle loop
(:class:`vehicle_sim.runner.VehicleRunner`, its ground link streaming to a loopback port nobody reads)
for a few wake-ups, which compiles the telemetry framing (the vehicle's own warm-up includes the ODOMETRY
it sends its agent). Kernels a fleet needs beyond these still compile in the process that first uses
them.

A stamp file beside numba's cache (``heliform_core/__pycache__``, or ``NUMBA_CACHE_DIR``) names a
digest of the sources, Python and numba; while it matches, :func:`is_warm` is true and ``heliform fleet
up`` skips the warm-up (numba itself recompiles a kernel whose source file changed).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import logging
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mission.model import Mission

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[1]
#: Packages whose sources hold kernels (or code the kernels inline).
KERNEL_PACKAGES = ("heliform_core", "vehicle_sim", "agent", "heliform")
DEFAULT_MISSION = ROOT / "examples" / "paper-cube.yaml"
WARM_UP_TIMEOUT_S = 600.0
"""How long a fleet waits for the warm-up process (a cold compile took 30–50 s on the reference machine)."""


def _numba_version() -> str | None:
    """numba's version from its metadata, without importing it (a fleet's GCS process never needs it)."""
    try:
        return importlib.metadata.version("numba")
    except importlib.metadata.PackageNotFoundError:  # pragma: no cover - numba is a declared dependency
        return None


def sources_digest() -> str:
    """Digest of every kernel package's sources, the Python version and the numba version."""
    h = hashlib.sha256(f"{sys.version}|{_numba_version()}".encode())
    for pkg in KERNEL_PACKAGES:
        for path in sorted((ROOT / pkg).glob("*.py")):
            h.update(path.name.encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:20]


def stamp_path(digest: str | None = None) -> Path:
    cache = os.environ.get("NUMBA_CACHE_DIR")
    folder = Path(cache) if cache else ROOT / "heliform_core" / "__pycache__"
    return folder / f"heliform-warm-{digest or sources_digest()}"


def is_warm() -> bool:
    """True if the kernels were compiled for these sources (a matching stamp exists), or run without numba
    (``HELIFORM_NO_JIT``, as :mod:`heliform_core.jit` reads it, or no numba installed)."""
    if os.environ.get("HELIFORM_NO_JIT", "") not in ("", "0") or _numba_version() is None:
        return True
    return stamp_path().exists()


def _vehicle_loop(seconds: float) -> None:
    """A real vehicle loop for ``seconds`` of wall time, streaming to an unread loopback port."""
    import socket

    from vehicle_sim.config import VehicleConfig
    from vehicle_sim.runner import VehicleRunner

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))  # a port of ours, so that no one else's socket gets the datagrams
        port = sink.getsockname()[1]
        cfg = VehicleConfig(sysid=1, gcs=f"udpout:127.0.0.1:{port}", onboard="udpin:127.0.0.1:0")
        runner = VehicleRunner(cfg, uid=1)
        end = time.monotonic() + seconds
        runner.run(lambda: time.monotonic() > end)


def _agent_kernels(mission: Mission) -> None:
    """What each agent calls when the mission loads (:meth:`agent.control.FormationController.warm_up`:
    the law of every helicopter, a formation blend), which half a second of the loop model does not
    reach: the blend of a formation change."""
    from agent.control import FormationController
    from agent.plan import plan_from_mission

    plan = plan_from_mission(mission)
    for member in mission.fleet:
        FormationController(member.sysid, plan).warm_up()


def load_kernels(mission: Mission) -> None:
    """Compile, or load from numba's cache into this process, the kernels a fleet flying ``mission`` uses:
    the loop model's half second, every agent's mission-load warm-up, a real vehicle loop. (Also what
    :mod:`gcs.forkserver` runs before it forks the fleet's processes.)"""
    from heliform import loopsim

    loopsim.run(mission, loopsim.LoopConfig(duration_s=0.5))
    _agent_kernels(mission)
    _vehicle_loop(0.3)


def warm_missions(extra: Sequence[Path] = ()) -> list[Path]:
    """The missions a warm-up flies: :data:`DEFAULT_MISSION` (what "warm" promises any fleet) and
    ``extra``, each once. A fleet's own mission can reach kernels the default does not (another scheme
    mix, other types); compiled where they were missing, they would be compiled again in the fork server
    (~25 s, and ~110 MiB more resident in it and in every process forked from it)."""
    out: list[Path] = []
    for path in (DEFAULT_MISSION, *extra):
        if all(path.resolve() != p.resolve() for p in out):
            out.append(path)
    return out


def load_missions_kernels(extra: Sequence[Path] = ()) -> None:
    """:func:`load_kernels` for every mission of :func:`warm_missions`, every file read and checked first
    (a bad one is named at once, not after a minute of compiling the others' kernels)."""
    from mission.load import load_file

    for mission in [load_file(path) for path in warm_missions(extra)]:
        load_kernels(mission)


def warm_up(missions: Sequence[Path] = ()) -> float:
    """Compile (or load) the kernels of fleets flying :data:`DEFAULT_MISSION` and ``missions`` and write
    the stamp.

    Returns the wall time it took [s].
    """
    t0 = time.perf_counter()
    digest = sources_digest()
    load_missions_kernels(missions)
    stamp = stamp_path(digest)
    try:
        stamp.parent.mkdir(parents=True, exist_ok=True)
        for old in stamp.parent.glob("heliform-warm-*"):
            old.unlink(missing_ok=True)
        stamp.write_text(f"{time.time():.0f}\n", encoding="utf-8")
    except OSError as exc:  # a read-only install: numba caches elsewhere; warm up every time
        log.warning("cannot write the warm-up stamp %s: %s", stamp, exc)
    return time.perf_counter() - t0


def mission_file(run_dir: Path, mission: Mission | None) -> Path:
    """``mission`` as a file a warm-up can fly (``run_dir/warm-up.yaml``), or :data:`DEFAULT_MISSION`."""
    if mission is None:
        return DEFAULT_MISSION
    from mission.dump import dump

    path = run_dir / "warm-up.yaml"
    path.write_text(dump(mission), encoding="utf-8")
    return path


def ensure_warm(run_dir: Path, mission: Mission | None = None) -> bool:
    """Run ``heliform warm-up`` on ``mission`` in a child process unless :func:`is_warm`; True if it ran.

    Its log is ``run_dir/warm-up.log``. A failed or timed-out warm-up is logged, not raised: the fleet
    then compiles as it goes.
    """
    if is_warm():
        return False
    path = mission_file(run_dir, mission)
    log_path = run_dir / "warm-up.log"
    log.warning("compiling the numerical kernels once for these sources (under a minute): %s", log_path)
    with open(log_path, "ab") as out:
        try:
            subprocess.run(
                [sys.executable, "-m", "heliform", "warm-up", str(path)],
                stdout=out,
                stderr=subprocess.STDOUT,
                timeout=WARM_UP_TIMEOUT_S,
                check=True,
            )
        except (subprocess.SubprocessError, OSError) as exc:
            log.warning("kernel warm-up failed (%s); the fleet's processes compile as they go", exc)
    return True


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="heliform warm-up",
        description="compile the numerical kernels into numba's on-disk cache (heliform fleet up does this "
        "by itself when the sources changed)",
    )
    p.add_argument(
        "mission",
        nargs="*",
        type=Path,
        help="missions to fly briefly, besides examples/paper-cube.yaml (always flown: the stamp says warm "
        "for any fleet)",
    )
    p.add_argument("--check", action="store_true", help="say whether the cache is warm (exit 0) or cold (1)")
    args = p.parse_args(argv)
    if args.check:
        warm = is_warm()
        print("warm" if warm else "cold")
        return 0 if warm else 1
    from mission.model import MissionError

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        took_s = warm_up(args.mission)
    except MissionError as exc:
        print(f"heliform warm-up: {exc}", file=sys.stderr)
        return 2
    print(f"kernels ready in {took_s:.1f} s")
    return 0
