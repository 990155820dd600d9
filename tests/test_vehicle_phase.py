"""The vehicle moves its wake-ups half a period away from its agent's arrivals (vehicle_sim.runner).

Pure: :func:`wake_phase_shift` on arrivals near and far from a wake-up. Real: a vehicle process flown in
OFFBOARD_FORMATION (its compiled steady loop) by an "agent" (this test's socket) that sends hover
setpoints on a fixed 100 Hz grid timed to arrive just as the vehicle wakes (it learns the phase from the
vehicle's ODOMETRY, sent at each wake-up); the vehicle must move its wake-ups (its ODOMETRY then comes
~half a period after each send) and say so in its log. Should a loaded host keep the sends from meeting
the wake-ups for three seconds in a row (the vehicle's rule), the test skips, naming that.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable

import pytest
from conftest import Vehicle, _stop
from pymavlink.dialects.v20 import common as m

from heliform_core.params import DEFAULT_LIMITS, NOMINAL
from heliform_core.trim import trim
from vehicle_sim.runner import PHASE_GUARD, wake_phase_shift

P = 0.01


@pytest.mark.parametrize("before_s", [0.0, 0.0003, 0.002, -0.0004, -0.002])
def test_an_arrival_at_a_wake_up_moves_the_wake_ups_half_a_period_away(before_s: float) -> None:
    next_wake = 100.0
    arrival = next_wake - before_s  # just before the wake-up (> 0) or just after the previous one (< 0)
    shift = wake_phase_shift(next_wake, arrival, P)
    assert 0.0 < shift < P
    assert ((next_wake + shift - arrival) % P) == pytest.approx(P / 2, abs=1e-9)


@pytest.mark.parametrize("before_s", [PHASE_GUARD * P * 1.01, 0.005, P * (1 - PHASE_GUARD) * 0.99])
def test_an_arrival_away_from_the_wake_ups_leaves_them(before_s: float) -> None:
    assert wake_phase_shift(100.0, 100.0 - before_s, P) == 0.0
    assert wake_phase_shift(100.0, 100.0 - before_s - 7 * P, P) == 0.0  # any earlier period alike


def test_a_vehicle_moves_its_wake_ups_off_an_agent_that_sends_as_it_wakes(
    vehicle_factory: Callable[..., Vehicle],
) -> None:
    v = vehicle_factory(3, "--log-level", "INFO", "--init-pos=0,0,-10")
    agent, dest, mav = v.onboard.sock, v.onboard.dest, v.onboard.mav  # (sysid 3, component 191)
    _x, u = trim(NOMINAL)
    controls = [float(u[i] / DEFAULT_LIMITS.full_scale()[i]) for i in range(4)] + [0.0] * 4

    def setpoint() -> bytes:
        return bytes(m.MAVLink_set_actuator_control_target_message(0, 0, 3, 1, controls).pack(mav))

    agent.sendto(setpoint(), dest)  # the vehicle streams ODOMETRY to the peers it hears
    agent.settimeout(2.0)
    t0 = (agent.recv(4096), time.monotonic())[1]
    # Where the vehicle wakes: its ODOMETRY's arrivals over 1 s, the least delayed one (a loaded host
    # only delays them), as an offset from the first within half a period.
    offsets = []
    while time.monotonic() < t0 + 1.0:
        agent.recv(4096)
        offsets.append(((time.monotonic() - t0 + P / 2) % P) - P / 2)
    grid0 = t0 + min(offsets)  # a wake-up: our sends, on its grid, arrive as the vehicle wakes
    phases: list[float] = []  # each ODOMETRY's arrival after our latest send [s]
    k = math.ceil((time.monotonic() - grid0) / P) + 1
    last_send, first_k = grid0 + (k - 1) * P, k
    met_run = met_most = 0
    end = time.monotonic() + 25.0  # (a loaded host breaks the vehicle's three checks in a row: retried)
    agent.setblocking(False)
    while time.monotonic() < end:
        if k in (first_k + 50, first_k + 100) and phases:
            # Our sends onto the vehicle's wake-ups: its ODOMETRY's median offset after them (within
            # half a period), twice in the first second, before the vehicle's three checks can move it.
            grid0 += statistics.median(((ph + P / 2) % P) - P / 2 for ph in phases)
            phases.clear()
        elif k % 100 == 0 and len(phases) > 200 and abs(statistics.median(phases[-100:]) - P / 2) < P / 5:
            break  # moved: ODOMETRY comes half a period after our sends
        elif k % 100 == 0 and k > first_k + 100 and phases:
            # Seconds in a row our sends met the vehicle's wake-ups (ODOMETRY within a quarter period).
            near = statistics.median(min(ph, P - ph) for ph in phases[-100:]) < P / 4
            met_run = met_run + 1 if near else 0
            met_most = max(met_most, met_run)
        t_send = grid0 + k * P
        while (now := time.monotonic()) < t_send:
            try:
                agent.recv(4096)
                phases.append((now - last_send) % P)
            except BlockingIOError:
                if t_send - now > 0.0015:  # sleep to within 1 ms of the send, then spin: on time
                    time.sleep(min(0.0005, t_send - now - 0.001))
        agent.sendto(setpoint(), dest)
        if k == first_k + 20:  # hover setpoints streaming: into OFFBOARD_FORMATION (the compiled loop)
            mode = m.MAVLink_command_long_message(3, 1, m.MAV_CMD_DO_SET_MODE, 0, 1, 2, 0, 0, 0, 0, 0)
            agent.sendto(mode.pack(mav), dest)
        last_send, k = t_send, k + 1
    _stop(v.proc)  # SIGTERM: a clean stop, the loop's summary in the log
    text = v.log_text()
    shifts = [int(line.rsplit(" ", 2)[-2]) for line in text.splitlines() if "moved off the setpoints" in line]
    assert shifts, text[-2000:]
    if shifts[0] == 0 and met_most < 3:  # a loaded host kept them apart: nothing for the vehicle to move
        pytest.skip(f"our sends met the vehicle's wake-ups for at most {met_most} s in a row")
    assert shifts[0] >= 1, text[-2000:]
    late = phases[-100:]  # the last second: the moved wake-ups
    assert len(phases) > 200 and abs(statistics.median(late) - P / 2) < P / 5, sorted(late)[::5]
