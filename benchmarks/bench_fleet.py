"""SITL fleet scale on this machine (see :mod:`gcs.fleet_bench`); prints a table.

.venv/bin/python benchmarks/bench_fleet.py [--sizes 4 8 16 32] [--flight-s 15] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from gcs.fleet_bench import bench, table


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--sizes", type=int, nargs="+", default=[4, 8, 16])
    p.add_argument("--flight-s", type=float, default=15.0)
    p.add_argument("--json", type=Path)
    args = p.parse_args()
    doc = bench(args.sizes, args.flight_s)
    print(table(doc["sizes"]))  # type: ignore[arg-type]
    if args.json:
        args.json.write_text(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
