"""The vehicle's compiled steady loop (vehicle_sim.steady) against the Python fast path, on real sockets.

A real :class:`VehicleRunner` (its UDP links on loopback) is flown into OFFBOARD_FORMATION by real
datagrams from an agent socket. Then each steady run is compared with a copy of the core taken before
it and driven through :meth:`VehicleCore.fast_tick` with the same wake-up time and receive stamp (what
:meth:`VehicleRunner._fast_wake` would have done; a TIMESYNC read first goes through
:meth:`VehicleCore.handle`), then, where another stream on simulated time fell due,
:meth:`VehicleCore.tick`: the state must be bit-identical, and what the agent and GCS sockets receive
(ODOMETRY, ATTITUDE, LOCAL_POSITION_NED, ...) byte-identical. The exits (another link's datagram, an
unknown sender, a message that is not a setpoint, a stream it does not frame due, a signal) must change
nothing and leave the datagram to the general path.
"""

from __future__ import annotations

import contextlib
import copy
import math
import select
import signal
import socket
import time
from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m

from heliform_core.params import DEFAULT_LIMITS, NOMINAL
from heliform_core.trim import trim
from vehicle_sim import steady as S
from vehicle_sim.autopilot import COMP_ID, FAST_GENERAL, VehicleCore
from vehicle_sim.config import VehicleConfig
from vehicle_sim.modes import Mode
from vehicle_sim.runner import SimClock, VehicleRunner, steady_available

pytestmark = pytest.mark.skipif(not steady_available(), reason="needs compiled kernels on 64-bit Linux")

SYS = 5
RIG_MAX_LAG_S = 30.0
_X, _U = trim(NOMINAL)
HOVER = [float(_U[i] / DEFAULT_LIMITS.full_scale()[i]) for i in range(4)]
AGENT = m.MAVLink(None, srcSystem=SYS, srcComponent=191)


def _frame(msg: m.MAVLink_message) -> bytes:
    return bytes(msg.pack(AGENT))


def _setpoint(c: list[float]) -> bytes:
    return _frame(m.MAVLink_set_actuator_control_target_message(0, 0, SYS, 1, c + [0.0] * 4))


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


class Rig:
    """A vehicle runner, an agent socket (its known peer) and a GCS socket, all on loopback."""

    def __init__(self) -> None:
        self.agent, self.gcs, self.stranger = _udp(), _udp(), _udp()
        cfg = VehicleConfig(
            sysid=SYS, gcs=f"udpout:127.0.0.1:{self.gcs.getsockname()[1]}", onboard="udpin:127.0.0.1:0",
            init_pos=(0.0, 0.0, -10.0), sp_timeout=10.0,
        )  # fmt: skip
        # (The setpoint timeout at its longest and the loop's lag bound in steady() at RIG_MAX_LAG_S: a
        # test thread descheduled for a moment on a loaded machine must not meet those exits instead of
        # the one a test is about. A CI run once saw R_WAKE where the unknown sender's stash was due.)
        self.runner = VehicleRunner(cfg, uid=1)
        self.runner.core.warm_up()
        self.runner._steady_warm_up()
        host, port = self.runner.links[1].url.split(":")[1:]
        self.onboard = (host, int(port))
        self.gcs_addr = self.runner.links[0].sock.getsockname()
        self.clock = SimClock(1.0, time.monotonic(), self.runner.core.sim.t_s)

    def close(self) -> None:
        self.runner.close()
        for s in (self.agent, self.gcs, self.stranger):
            s.close()

    def send(self, data: bytes, sock: socket.socket | None = None, to: tuple[str, int] | None = None) -> None:
        """Send ``data`` and wait until the vehicle's socket has it (a deadline, not a sleep)."""
        (sock or self.agent).sendto(data, to or self.onboard)
        fd = self.runner.links[1 if to is None else 0].fileno()
        p = select.poll()
        p.register(fd, select.POLLIN)
        assert p.poll(2000), "datagram never arrived"

    def python_wake(self, data: bytes | None = None) -> None:
        """One wake-up the runner's Python way (general or fast path)."""
        if data is not None:
            self.send(data)
        now = time.monotonic()
        self.runner._wake(now, self.clock, self.clock.target(now))

    def to_offboard(self) -> None:
        for _ in range(5):
            self.python_wake(_setpoint(HOVER))
            time.sleep(0.002)  # (let simulated time advance between wake-ups)
        self.python_wake(
            _frame(m.MAVLink_command_long_message(SYS, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0))
        )
        assert self.runner.core.mode == Mode.OFFBOARD_FORMATION
        for _ in range(3):
            time.sleep(0.002)
            self.python_wake(_setpoint(HOVER))
        assert self.runner.core.fast_ok
        while self.agent_frames():  # drop what the set-up sent
            pass

    def agent_frames(self) -> list[bytes]:
        return _drain(self.agent)

    def gcs_frames(self) -> list[bytes]:
        return _drain(self.gcs)

    def steady(self, max_wakes: int = 1, next_wake: float | None = None) -> tuple[int, float]:
        reason, now, _next, _work = self.runner._steady_run(
            self.clock,
            time.monotonic() if next_wake is None else next_wake,
            0.002,
            math.inf,
            RIG_MAX_LAG_S,
            max_wakes,
        )
        return reason, now


