"""Run a ground-station coroutine so that SIGTERM stops it as Ctrl-C does.

``asyncio.run`` cancels the main task on SIGINT, so the fleet's clean-up (``finally``: stop every vehicle,
agent and relay it started) runs; SIGTERM — what ``kill``, ``timeout``, a CI runner's cancel, a service
manager and ``Popen.terminate`` send — would end the interpreter at once and orphan every one of them
(found by a test fixture whose ``terminate()`` left a fleet's four processes running). :func:`run` makes
SIGTERM cancel the main task too; the caller sees :class:`Terminated`. (In the main thread only, where
signals are delivered; elsewhere the coroutine runs as under ``asyncio.run``.)
"""

from __future__ import annotations

import asyncio
import signal
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")

#: Exit status of a command stopped by SIGTERM (128 + the signal's number, as a shell reports it).
TERMINATED_EXIT = 128 + signal.SIGTERM

#: The message of the cancellation SIGTERM makes (asyncio's Ctrl-C cancels with none).
CANCELLED_BY_SIGTERM = "SIGTERM"


class Terminated(Exception):
    """The coroutine was stopped by SIGTERM (after its clean-up ran)."""


def run(coro: Coroutine[Any, Any, T]) -> T:
    """``asyncio.run(coro)``, with SIGTERM cancelling it as SIGINT does; raises :class:`Terminated` then."""
    terminated = False

    async def main() -> T:
        task = asyncio.current_task()
        assert task is not None
        loop = asyncio.get_running_loop()

        def on_sigterm() -> None:
            nonlocal terminated
            terminated = True
            task.cancel(CANCELLED_BY_SIGTERM)  # so that the clean-up can tell it from Ctrl-C

        try:
            loop.add_signal_handler(signal.SIGTERM, on_sigterm)
        except (ValueError, RuntimeError):  # not the main thread: SIGTERM is its main thread's to handle
            return await coro
        try:
            return await coro
        finally:
            loop.remove_signal_handler(signal.SIGTERM)

    try:
        return asyncio.run(main())
    except asyncio.CancelledError:
        if terminated:
            raise Terminated() from None
        raise
