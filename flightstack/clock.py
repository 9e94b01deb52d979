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
    """The simulation's clock: the time of the bridge's latest ``sim/clock`` tick.

    If ticks stop (the bridge died or hangs) the clock goes on with wall time after a grace of
    ``grace_s``, so mocap ages grow and the health checks see the loss instead of a frozen
    world. Within the grace (always, in lockstep) it is exactly the tick's time. In lockstep the
    bridge waits for this stack's acks, so a gap between ticks is often the stack's own doing (a
    MAVSDK command awaited on a loaded machine): use a grace of about a second there
    (``flightstack run --lockstep`` does), or the clock runs on wall time mid-mission.
    """

    def __init__(self, sim: SimClock | None = None, grace_s: float = 0.05) -> None:
        self.sim = sim or SimClock()
        self.grace_s = grace_s
        self._wall: float | None = None
        self._last = 0.0

    def now(self) -> float:
        t = self.sim.now()
        if self._wall is not None:
            late = time.monotonic() - self._wall - self.grace_s
            if late > 0.0:
                t += late
        # never backwards: after a gap filled with wall time, the next tick may be earlier
        self._last = max(self._last, t)
        return self._last

    def on_tick(self, data):
        tick = self.sim.on_tick(data)
        self._wall = time.monotonic()
        return tick

    @property
    def last_tick(self):
        return self.sim.last_tick

    @property
    def ticking(self) -> bool:
        return self._wall is not None
