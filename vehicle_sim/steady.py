"""The vehicle's steady loop: many ordinary OFFBOARD wake-ups in one compiled call, system calls included.

On this kind of machine (a VM, every wake-up finds the caches cold) what a 100 Hz vehicle costs beyond
the sleep itself is the Python it runs per wake-up, even on the fast path (:meth:`VehicleRunner._fast_wake`,
about 20 calls). :func:`steady_wakes` runs the same wake-ups without the interpreter: it sleeps to the
next wake-up (``clock_nanosleep``, absolute), polls the links, receives the onboard datagram with its
kernel time stamp, hands it with the physics to :func:`vehicle_sim.kernels.offboard_wake` (the fast
path's kernel, the same semantics) and sends ODOMETRY to the stream targets, and the other streams on
simulated time that fall due (ATTITUDE, LOCAL_POSITION_NED, ... on both links: the rows of ``st_i`` /
``st_f``, framed by :func:`vehicle_sim.streamjit.stream_frame`, rescheduled as
:meth:`vehicle_sim.telemetry.StreamSchedule.due` does), and answers a known peer's TIMESYNC (alone,
or before its setpoint in one wake-up) as :meth:`vehicle_sim.autopilot.VehicleCore.handle` does, until a
wake-up needs anything else. Then it returns, and the runner does that wake-up the usual way:

* :data:`R_WAKE`: woke at ``fv[F_NOW]`` and did nothing but answer a TIMESYNC it read first, if any
  (another link has data, a stream that is not a row or the heartbeat is due, the setpoint may have
  timed out, the clock must slip, the once-a-second accounting, the stream targets may have gone stale,
  a socket error);
* :data:`R_STASH`: as ``R_WAKE``, but the datagram it read (``rx[:iv[I_STASH_LEN]]``, sender in the
  ``name`` buffer, receive time ``iv[I_STASH_RX_NS]``) is not an ordinary setpoint from a known peer,
  or another one waits: the general path handles it;
* :data:`R_GENERAL`: the setpoint was applied and the physics ran, but the kernel says something else
  happened (the setpoint timeout, a crash): :meth:`VehicleCore.tick` finishes the wake-up;
* :data:`R_DONE`: ``iv[I_MAX_WAKES]`` wake-ups done, or a setpoint came from a new sender (the router
  records senders); :data:`R_SIGNAL`: the sleep was interrupted (a signal for the Python handler).

Everything the Python objects keep (simulation steps, last setpoint, counters, peers' times, the
ODOMETRY schedule, the sequence number) travels in the two arrays ``iv`` and ``fv`` and is written back by
:meth:`VehicleRunner._steady_run`. ``tests/test_vehicle_steady.py`` drives a real vehicle socket both ways
and checks that state and frames are identical.
"""

from __future__ import annotations

import math

import numpy as np

from heliform_core.jit import njit
from heliform_core.mavfast import HEADER_LEN
from heliform_core.mavjit import checked_frame, finish_frame

from . import kernels as K
from .streamjit import stream_frame
from .sysjit import (
    CLOCK_MONOTONIC,
    MSG_DONTWAIT,
    POLLIN,
    SOCKADDR_IN_BYTES,
    TIMER_ABSTIME,
    c_clock_gettime,
    c_clock_nanosleep,
    c_poll,
    c_recvmsg,
    c_sendto,
)

R_SIGNAL, R_WAKE, R_STASH, R_GENERAL, R_DONE = 1, 2, 3, 4, 5

