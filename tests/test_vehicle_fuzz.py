"""Garbage at both of a running vehicle's ports: it keeps running and answering."""

from __future__ import annotations

import math
import struct

import numpy as np
from pymavlink.dialects.v20 import common as m

N_DATAGRAMS = 2000


def _valid_crc_frame(rng: np.random.Generator, msgid: int, payload: bytes, seq: int) -> bytes:
    """A MAVLink 2 frame with a correct CRC around arbitrary payload bytes for a known message id."""
    cls = m.mavlink_map[msgid]
    hdr = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload),
        0,
        0,
        seq & 0xFF,
        int(rng.integers(1, 256)),
        int(rng.integers(0, 256)),
        msgid & 0xFFFF,
        msgid >> 16,
    )
    crc = m.x25crc(hdr[1:] + payload)
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return hdr + payload + struct.pack("<H", crc.crc)


def _garbage(rng: np.random.Generator, sysid: int, i: int) -> bytes:
    packer = m.MAVLink(None, srcSystem=int(rng.integers(1, 256)), srcComponent=int(rng.integers(0, 256)))
    good = [
        m.MAVLink_command_long_message(
            sysid,
            1,
            int(rng.integers(0, 65536)),
            0,
            *[float(v) for v in rng.choice([math.nan, math.inf, -1e38, 0.0, 1.0, 2.0], 7)],
        ),
        m.MAVLink_mission_item_int_message(
            sysid,
            1,
            int(rng.integers(0, 5)),
            int(rng.integers(0, 256)),
            int(rng.integers(0, 65536)),
            0,
            1,
            math.nan,
            0,
            0,
            0,
            int(rng.integers(-(2**31), 2**31)),
            0,
            math.inf,
            int(rng.integers(0, 256)),
        ),
        m.MAVLink_mission_count_message(sysid, 1, int(rng.integers(0, 65536)), int(rng.integers(0, 256))),
        m.MAVLink_set_actuator_control_target_message(
            0, int(rng.integers(0, 4)), sysid, 1, [float(v) for v in rng.normal(0, 3, 8)]
        ),
        m.MAVLink_param_set_message(
            sysid,
            1,
            bytes(rng.integers(0, 256, 16, dtype=np.uint8)),
            float(rng.normal()),
            int(rng.integers(0, 12)),
        ),
        m.MAVLink_param_request_read_message(sysid, 1, b"\xff\xfe", int(rng.integers(-2, 40))),
    ]
    frame = bytes(good[int(rng.integers(0, len(good)))].pack(packer))
    kind = i % 5
    if kind == 0:  # random bytes
        return bytes(rng.integers(0, 256, int(rng.integers(1, 400)), dtype=np.uint8))
    if kind == 1:  # truncated good frame
        return frame[: int(rng.integers(1, len(frame)))]
    if kind == 2:  # wrong CRC / flipped byte
        b = bytearray(frame)
        b[int(rng.integers(0, len(b)))] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if kind == 3:  # valid CRC, random payload for a random known message
        msgid = int(rng.choice(list(m.mavlink_map)))
        payload = bytes(rng.integers(0, 256, int(rng.integers(1, 256)), dtype=np.uint8))
        return _valid_crc_frame(rng, msgid, payload, i)
    return frame + bytes(rng.integers(0, 256, 5, dtype=np.uint8))  # good frame with trailing junk


def test_fuzzed_datagrams_do_not_stop_the_vehicle(vehicle_factory):
    veh = vehicle_factory(9)
    veh.gcs.wait("HEARTBEAT")
    assert veh.gcs.peer is not None  # the vehicle's GCS-link socket address
    rng = np.random.default_rng(20261213)
    for i in range(N_DATAGRAMS):
        data = _garbage(rng, 9, i)
        if i % 2:
            veh.onboard.send_raw(data)
        else:
            veh.gcs.send_raw(data)
        if i % 100 == 0:
            veh.gcs.drain()
            veh.onboard.drain()
    assert veh.proc.poll() is None, veh.log_text()
    veh.gcs.drain()
    veh.gcs.wait("HEARTBEAT", lambda h: h.get_srcSystem() == 9, timeout_s=3)
    veh.gcs.send(m.MAVLink_param_request_read_message(9, 1, b"HF_SYSID", -1))
    assert veh.gcs.wait("PARAM_VALUE", lambda p: p.param_id == "HF_SYSID").param_count > 0
    veh.onboard.drain()
    veh.onboard.send(m.MAVLink_param_request_read_message(9, 1, b"HF_ODOM_HZ", -1))
    veh.onboard.wait("PARAM_VALUE", lambda p: p.param_id == "HF_ODOM_HZ")
    status = veh.gcs.wait("SYS_STATUS", timeout_s=3)
    assert status.errors_comm > 0  # bad frames are counted
    assert "Traceback" not in veh.log_text()
