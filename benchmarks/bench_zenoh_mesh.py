"""What Zenoh costs a fleet of agents, apart from everything else an agent does; prints a table.

Run: ``python benchmarks/bench_zenoh_mesh.py [--sizes 8 16 32] [--seconds 15] [--variants ...]``.

Each of N worker processes opens the agent's own :class:`agent.zenoh_link.NeighbourLink` (so what is
measured is the link the agents use, with its configuration), publishes a 164-byte record at 100 Hz on
the fleet-clock grid, follows its leader in :mod:`gcs.fleet_bench`'s mission topology (columns of four),
watches the slow streams of its leader's ancestors, publishes a status document at 2 Hz and hears its
mesh neighbours' — the agent's Zenoh traffic without its vehicle link or its law. Reported per variant:
CPU per process (user + system time from /proc, a fair measure on a shared machine), how much of it is
Zenoh's own threads, and the transport latency of the records (the leader's put to the follower's
callback, one host clock) p50 / p99.

Variants (``--variants``): how the processes connect and what the runtime looks like —

* ``mesh``: peer mode, every agent linked to every other (``heliform fleet up`` before this work)
* ``neighbours``: peer mode, gossip off, each agent linked only to its mesh neighbours (ancestors,
  followers) and the lead (the clock reference)
* ``router``: clients of one ``heliform router`` process (its CPU is reported apart)

and options appended with ``+``: ``+1t`` Zenoh's runtimes folded onto one thread (``ZENOH_RUNTIME``,
:data:`agent.zenoh_link.RUNTIME_ONE_THREAD`), ``+ind`` callbacks on a Python thread per subscriber
(zenoh-python's default; without it they run on Zenoh's receiving thread), ``+noex`` records
batched (not ``express``), ``+ll`` Zenoh's low-latency transport (the agent's default), ``+unix`` the
peers' links over Unix-domain stream sockets (``unixsock-stream/PATH``) instead of TCP on loopback,
``+gil`` / ``+nogil`` a stand-in for the agent's own work on each tick before its put: :data:`WORK_S` of
main-thread CPU in Python bytecode (holding the GIL, as the agent's tick does) or in hashing that
releases the GIL — the same CPU, so that the two differ in whether the records' callbacks must wait for
the main thread.
``mesh+ind+noex`` is the link before this work.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

FLEET = "mesh"


def leader_of(sysid: int) -> int | None:
    """The bench mission's topology: row 0 a line behind 1, every later row trailing the one before."""
    if sysid == 1:
        return None
    return sysid - 1 if sysid <= 4 else sysid - 4


def ancestors(sysid: int) -> list[int]:
    out, s = [], leader_of(sysid)
    while s is not None:
        out.append(s)
        s = leader_of(s)
    return out


def followers(sysid: int, n: int) -> list[int]:
    return [s for s in range(1, n + 1) if leader_of(s) == sysid]


def neighbours(sysid: int, n: int) -> list[int]:
    """Whom an agent exchanges anything with: its ancestors, its followers and the lead (clock)."""
    out = set(ancestors(sysid)) | set(followers(sysid, n)) | {1}
    out.discard(sysid)
    return sorted(out)


#: Main-thread CPU per tick of the ``+gil`` / ``+nogil`` work [s] (an agent's tick is ~0.3-0.5 ms).
WORK_S = 300e-6


def _work(seconds: float, hold_gil: bool, buf: bytes) -> None:
    """Spend ``seconds`` of this thread's CPU: in bytecode, or in sha256 calls that release the GIL."""
    end = time.thread_time() + seconds
    if hold_gil:
        x = 0
        while time.thread_time() < end:
            for i in range(200):
                x += i * i
    else:
        while time.thread_time() < end:
            hashlib.sha256(buf).digest()  # > 2 KiB: hashed with the GIL released