# iv (int64): in, in/out and out slots
I_FD, I_NFDS, I_NPEERS, I_NTARGETS, I_SYSID, I_COMPID, I_MAX_WAKES, I_RT2MONO = range(8)
I_SEQ, I_STEPS = 8, 9
I_REASON, I_WAKES, I_ACCEPTED, I_SENDER, I_STATUS, I_DATAGRAMS, I_RX_NS, I_SENT, I_SEND_ERRORS = range(10, 19)
I_STASH_LEN, I_STASH_RX_NS, I_ODOM_MOVED = 19, 20, 21
# (I_STREAMS_SENT: frames sent besides ODOMETRY, the TIMESYNC answers too)
I_NSTREAMS, I_GCS_FD, I_GCS_NTARGETS, I_GCS_SEQ, I_STREAMS_SENT, I_GCS_SEND_ERRORS = range(22, 28)
I_TIMESYNC_SENDER, I_TIMESYNC_PEER, I_TIMESYNCS = 28, 29, 30
I_TIMESYNC_RX_NS = 31  # (the kernel receive time of the last TIMESYNC answered: for the tests' reference)
IV_SIZE = 32
# fv (float64)
F_PERIOD, F_SIM0, F_WALL0, F_SPEED, F_PHYSICS_HZ, F_H, F_SP_TIMEOUT, F_ODOM_IV = range(8)
F_FAST_UNTIL_SIM, F_FAST_UNTIL_WALL, F_TARGETS_UNTIL, F_LOAD_UNTIL, F_MAX_LAG = range(8, 13)
F_NEXT_WAKE, F_LAST_SP, F_ODOM_NEXT = 13, 14, 15
F_NOW, F_TARGET, F_T_WORK = 16, 17, 18
F_LAT0, F_LON0, F_ALT0 = 19, 20, 21
FV_SIZE = 22
# st_i (int64, one row per stream): link, streamjit kind, whether it goes before ODOMETRY on its link;
# st_f (float64): interval [s], next instant due [s] (both simulated)
ST_LINK, ST_KIND, ST_BEFORE_ODOMETRY = 0, 1, 2
ST_INTERVAL, ST_NEXT = 0, 1
LINK_GCS, LINK_ONBOARD = 0, 1
#: As vehicle_sim.telemetry.GRID_EPS_S (grid_after's).
_GRID_EPS_S = 1e-9
#: TIMESYNC (common.xml, as the installed pymavlink has it: tc1, ts1, no target fields).
TIMESYNC_ID, TIMESYNC_CRC_EXTRA, TIMESYNC_PAYLOAD_LEN = 111, 34, 16


@njit
def _timesync(
    rx: np.ndarray, nrx: int, sysid: int, compid: int, crc_table: np.ndarray
) -> tuple[int, np.int64, int]:
    """``rx[:nrx]`` as an unsigned MAVLink 2 TIMESYNC from another component: (1 if it asks for our time
    (tc1 0) else 0, its ts1, its sender ``src_system * 256 + src_component``); (-1, 0, -1) if it is not
    one (the Python path takes it: ``VehicleCore.handle``'s TIMESYNC answer)."""
    plen = checked_frame(rx, nrx, TIMESYNC_ID, TIMESYNC_CRC_EXTRA, crc_table)
    if plen < 0 or plen > TIMESYNC_PAYLOAD_LEN or (rx[5] == sysid and rx[6] == compid):
        return -1, np.int64(0), -1
    tc1 = np.int64(0)
    ts1 = np.int64(0)
    for i in range(7, -1, -1):  # little-endian int64s; bytes past the cut payload are zero
        tc1 = (tc1 << 8) | np.int64(rx[HEADER_LEN + i] if i < plen else 0)
        ts1 = (ts1 << 8) | np.int64(rx[HEADER_LEN + 8 + i] if 8 + i < plen else 0)
    return (1 if tc1 == 0 else 0), ts1, int(rx[5]) * 256 + int(rx[6])


@njit
def _timesync_reply(
    tc1: np.int64, ts1: np.int64, sbuf: np.ndarray, seq: int, sysid: int, compid: int, crc_table: np.ndarray
) -> int:
    """TIMESYNC(tc1, ts1) framed into ``sbuf``; returns its length."""
    for i in range(8):
        sbuf[HEADER_LEN + i] = (tc1 >> (8 * i)) & 0xFF
        sbuf[HEADER_LEN + 8 + i] = (ts1 >> (8 * i)) & 0xFF
    return finish_frame(
        sbuf, TIMESYNC_PAYLOAD_LEN, TIMESYNC_ID, TIMESYNC_CRC_EXTRA, seq, sysid, compid, 0, crc_table
    )


