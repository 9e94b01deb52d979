"""The injected clock: every part of the flight stack asks a ``Clock`` for the time.

Why: onboard, time is ``time.monotonic`` (never jumps with NTP); in simulation the bridge owns
time and publishes it on ``sim/clock`` (lockstep), so the same mission code must run on the
bridge's time or a slowed-down simulation would look like stale mocap. Tests use ``ManualClock``.
"""

from __future__ import annotations

import time
from typing import Protocol

from flightstack.sim_clock import SimClock

__all__ = ["Clock", "MonotonicClock", "ManualClock", "BridgeClock"]


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on this clock's time base (only differences are meaningful)."""
        ...


class MonotonicClock:
    """The onboard clock."""

    def now(self) -> float:
        return time.monotonic()


class ManualClock:
    """A clock that moves only when told to (tests, replays)."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = float(t)

    def now(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        self.t += dt
        return self.t

    def set(self, t: float) -> None:
        self.t = float(t)


class BridgeClock:
    """The simulation's clock: the time of the bridge's latest ``sim/clock`` tick."""

    def __init__(self, sim: SimClock | None = None) -> None:
        self.sim = sim or SimClock()

    def now(self) -> float:
        return self.sim.now()

    def on_tick(self, data):
        return self.sim.on_tick(data)
