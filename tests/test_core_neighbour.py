"""Neighbour-state records: codec round trip, refusal of bad payloads, newest-only table, extrapolation."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from heliform_core import model
from heliform_core.neighbour import (
    RECORD_SIZE,
    NeighbourDecodeError,
    NeighbourState,
    NeighbourTable,
    decode,
    encode,
    extrapolate,
    stamp_of,
    with_put_lag,
)
from heliform_core.params import NOMINAL
from heliform_core.trim import trim

FINITE = st.floats(allow_nan=False, allow_infinity=False, width=64)


def _rec(seq: int = 1, stamp_ns: int = 1_000, sysid: int = 3, state: tuple[float, ...] | None = None):
    return NeighbourState(
        sysid=sysid, seq=seq, stamp_ns=stamp_ns, state=state or tuple(float(i) for i in range(18))
    )


@settings(max_examples=200)
@given(
    sysid=st.integers(0, 65535),
    seq=st.integers(0, 2**32 - 1),
    stamp=st.integers(-(2**63), 2**63 - 1),
    state=st.lists(FINITE, min_size=18, max_size=18),
    flags=st.integers(0, 255),
)
def test_round_trip(sysid: int, seq: int, stamp: int, state: list[float], flags: int) -> None:
    rec = NeighbourState(sysid=sysid, seq=seq, stamp_ns=stamp, state=tuple(state), flags=flags)
    data = encode(rec)
    assert len(data) == RECORD_SIZE == 164
    assert decode(data) == rec


def test_the_put_lag_rides_in_the_reserved_field_and_leaves_the_record_as_it_was() -> None:
    data = encode(_rec(stamp_ns=5_000_000))
    assert stamp_of(data) == (3, 5_000_000, 0)  # not given
    probe = with_put_lag(data, 263_999)  # whole microseconds
    assert stamp_of(probe) == (3, 5_000_000, 263_000) and len(probe) == RECORD_SIZE
    assert decode(probe) == decode(data)  # a v1 decoder reads the same state
    assert stamp_of(with_put_lag(data, 10**9)) == (3, 5_000_000, 65_535_000)  # saturated, not wrapped
    assert stamp_of(with_put_lag(data, -5)) == (3, 5_000_000, 0)


@settings(max_examples=200)
@given(data=st.binary(max_size=400))
def test_random_bytes_are_refused_or_decoded_never_crash(data: bytes) -> None:
    try:
        rec = decode(data)
    except NeighbourDecodeError as exc:
        assert exc.reason in {"length", "magic", "version", "non-finite"}
    else:
        assert all(math.isfinite(v) for v in rec.state)


@pytest.mark.parametrize("cut", [0, 1, 20, RECORD_SIZE - 1])
def test_truncated_record_is_refused(cut: int) -> None:
    with pytest.raises(NeighbourDecodeError, match="bytes, expected 164"):
        decode(encode(_rec())[:cut])


def test_bad_magic_version_and_nan_are_refused() -> None:
    good = bytearray(encode(_rec()))
    bad = bytearray(good)
    bad[0:2] = b"XX"
    with pytest.raises(NeighbourDecodeError, match="magic"):
        decode(bad)
    bad = bytearray(good)
    bad[2] = 9
    with pytest.raises(NeighbourDecodeError, match="version 9"):
        decode(bad)
    bad = bytearray(good)
    struct.pack_into("<d", bad, 20 + 8 * 5, float("nan"))
    with pytest.raises(NeighbourDecodeError, match="non-finite"):
        decode(bad)
    with pytest.raises(ValueError, match="non-finite"):
        encode(_rec(state=(math.inf,) + (0.0,) * 17))


def test_table_keeps_only_the_newest_and_counts_drops() -> None:
    table = NeighbourTable()
    assert table.receive(encode(_rec(seq=5, stamp_ns=500)), now_ns=600) is not None
    assert table.receive(encode(_rec(seq=4, stamp_ns=400)), now_ns=700) is None  # late, older
    assert table.receive(encode(_rec(seq=5, stamp_ns=500)), now_ns=700) is None  # duplicate
    assert table.receive(b"\x00" * 10, now_ns=700) is None
    nan_payload = bytearray(encode(_rec(seq=9, stamp_ns=900)))
    struct.pack_into("<d", nan_payload, 20, float("inf"))
    assert table.receive(nan_payload, now_ns=900) is None
    assert table.get(3).seq == 5  # type: ignore[union-attr]
    assert table.dropped == {"out-of-order": 2, "length": 1, "non-finite": 1}
    assert table.receive(encode(_rec(seq=6, stamp_ns=600)), now_ns=800) is not None
    assert table.get(3).seq == 6 and table.accepted == 2  # type: ignore[union-attr]
    assert table.age_s(3, now_ns=600 + 2_000_000_000) == pytest.approx(2.0)
    assert table.age_s(42, now_ns=0) == math.inf


def test_a_restarted_sender_is_followed_at_once() -> None:
    # A leader's agent killed after 330 records and started again numbers from 0; its stamps go on. Held
    # to sequence numbers alone, its follower would drop 330 records (3.3 s at 100 Hz) as out of order.
    table = NeighbourTable()
    assert table.offer(_rec(seq=330, stamp_ns=3_300), 1)
    assert table.offer(_rec(seq=0, stamp_ns=5_000), 2)  # the new process's first record
    assert table.offer(_rec(seq=1, stamp_ns=5_010), 3)
    assert table.restarts == {3: 1} and table.get(3).seq == 1  # type: ignore[union-attr]
    # A late record of the old process (older stamp) is still a reordered one.
    assert not table.offer(_rec(seq=331, stamp_ns=3_310), 4)
    assert table.dropped == {"out-of-order": 1}
    # A sender's fleet clock stepping back: waited out, not followed, whatever its sequence numbers say.
    assert not table.offer(_rec(seq=2, stamp_ns=5_005), 5)
    assert not table.offer(_rec(seq=1, stamp_ns=5_010), 6)  # a duplicate
    assert table.offer(_rec(seq=4, stamp_ns=5_010), 7)  # the same stamp with a newer number: taken
    assert table.dropped == {"out-of-order": 3} and table.restarts == {3: 1}


def test_sequence_numbers_wrap() -> None:
    table = NeighbourTable()
    assert table.offer(_rec(seq=2**32 - 1, stamp_ns=1), 1)
    assert table.offer(_rec(seq=0, stamp_ns=2), 2)  # wrapped: newer


def test_extrapolation_removes_the_transport_delay_offset() -> None:
    # A leader in steady 1 m/s flight; its record arrives 100 ms late. Used as is, it is v * tau = 10 cm
    # behind; extrapolated, the error is what the constant-acceleration model misses (here ~0).
    P = NOMINAL.packed()
    x, u = trim(NOMINAL, (1.0, 0.0, 0.0))
    x[11] = 0.2  # and turning
    sent = model.kinematics(x, u, P, np.zeros(3))
    rec = NeighbourState(sysid=1, seq=1, stamp_ns=0, state=tuple(sent))
    later = x.copy()
    for _ in range(100):
        later = model.rk4_step(later, u, 1e-3, P, np.zeros(3))
    truth = model.kinematics(later, u, P, np.zeros(3))
    stale_err = np.linalg.norm(sent[0:3] - truth[0:3])
    comp = extrapolate(rec, t_ns=100_000_000)
    comp_err = np.linalg.norm(comp[0:3] - truth[0:3])
    assert stale_err == pytest.approx(0.1, rel=0.05)
    assert comp_err < 0.002
    assert abs(comp[11] - truth[11]) < 1e-3  # yaw advanced with the turn


def test_extrapolation_horizon_is_clipped() -> None:
    rec = _rec(state=(0.0,) * 3 + (1.0, 0.0, 0.0) + (0.0,) * 12, stamp_ns=0)
    assert extrapolate(rec, t_ns=-5_000_000)[0] == 0.0  # from the future: as is
    assert extrapolate(rec, t_ns=10_000_000_000)[0] == pytest.approx(0.5)  # at most 0.5 s ahead


def _extrapolate_vectorised(rec: NeighbourState, t_ns: int) -> np.ndarray:
    """The numpy formulation extrapolate() had before it became plain float arithmetic (the reference)."""
    tau = min(max(0.0, (t_ns - rec.stamp_ns) * 1e-9), 0.5)
    s = rec.vector()
    out = s.copy()
    out[0:3] = s[0:3] + s[3:6] * tau + 0.5 * s[6:9] * tau * tau
    out[3:6] = s[3:6] + s[6:9] * tau
    w_mid = s[12:15] + 0.5 * s[15:18] * tau
    phi, theta = s[9], s[10]
    cf, sf, ct, tt = math.cos(phi), math.sin(phi), math.cos(theta), math.tan(theta)
    out[9] = phi + (w_mid[0] + sf * tt * w_mid[1] + cf * tt * w_mid[2]) * tau
    out[10] = theta + (cf * w_mid[1] - sf * w_mid[2]) * tau
    out[11] = s[11] + (sf * w_mid[1] + cf * w_mid[2]) / ct * tau
    out[12:15] = s[12:15] + s[15:18] * tau
    return out


@settings(max_examples=300)
@given(
    state=st.lists(st.floats(-100, 100), min_size=18, max_size=18),
    dt_ns=st.integers(-(10**9), 10**9),
)
def test_extrapolation_matches_its_vectorised_formulation(state: list[float], dt_ns: int) -> None:
    state[10] = max(-1.4, min(1.4, state[10]))  # pitch away from the Euler singularity
    rec = _rec(state=tuple(state), stamp_ns=10**12)
    got = extrapolate(rec, 10**12 + dt_ns)
    assert got.shape == (18,) and got.dtype == np.float64
    np.testing.assert_allclose(got, _extrapolate_vectorised(rec, 10**12 + dt_ns), rtol=1e-12, atol=1e-9)