def _drain(sock: socket.socket) -> list[bytes]:
    out = []
    sock.setblocking(False)
    while True:
        try:
            out.append(sock.recv(65536))
        except BlockingIOError:
            return out


def _framed(msg: object, seq: int) -> bytes:
    """``msg`` as the vehicle's unsigned link frames it with sequence number ``seq``."""
    if isinstance(msg, m.MAVLink_message):
        mav = m.MAVLink(None, srcSystem=SYS, srcComponent=COMP_ID)
        mav.seq = seq
        return bytes(msg.pack(mav))
    return msg.frame(seq, SYS, COMP_ID, None)  # type: ignore[attr-defined]


@pytest.fixture
def rig() -> Iterator[Rig]:
    r = Rig()
    try:
        r.to_offboard()
        yield r
    finally:
        r.close()


def _state(core: VehicleCore) -> tuple:
    s, f = core.sim, core.flight
    return (
        s.x.tobytes(), s.u.tobytes(), s.u_ext.tobytes(), s._ctx.tobytes(), s.steps, s.t_s, s.landed,
        s.crashes,
        f.mode, f.last_setpoint_s, f.last_setpoint_u.tobytes(), f.setpoints_accepted, f.setpoints_dropped,
        dict(core.router._seen), dict(core.router._heard),
        [(sorted(sc._sim_heap), dict(sc._next)) for sc in core.schedules],
    )  # fmt: skip


def _reference(
    rig: Rig, ref: VehicleCore, data: list[bytes], now: float, seqs: tuple[int, int]
) -> tuple[list[bytes], list[bytes]]:
    """What the Python path does on core ``ref`` for this wake-up's datagrams ``data`` (in arrival order):
    a TIMESYNC handled as the general path handles it, then the wake-up (with the setpoint, if any) by
    the fast path, and where another stream is due, the general tick after it. Returns the frames it
    sends (GCS link, onboard link) with the links' sequence numbers ``seqs`` to start from."""
    runner = rig.runner

    def arrival(rx_ns: int) -> float:
        assert rx_ns > 0  # the kernel's receive time was read
        sim_s = runner._arrival_sim_s(rx_ns, now, rig.clock)  # as the Python path takes it
        assert sim_s is not None
        return sim_s

    outs = []
    for d in data:
        if d[7] == m.MAVLINK_MSG_ID_TIMESYNC:  # at its arrival, answered at the wake-up's time
            ts_rx_ns = int(runner._steady.iv[S.I_TIMESYNC_RX_NS])  # type: ignore[union-attr]
            msg = m.MAVLink(None).decode(bytearray(d))
            outs += ref.handle(1, rig.agent.getsockname(), msg, now, arrival(ts_rx_ns), rig.clock.target(now))
    setpoints = [d for d in data if d[7] != m.MAVLINK_MSG_ID_TIMESYNC]
    rx = np.zeros(65536, np.uint8)
    nrx, sim_arrival = 0, None
    if setpoints:
        nrx = len(setpoints[0])
        rx[:nrx] = np.frombuffer(setpoints[0], np.uint8)
        sim_arrival = arrival(int(runner._steady.iv[S.I_RX_NS]))  # type: ignore[union-attr]
    n = ref.fast_tick(rx, nrx, sim_arrival, now, rig.clock.target(now), (seqs[1] + len(outs)) & 0xFF)
    assert n >= 0 or n == FAST_GENERAL
    if n == FAST_GENERAL:
        outs += ref.tick(now, rig.clock.target(now))
    frames: tuple[list[bytes], list[bytes]] = ([], [])
    seq = list(seqs)
    for lk, msg, peer, raw in outs:
        assert raw is None and peer in (None, rig.agent.getsockname())  # streams, and the TIMESYNC answer
        frames[lk].append(_framed(msg, seq[lk]))
        seq[lk] = (seq[lk] + 1) & 0xFF
    if n > 0:  # ODOMETRY, framed by the fast path after the answers
        frames[1].append(bytes(ref.fast_frame[:n]))
    return frames


