"""``heliform router``: a Zenoh router from the Python bindings (no zenohd binary is packaged)."""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading

import zenoh

from .zenoh_link import ZenohConfig

log = logging.getLogger("heliform.router")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="heliform router", description=__doc__)
    p.add_argument(
        "--listen", action="append", default=[], help="endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)"
    )
    p.add_argument("--connect", action="append", default=[], help="other routers to join (repeatable)")
    p.add_argument("--auth", metavar="FILE", help="fleet credentials file (lines user:password)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s router %(message)s")
    try:
        cfg = ZenohConfig(
            "router", tuple(args.listen or ["tcp/127.0.0.1:7447"]), tuple(args.connect), auth_file=args.auth
        )
    except ValueError as exc:
        print(f"heliform router: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        built = cfg.build()
    except ValueError as exc:  # the credentials file (missing, malformed)
        print(f"heliform router: {exc}", file=sys.stderr)
        return 2
    try:
        session = zenoh.open(built)
    except zenoh.ZError as exc:  # e.g. an address in use
        print(f"heliform router: cannot open the router on {', '.join(cfg.listen)}: {exc}", file=sys.stderr)
        return 2
    with session:
        log.info("zenoh router %s listening on %s", session.zid(), ", ".join(cfg.listen))
        stop.wait()
    return 0
