"""Link and sensor health monitors: pure logic, fed by the IO adapters, read by the mission.

Two faults a flight stack must see for itself, because neither stops the data outright:

* **A lossy MAVLink link** (``StreamLossMonitor``). Telemetry keeps arriving, only less of it,
  and MAVSDK hides MAVLink sequence numbers. What it does give is each ATTITUDE_QUATERNION's
  ``time_boot_ms`` (``Quaternion.timestamp_us``): the *sender's* clock. The stack requests that
  stream at a known rate (``health.link_stream_hz``), so over the last ``window_s`` of sender
  time it expects ``window_s x rate`` messages; the shortfall is the loss, exactly like a
  sequence-gap count, and it does not depend on when the messages were processed here (a loaded
  companion computer, or the lockstep clock, delays arrival but not the sender's stamps). The
  estimate counts the direction autopilot -> companion; a real link's loss is rarely one-sided,
  and the uplink's (setpoints) cannot be observed from this side at all.
* **Late mocap** (``LatencyMonitor``). A constant latency never makes the data *stale* (a new
  sample arrives every 10 ms), so the stale check (``approach.mocap_timeout_s``) passes, yet the
  vehicle is controlled on where it was. The latency of the stream is the freshest the data ever
  gets: the minimum, over ``window_s``, of the newest sample's age at the control steps
  (``flightstack.adapters.clock.sample_age``). A single late sample or a short gap does not raise it;
  only a stream that is late all the time does.

Both return ``None`` until they have seen a whole window (no verdict on too little data).
"""

from __future__ import annotations

import math
from collections import deque

__all__ = ["StreamLossMonitor", "LatencyMonitor", "link_problem"]


class StreamLossMonitor:
    """Loss of a periodic stream from the sender's own timestamps (seconds, sender clock)."""

    def __init__(self, rate_hz: float, window_s: float = 1.0) -> None:
        if rate_hz <= 0 or window_s <= 0:
            raise ValueError("rate_hz and window_s must be > 0")
        self.rate_hz = float(rate_hz)
        self.window_s = float(window_s)
        self._stamps: deque[float] = deque()
        self._first: float | None = None
        self.received = 0

    def reset(self, rate_hz: float | None = None) -> None:
        """Start over (the stream's rate was changed: the old stamps were at another rate)."""
        if rate_hz is not None:
            self.rate_hz = float(rate_hz)
        self._stamps.clear()
        self._first = None

    def on_message(self, t_sender: float) -> None:
        if not math.isfinite(t_sender):
            return
        if self._stamps and t_sender <= self._stamps[-1]:
            if t_sender < self._stamps[-1] - 1.0:  # the sender rebooted (its clock went back)
                self.reset()
            else:
                return  # a duplicate or reordered message: not a new sample
        if self._first is None:
            self._first = t_sender
        self._stamps.append(t_sender)
        self.received += 1
        lo = t_sender - self.window_s
        while self._stamps and self._stamps[0] <= lo:
            self._stamps.popleft()

    @property
    def newest(self) -> float | None:
        """The newest sender timestamp received (None: none yet)."""
        return self._stamps[-1] if self._stamps else None

    def loss(self) -> float | None:
        """Fraction of the expected messages missing over the last window (0..1), or None."""
        if not self._stamps or self._first is None:
            return None
        newest = self._stamps[-1]
        if newest - self._first < self.window_s:
            return None
        expected = self.window_s * self.rate_hz
        return max(0.0, 1.0 - len(self._stamps) / expected)

    def describe(self) -> str:
        n = len(self._stamps)
        return f"{n} of {self.window_s * self.rate_hz:.0f} expected in {self.window_s:g} s at {self.rate_hz:g} Hz"


class LatencyMonitor:
    """The minimum of the newest sample's age over the last ``window_s`` (the stream's latency)."""

    def __init__(self, window_s: float = 0.2) -> None:
        if window_s <= 0:
            raise ValueError("window_s must be > 0")
        self.window_s = float(window_s)
        self._ages: deque[tuple[float, float]] = deque()
        self._first: float | None = None

    def on_step(self, now: float, age: float) -> None:
        """One observation at a control step: ``age`` = now - capture stamp of the newest sample."""
        if not math.isfinite(age):
            return  # no sample at all: the stale check's business
        if self._first is None:
            self._first = now
        # a monotone deque of minima: only ages smaller than the ones before can become the minimum
        while self._ages and self._ages[-1][1] >= age:
            self._ages.pop()
        self._ages.append((now, age))
        while self._ages and self._ages[0][0] < now - self.window_s:
            self._ages.popleft()

    def latency(self, now: float) -> float | None:
        if self._first is None or now - self._first < self.window_s or not self._ages:
            return None
        return self._ages[0][1]


def link_problem(monitor: StreamLossMonitor | None, limit: float) -> tuple[float | None, str | None]:
    """(loss, problem text or None) of a link monitor against ``limit`` (the one wording, for the
    preflight's item and the mission's health check)."""
    loss = monitor.loss() if monitor is not None else None
    if loss is None or loss <= limit:
        return loss, None
    return loss, (f"MAVLink link lossy: {loss * 100:.0f} % of the requested ATTITUDE_QUATERNION stream lost "
                  f"({monitor.describe()}; limit {limit * 100:.0f} %)")
