"""The vehicle's fast path (one compiled call per ordinary OFFBOARD wake-up) against the general path.

Two cores with the same configuration are driven through the same wake-ups: one always by
``handle`` + ``tick`` (the reference), one the runner's way (``fast_tick`` when it may, else the
general path). Their states must stay bit-identical and the frames they send byte-identical, per link
and in order, through setpoints arriving anywhere in a batch, refused datagrams, streams due on both
links, the setpoint timeout and a crash. No sockets: the runner's socket side is tested in
tests/test_vehicle_runner.py.
"""

from __future__ import annotations

import collections
import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as m

from heliform_core.mavfast import ActuatorTarget, FrameError, decode_actuator_target
from heliform_core.mavframes import parse_datagram
from heliform_core.params import DEFAULT_LIMITS, NOMINAL
from heliform_core.trim import trim
from vehicle_sim import kernels as K
from vehicle_sim.autopilot import COMP_ID, FAST_GENERAL, FAST_REFUSED, VehicleCore
from vehicle_sim.config import VehicleConfig, WindProfile
from vehicle_sim.modes import Mode

SYS = 4
ONBOARD = 1
PEER = ("127.0.0.1", 40000)
PERIOD_S = 0.01
_X, _U = trim(NOMINAL)
HOVER = [float(_U[i] / DEFAULT_LIMITS.full_scale()[i]) for i in range(4)]


def _frame(msg: m.MAVLink_message, sysid: int = SYS, compid: int = 191) -> bytes:
    return bytes(msg.pack(m.MAVLink(None, srcSystem=sysid, srcComponent=compid)))


def _setpoint(c: list[float], target: tuple[int, int] = (SYS, 1), group: int = 0, **kw) -> bytes:
    return _frame(m.MAVLink_set_actuator_control_target_message(0, group, *target, c + [0.0] * 4), **kw)


class Driven:
    """A VehicleCore and the bytes it sends per link (framed as the runner's links frame them)."""

    def __init__(self, fast: bool, **cfg) -> None:
        self.core = VehicleCore(
            VehicleConfig(sysid=SYS, init_pos=(0.0, 0.0, -10.0), **cfg), uid=1, link_roles=("gcs", "onboard")
        )
        self.core.warm_up()
        self.fast = fast
        self.packers = [m.MAVLink(None, srcSystem=SYS, srcComponent=COMP_ID) for _ in range(2)]
        self.parser = m.MAVLink(None)
        self.parser.robust_parsing = True
        self.sent: list[list[bytes]] = [[], []]
        self.rx = np.zeros(65536, np.uint8)
        self.fast_wakes = 0
        self.codes: collections.Counter[int] = collections.Counter()

    def _decode(self, data: bytes) -> list:
        try:
            sp = decode_actuator_target(data)
        except FrameError:
            return []
        return [sp] if sp is not None else parse_datagram(self.parser, data)[0]

    def _out(self, outs: list) -> None:
        for o in outs:
            p = self.packers[o.link]
            if o.raw is not None:
                self.sent[o.link].append(o.raw)
                continue
            if isinstance(o.msg, m.MAVLink_message):
                data = bytes(o.msg.pack(p))
            else:
                data = o.msg.frame(p.seq, SYS, COMP_ID)
            p.seq = (p.seq + 1) & 0xFF
            self.sent[o.link].append(data)

    def wake(self, wall_s: float, data: bytes | None = None, arrival_s: float | None = None) -> None:
        """One wake-up at ``wall_s`` (simulated = wall time), ``data`` received on the onboard link."""
        core = self.core
        code = FAST_REFUSED
        if self.fast and core.fast_ok:
            n = 0
            if data is not None:
                n = len(data)
                self.rx[:n] = np.frombuffer(data, np.uint8)
            p = self.packers[ONBOARD]
            code = core.fast_tick(self.rx, n, arrival_s, wall_s, wall_s, p.seq)
            self.codes[code] += 1
            if code > 0:
                self.sent[ONBOARD].append(bytes(core.fast_frame[:code]))
                p.seq = (p.seq + 1) & 0xFF
            if code >= 0:
                self.fast_wakes += 1
                return
        if code == FAST_REFUSED and data is not None:
            for msg in self._decode(data):
                self._out(core.handle(ONBOARD, PEER, msg, wall_s, arrival_s))
        self._out(core.tick(wall_s, wall_s))


