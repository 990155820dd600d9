"""``heliform demo``: what ``make demo`` runs.

For now the in-process reproduction of the paper: the l-alpha pair with and without wind and the
eight-helicopter grid-to-cube change with wind, with tables, JSON documents and figures in the run
directory. (The SITL fleet demo replaces this once the agents and the fleet runner land.)
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from heliform import sim_cli

log = logging.getLogger("heliform.demo")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="heliform demo", description=__doc__.splitlines()[0] if __doc__ else None
    )
    p.add_argument(
        "--run-dir", type=Path, default=Path("runs/demo"), help="where results go (default runs/demo)"
    )
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    for name, extra in (("l-alpha", ["--compare-wind"]), ("l-l", ["--compare-wind"]), ("cube", ["--wind"])):
        out = args.run_dir / name
        rc = sim_cli.main([name, *extra, "--json", str(out / "result.json"), "--plot", str(out)])
        if rc != 0:
            return rc
    log.info("demo results and figures in %s", args.run_dir)
    return 0
