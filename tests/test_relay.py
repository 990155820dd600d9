"""The impairing relay with real sockets: UDP datagrams, a TCP stream, a real vehicle over lossy MAVLink."""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO, STARTUP_DEADLINE_S, MavClient
from pymavlink.dialects.v20 import common as mavlink2

from gcs.procstop import stop_process
from heliform.relay import Relay, RelayError, parse_rule
from heliform_core.impair import Impairment

LOCAL = ("127.0.0.1", 0)


def test_rule_parsing() -> None:
    assert parse_rule("127.0.0.1:0=10.0.0.2:7447") == (("127.0.0.1", 0), ("10.0.0.2", 7447))
    for bad in ("127.0.0.1:5", "a=b", "h:1=h:0", "h:x=h:1"):
        with pytest.raises(RelayError):
            parse_rule(bad)


async def _udp_roundtrip(imp: Impairment, n: int) -> tuple[list[int], list[int], object]:
    """n datagrams client → relay → echo server → relay → client; (seen by server, seen back, counters)."""
    loop = asyncio.get_running_loop()
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for s in (server, client):
            s.bind(LOCAL)
            s.setblocking(False)
        at_server: list[int] = []
        at_client: list[int] = []

        def on_server() -> None:
            while True:
                try:
                    data, addr = server.recvfrom(2048)
                except BlockingIOError:
                    return
                at_server.append(int.from_bytes(data[:4], "big"))
                server.sendto(data, addr)  # echo to the relay's session socket

        def on_client() -> None:
            while True:
                try:
                    data = client.recv(2048)
                except BlockingIOError:
                    return
                at_client.append(int.from_bytes(data[:4], "big"))

        loop.add_reader(server.fileno(), on_server)
        loop.add_reader(client.fileno(), on_client)
        try:
            async with Relay(imp, seed=11) as relay:
                listen = await relay.add_udp(LOCAL, server.getsockname())
                for k in range(n):
                    client.sendto(k.to_bytes(4, "big") + bytes(60), listen)
                    if k % 20 == 19:
                        await asyncio.sleep(0.002)  # pace below the socket buffers
                # Settled: nothing moved for 0.3 s (the longest delay here is a few ms); bounded by 5 s.
                deadline = loop.time() + 5.0
                last = None
                while loop.time() < deadline:
                    await asyncio.sleep(0.3)
                    now = (len(at_server), len(at_client), relay.counters()[0].down.packets_out)
                    if now == last:
                        break
                    last = now
                counters = relay.counters()[0]
        finally:
            loop.remove_reader(server.fileno())
            loop.remove_reader(client.fileno())
    finally:
        server.close()
        client.close()
    return at_server, at_client, counters


def test_udp_passes_unimpaired_in_order() -> None:
    at_server, at_client, c = asyncio.run(_udp_roundtrip(Impairment(), 400))
    assert at_server == list(range(400))
    assert at_client == list(range(400))
    assert c.sessions == 1  # type: ignore[attr-defined]


def test_udp_loss_and_duplication_both_directions() -> None:
    imp = Impairment(loss=0.2, duplicate=0.05, delay_s=0.005, jitter_s=0.003)
    at_server, at_client, c = asyncio.run(_udp_roundtrip(imp, 1000))
    up, down = c.up, c.down  # type: ignore[attr-defined]
    assert up.packets_in == 1000
    assert 120 < up.dropped < 280 and up.duplicated > 20
    assert len(at_server) == up.packets_out
    assert down.packets_in == len(at_server) and len(at_client) == down.packets_out
    assert 0.1 * down.packets_in < down.dropped < 0.3 * down.packets_in
    assert at_server == sorted(at_server)  # no reordering asked for


def test_udp_delay_is_added() -> None:
    async def one() -> float:
        loop = asyncio.get_running_loop()
        server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            server.bind(LOCAL)
            server.setblocking(False)
            client.bind(LOCAL)
            async with Relay(Impairment(delay_s=0.05), seed=1) as relay:
                listen = await relay.add_udp(LOCAL, server.getsockname())
                t0 = loop.time()
                client.sendto(b"x", listen)
                deadline = t0 + 2.0
                while loop.time() < deadline:
                    try:
                        server.recvfrom(16)
                        return loop.time() - t0
                    except BlockingIOError:
                        await asyncio.sleep(0.001)
                raise AssertionError("datagram never arrived")
        finally:
            server.close()
            client.close()

    assert 0.045 < asyncio.run(one()) < 0.2


