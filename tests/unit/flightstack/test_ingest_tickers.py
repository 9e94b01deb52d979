"""The ingest's hand-over to the control step: ``MocapTicker`` and ``LockstepTicker``.

The tickers are driven here by a minimal stand-in for ``MocapIngest`` (listener lists, an ack
log): what is tested is their own scheduling logic on a real asyncio loop.
"""

from __future__ import annotations

import asyncio
import time
from types import SimpleNamespace

from flightstack.mission.tickers import LockstepTicker, MocapTicker


class FakeIngest:
    def __init__(self, rate_hz: float = 100.0) -> None:
        self.cfg = SimpleNamespace(mocap=SimpleNamespace(rate_hz=rate_hz))
        self.listeners: list = []
        self.tick_listeners: list = []
        self.acked: list = []
        self.last_arrival_perf: dict = {}

    def sample(self, body: str = "drone", ok: bool = True) -> float:
        perf = time.perf_counter()
        self.last_arrival_perf[body] = perf
        for f in self.listeners:
            f(body, None, ok, perf)
        return perf

    def tick(self, t: float) -> None:
        for f in self.tick_listeners:
            f(SimpleNamespace(t=t))

    def ack(self, tick) -> None:
        self.acked.append(round(tick.t, 6))


def test_mocap_ticker_steps_on_every_second_drone_sample_and_reports_its_arrival():
    async def go():
        ing = FakeIngest()
        tk = MocapTicker(ing, 50.0)
        await tk.wait()  # the first step runs at once (no step yet: the watchdog is already due)
        loop = asyncio.get_running_loop()
        perfs = []

        def feed(i=0):
            if i < 6:
                perfs.append(ing.sample("weight"))  # other bodies never trigger
                perfs.append(ing.sample("drone"))
                loop.call_later(0.003, feed, i + 1)

        loop.call_soon(feed)
        got = []
        for _ in range(3):
            await tk.wait()
            got.append(tk.trigger_perf)
        return perfs, got

    perfs, got = asyncio.run(go())
    drone = perfs[1::2]
    assert got == [drone[1], drone[3], drone[5]]


def test_mocap_ticker_watchdog_steps_without_samples_and_says_so():
    async def go():
        ing = FakeIngest()
        tk = MocapTicker(ing, 50.0)
        t0 = time.perf_counter()
        await tk.wait()
        await tk.wait()
        return time.perf_counter() - t0, tk.trigger_perf

    dt, trig = asyncio.run(go())
    assert trig is None
    assert 0.025 <= dt < 0.5  # 1.5 periods (30 ms) after the first step


def test_mocap_ticker_rejected_samples_do_not_trigger():
    async def go():
        ing = FakeIngest()
        tk = MocapTicker(ing, 50.0)
        await tk.wait()
        loop = asyncio.get_running_loop()
        loop.call_later(0.001, lambda: [ing.sample("drone", ok=False) for _ in range(4)])
        await tk.wait()
        return tk.trigger_perf

    assert asyncio.run(go()) is None  # the watchdog, not the bad samples


def test_mocap_ticker_samples_during_a_step_make_the_next_wait_immediate():
    async def go():
        ing = FakeIngest()
        tk = MocapTicker(ing, 50.0)
        await tk.wait()
        ing.sample()
        p2 = ing.sample()  # both arrive while "the step" runs
        t0 = time.perf_counter()
        await tk.wait()
        return time.perf_counter() - t0, tk.trigger_perf, p2

    dt, trig, p2 = asyncio.run(go())
    assert trig == p2 and dt < 0.01


def test_lockstep_ticker_steps_every_second_tick_and_acks_after_the_step():
    async def go():
        ing = FakeIngest()
        tk = LockstepTicker(ing, 50.0)
        ing.last_arrival_perf["drone"] = 1.5
        loop = asyncio.get_running_loop()
        for i in range(5):
            loop.call_soon(ing.tick, i * 0.01)
        log = []
        for _ in range(3):
            await tk.wait()
            log.append(("step", list(ing.acked)))
            tk.done()
        return log, ing.acked, tk.trigger_perf

    log, acked, trig = asyncio.run(go())
    # ticks 0, 0.02, 0.04 are steps; 0.01 and 0.03 are acked as they come; a step's tick only after it
    assert log == [("step", []), ("step", [0.0, 0.01]), ("step", [0.0, 0.01, 0.02, 0.03])]
    assert acked == [0.0, 0.01, 0.02, 0.03, 0.04]
    assert trig == 1.5


def test_lockstep_ticker_times_out_when_the_bridge_stops(monkeypatch):
    async def go():
        ing = FakeIngest()
        tk = LockstepTicker(ing, 50.0)
        loop = asyncio.get_running_loop()
        real = loop.call_later
        monkeypatch.setattr(loop, "call_later", lambda d, *a: real(0.05 if d == 2.0 else d, *a))  # 2 s -> 50 ms
        await tk.wait()
        return tk.trigger_perf, ing.acked

    trig, acked = asyncio.run(go())
    assert trig is None and acked == []

