"""MAVLink over datagrams: one datagram's frames, parsed robustly (pure; shared by every link end).

A datagram boundary is a frame boundary: a truncated frame never swallows the next datagram, and a
datagram that holds no whole valid frame counts as a bad frame. Never raises.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink2


def reset_parser(mav: mavlink2.MAVLink) -> None:
    # pymavlink keeps partial frames between calls; a datagram boundary is a frame boundary.
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


def parse_datagram(mav: mavlink2.MAVLink, data: bytes) -> tuple[list[mavlink2.MAVLink_message], int]:
    """All messages in one datagram and the number of bad frames in it (never raises)."""
    n = len(data)
    if n >= 12 and data[0] == 0xFD:
        # Fast path for the usual case, one MAVLink 2 frame per datagram: decode it directly.
        frame_len = 12 + data[1] + (13 if data[2] & mavlink2.MAVLINK_IFLAG_SIGNED else 0)
        if frame_len == n:
            try:
                return [mav.decode(bytearray(data))], 0
            except Exception:
                return [], 1
    reset_parser(mav)
    msgs: list[mavlink2.MAVLink_message] = []
    bad = 0
    feed: bytes = data
    for _ in range(len(data) + 2):
        before = (mav.buf_index, len(mav.buf))
        try:
            m = mav.parse_char(feed)
        except Exception:  # pymavlink raises on some malformed input even in robust mode
            bad += 1
            if not feed and (mav.buf_index, len(mav.buf)) == before:
                break
            feed = b""
            continue
        feed = b""
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            bad += 1
        else:
            msgs.append(m)
    if mav.buf_len() > 0:  # a truncated frame at the end of the datagram
        bad += 1
    reset_parser(mav)
    if not msgs and not bad and n:
        bad = 1  # no whole frame in it at all
    return msgs, bad