def test_tcp_stream_is_delayed_rate_capped_and_intact() -> None:
    async def go() -> None:
        received = bytearray()
        done = asyncio.Event()
        size = 60_000

        async def echo(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
            try:
                while data := await reader.read(4096):
                    writer.write(data)
                    await writer.drain()
            finally:
                writer.close()

        server = await asyncio.start_server(echo, "127.0.0.1", 0)
        try:
            target = server.sockets[0].getsockname()[:2]
            # 400 kbit/s = 50 kB/s each way: 60 kB there and back takes > 1 s after the 8 kB bursts.
            imp = Impairment(delay_s=0.02, jitter_s=0.01, rate_bps=400_000, burst=8192, loss=0.5)
            async with Relay(imp, seed=2) as relay:
                listen = await relay.add_tcp(LOCAL, target)
                reader, writer = await asyncio.open_connection(*listen)
                payload = bytes(k % 251 for k in range(size))
                t0 = time.monotonic()

                async def read_back() -> None:
                    while len(received) < size:
                        chunk = await reader.read(65536)
                        if not chunk:
                            break
                        received.extend(chunk)
                    done.set()

                rt = asyncio.create_task(read_back())
                for k in range(0, size, 1500):
                    writer.write(payload[k : k + 1500])
                    await writer.drain()
                await asyncio.wait_for(done.wait(), 10.0)
                elapsed = time.monotonic() - t0
                writer.close()
                await rt
                assert bytes(received) == payload  # loss does not apply to a stream
                assert elapsed > (2 * size - 2 * 8192) / 50_000 * 0.5
                c = relay.counters()[0]
                assert c.kind == "tcp" and c.sessions == 1
                assert c.up.bytes_out == size and c.down.bytes_out == size and c.up.dropped == 0
        finally:
            server.close()
            await server.wait_closed()

    asyncio.run(go())


def test_tcp_to_a_closed_target_closes_the_client() -> None:
    async def go() -> None:
        with socket.socket() as s:
            s.bind(LOCAL)
            dead = s.getsockname()[:2]  # bound, never listening: connections are refused
            async with Relay(Impairment()) as relay:
                listen = await relay.add_tcp(LOCAL, dead)
                reader, writer = await asyncio.open_connection(*listen)
                assert await asyncio.wait_for(reader.read(10), 5.0) == b""
                writer.close()

    asyncio.run(go())


def _stop(p: subprocess.Popen[bytes]) -> None:
    stop_process(p, signal.SIGINT, 10.0)


def _wait_file(path: Path, proc: subprocess.Popen[bytes], timeout_s: float, what: str) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        assert proc.poll() is None, f"{what} exited early with {proc.returncode}"
        if path.exists():
            return json.loads(path.read_text())
        assert time.monotonic() < deadline, f"{what} not ready in {timeout_s} s"
        time.sleep(0.05)  # polling a file; the deadline bounds it


def test_vehicle_mavlink_through_a_lossy_relay_cli(tmp_path: Path) -> None:
    """A real vehicle's GCS link through ``heliform relay`` with 10 % loss both ways."""
    gcs = MavClient()
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    procs: list[subprocess.Popen[bytes]] = []
    try:
        relay_ready, stats = tmp_path / "relay.json", tmp_path / "relay-stats.json"
        with (tmp_path / "relay.log").open("wb") as out:
            relay = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "heliform",
                    "relay",
                    "--udp",
                    f"127.0.0.1:0=127.0.0.1:{gcs.port}",
                    "--loss",
                    "0.1",
                    "--seed",
                    "5",
                    "--ready-file",
                    str(relay_ready),
                    "--stats-file",
                    str(stats),
                ],
                stdout=out,
                stderr=subprocess.STDOUT,
                env=env,
                cwd=REPO,
            )
        procs.append(relay)
        relay_port = int(_wait_file(relay_ready, relay, 30, "relay")["rules"][0]["listen"].rsplit(":", 1)[1])
        ready = tmp_path / "vehicle.json"
        with (tmp_path / "vehicle.log").open("wb") as out:
            vehicle = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "vehicle_sim",
                    "--sysid",
                    "7",
                    "--gcs",
                    f"udpout:127.0.0.1:{relay_port}",
                    "--onboard",
                    "udpin:127.0.0.1:0",
                    "--ready-file",
                    str(ready),
                ],
                stdout=out,
                stderr=subprocess.STDOUT,
                env=env,
                cwd=REPO,
            )
        procs.append(vehicle)
        _wait_file(ready, vehicle, STARTUP_DEADLINE_S, "vehicle")
        beats = 0
        deadline = time.monotonic() + 30
        # Enough datagrams for the loss figure: ~11 a second, the GCS link's frames of one wake-up
        # sharing one.
        while beats < 8:
            assert time.monotonic() < deadline, f"only {beats} heartbeats through the relay"
            gcs.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 7, timeout_s=10)
            beats += 1
        answered = None
        for _attempt in range(10):  # retries, as a ground station would
            gcs.send(mavlink2.MAVLink_param_request_read_message(7, 1, b"", 0))
            try:
                answered = gcs.wait("PARAM_VALUE", lambda m: m.param_index == 0, timeout_s=0.5)
                break
            except AssertionError:
                continue
        assert answered is not None, "PARAM_REQUEST_READ never answered through the relay"
    finally:
        for p in reversed(procs):
            _stop(p)
        gcs.close()
    doc = json.loads(stats.read_text())
    down = doc[0]["down"]  # vehicle → relay → GCS is "up"; replies "down": both lossy
    up = doc[0]["up"]
    assert up["packets_in"] > 50 and 0.04 < up["dropped"] / up["packets_in"] < 0.2, up
    assert down["packets_in"] >= 1
    assert "dropped" in (tmp_path / "relay.log").read_text()  # counters printed on exit


def test_cli_rejects_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    from gcs import fleet_cli
    from heliform import relay

    assert relay.main([]) == 2
    assert relay.main(["--udp", "127.0.0.1:0"]) == 2
    assert relay.main(["--udp", "127.0.0.1:0=127.0.0.1:9", "--loss", "1.5"]) == 2
    mission = str(REPO / "examples" / "line-4.yaml")
    assert fleet_cli.main(["up", mission, "--impair", "2,0,0"]) == 2
    assert fleet_cli.main(["up", mission, "--impair", "0.1", "--impair-links", "gcs,radio"]) == 2
    err = capsys.readouterr().err
    assert "loss must be in 0..1" in err and "--impair-links" in err
