"""The compiled state-stream frames (vehicle_sim.streamjit) are the bytes the Python path sends.

For random states (angles past ±pi, velocities past GLOBAL_POSITION_INT's int16 range, headings
around 0 and 2 pi, times past the 32-bit millisecond wrap, a NaN) every kind is framed both ways:
the ``*_payload`` functions of :mod:`vehicle_sim.telemetry` framed as a link frames them
(ACTUATOR_OUTPUT_STATUS: the pymavlink message packed), against
:func:`vehicle_sim.streamjit.stream_frame`.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m

from heliform_core.mavjit import CRC_TABLE
from vehicle_sim import streamjit as SJ
from vehicle_sim import telemetry as tm

SYS, COMP = 7, 1
ORIGIN = tm.GeoOrigin(47.397742, 8.545594, 488.0)


def _python_frame(kind: int, x: np.ndarray, u: np.ndarray, t_s: float, seq: int) -> bytes:
    s = x.tolist()
    if kind == SJ.K_ACTUATOR_OUTPUT_STATUS:
        mav = m.MAVLink(None, srcSystem=SYS, srcComponent=COMP)
        mav.seq = seq
        return bytes(tm.actuator_output_status(t_s, u).pack(mav))
    payload = {
        SJ.K_ATTITUDE: lambda: tm.attitude_payload(t_s, s),
        SJ.K_ATTITUDE_QUATERNION: lambda: tm.attitude_quaternion_payload(t_s, s),
        SJ.K_LOCAL_POSITION_NED: lambda: tm.local_position_ned_payload(t_s, s),
        SJ.K_GLOBAL_POSITION_INT: lambda: tm.global_position_int_payload(t_s, s, ORIGIN),
    }[kind]()
    return payload.frame(seq, SYS, COMP)


def _compiled_frame(kind: int, x: np.ndarray, u: np.ndarray, t_s: float, seq: int) -> bytes:
    out = np.zeros(SJ.FRAME_BYTES, np.uint8)
    n = SJ.stream_frame(
        kind, x, u, t_s, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m, out, seq, SYS, COMP, CRC_TABLE
    )
    return out[:n].tobytes()


def _states(rng: random.Random, n: int) -> list[tuple[np.ndarray, np.ndarray, float]]:
    out = []
    for i in range(n):
        spans = (500.0,) * 3 + (8.0,) * 3 + (4.0,) * 3 + (3.0,) * 3
        x = np.array([rng.uniform(-a, a) for a in spans])
        if i % 7 == 0:
            x[3:6] = [rng.uniform(-400, 400) for _ in range(3)]  # past int16 cm/s
        if i % 11 == 0:
            x[8] = rng.choice([0.0, -0.0, 2 * math.pi, -2 * math.pi, math.pi, -math.pi, 1e-12, -1e-12])
        if i % 13 == 0:
            x[rng.randrange(12)] = math.nan
        u = np.array([rng.uniform(0, 30), rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-5, 5)])
        t_s = rng.choice([rng.uniform(0, 100), rng.uniform(4.29e6, 4.3e6), 0.0, 0.0015, 1.0005])
        out.append((x, u, t_s))
    return out


@pytest.mark.parametrize("kind", range(len(SJ.KINDS)))
def test_every_stream_is_framed_to_the_same_bytes(kind: int) -> None:
    for k, (x, u, t_s) in enumerate(_states(random.Random(kind), 400)):
        seq = k & 0xFF
        assert _compiled_frame(kind, x, u, t_s, seq) == _python_frame(kind, x, u, t_s, seq), (kind, x, t_s)


def test_the_kinds_are_the_simulated_time_streams_but_odometry() -> None:
    sim_streams = {mid for mid, clock in tm.STREAM_CLOCK.items() if clock == tm.SIM}
    assert set(SJ.KIND_OF) == sim_streams - {m.MAVLINK_MSG_ID_ODOMETRY}
    assert max(cls.unpacker.size for cls in SJ.KINDS) + 12 == SJ.FRAME_BYTES