def _state(core: VehicleCore) -> tuple:
    """What the vehicle does and reports. The external input counts as applied once it is due: the
    general path keeps one that arrived in a batch's last step pending, the fast path sets it then."""
    s, f = core.sim, core.flight
    u_ext = s._ctx[K.CTX_U_NEXT : K.CTX_U_NEXT + 4] if s._pending_step >= 0 else s.u_ext
    return (
        s.x.tobytes(), s.u.tobytes(), u_ext.tobytes(), s.steps, s.t_s, s.landed, int(s.source), s.crashes,
        f.mode, f.last_setpoint_s, f.last_setpoint_u.tobytes(), f.setpoints_accepted, f.setpoints_dropped,
        dict(core.router._seen), core.bad_frames,
    )  # fmt: skip


def _pair(**cfg) -> tuple[Driven, Driven]:
    return Driven(False, **cfg), Driven(True, **cfg)


def _to_offboard(pair: tuple[Driven, Driven], t: float) -> float:
    """Airborne-start cores (holding) put into OFFBOARD_FORMATION alike; returns the wall time reached."""
    for _ in range(5):
        t += PERIOD_S
        for d in pair:
            d.wake(t, _setpoint(HOVER), t - 0.003)
    t += PERIOD_S
    cmd = _frame(m.MAVLink_command_long_message(SYS, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0))
    for d in pair:
        d.wake(t, cmd)
        assert d.core.mode == Mode.OFFBOARD_FORMATION
    return t


def _check_same(ref: Driven, fast: Driven) -> None:
    assert _state(fast.core) == _state(ref.core)
    assert fast.sent[0] == ref.sent[0]
    assert fast.sent[1] == ref.sent[1]


#: A changing wind (the paper-cube's kind: knots on a ramp) the kernel moves on by itself; and one of more
#: knots than it packs, which Python sets each batch (no fast path then).
GUSTS = WindProfile(
    base_mps=(0.5, 0.0, 0.0),
    ramp_mps_per_s=(0.0, -0.5, 0.0),
    ramp_start_s=0.3,
    ramp_stop_s=2.5,
    knots=((0.0, 0.0, 0.0, 0.0), (1.0, 0.0, -6.0, 0.2), (1.0, 1.0, -6.0, 0.2), (3.0, 2.0, -1.0, 0.0)),
    knots_t0_s=0.4,
)
TOO_MANY_KNOTS = WindProfile(knots=tuple((0.1 * i, 0.0, -0.2 * i, 0.0) for i in range(K.MAX_WIND_KNOTS + 1)))


@pytest.mark.parametrize("wind", [WindProfile(), GUSTS], ids=["still", "gusts"])
def test_ordinary_wakeups_take_the_fast_path_and_match_the_general_one(wind: WindProfile) -> None:
    ref, fast = pair = _pair(wind=wind)
    t = _to_offboard(pair, 0.0)
    rng = np.random.default_rng(1)
    for k in range(400):
        t += PERIOD_S * float(rng.choice([1.0, 1.0, 1.0, 0.93, 1.08, 0.4, 1.6, 2.7]))  # late, early
        c = [HOVER[0] + 0.01 * math.sin(k / 9), 0.002 * rng.standard_normal(), HOVER[2], HOVER[3]]
        # arrivals anywhere in the period: before what is simulated, inside the batch, in its last step
        arrival = t - PERIOD_S * float(rng.choice([1.3, 0.95, 0.5, 0.05, 0.0004, 0.0]))
        data = None if k % 7 == 3 else _setpoint(c)  # sometimes nothing came
        for d in pair:
            d.wake(t, data, arrival if k % 11 else None)
        assert _state(fast.core) == _state(ref.core), k
    _check_same(ref, fast)
    assert fast.fast_wakes > 300  # GCS streams and the heartbeat take the general path
    assert fast.core.mode == Mode.OFFBOARD_FORMATION
    odometry = [f for f in fast.sent[1] if f[7] | (f[8] << 8) == m.MAVLINK_MSG_ID_ODOMETRY]
    assert len(odometry) >= 300  # one per 10 ms of simulated time at most, as on the general path


def test_a_wind_of_more_knots_than_the_kernel_packs_stays_on_the_general_path() -> None:
    ref, fast = pair = _pair(wind=TOO_MANY_KNOTS)
    t = _to_offboard(pair, 0.0)
    for _ in range(100):
        t += PERIOD_S
        for d in pair:
            d.wake(t, _setpoint(HOVER), t - 0.002)
    _check_same(ref, fast)
    assert fast.fast_wakes == 0
    assert ref.core.sim._ctx[K.CTX_WIND + 1] == TOO_MANY_KNOTS.at(ref.core.sim.t_s - 0.01)[1]


