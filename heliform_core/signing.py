"""MAVLink 2 message signing for heliform links: key files and the set-up of a pymavlink parser/packer.

Key file: the 32-byte secret, as 64 hex digits (whitespace and a trailing newline ignored) — e.g.
``python -c "import secrets; print(secrets.token_hex(32))" > fleet.key``. Every link end that shares
the file signs what it sends and checks what it receives: frames with a bad signature, replayed frames
(timestamps not increasing per stream) and unsigned frames are refused and counted, except the
unsigned messages in :data:`ALLOWED_UNSIGNED` (a HEARTBEAT says who is there, never what to do).
A receiver *without* a key accepts signed frames unchecked, so MAVSDK, which cannot sign, still
reads a signed vehicle's telemetry (but cannot command it).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

ALLOWED_UNSIGNED = frozenset({"HEARTBEAT", "RADIO_STATUS"})
#: MAVLink signing timestamps count 10 µs units since 2015-01-01 00:00 UTC.
_EPOCH_2015 = 1420070400


class SigningKeyError(ValueError):
    """A key file that is not a 32-byte MAVLink signing key."""


def load_key(path: str | Path) -> bytes:
    p = Path(path)
    try:
        text = p.read_text().strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(f"signing key file {p}: {exc}") from None
    try:
        key = bytes.fromhex("".join(text.split()))
    except ValueError:
        raise SigningKeyError(f"signing key file {p}: not hexadecimal") from None
    if len(key) != 32:
        raise SigningKeyError(f"signing key file {p}: {len(key)} bytes, a MAVLink key has 32 (64 hex digits)")
    return key


def _allowed_ids(names: frozenset[str]) -> frozenset[int]:
    return frozenset(getattr(mavlink2, f"MAVLINK_MSG_ID_{n}") for n in names)


def apply(
    mav: mavlink2.MAVLink,
    key: bytes,
    link_id: int = 0,
    allow_unsigned: frozenset[str] = ALLOWED_UNSIGNED,
    now_unix_s: float | None = None,
) -> None:
    """Make ``mav`` sign what it packs and refuse unsigned/badly signed frames it parses."""
    allowed = _allowed_ids(allow_unsigned)

    def allow(_mav: Any, msg_id: int) -> bool:
        return msg_id in allowed

    mav.signing.secret_key = key
    mav.signing.link_id = link_id & 0xFF
    mav.signing.sign_outgoing = True
    mav.signing.allow_unsigned_callback = allow
    t = time.time() if now_unix_s is None else now_unix_s
    mav.signing.timestamp = max(mav.signing.timestamp, int((t - _EPOCH_2015) * 1e5))


def rejected(mav: mavlink2.MAVLink) -> int:
    """Frames this parser refused for their signature (bad, replayed or unsigned)."""
    return int(mav.signing.badsig_count + mav.signing.reject_count)