# --- the worker: one agent's Zenoh side --------------------------------------------------------------
def worker(args: argparse.Namespace) -> int:
    from agent import zenoh_link
    from agent.zenoh_link import NeighbourLink, ZenohConfig, configure_runtime
    from heliform_core.neighbour import NeighbourState, decode, encode

    zenoh_link.DIRECT_CALLBACKS = not args.indirect
    zenoh_link.EXPRESS = not args.no_express
    if args.one_thread:
        configure_runtime()
    cfg = ZenohConfig(
        mode=args.mode,
        listen=tuple(args.listen),
        connect=tuple(args.connect),
        gossip=not args.no_gossip,
        lowlatency=args.lowlatency,
    )
    lead = leader_of(args.sysid)
    link = NeighbourLink(cfg, FLEET, args.sysid, [lead] if lead else [])
    anc = ancestors(args.sysid)
    link.follow([lead] if lead else [], anc[1:])
    link.watch_status(neighbours(args.sysid, args.n))
    stop = False

    def on_signal(*_: object) -> None:
        nonlocal stop
        stop = True

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    Path(args.ready).write_text("1")
    period = 10_000_000
    seq = 0
    lat: list[float] = []
    state = tuple(float(i) for i in range(18))
    work_buf = bytes(16384)
    t = (time.time_ns() // period + 1) * period
    next_status = 0
    status = {"sysid": args.sysid, "status": "ok", "error": {"l12": 0.001, "z12": 0.0}}
    while not stop:
        d = (t - time.time_ns()) * 1e-9
        if d > 0:
            time.sleep(d)
        while link.inbox:
            payload, rx_ns, _key = link.inbox.popleft()
            rec = decode(payload)
            if rec.sysid == lead:
                lat.append((rx_ns - rec.stamp_ns) * 1e-6)  # stamped at the put, on the one host clock
        link.status_inbox.clear()
        if args.work is not None:
            _work(WORK_S, args.work == "gil", work_buf)
        seq += 1
        now = time.time_ns()
        link.publish(encode(NeighbourState(args.sysid, seq, now, state)))
        if now >= next_status:
            next_status = now + 500_000_000
            link.publish_status(status)
        t += period
        if time.time_ns() > t + period:
            t = (time.time_ns() // period + 1) * period
    link.close()
    Path(args.out).write_text(json.dumps({"latency_ms": lat}))
    return 0


# --- the conductor ---------------------------------------------------------------------------------
def run_variant(variant: str, n: int, seconds: float, tmp: Path) -> dict[str, float]:
    from gcs.fleet_run import free_tcp_port  # here, not at the top: a worker loads only the agent's link
    from gcs.overload import thread_cpu_s

    if "unix" in variant.split("+")[1:]:  # tmp is short: a socket's path has at most 107 bytes
        eps = {s: f"unixsock-stream/{tmp}/{variant}-{s}.sock" for s in range(1, n + 1)}
    else:
        eps = {s: f"tcp/127.0.0.1:{free_tcp_port()}" for s in range(1, n + 1)}
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("ZENOH_RUNTIME", None)
    procs: dict[int, subprocess.Popen[bytes]] = {}
    router: subprocess.Popen[bytes] | None = None
    router_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    logs: list[object] = []
    try:
        base, *opts = variant.split("+")
        known = {"1t", "ind", "noex", "ll", "unix", "gil", "nogil"}
        if base not in ("mesh", "neighbours", "router") or set(opts) - known or {"gil", "nogil"} <= set(opts):
            raise ValueError(
                f"unknown variant {variant!r}: "
                "mesh|neighbours|router[+1t][+ind][+noex][+ll][+unix][+gil|+nogil]"
            )
        if base == "router":
            router = subprocess.Popen(
                [sys.executable, "-m", "heliform", "router", "--listen", router_ep],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            wait_port(router_ep, 30)
        for s in range(1, n + 1):
            cmd = [sys.executable, __file__, "--worker", "--sysid", str(s), "--n", str(n)]
            cmd += ["--ready", str(tmp / f"{variant}-{s}.ready"), "--out", str(tmp / f"{variant}-{s}.json")]
            cmd += ["--one-thread"] if "1t" in opts else []
            cmd += ["--indirect"] if "ind" in opts else []
            cmd += ["--no-express"] if "noex" in opts else []
            cmd += ["--lowlatency"] if "ll" in opts else []
            cmd += ["--work", "gil"] if "gil" in opts else ["--work", "nogil"] if "nogil" in opts else []
            if base == "router":
                cmd += ["--mode", "client", "--connect", router_ep]
            elif base == "mesh":  # everyone connects to everyone before it (fleet up before this work)
                cmd += ["--listen", eps[s], *(a for o in range(1, s) for a in ("--connect", eps[o]))]
            else:
                cmd += ["--listen", eps[s], "--no-gossip"]
                cmd += [a for o in neighbours(s, n) for a in ("--connect", eps[o])]
            log = (tmp / f"{variant}-{s}.log").open("wb")
            logs.append(log)
            procs[s] = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 60
        while not all((tmp / f"{variant}-{s}.ready").exists() for s in procs):
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs.values()):
                raise RuntimeError(f"{variant} {n}: workers not ready; see {tmp}")
            time.sleep(0.1)
        time.sleep(3.0)  # links up, subscriptions declared, caches warm
        c0 = {s: thread_cpu_s(p.pid) for s, p in procs.items()}
        r0 = thread_cpu_s(router.pid) if router else {}
        w0 = time.monotonic()
        time.sleep(seconds)
        c1 = {s: thread_cpu_s(p.pid) for s, p in procs.items()}
        r1 = thread_cpu_s(router.pid) if router else {}
        wall = time.monotonic() - w0
        threads = max(len(list(Path(f"/proc/{p.pid}/task").iterdir())) for p in procs.values())
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs.values():
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if router is not None:
            router.send_signal(signal.SIGTERM)
            try:
                router.wait(timeout=10)
            except subprocess.TimeoutExpired:
                router.kill()
                router.wait()
        for f in logs:
            f.close()  # type: ignore[attr-defined]
    total = [sum(c1[s].values()) - sum(c0[s].values()) for s in procs]
    zen = [sum(v - c0[s].get(k, 0.0) for k, v in c1[s].items() if k != "main") for s in procs]
    lat: list[float] = []
    for s in range(2, n + 1):
        lat += json.loads((tmp / f"{variant}-{s}.json").read_text())["latency_ms"][300:]  # past the warm-up
    lat.sort()
    return {
        "variant": variant,  # type: ignore[dict-item]
        "n": n,
        "cpu_pct": 100 * statistics.mean(total) / wall,
        "zenoh_threads_pct": 100 * statistics.mean(zen) / wall,
        "threads": threads,
        "router_cpu_pct": 100 * (sum(r1.values()) - sum(r0.values())) / wall if router else 0.0,
        "lat_p50_ms": lat[len(lat) // 2] if lat else float("nan"),
        "lat_p99_ms": lat[int(0.99 * len(lat))] if lat else float("nan"),
        "records": len(lat),
        "load1": os.getloadavg()[0],
    }


def wait_port(ep: str, timeout_s: float) -> None:
    host, port = ep.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=1):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[16])
    ap.add_argument("--seconds", type=float, default=15.0)
    ap.add_argument("--variants", nargs="+", default=["mesh+ind", "mesh+1t", "neighbours+1t", "router+1t"])
    ap.add_argument("--repeat", type=int, default=1, help="rounds, variants interleaved in each")
    ap.add_argument("--json", type=Path)
    # worker mode (internal)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--sysid", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--mode", default="peer", help=argparse.SUPPRESS)
    ap.add_argument("--listen", action="append", default=[], help=argparse.SUPPRESS)
    ap.add_argument("--connect", action="append", default=[], help=argparse.SUPPRESS)
    ap.add_argument("--one-thread", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-gossip", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--indirect", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-express", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--lowlatency", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--work", choices=("gil", "nogil"), help=argparse.SUPPRESS)
    ap.add_argument("--ready", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        return worker(args)
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-zmesh-") as d:
        for _ in range(args.repeat):
            for n in args.sizes:
                for v in args.variants:
                    rows.append(run_variant(v, n, args.seconds, Path(d)))
                    print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    cols = list(rows[0])
    print("  ".join(f"{c:>17}" for c in cols))
    for r in rows:
        print("  ".join(f"{r[c]:>17}" if isinstance(r[c], str) else f"{r[c]:>17.3g}" for c in cols))
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