def test_steady_wakeups_match_the_python_fast_path_bit_for_bit(rig: Rig) -> None:
    rng = np.random.default_rng(3)
    frames = streamed = answered = 0
    rig.gcs_frames()
    for k in range(120):
        time.sleep(float(rng.choice([0.0, 0.001, 0.003, 0.011])))  # wake-ups late, early, several steps
        data: list[bytes] = []
        if k % 5 == 4:  # the agent's TIMESYNC request (ts1: its clock), or an answer (tc1 set: no reply)
            tc1 = 0 if k % 10 == 4 else 123_456_789
            data.append(_frame(m.MAVLink_timesync_message(tc1, int(rng.integers(-(2**62), 2**62)))))
        if k % 5 != 2:  # (after a TIMESYNC in one wake-up, as the agent sends them, or alone)
            c = [HOVER[0] + 0.02 * math.sin(k / 7), 0.003 * float(rng.standard_normal()), HOVER[2], HOVER[3]]
            data.append(_setpoint(c))
        for d in data:
            rig.send(d)
        ref = copy.deepcopy(rig.runner.core)
        seqs = (rig.runner.links[0].packer.seq, rig.runner.links[1].packer.seq)
        reason, now = rig.steady()
        if reason == S.R_WAKE:  # a wall-clock stream or the heartbeat due: the Python path does the wake-up
            rig.runner._wake(now, rig.clock, rig.clock.target(now))
            rig.agent_frames()
            rig.gcs_frames()
            continue
        assert reason == S.R_DONE, k
        woke = float(rig.runner._steady.fv[S.F_NOW])  # type: ignore[union-attr]  # the wake-up's time
        to_gcs, to_agent = _reference(rig, ref, data, woke, seqs)
        assert _state(rig.runner.core) == _state(ref), k
        assert rig.agent_frames() == to_agent, k
        assert rig.gcs_frames() == ([b"".join(to_gcs)] if to_gcs else []), k  # (one datagram, as PX4 sends)
        assert (rig.runner.links[0].packer.seq, rig.runner.links[1].packer.seq) == (
            (seqs[0] + len(to_gcs)) & 0xFF, (seqs[1] + len(to_agent)) & 0xFF
        )  # fmt: skip
        frames += len(to_agent)
        streamed += len(to_gcs)
        answered += sum(f[7] == m.MAVLINK_MSG_ID_TIMESYNC for f in to_agent)
    assert frames > 40
    assert answered >= 5  # the TIMESYNC requests answered in the compiled loop
    assert streamed >= 3  # the 10 Hz GCS streams fell due in the compiled loop
    assert rig.runner.core.mode == Mode.OFFBOARD_FORMATION


def test_several_wakeups_in_one_run_stream_odometry_with_consecutive_sequence_numbers(rig: Rig) -> None:
    rig.runner.core._fast_until_wall_s = math.inf  # nothing on the wall clock due
    onboard = rig.runner.core.schedules[1]
    for mid in (m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, m.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS):
        onboard.set_interval(mid, -1.0)  # ODOMETRY alone on the onboard link
    rig.runner.links[1]._oldest_peer_s -= 3600.0  # as after an hour with the same one peer
    seq = rig.runner.links[1].packer.seq
    steps = rig.runner.core.sim.steps
    reason, _now = rig.steady(max_wakes=8)
    assert reason == S.R_DONE
    frames = rig.agent_frames()
    assert 1 <= len(frames) <= 8
    assert [f[4] for f in frames] == [(seq + i) & 0xFF for i in range(len(frames))]
    assert all(f[7] | (f[8] << 8) == m.MAVLINK_MSG_ID_ODOMETRY for f in frames)
    assert rig.runner.links[1].packer.seq == (seq + len(frames)) & 0xFF
    assert rig.runner.core.sim.steps > steps
    assert rig.runner.fast_wakes >= 8
    assert rig.runner.steady_runs == 1


