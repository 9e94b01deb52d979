"""A pymavlink ground station's one helper: wait for a message of a kind that meets a condition."""

from __future__ import annotations

import time
from typing import Any, Callable


def recv(c: Any, kind: str, timeout: float = 3.0, cond: Callable[[Any], bool] = lambda m: True) -> Any:
    """The first ``kind`` message on connection ``c`` for which ``cond`` holds, within ``timeout`` s
    (others of the kind are read and dropped); AssertionError if none comes."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = c.recv_match(type=kind, blocking=True, timeout=max(0.01, end - time.monotonic()))
        if m is not None and cond(m):
            return m
    raise AssertionError(f"no {kind} within {timeout} s")
