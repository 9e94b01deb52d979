"""Straight-line setpoint motion shared by the phases that move a position hold."""

from __future__ import annotations

import numpy as np

__all__ = ["move_toward"]


def move_toward(start: np.ndarray, end: np.ndarray, speed_mps: float, elapsed_s: float) -> np.ndarray:
    """A setpoint moving from ``start`` to ``end`` in a straight line at ``speed_mps``, ``elapsed_s``
    after it set off (then ``end``): the take-off's climb to the start point and the wrapping
    phase's move to the descent entry."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    dist = float(np.linalg.norm(end - start))
    if dist < 1e-6:
        return end
    return start + (end - start) * min(1.0, elapsed_s * speed_mps / dist)