@pytest.mark.parametrize("wind", [GUSTS, TOO_MANY_KNOTS, WindProfile(knots=((2.0, 1.0, 2.0, 3.0),))])
def test_the_kernels_wind_is_the_profiles_to_the_bit(wind: WindProfile) -> None:
    core = VehicleCore(VehicleConfig(sysid=SYS, wind=wind), uid=1, link_roles=("gcs", "onboard"))
    sim = core.sim
    ctx = sim._ctx.copy()
    # Packed here as the simulator packs a changing wind (it leaves a constant one and one of too many
    # knots to Python; cut to what fits, the kernel is tested on them too).
    wind = replace(wind, knots=wind.knots[: K.MAX_WIND_KNOTS])
    ctx[K.CTX_WIND_PROFILE] = 1.0
    ctx[K.CTX_WIND_NKNOTS] = len(wind.knots)
    for i, k in enumerate(wind.knots):
        ctx[K.CTX_WIND_KNOTS + 4 * i : K.CTX_WIND_KNOTS + 4 * i + 4] = k
    edges = [-1.0, 0.0, 0.3, 0.4, 0.9999, 1.0, 1.4, 1.4001, 2.5, 3.0, 3.4, 3.41, 7.0]
    for t in [*edges, *np.linspace(0, 5, 97)]:
        K.wind_at(ctx, float(t))
        assert tuple(ctx[K.CTX_WIND : K.CTX_WIND + 3]) == wind.at(float(t)), t


def test_a_new_knot_time_zero_moves_the_kernels_wind() -> None:
    core = VehicleCore(VehicleConfig(sysid=SYS, wind=GUSTS), uid=1, link_roles=("gcs", "onboard"))
    sim = core.sim
    sim.wind_profile = replace(GUSTS, knots_t0_s=5.0)  # as HF_WIND_T0 sets it
    ctx = sim._ctx.copy()
    K.wind_at(ctx, 6.0)
    assert tuple(ctx[K.CTX_WIND : K.CTX_WIND + 3]) == replace(GUSTS, knots_t0_s=5.0).at(6.0) != GUSTS.at(6.0)


@pytest.mark.parametrize(
    "data",
    [
        _setpoint([1.5, 0.0, 0.0, 0.0]),  # out of range: dropped and counted
        _setpoint([math.nan, 0.0, 0.0, 0.0]),
        _setpoint(HOVER, group=1),
        _setpoint(HOVER, target=(SYS, 0)),  # for every component of ours: also forwarded
        _setpoint(HOVER, target=(SYS + 1, 1)),  # for another vehicle
        _setpoint(HOVER, sysid=SYS, compid=COMP_ID),  # from ourselves: a loop
        _setpoint(HOVER)[:-1] + b"\x00",  # bad CRC
        _setpoint(HOVER)[:20],  # truncated datagram
        _setpoint(HOVER) + _setpoint(HOVER),  # two frames in one datagram
        _frame(m.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3)),
        _frame(m.MAVLink_command_long_message(SYS, 1, m.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0)),
        b"\xfd\x01junk",
    ],
    ids=[
        "out-of-range",
        "nan",
        "group-1",
        "component-0",
        "other-vehicle",
        "from-ourselves",
        "bad-crc",
        "truncated",
        "two-frames",
        "heartbeat",
        "command",
        "junk",
    ],
)
def test_unusual_datagrams_are_refused_unchanged_and_handled_by_the_general_path(data: bytes) -> None:
    ref, fast = pair = _pair()
    t = _to_offboard(pair, 0.0)
    for _ in range(3):
        t += PERIOD_S
        for d in pair:
            d.wake(t, _setpoint(HOVER), t - 0.004)
    before = _state(fast.core)
    sim = fast.core.sim
    assert fast.core.fast_ok
    n = len(data)
    fast.rx[:n] = np.frombuffer(data, np.uint8)
    assert fast.core.fast_tick(fast.rx, n, t, t + PERIOD_S, t + PERIOD_S, 0) == FAST_REFUSED
    assert _state(fast.core) == before and sim._ctx[K.CTX_SWITCH_STEP] == -1.0
    for k in range(30):
        t += PERIOD_S
        for d in pair:
            d.wake(t, data if k == 0 else _setpoint(HOVER), t - 0.002)
    _check_same(ref, fast)


