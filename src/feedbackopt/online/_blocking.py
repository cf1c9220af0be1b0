"""A blocking ``read()`` cut off at a timeout: run in a daemon thread, one call at a time."""

from __future__ import annotations

import asyncio
import concurrent.futures
import threading
from collections.abc import Callable
from typing import Any


class StillRunning(Exception):  # noqa: N818 - says what happened
    """The previous call has not returned yet (a new one is not started beside it)."""


class BlockingCall:
    """Calls ``fn()`` in a daemon thread and awaits it for at most ``timeout`` seconds.

    A call that outlives its timeout keeps running; until it returns, further calls raise
    :class:`StillRunning` instead of starting a second one beside it (a device client is
    rarely safe to use from two threads), and its late answer is dropped. The thread is a
    daemon: a read that never returns does not keep the process alive.
    """

    def __init__(self, fn: Callable[[], Any]) -> None:
        self.fn = fn
        self.pending: concurrent.futures.Future[Any] | None = None

    async def __call__(self, timeout: float) -> Any:
        if self.pending is not None and not self.pending.done():
            raise StillRunning
        fut: concurrent.futures.Future[Any] = concurrent.futures.Future()

        def work() -> None:
            try:
                fut.set_result(self.fn())
            except BaseException as exc:  # noqa: BLE001 - handed to the awaiting loop
                fut.set_exception(exc)

        threading.Thread(target=work, name="feedbackopt-read", daemon=True).start()
        self.pending = fut
        return await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(fut)), timeout)
