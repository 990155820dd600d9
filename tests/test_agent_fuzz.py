"""The agent process fed garbage by its 'vehicle': random bytes, truncated frames, bad CRCs, absurd values."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs.procstop import stop_process
from heliform_core import fleet_commands as fc

ROOT = Path(__file__).resolve().parent.parent


def test_agent_survives_garbage_and_refuses_absurd_values(tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # we play the vehicle
    veh.bind(("127.0.0.1", 0))
    veh.settimeout(0.2)
    port = veh.getsockname()[1]
    stats = tmp_path / "agent.json"
    zport = socket.socket()
    zport.bind(("127.0.0.1", 0))
    zp = zport.getsockname()[1]
    zport.close()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "agent",
            "--sysid",
            "4",
            "--vehicle",
            f"udpout:127.0.0.1:{port}",
            "--zenoh-listen",
            f"tcp/127.0.0.1:{zp}",
            "--stats-file",
            str(stats),
        ],
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    mav = mavlink2.MAVLink(None, srcSystem=4, srcComponent=1)
    rx = mavlink2.MAVLink(None)
    try:
        addr = None
        deadline = time.monotonic() + 60
        while addr is None:  # the agent's first heartbeat tells us where it is
            assert time.monotonic() < deadline, "no heartbeat from the agent"
            with contextlib.suppress(TimeoutError):
                _data, addr = veh.recvfrom(65535)
        good = mavlink2.MAVLink_heartbeat_message(4, 0, 0, 1, 3, 3).pack(mav)
        nan_odom = mavlink2.MAVLink_odometry_message(
            0,
            1,
            12,
            math.nan,
            0,
            -10,
            [1, 0, 0, 0],
            math.inf,
            0,
            0,
            0,
            0,
            0,
            [math.nan] * 21,
            [math.nan] * 21,
        ).pack(mav)
        bad_cmd = fc.FleetCommand(fc.ACTION_START, 10**18).to_msg(4)
        bad_cmd.param1 = 77.0  # unknown action
        bad_cmd = bad_cmd.pack(mavlink2.MAVLink(None, srcSystem=255, srcComponent=190))
        sent = 0
        t_next = time.perf_counter()
        for i in range(2000):
            # Paced at 4 kHz so that the kernel's socket buffer, not the agent, is never the limit.
            while time.perf_counter() < t_next:
                pass
            t_next += 0.00025
            kind = i % 5
            if kind == 0:
                data = rng.bytes(int(rng.integers(1, 300)))
            elif kind == 1:
                data = good[: int(rng.integers(1, len(good)))]  # truncated
            elif kind == 2:
                b = bytearray(good)
                b[-1] ^= 0xFF  # bad CRC
                data = bytes(b)
            elif kind == 3:
                data = nan_odom
            else:
                data = bad_cmd
            veh.sendto(data, addr)
            sent += 1
        # Still alive and still talking: a fresh heartbeat arrives after the flood.
        t_flood = time.monotonic()
        hb = None
        seqs: list[int] = []
        while hb is None and time.monotonic() - t_flood < 5:
            try:
                data, _ = veh.recvfrom(65535)
            except TimeoutError:
                continue
            for m in rx.parse_buffer(data) or []:
                seqs.append(m.get_seq())
                if m.get_type() == "HEARTBEAT":
                    hb = m
        assert hb is not None and proc.poll() is None
        # A start it cannot take yet (no mission) is refused with the reason in result_param2.
        start = fc.FleetCommand(fc.ACTION_START, 10**18).to_msg(4)
        veh.sendto(start.pack(mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)), addr)
        acks = []
        veh.settimeout(0.05)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            try:
                data, _ = veh.recvfrom(65535)
            except TimeoutError:
                continue
            msgs = rx.parse_buffer(data) or []
            seqs += [m.get_seq() for m in msgs]
            acks += [m for m in msgs if m.get_type() == "COMMAND_ACK"]
    finally:
        stop_process(proc, signal.SIGINT, 15.0)
        veh.close()
    assert proc.returncode == 0, proc.stderr.read().decode()[-2000:] if proc.stderr else ""
    doc = json.loads(stats.read_text())
    assert doc["bad_frames"] >= 800  # random, truncated and bad-CRC datagrams, counted
    assert doc["bad_odometry"] == 400  # every non-finite ODOMETRY refused, none became a state
    assert doc["commands"] == 0
    assert sent == 2000
    reasons = {(a.result, a.result_param2) for a in acks}
    assert (mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, fc.REFUSED_NO_MISSION) in reasons, reasons
    assert reasons <= {
        (mavlink2.MAV_RESULT_TEMPORARILY_REJECTED, fc.REFUSED_NO_MISSION),
        (mavlink2.MAV_RESULT_DENIED, fc.REFUSED_INVALID),  # the flood's unknown action
    }, reasons
    # Every frame the agent sends carries the next sequence number (a receiver counts losses by them); our
    # socket's buffer may overflow during the flood, which shows as a forward jump, never as a repeat.
    steps = [(b - a) % 256 for a, b in zip(seqs[:-1], seqs[1:], strict=True)]
    assert len(steps) >= 3 and 0 not in steps and steps.count(1) >= len(steps) - 2, steps
