"""MAVLink 2 framing inside numba kernels (pure): the same bytes as :mod:`~heliform_core.mavfast`'s.

A kernel that computes a message's payload from numerical state (e.g. the vehicle's ODOMETRY from its
12-state) can frame it in the same call with :func:`finish_frame`: one compiled call per frame instead
of a dozen Python-level struct, CRC and bytes operations. On a VM where every 10 ms wake-up starts with
cold caches, that is what the Python framing costs (tens of µs per frame); the compiled code is small.

Buffers are ``uint8`` numpy arrays laid out as a whole frame: the 10-byte header, the payload at
``[HEADER_LEN, HEADER_LEN + payload_len)`` (full length, wire order), then room for the 2-byte CRC.
Signing is left to the caller (:func:`heliform_core.mavfast.sign` appends the signature to the frame
returned here with ``incompat_flags = IFLAG_SIGNED``). :func:`checked_frame` is the receiving side's
check of one such unsigned frame.
"""

from __future__ import annotations

import numpy as np

from .jit import njit
from .mavfast import CRC_LEN, HEADER_LEN, MAGIC_V2, crc_table

#: CRC-16/MCRF4XX lookup table (MAVLink's "x25" checksum).
CRC_TABLE = np.array(crc_table(), dtype=np.uint16)


@njit
def crc_x25(buf: np.ndarray, start: int, stop: int, crc: int, table: np.ndarray) -> int:
    """CRC-16/MCRF4XX of ``buf[start:stop]`` continuing from ``crc`` (``table`` = :data:`CRC_TABLE`)."""
    for i in range(start, stop):
        crc = (crc >> 8) ^ int(table[(crc ^ int(buf[i])) & 0xFF])
    return crc


@njit
def finish_frame(
    out: np.ndarray,
    payload_len: int,
    msg_id: int,
    crc_extra: int,
    seq: int,
    sysid: int,
    compid: int,
    incompat_flags: int,
    table: np.ndarray,
) -> int:
    """Write the header and CRC around the payload in ``out``; returns the frame's length in bytes.

    As pymavlink packs MAVLink 2: trailing zero bytes of the payload are cut (at least one is kept),
    the CRC covers header (without the magic byte), the cut payload and the message's CRC extra.
    ``out`` needs room for ``HEADER_LEN + payload_len + CRC_LEN`` bytes; the CRC may overwrite what
    followed a cut payload.
    """
    n = payload_len
    while n > 1 and out[HEADER_LEN + n - 1] == 0:
        n -= 1
    out[0] = MAGIC_V2
    out[1] = n
    out[2] = incompat_flags
    out[3] = 0
    out[4] = seq & 0xFF
    out[5] = sysid & 0xFF
    out[6] = compid & 0xFF
    out[7] = msg_id & 0xFF
    out[8] = (msg_id >> 8) & 0xFF
    out[9] = (msg_id >> 16) & 0xFF
    end = HEADER_LEN + n
    crc = crc_x25(out, 1, end, 0xFFFF, table)
    crc = (crc >> 8) ^ int(table[(crc ^ crc_extra) & 0xFF])
    out[end] = crc & 0xFF
    out[end + 1] = crc >> 8
    return end + CRC_LEN


@njit
def checked_frame(rx: np.ndarray, nrx: int, msg_id: int, crc_extra: int, table: np.ndarray) -> int:
    """The payload length of ``rx[:nrx]`` if it is exactly one unsigned MAVLink 2 frame of message
    ``msg_id`` with a good CRC (``crc_extra`` the message's), else -1: the checks pymavlink's parser
    makes of a frame, with nothing decoded. (A signed frame, a MAVLink 1 frame or two frames in one
    datagram are -1: a caller leaves those to the general path.)"""
    if nrx < HEADER_LEN + CRC_LEN or rx[0] != MAGIC_V2 or rx[2] != 0:
        return -1
    if rx[7] != (msg_id & 0xFF) or rx[8] != ((msg_id >> 8) & 0xFF) or rx[9] != ((msg_id >> 16) & 0xFF):
        return -1
    plen = int(rx[1])
    if nrx != plen + HEADER_LEN + CRC_LEN:
        return -1
    crc = crc_x25(rx, 1, nrx - CRC_LEN, 0xFFFF, table)
    crc = (crc >> 8) ^ int(table[(crc ^ crc_extra) & 0xFF])
    if crc != int(rx[nrx - 2]) | (int(rx[nrx - 1]) << 8):
        return -1
    return plen
