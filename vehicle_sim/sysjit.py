"""C library calls from compiled code: the system calls of the vehicle's steady loop (Linux, x86-64/arm64).

:mod:`vehicle_sim.steady` runs whole wake-ups (sleep, poll, receive, physics, send) in one compiled
call; these intrinsics let numba call ``clock_nanosleep``, ``clock_gettime``, ``poll``, ``recvmsg`` and
``sendto`` directly. Each is declared by its symbol name and resolved when the compiled code is loaded,
so numba's on-disk cache keeps working (a ctypes function pointer would be a process-specific address,
which numba refuses to cache). Pointer arguments are passed as integer addresses (``arr.ctypes.data``):
on the 64-bit Linux ABIs a pointer and a 64-bit integer travel in the same register.

Each call returns what the C function returns (``-1`` on error for the socket calls, an error number
for ``clock_nanosleep``); ``errno`` is not read: the loop hands any failure to the Python path, which
calls again and reports.
"""

from __future__ import annotations

import socket
import struct

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
MSG_DONTWAIT = 0x40
POLLIN = 0x001
SOCKADDR_IN_BYTES = 16
#: struct msghdr on 64-bit Linux, as 7 uint64 words: name, namelen, iov, iovlen, control, controllen, flags.
MSGHDR_WORDS = 7


def _extern(name: str, ret: types.Type, nargs: int, int32_args: tuple[int, ...] = ()):
    """An intrinsic calling C function ``name`` with ``nargs`` arguments, 64-bit integers except the
    positions in ``int32_args`` (C ``int``); numba casts what the caller passes."""
    arg_types = tuple(types.int32 if i in int32_args else types.int64 for i in range(nargs))

    def typer(typingctx, args):
        def codegen(context, builder, signature, llargs):
            fnty = ir.FunctionType(
                context.get_value_type(ret), [context.get_value_type(t) for t in arg_types]
            )
            fn = cgutils.get_or_insert_function(builder.module, fnty, name)
            return builder.call(fn, llargs)

        return ret(*arg_types), codegen

    # intrinsic needs a fixed arity (no *args): one wrapper per arity.
    if nargs == 2:

        def call(typingctx, a, b):
            return typer(typingctx, (a, b))
    elif nargs == 3:

        def call(typingctx, a, b, c):
            return typer(typingctx, (a, b, c))
    elif nargs == 4:

        def call(typingctx, a, b, c, d):
            return typer(typingctx, (a, b, c, d))
    elif nargs == 6:

        def call(typingctx, a, b, c, d, e, f):
            return typer(typingctx, (a, b, c, d, e, f))
    else:
        raise ValueError(nargs)
    call.__name__ = f"c_{name}"
    return intrinsic(call)


c_clock_nanosleep = _extern("clock_nanosleep", types.int32, 4, (0, 1))
"""``clock_nanosleep(clockid, flags, timespec *request, timespec *remain)`` -> 0 or an error number."""
c_clock_gettime = _extern("clock_gettime", types.int32, 2, (0,))
"""``clock_gettime(clockid, timespec *tp)`` -> 0 or -1."""
c_poll = _extern("poll", types.int32, 3, (2,))
"""``poll(pollfd *fds, nfds, int timeout_ms)`` -> ready count or -1."""
c_recvmsg = _extern("recvmsg", types.int64, 3, (0, 2))
"""``recvmsg(int fd, msghdr *msg, int flags)`` -> bytes received or -1."""
c_sendto = _extern("sendto", types.int64, 6, (0, 3, 5))
"""``sendto(int fd, buf, len, int flags, sockaddr *to, socklen_t tolen)`` -> bytes sent or -1."""


def sockaddr_in(addr: tuple[str, int]) -> bytes:
    """The 16-byte ``struct sockaddr_in`` of an IPv4 (host, port), as the kernel writes it."""
    return (
        struct.pack("<H", socket.AF_INET) + struct.pack(">H", addr[1]) + socket.inet_aton(addr[0]) + bytes(8)
    )


def address_of(raw: bytes) -> tuple[str, int]:
    """(host, port) of a ``struct sockaddr_in`` (the inverse of :func:`sockaddr_in`)."""
    return socket.inet_ntoa(raw[4:8]), struct.unpack(">H", raw[2:4])[0]