def test_a_peer_gone_quiet_is_dropped_from_the_stream_targets_before_a_run(rig: Rig) -> None:
    runner = rig.runner
    link = runner.links[1]
    runner.core._fast_until_sim_s = runner.core._fast_until_wall_s = math.inf
    old_peer = rig.stranger.getsockname()
    now = time.monotonic()
    link._note_peer(old_peer, now - 30.0)  # a second peer, last heard 30 s ago
    assert old_peer in link._targets
    link._oldest_peer_s = now - 30.0
    reason, _ = rig.steady(max_wakes=8)  # 2 ms apart: 14 ms or more, an ODOMETRY (100 Hz) falls due
    assert reason == S.R_DONE
    assert old_peer not in link._peers and link._targets == [rig.agent.getsockname()]
    assert len(rig.agent_frames()) >= 1
    rig.stranger.setblocking(False)
    with pytest.raises(BlockingIOError):
        rig.stranger.recv(65536)  # no ODOMETRY went to the dropped peer


@pytest.mark.parametrize("case", ["unknown-sender", "heartbeat", "out-of-range", "gcs-link", "stream-due"])
def test_a_wakeup_it_cannot_serve_changes_nothing_and_goes_the_general_way(rig: Rig, case: str) -> None:
    runner = rig.runner
    data = None
    if case == "unknown-sender":
        data = _setpoint(HOVER)
        rig.send(data, rig.stranger)
    elif case == "heartbeat":
        data = _frame(m.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3))
        rig.send(data)
    elif case == "out-of-range":
        data = _setpoint([1.5, 0.0, 0.0, 0.0])
        rig.send(data)
    elif case == "gcs-link":
        rig.send(_frame(m.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)), rig.gcs, rig.gcs_addr)
    else:  # ODOMETRY on the GCS link, due now: a stream on simulated time the compiled loop does not frame
        runner.core.schedules[0].set_interval(m.MAVLINK_MSG_ID_ODOMETRY, 0.1)
    before = _state(runner.core)
    reason, now = rig.steady()
    assert _state(runner.core) == before
    assert rig.agent_frames() == []
    if case in ("gcs-link", "stream-due"):
        assert reason == S.R_WAKE
        assert runner._stash is None
    else:
        assert reason == S.R_STASH
        assert runner._stash is not None
        stashed, sender, rx_ns = runner._stash
        assert stashed == data and rx_ns > 0
        who = rig.stranger if case == "unknown-sender" else rig.agent
        assert sender == who.getsockname()
    assert now <= time.monotonic()
    # The general path then takes it as it always does (the out-of-range setpoint is counted, the
    # vehicle stays in OFFBOARD_FORMATION).
    dropped = runner.core.flight.setpoints_dropped
    runner._general_wake(now, rig.clock, rig.clock.target(now))
    assert runner._stash is None
    assert runner.core.mode == Mode.OFFBOARD_FORMATION
    if case == "out-of-range":
        assert runner.core.flight.setpoints_dropped == dropped + 1


def test_a_signal_interrupts_the_sleep_and_returns_to_python(rig: Rig) -> None:
    hits = []
    old = signal.signal(signal.SIGALRM, lambda *_: hits.append(1))
    try:
        signal.setitimer(signal.ITIMER_REAL, 0.05)
        t0 = time.monotonic()
        reason, _ = rig.steady(next_wake=t0 + 30.0)  # would sleep 30 s
        assert reason == S.R_SIGNAL
        assert time.monotonic() - t0 < 10.0
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)
    assert hits == [1]  # the Python handler ran once the loop returned


@pytest.mark.parametrize("steady", [True, False])
def test_the_runner_loop_flies_with_and_without_the_compiled_loop(steady: bool) -> None:
    """The whole run loop, steady path on or off (signed links and ``--no-jit`` have none): it streams
    telemetry to the GCS and returns when told to stop. (Without the steady path the loop once read the
    steady module's exit codes before importing them, and every signed vehicle died at its first wake-up.)"""
    gcs = _udp()
    gcs.settimeout(0.1)
    gcs_url = f"udpout:127.0.0.1:{gcs.getsockname()[1]}"
    cfg = VehicleConfig(sysid=SYS, gcs=gcs_url, onboard="udpin:127.0.0.1:0")
    runner = VehicleRunner(cfg, uid=1, steady=steady)
    assert (runner._steady is not None) is steady
    heard: list[bytes] = []

    def stop() -> bool:
        with contextlib.suppress(TimeoutError):
            heard.append(gcs.recv(65536))
        return len(heard) >= 20

    try:
        runner.run(stop)  # (it closes the runner)
    finally:
        gcs.close()
    assert runner.wakes > 0 and len(heard) >= 20
