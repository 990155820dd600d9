"""``heliform``: one entry point, one subcommand per part of the system.

Subcommands are imported lazily so that, e.g., a vehicle process does not pay for matplotlib.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

#: subcommand -> (module with ``main(argv) -> int``, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("heliform.sim_cli", "run a paper scenario in-process (l-alpha, l-l, cube)"),
    "formation": ("heliform.formation_cli", "show a formation's desired shape"),
    "sweep": ("heliform.sweep", "Monte Carlo robustness envelope (wind, mass, offsets, delay)"),
    "vehicle": ("vehicle_sim.cli", "one simulated helicopter speaking MAVLink 2 over UDP"),
    "agent": ("agent.cli", "onboard formation-control agent (MAVLink + Zenoh)"),
    "router": ("agent.router", "a Zenoh router for multi-host fleets"),
    "relay": ("heliform.relay", "impairing UDP/TCP relay: loss, delay, jitter, duplication, rate cap"),
    "fleet": ("gcs.fleet_cli", "bring a SITL fleet up and fly a mission"),
    "gcs": ("gcs.cli", "ground station: status, upload, commands, log"),
    "mission": ("mission.cli", "check formation mission files"),
    "plot": ("heliform.plot_cli", "plot a run directory"),
    "demo": ("heliform.demo", "the quick-start demo (what `make demo` runs)"),
    "warm-up": ("heliform.warmup", "compile the numerical kernels once (fleet up does it when needed)"),
}


def _available() -> dict[str, tuple[str, str]]:
    out = {}
    for name, (mod, doc) in COMMANDS.items():
        try:
            if importlib.util.find_spec(mod) is not None:
                out[name] = (mod, doc)
        except ModuleNotFoundError:
            pass
    return out


def usage() -> str:
    lines = ["usage: heliform <command> [options]   (heliform <command> --help for each)", "", "commands:"]
    for name, (_mod, doc) in _available().items():
        lines.append(f"  {name:<10} {doc}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(usage())
        return 0
    avail = _available()
    if args[0] not in avail:
        print(f"heliform: unknown command {args[0]!r}\n\n{usage()}", file=sys.stderr)
        return 2
    module = importlib.import_module(avail[args[0]][0])
    return int(module.main(args[1:]) or 0)