_SOL_SOCKET, _SO_TIMESTAMPNS = 1, 35
_CMSG_HEADER_BYTES = 16  # cmsg_len (size_t), cmsg_level, cmsg_type (int)


@njit
def _monotonic(ts: np.ndarray) -> float:
    c_clock_gettime(CLOCK_MONOTONIC, ts.ctypes.data)
    return float(ts[0]) + float(ts[1]) * 1e-9


@njit
def _le(buf: np.ndarray, off: int, nbytes: int) -> np.int64:
    """Little-endian unsigned integer of ``nbytes`` bytes of ``buf`` at ``off`` (C struct fields)."""
    v = np.int64(0)
    for i in range(nbytes - 1, -1, -1):
        v = (v << 8) | np.int64(buf[off + i])
    return v


@njit
def _send_all(fd: int, buf: np.ndarray, n: int, targets: np.ndarray, ntargets: int) -> int:
    """``buf[:n]`` to each of the first ``ntargets`` ``struct sockaddr_in`` of ``targets``; returns the
    sends that failed."""
    errors = 0
    for k in range(ntargets):
        to = targets.ctypes.data + k * SOCKADDR_IN_BYTES
        if c_sendto(fd, buf.ctypes.data, n, 0, to, SOCKADDR_IN_BYTES) < 0:
            errors += 1
    return errors


@njit
def _send_streams(
    link: int,
    before_odometry: int,
    t_end: float,
    iv: np.ndarray,
    fv: np.ndarray,
    st_i: np.ndarray,
    st_f: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    sbuf: np.ndarray,
    fd: int,
    targets: np.ndarray,
    ntargets: int,
    seq_slot: int,
    errors_slot: int,
    crc_table: np.ndarray,
) -> None:
    """Frame and send the rows of ``link`` due at ``t_end`` (those that go before ODOMETRY on the onboard
    link if ``before_odometry`` is 1, after it if 0, all of the link's if -1), each with the link's next
    sequence number, and reschedule them on their grids. No targets: no frame and no sequence number,
    but rescheduled all the same (as the runner's ``_send`` and ``StreamSchedule.due``). The GCS link's
    go out in one datagram (as the runner's ``_send`` batches them), the onboard link's one by one."""
    sysid, compid = int(iv[I_SYSID]), int(iv[I_COMPID])
    batch = link == LINK_GCS
    off = 0
    for r in range(int(iv[I_NSTREAMS])):
        if st_i[r, ST_LINK] != link or st_f[r, ST_NEXT] > t_end:
            continue
        if before_odometry >= 0 and st_i[r, ST_BEFORE_ODOMETRY] != before_odometry:
            continue
        step = st_f[r, ST_INTERVAL]
        st_f[r, ST_NEXT] = (math.floor(t_end / step + 1e-6) + 1) * step - _GRID_EPS_S  # grid_after
        if ntargets <= 0:
            continue
        n = stream_frame(
            int(st_i[r, ST_KIND]), x, u, t_end, fv[F_LAT0], fv[F_LON0], fv[F_ALT0], sbuf[off:],
            int(iv[seq_slot]), sysid, compid, crc_table,
        )  # fmt: skip
        iv[seq_slot] = (iv[seq_slot] + 1) & 0xFF
        iv[I_STREAMS_SENT] += 1
        if batch:
            off += n
        else:
            iv[errors_slot] += _send_all(fd, sbuf, n, targets, ntargets)
    if off > 0:
        iv[errors_slot] += _send_all(fd, sbuf, off, targets, ntargets)


