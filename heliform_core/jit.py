"""Optional ahead-of-use compilation of the numerical kernels with numba.

The kernels are written in a plain, numba-compatible subset of Python/numpy. With numba installed
(the default) they compile on first use and are cached on disk; set ``HELIFORM_NO_JIT=1`` to run them as
ordinary Python (slow, but identical results; useful for debugging and on targets without LLVM).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

F = TypeVar("F", bound=Callable[..., Any])

JIT_ENABLED = os.environ.get("HELIFORM_NO_JIT", "") in ("", "0")

if JIT_ENABLED:
    try:
        from numba import njit as _njit
    except ImportError:  # pragma: no cover - numba is a declared dependency
        JIT_ENABLED = False


def njit(func: F) -> F:
    """Compile ``func`` with numba (nopython, cached) when available, else return it unchanged."""
    if JIT_ENABLED:
        return cast(F, _njit(cache=True, nogil=True)(func))
    return func


def njit_ieee(func: F) -> F:
    """Like :func:`njit`, but float division by zero gives inf/nan (IEEE) instead of raising.

    For kernels that must never raise (the batch simulator): a diverged sample turns non-finite and is
    caught by a status check instead of aborting the whole batch with ZeroDivisionError.
    """
    if JIT_ENABLED:
        return cast(F, _njit(cache=True, nogil=True, error_model="numpy")(func))
    return func


def njit_parallel(func: F) -> F:
    """Like :func:`njit_ieee` with ``parallel=True`` (``prange`` loops run on numba's thread pool)."""
    if JIT_ENABLED:
        return cast(F, _njit(cache=True, nogil=True, parallel=True, error_model="numpy")(func))
    return func


if JIT_ENABLED:
    from numba import prange
else:  # pragma: no cover - plain-Python fallback
    prange = range  # type: ignore[misc]
