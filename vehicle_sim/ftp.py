"""MAVLink FTP, vehicle side: the simulated vehicle has no file system, and says so (pure).

Ground stations try MAVLink FTP before the older protocols: MAVProxy fetches parameters as
``@PARAM/param.pck`` over FTP first and falls back to PARAM_REQUEST_LIST only after ten unanswered
requests (several seconds at connection). So every request (FILE_TRANSFER_PROTOCOL addressed to this
vehicle) gets the answer of an autopilot without the file: a NAK naming why, per the MAVLink FTP spec
(https://mavlink.io/en/services/ftp.html):

* TerminateSession, ResetSessions: ACK (no session is open, so there is nothing to close);
* an operation on a path (list, open, create, remove, rename, CRC): NAK ``FileNotFound``;
* an operation on an open session (read, burst read, write, truncate): NAK ``InvalidSession``;
* anything else: NAK ``UnknownCommand``.

The capability bit MAV_PROTOCOL_CAPABILITY_FTP stays clear in AUTOPILOT_VERSION.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink2

PAYLOAD_LEN = 251
"""FILE_TRANSFER_PROTOCOL.payload [bytes]."""
#: seq_number, session, opcode, size, req_opcode, burst_complete, padding, offset; then the data.
_HEADER = struct.Struct("<HBBBBBBI")
HEADER_LEN = _HEADER.size

OP_TERMINATE_SESSION, OP_RESET_SESSIONS = 1, 2
OP_ACK, OP_NAK = 128, 129
ERR_INVALID_SESSION, ERR_UNKNOWN_COMMAND, ERR_FILE_NOT_FOUND = 4, 7, 10

_ON_PATH = frozenset({3, 4, 6, 8, 9, 10, 11, 13, 14})
"""ListDirectory, OpenFileRO, CreateFile, RemoveFile, CreateDirectory, RemoveDirectory, OpenFileWO,
Rename, CalcFileCRC32."""
_ON_SESSION = frozenset({5, 7, 12, 15})
"""ReadFile, WriteFile, TruncateFile, BurstReadFile."""


def reply_payload(request: bytes) -> bytes:
    """The 251-byte payload answering an FTP request payload (a short one read as zero-padded, as MAVLink 2
    restores a payload's truncated trailing zeros)."""
    seq, session, opcode, _size, _req, _burst, _pad, _offset = _HEADER.unpack_from(
        request.ljust(HEADER_LEN, b"\0")
    )
    if opcode in (OP_TERMINATE_SESSION, OP_RESET_SESSIONS):
        code, data = OP_ACK, b""
    elif opcode in _ON_PATH:
        code, data = OP_NAK, bytes([ERR_FILE_NOT_FOUND])
    elif opcode in _ON_SESSION:
        code, data = OP_NAK, bytes([ERR_INVALID_SESSION])
    else:
        code, data = OP_NAK, bytes([ERR_UNKNOWN_COMMAND])
    head = _HEADER.pack((seq + 1) & 0xFFFF, session, code, len(data), opcode, 0, 0, 0)
    return (head + data).ljust(PAYLOAD_LEN, b"\0")


def reply(msg: mavlink2.MAVLink_file_transfer_protocol_message) -> mavlink2.MAVLink_message:
    """The FILE_TRANSFER_PROTOCOL answering ``msg``, addressed back to its sender."""
    payload = reply_payload(bytes(msg.payload))
    return mavlink2.MAVLink_file_transfer_protocol_message(
        0, msg.get_srcSystem(), msg.get_srcComponent(), list(payload)
    )