def test_a_truncated_setpoint_payload_is_zero_padded_as_pymavlink_does() -> None:
    """A sender that cuts trailing zeros (MAVLink 2) of a payload ending in controls: still ours to apply."""
    full = bytearray(_setpoint(HOVER))
    ref, fast = pair = _pair()
    t = _to_offboard(pair, 0.0)
    # The same setpoint with a payload one byte longer than the message (pymavlink cuts it).
    payload = bytes(full[10:-2]) + b"\x00"
    head = bytes([0xFD, len(payload)]) + bytes(full[2:10])
    from heliform_core.mavfast import crc_x25

    body = head + payload
    crc = crc_x25(bytes([m.MAVLink_set_actuator_control_target_message.crc_extra]), crc_x25(body[1:]))
    longer = body + crc.to_bytes(2, "little")
    assert isinstance(decode_actuator_target(longer), ActuatorTarget)
    for k in range(20):
        t += PERIOD_S
        for d in pair:
            d.wake(t, longer if k % 2 else bytes(full), t - 0.005)
    _check_same(ref, fast)
    assert fast.fast_wakes >= 15


def test_setpoint_timeout_and_crash_leave_the_fast_path_as_the_general_one_does() -> None:
    ref, fast = pair = _pair(sp_timeout=0.1)
    t = _to_offboard(pair, 0.0)
    for _ in range(30):  # the stream stops: FAILSAFE_HOLD with a STATUSTEXT
        t += PERIOD_S
        for d in pair:
            d.wake(t)
    _check_same(ref, fast)
    assert fast.core.mode == Mode.FAILSAFE_HOLD
    assert fast.codes[FAST_GENERAL] >= 1  # the fast path noticed the timeout
    t = _to_offboard(pair, t)
    for _ in range(200):  # full roll moment: the vehicle tumbles and crashes
        t += PERIOD_S
        for d in pair:
            d.wake(t, _setpoint([HOVER[0], 1.0, HOVER[2], HOVER[3]]), t - 0.006)
        if ref.core.sim.crashes:
            break
    assert ref.core.sim.crashes == 1
    for _ in range(5):
        t += PERIOD_S
        for d in pair:
            d.wake(t)
    _check_same(ref, fast)
    assert fast.core.mode == Mode.STANDBY
    assert fast.codes[FAST_GENERAL] >= 2 and fast.core.sim.crashes == 1


def test_kernel_wire_constants_are_pymavlinks() -> None:
    sp, odo = m.MAVLink_set_actuator_control_target_message, m.MAVLink_odometry_message
    assert (sp.id, sp.crc_extra, sp.unpacker.size) == (
        K.SETPOINT_MSG_ID, K.SETPOINT_CRC_EXTRA, K.SETPOINT_PAYLOAD_LEN
    )  # fmt: skip
    assert (odo.id, odo.crc_extra) == (K.ODOMETRY_MSG_ID, K.ODOMETRY_CRC_EXTRA)
    assert FAST_GENERAL != FAST_REFUSED and min(FAST_GENERAL, FAST_REFUSED) < 0


def _offboard_pair() -> tuple[Driven, Driven, float]:
    """A fresh pair in OFFBOARD_FORMATION, a few wake-ups into the stream."""
    pair = _pair()
    t = _to_offboard(pair, 0.0)
    for _ in range(3):
        t += PERIOD_S
        for d in pair:
            d.wake(t, _setpoint(HOVER), t - 0.004)
    return pair[0], pair[1], t


@settings(max_examples=40, deadline=None)
@given(
    st.one_of(
        st.binary(max_size=80),
        st.tuples(st.integers(0, 54), st.integers(0, 255)).map(
            lambda iv: (lambda f: f[: iv[0]] + bytes([iv[1]]) + f[iv[0] + 1 :])(_setpoint(HOVER))
        ),
        st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=4, max_size=4).map(
            _setpoint
        ),
    )
)
def test_any_datagram_does_on_the_fast_path_what_it_does_on_the_general_one(data: bytes) -> None:
    """Random bytes, a setpoint with one byte changed, any float controls: refused unchanged, or the same."""
    ref, fast, t = _offboard_pair()
    for k in range(3):
        t += PERIOD_S
        for d in (ref, fast):
            d.wake(t, data if k == 0 else None, t - 0.003)
    _check_same(ref, fast)
