"""SITL fleet scale on this machine (see :mod:`gcs.fleet_bench`); prints a table.

.venv/bin/python benchmarks/bench_fleet.py [--sizes 4 8 16 32] [--flight-s 15] [--json PATH] [--keep-runs DIR]
    [--repeat K]

Run directories: as ``heliform fleet bench`` keeps them (every size's with ``--keep-runs``, else the failed
ones).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs.fleet_bench import bench, kept_lines, table


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--sizes", type=int, nargs="+", default=[4, 8, 16])
    p.add_argument("--flight-s", type=float, default=15.0)
    p.add_argument("--json", type=Path)
    p.add_argument("--repeat", type=int, default=1, help="fly each size this many times (median run)")
    p.add_argument(
        "--keep-runs", type=Path, metavar="DIR", help="keep every size's run directory as DIR/fleet-<N>"
    )
    args = p.parse_args()
    doc = bench(args.sizes, args.flight_s, args.keep_runs, args.repeat)
    print(table(doc["sizes"]))
    print("\n".join(kept_lines(doc)))
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
