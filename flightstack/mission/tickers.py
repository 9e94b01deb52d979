"""What starts each control step of the mission: a mocap sample, or the bridge's lockstep tick.

* ``MocapTicker`` (the default, onboard): a step runs right after a drone sample arrives,
  decimated to ``approach.setpoint_hz``, with a watchdog that runs the step anyway when mocap
  stops (so the hold keeps streaming and the health check sees the staleness). A setpoint
  therefore leaves a few hundred microseconds after the sample it used, not up to a period later.
* ``LockstepTicker`` (``flightstack run --lockstep``): a step runs on the bridge's ``sim/clock``
  ticks, and each tick is acked after the setpoints of that tick were sent.

Both expose ``wait()`` (until the next step is due), ``done()`` (the step's setpoints are out)
and ``trigger_perf`` (when the sample or tick that triggered the step arrived, for the latency
record).
"""

from __future__ import annotations

import asyncio
import math
import time

__all__ = ["MocapTicker", "LockstepTicker"]


class MocapTicker:
    """Steps right after a drone sample, at most ``hz``; a watchdog steps anyway after 1.5 periods.

    Why a bare future and not ``asyncio.wait_for(event.wait())``: in Python 3.11 ``wait_for``
    wraps the wait in a new Task, so a sample's ``event.set()`` reached the mission three loop
    iterations later (the event's waiter, the inner task, the outer ``wait_for``), each one
    behind whatever else was queued (the weight's sample, clock ticks, telemetry). Here the
    drone sample's listener resolves the step's future itself: one hop. The watchdog is a
    ``call_later`` handle on the same future.
    """

    def __init__(self, ingest, hz: float) -> None:
        self.period = 1.0 / hz
        # every k-th drone sample (2 at 100 Hz mocap, 50 Hz setpoints): robust to samples that
        # arrive in bursts on a loaded machine, where a time-only rule skips steps
        self.k = max(1, round(ingest.cfg.mocap.rate_hz / hz))
        self._waiter: asyncio.Future | None = None
        self._last_step = -math.inf
        self._since = 0
        self.trigger_perf: float | None = None
        self._pending_perf: float | None = None
        ingest.listeners.append(self._on_sample)

    def _due(self, now_perf: float) -> bool:
        return self._since >= self.k or (self._since > 0 and now_perf - self._last_step >= 0.75 * self.period)

    def _on_sample(self, body: str, est, ok: bool, perf: float) -> None:
        if body == "drone" and ok:
            self._pending_perf = perf
            self._since += 1
            w = self._waiter
            if w is not None and not w.done() and self._due(time.perf_counter()):
                w.set_result(perf)

    @staticmethod
    def _watchdog(w: asyncio.Future) -> None:
        if not w.done():
            w.set_result(None)  # no fresh sample: step anyway, health sees the staleness

    async def wait(self) -> None:
        now = time.perf_counter()
        if self._due(now):  # samples came in while the last step ran
            trig = self._pending_perf
        else:
            loop = asyncio.get_running_loop()
            w = loop.create_future()
            self._waiter = w
            h = loop.call_later(max(0.0, self._last_step + 1.5 * self.period - now), self._watchdog, w)
            try:
                trig = await w
            finally:
                h.cancel()
                self._waiter = None
        self.trigger_perf = trig
        self._since = 0
        self._last_step = time.perf_counter()

    def done(self) -> None:
        pass


class LockstepTicker:
    """Steps on the bridge's clock ticks (every ``k``-th tick for the setpoint rate), acks each tick.

    A tick that is not a step is acked at once (on arrival, when the step task is waiting with
    nothing unacked); a step's ticks are acked in ``done()``, after its setpoints were sent.
    Ticks are handed over by a bare future (see ``MocapTicker``), and
    the wait for one is bounded: after 2 s without a tick the step runs on wall time, so the
    health checks see a bridge that stopped.
    """

    def __init__(self, ingest, hz: float) -> None:
        self.ingest = ingest
        self.hz = hz
        self._ticks: list = []  # a few at most: the bridge waits for the acks
        self._waiter: asyncio.Future | None = None
        self.trigger_perf: float | None = None
        self._last_t = -math.inf
        self._pending: list = []
        ingest.tick_listeners.append(self._on_tick)

    def _on_tick(self, tick) -> None:
        w = self._waiter
        if (w is not None and not w.done() and not self._ticks and not self._pending
                and not self._is_step(tick)):
            # the step task waits with nothing queued or unacked, and this tick is no step: ack it
            # here, without waking the task (half the ticks at 100 Hz mocap and 50 Hz setpoints)
            self.ingest.ack(tick)
            return
        self._ticks.append(tick)
        if w is not None and not w.done():
            w.set_result(True)

    def _is_step(self, tick) -> bool:
        return tick.t - self._last_t >= 1.0 / self.hz - 1e-6

    @staticmethod
    def _timeout(w: asyncio.Future) -> None:
        if not w.done():
            w.set_result(False)

    async def wait(self) -> None:
        while True:
            if not self._ticks:
                loop = asyncio.get_running_loop()
                w = loop.create_future()
                self._waiter = w
                h = loop.call_later(2.0, self._timeout, w)
                try:
                    got = await w
                finally:
                    h.cancel()
                    self._waiter = None
                if not got:
                    self.trigger_perf = None
                    return  # the bridge stopped ticking: step on wall time so health sees it
            tick = self._ticks.pop(0)
            self._pending.append(tick)
            if self._is_step(tick):
                self._last_t = tick.t
                self.trigger_perf = self.ingest.last_arrival_perf.get("drone")
                return
            self.done()

    def done(self) -> None:
        for tick in self._pending:
            self.ingest.ack(tick)
        self._pending.clear()
