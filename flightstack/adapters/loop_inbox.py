"""Work handed from other threads (Zenoh's, MAVSDK's) to the asyncio loop, in order, with one wake-up a burst.

Why not ``loop.call_soon_threadsafe`` per item: each call writes the loop's self-pipe and wakes it,
and a mocap frame (drone, weight, the clock tick) or a telemetry burst arrives as several items
within microseconds, so the loop woke once for each. Here a thread appends to a deque and wakes
the loop only when no drain is pending; the drain runs everything queued, in arrival order,
including what arrives while it runs.
"""

from __future__ import annotations

import asyncio
import threading
from collections import deque
from typing import Any, Callable

__all__ = ["LoopInbox"]


class LoopInbox:
    """``post(fn, *args)`` from any thread; ``fn(*args)`` runs on ``loop``, in posting order."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self._items: deque[tuple[Callable, tuple]] = deque()
        self._lock = threading.Lock()
        self._scheduled = False
        #: loop wake-ups requested (a measure of how well bursts coalesce)
        self.wakeups = 0

    def post(self, fn: Callable, *args: Any) -> None:
        with self._lock:
            self._items.append((fn, args))
            if self._scheduled:
                return
            self._scheduled = True
            self.wakeups += 1
        try:
            self.loop.call_soon_threadsafe(self._drain)
        except RuntimeError:
            pass  # the loop is closed: shutting down

    def _drain(self) -> None:
        with self._lock:
            self._scheduled = False
        items = self._items
        while items:
            fn, args = items.popleft()
            fn(*args)