@njit
def steady_wakes(
    iv: np.ndarray,
    fv: np.ndarray,
    pfd: np.ndarray,
    msghdr: np.ndarray,
    ctl: np.ndarray,
    name: np.ndarray,
    peers: np.ndarray,
    seen: np.ndarray,
    targets: np.ndarray,
    ts: np.ndarray,
    rx: np.ndarray,
    x: np.ndarray,
    u: np.ndarray,
    u_ext: np.ndarray,
    ctx: np.ndarray,
    sp_u: np.ndarray,
    full_scale: np.ndarray,
    template: np.ndarray,
    out: np.ndarray,
    crc_table: np.ndarray,
    st_i: np.ndarray,
    st_f: np.ndarray,
    gcs_targets: np.ndarray,
    sbuf: np.ndarray,
) -> int:
    """Ordinary wake-ups until one needs the Python path; returns the reason (also ``iv[I_REASON]``).

    ``pfd`` (int32, 2 per link: fd, events | revents << 16) polls every link, the onboard one (``iv[I_FD]``)
    first; ``msghdr`` (uint64, 7) points at ``rx`` (one iovec), ``name`` (16 bytes) and ``ctl`` (64 bytes);
    ``peers`` (uint8, (n, 16)): the onboard link's known peers as ``struct sockaddr_in`` (``iv[I_NPEERS]``
    < 0: any sender), ``seen`` their last-heard wall times [s]; ``targets`` (uint8, (n, 16)): where
    ODOMETRY goes; ``st_i``/``st_f`` the streams it sends besides (``iv[I_NSTREAMS]`` rows, each link's in
    the order several due at once go out), ``gcs_targets`` where the GCS link's go (``iv[I_GCS_NTARGETS]``,
    on socket ``iv[I_GCS_FD]``), ``sbuf`` (:data:`vehicle_sim.streamjit.FRAME_BYTES` per kind) where they
    and TIMESYNC answers are framed. The rest is :func:`vehicle_sim.kernels.offboard_wake`'s.
    """
    fd = int(iv[I_FD])
    nfds = int(iv[I_NFDS])
    npeers = int(iv[I_NPEERS])
    ntargets = int(iv[I_NTARGETS])
    sysid, compid = int(iv[I_SYSID]), int(iv[I_COMPID])
    rt2mono = iv[I_RT2MONO]
    period, sim0, wall0, speed = fv[F_PERIOD], fv[F_SIM0], fv[F_WALL0], fv[F_SPEED]
    physics_hz, h, sp_timeout, odom_iv = fv[F_PHYSICS_HZ], fv[F_H], fv[F_SP_TIMEOUT], fv[F_ODOM_IV]
    until_sim, until_wall = fv[F_FAST_UNTIL_SIM], fv[F_FAST_UNTIL_WALL]
    targets_until, load_until, max_lag = fv[F_TARGETS_UNTIL], fv[F_LOAD_UNTIL], fv[F_MAX_LAG]
    name_len = msghdr[1]
    ctl_len = msghdr[5]
    first_sender = -1
    reason = R_DONE
    wakes = 0
    while wakes < iv[I_MAX_WAKES]:
        next_wake = fv[F_NEXT_WAKE]
        if next_wake > _monotonic(ts):
            sec = math.floor(next_wake)
            ts[0] = np.int64(sec)
            ts[1] = min(np.int64((next_wake - sec) * 1e9), np.int64(999_999_999))
            if c_clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ts.ctypes.data, 0) != 0:
                reason = R_SIGNAL
                break
        now = _monotonic(ts)
        target = sim0 + (now - wall0) * speed
        fv[F_NOW] = now
        fv[F_TARGET] = target
        steps = iv[I_STEPS]
        t_s = steps * h
        n = np.int64(math.floor(target * physics_hz + 1e-9)) - steps
        if n < 0:
            n = 0
        t_end = (steps + n) * h
        last_sp = fv[F_LAST_SP]
        if (
            target - t_s > max_lag
            or now >= load_until
            or now > targets_until
            or t_end >= until_sim
            or now >= until_wall
            or t_end - last_sp > sp_timeout
        ):
            reason = R_WAKE
            break
        for k in range(nfds):
            pfd[2 * k + 1] = POLLIN
        ready = c_poll(pfd.ctypes.data, nfds, 0)
        if ready < 0:
            reason = R_WAKE
            break
        nrx = 0
        rx_ns = np.int64(0)
        t_arrival = t_s
        peer = -1
        ts_sender = -1
        stop = False
        # Datagrams in arrival order. A TIMESYNC from a known peer (the agent's, 4 Hz, sent just before its
        # setpoint) is answered here as VehicleCore.handle answers it and the next one read; anything else
        # is the wake-up's setpoint, alone.
        while ready > 0:
            if ready != 1 or (pfd[1] >> 16) == 0:  # only the onboard link (the first) may have data
                reason = R_WAKE
                stop = True
                break
            msghdr[1] = name_len
            msghdr[5] = ctl_len
            got = c_recvmsg(fd, msghdr.ctypes.data, MSG_DONTWAIT)
            if got < 0:
                reason = R_WAKE
                stop = True
                break
            nrx = got
            rx_ns = np.int64(0)
            t_arrival = t_s
            if (
                msghdr[5] >= _CMSG_HEADER_BYTES + 16
                and _le(ctl, 0, 8) >= _CMSG_HEADER_BYTES + 16
                and _le(ctl, 8, 4) == _SOL_SOCKET
                and _le(ctl, 12, 4) == _SO_TIMESTAMPNS
            ):  # the receive time, as UdpLink.recv_one reads it
                rx_ns = _le(ctl, 16, 8) * 1_000_000_000 + _le(ctl, 24, 8)
                wall = (rx_ns - rt2mono) * 1e-9
                if wall > now:
                    wall = now
                sim_arrival = sim0 + (wall - wall0) * speed
                if sim_arrival > t_arrival:
                    t_arrival = sim_arrival
            peer = -1
            if npeers >= 0:
                for k in range(npeers):
                    same = True
                    for b in range(8):  # family, port, address
                        if peers[k, b] != name[b]:
                            same = False
                            break
                    if same:
                        peer = k
                        break
            ask, ts1, asker = -1, np.int64(0), -1
            if peer >= 0:
                ask, ts1, asker = _timesync(rx, nrx, sysid, compid, crc_table)
            more = c_poll(pfd.ctypes.data, nfds, 0)
            if (
                (npeers >= 0 and peer < 0)
                or (asker < 0 and more != 0)
                or (asker >= 0 and first_sender >= 0 and asker != first_sender)
            ):  # (another sender: the router records each one, R_DONE's rule)
                iv[I_STASH_LEN] = nrx
                iv[I_STASH_RX_NS] = rx_ns
                reason = R_STASH
                stop = True
                break
            if asker < 0:
                break  # the setpoint (or nothing the loop knows: offboard_wake refuses it)
            if ask == 1:  # tc1: midway between its arrival and our reply (VehicleCore's TIMESYNC answer)
                tc1 = np.int64((t_arrival + target) * 0.5 * 1e9)
                m = _timesync_reply(tc1, ts1, sbuf, int(iv[I_SEQ]), sysid, compid, crc_table)
                if c_sendto(fd, sbuf.ctypes.data, m, 0, name.ctypes.data, SOCKADDR_IN_BYTES) < 0:
                    iv[I_SEND_ERRORS] += 1
                iv[I_SEQ] = (iv[I_SEQ] + 1) & 0xFF
                iv[I_STREAMS_SENT] += 1
            ts_sender = asker
            iv[I_TIMESYNC_SENDER] = asker
            iv[I_TIMESYNC_PEER] = peer
            iv[I_TIMESYNC_RX_NS] = rx_ns
            iv[I_TIMESYNCS] += 1
            iv[I_DATAGRAMS] += 1  # (what UdpLink.accept records of any datagram)
            iv[I_RX_NS] = rx_ns
            seen[peer] = now
            nrx = 0
            t_arrival = t_s
            ready = more
        if stop:
            break
        # The onboard rows due before ODOMETRY take their sequence numbers first (sent once the wake-up
        # is known to be ordinary, below).
        odom_seq = iv[I_SEQ]
        if ntargets > 0:
            for r in range(int(iv[I_NSTREAMS])):
                if (
                    st_i[r, ST_LINK] == LINK_ONBOARD
                    and st_i[r, ST_BEFORE_ODOMETRY] == 1
                    and st_f[r, ST_NEXT] <= t_end
                ):
                    odom_seq = (odom_seq + 1) & 0xFF
        code, status, sender = K.offboard_wake(
            rx, nrx, x, u, u_ext, ctx, sp_u, full_scale, n, h, steps, physics_hz, t_arrival, last_sp,
            sp_timeout, fv[F_ODOM_NEXT], template, out, odom_seq, sysid, compid, crc_table,
        )  # fmt: skip
        if code == K.WAKE_REFUSED:
            iv[I_STASH_LEN] = nrx
            iv[I_STASH_RX_NS] = rx_ns
            reason = R_STASH
            break
        # What VehicleCore.fast_tick and VehicleRunner._fast_wake record.
        if n:
            iv[I_STEPS] = steps + n
        if sender >= 0:
            fv[F_LAST_SP] = t_arrival
            iv[I_ACCEPTED] += 1
            iv[I_SENDER] = sender
        if status >= 0:
            iv[I_STATUS] = status
        if nrx:
            iv[I_DATAGRAMS] += 1
            iv[I_RX_NS] = rx_ns
            if peer >= 0:
                seen[peer] = now
        if code == K.WAKE_GENERAL:
            reason = R_GENERAL
            break
        if iv[I_NSTREAMS] > 0:
            _send_streams(
                LINK_GCS, -1, t_end, iv, fv, st_i, st_f, x, u, sbuf, int(iv[I_GCS_FD]), gcs_targets,
                int(iv[I_GCS_NTARGETS]), I_GCS_SEQ, I_GCS_SEND_ERRORS, crc_table,
            )  # fmt: skip
            _send_streams(
                LINK_ONBOARD, 1, t_end, iv, fv, st_i, st_f, x, u, sbuf, fd, targets, ntargets, I_SEQ,
                I_SEND_ERRORS, crc_table,
            )  # fmt: skip
        if code > 0:
            nxt = fv[F_ODOM_NEXT]
            fv[F_ODOM_NEXT] = t_end + odom_iv if t_end - nxt > odom_iv else nxt + odom_iv
            iv[I_ODOM_MOVED] = 1
            if ntargets > 0:
                iv[I_SEQ] = (iv[I_SEQ] + 1) & 0xFF
                iv[I_SEND_ERRORS] += _send_all(fd, out, code, targets, ntargets)
                iv[I_SENT] += 1
        if iv[I_NSTREAMS] > 0:
            _send_streams(
                LINK_ONBOARD, 0, t_end, iv, fv, st_i, st_f, x, u, sbuf, fd, targets, ntargets, I_SEQ,
                I_SEND_ERRORS, crc_table,
            )  # fmt: skip
        wakes += 1
        iv[I_WAKES] = wakes
        nw = next_wake + period
        fv[F_NEXT_WAKE] = nw if nw >= now else now + period
        fv[F_T_WORK] += _monotonic(ts) - now
        heard = sender if sender >= 0 else ts_sender
        if heard >= 0:
            if first_sender < 0:
                first_sender = heard
            elif heard != first_sender:
                break  # R_DONE: the router records each sender
    iv[I_REASON] = reason
    return reason
