"""The injected clock: every part of the flight stack asks a ``Clock`` for the time.

Why: onboard, time is ``time.monotonic`` (never jumps with NTP); in simulation the bridge owns
time and publishes it on ``sim/clock`` (lockstep), so the same mission code must run on the
bridge's time or a slowed-down simulation would look like stale mocap. Tests use ``ManualClock``.
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from typing import Iterator, Protocol

from flightstack.core.sim_clock import SimClock

__all__ = ["Clock", "MonotonicClock", "ManualClock", "BridgeClock", "sample_age", "held"]


def sample_age(now: float, t_capture: float) -> float:
    """How old a mocap sample is: THE definition of mocap age and latency, used everywhere.

    ``now`` is the stack's injected clock and ``t_capture`` the sample's capture stamp, on the
    same time base: in simulation both are the bridge's simulated seconds (lockstep: ``now`` is
    the latest tick, and a frame's samples arrive before its tick, so a sample without latency
    has age 0 at its tick); on the vehicle ``now`` is ``time.monotonic()`` and the mocap ingest
    must stamp ``t_capture`` on the same clock (the Vicon frame's timestamp mapped onto the
    companion's monotonic clock, not the Vicon PC's wall clock). Never negative: a stamp a
    little ahead of the clock (between ticks) is age 0. The *latency* of the stream is the
    minimum of this over a window (``flightstack.mission.health.LatencyMonitor``).
    """
    return max(0.0, now - t_capture)


@contextmanager
def held(clock) -> Iterator[None]:
    """While the stack itself holds the simulation (a lockstep tick not yet acked, e.g. while a
    MAVSDK command is awaited), the bridge sends no ticks: a ``BridgeClock`` must not mistake
    that for a dead bridge and run on wall time. A no-op for any other clock (onboard time runs)."""
    hold = getattr(clock, "hold", None)
    if hold is None:
        yield
        return
    hold()
    try:
        yield
    finally:
        clock.release()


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
    MAVSDK command awaited on a loaded machine): the stack says so with ``hold()`` /
    ``release()`` (or ``held(clock)``), and while held the clock stands still however long the
    hold lasts, so nothing the mission decides depends on wall time. Held wall
    time does not count as the bridge's silence. Holds nest.
    """

    def __init__(self, sim: SimClock | None = None, grace_s: float = 0.05) -> None:
        self.sim = sim or SimClock()
        self.grace_s = grace_s
        self._wall: float | None = None
        self._last = 0.0
        self._holds = 0
        self._hold_wall = 0.0
        #: the time of the first tick this clock saw (a mission's sim-time origin)
        self.first_t: float | None = None
        #: the tick at which the stack stopped acking (``hold_at``), to be acked on release
        self.held_tick = None

    def now(self) -> float:
        t = self.sim.now()
        if self._wall is not None and self._holds == 0:
            late = time.monotonic() - self._wall - self.grace_s
            if late > 0.0:
                t += late
        # never backwards: after a gap filled with wall time, the next tick may be earlier
        self._last = max(self._last, t)
        return self._last

    def on_tick(self, data):
        tick = self.sim.on_tick(data)
        self._wall = time.monotonic()
        if self.first_t is None:
            self.first_t = tick.t
        return tick

    def hold(self) -> None:
        """The stack holds the bridge (it has not acked the latest tick): no wall-time fill-in."""
        self.now()  # a fill-in that already happened stays (never backwards)
        if self._holds == 0:
            self._hold_wall = time.monotonic()
        self._holds += 1

    def release(self) -> None:
        if self._holds == 0:
            return
        self._holds -= 1
        if self._holds == 0 and self._wall is not None:
            # the held wall time does not count as the bridge's silence; the silence before the
            # hold does (a dead bridge's fill-in goes on from where it was, it does not restart)
            self._wall += time.monotonic() - self._hold_wall

    @property
    def is_held(self) -> bool:
        return self._holds > 0

    def hold_at(self, tick) -> None:
        """The stack stops acking at ``tick`` (a lockstep bridge holds there until it is acked)."""
        self.held_tick = tick
        self.hold()

    def release_held_tick(self):
        """End a ``hold_at``: returns the held tick, which the caller must now ack (None: no hold)."""
        tick, self.held_tick = self.held_tick, None
        if tick is not None:
            self.release()
        return tick

    @property
    def last_tick(self):
        return self.sim.last_tick

    @property
    def ticking(self) -> bool:
        return self._wall is not None
