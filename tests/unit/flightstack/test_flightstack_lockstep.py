"""The lockstep ticker: a control step every k-th bridge tick, every tick acked after its step."""

from __future__ import annotations

import asyncio
import time

from flightstack.mission.health import StreamLossMonitor
from flightstack.mission.preflight import link_caught_up
from flightstack.mission.tickers import LockstepTicker
from flightstack.core.sim_clock import ClockTick


class FakeIngest:
    def __init__(self):
        self.tick_listeners = []
        self.acks: list[int] = []
        self.last_arrival_perf = {"drone": 1.0}

    def ack(self, tick, leaving=False):
        self.acks.append(tick.step)


def test_steps_at_the_setpoint_rate_and_acks_every_tick_after_the_step():
    ing = FakeIngest()
    tk = LockstepTicker(ing, hz=50.0)
    log: list[tuple[str, int]] = []

    async def main():
        async def bridge():
            for n in range(1, 11):  # ten 100 Hz ticks
                for f in ing.tick_listeners:
                    f(ClockTick(step=n, t=n * 0.01, lockstep=True))
                await asyncio.sleep(0)
                await asyncio.sleep(0)

        b = asyncio.create_task(bridge())
        for _ in range(5):
            await tk.wait()
            log.append(("step", len(ing.acks)))
            tk.done()
        await b

    asyncio.run(main())
    # five steps for ten ticks (50 of 100 Hz); when a step runs, the ticks before it are acked
    # and its own tick is not, until done() after its setpoints
    assert [n for _, n in log] == [0, 2, 4, 6, 8]  # steps on ticks 1, 3, 5, 7, 9
    assert ing.acks == list(range(1, 10))  # tick 10 waits for the next wait(): the bridge holds


def test_no_ticks_returns_so_health_sees_the_stop():
    ing = FakeIngest()
    tk = LockstepTicker(ing, hz=50.0)

    async def main():
        t0 = asyncio.get_running_loop().time()
        await asyncio.wait_for(tk.wait(), timeout=5.0)
        return asyncio.get_running_loop().time() - t0

    waited = asyncio.run(main())
    assert 1.5 <= waited <= 3.0 and tk.trigger_perf is None


class StreamingVehicle:
    """The attitude stream's loss monitor, fed by the test as mavsdk_server would deliver it."""

    def __init__(self, hz: float = 50.0):
        self.link_stream_hz = hz
        self.link = StreamLossMonitor(hz, 1.0)


def test_the_link_check_waits_for_messages_stamped_before_the_held_tick():
    """Held at t = 2.4 s, the messages stamped up to it come late (a loaded host): the check waits
    for them in wall time rather than running simulated time on, and gives up only at its limit."""
    v = StreamingVehicle()

    async def deliver_late():
        for k in range(61):  # 1.2 s of the stream, from 1.2 s to the held tick 2.4 s
            if k % 20 == 0:
                await asyncio.sleep(0.02)
            v.link.on_message(1.2 + k * 0.02)

    async def main():
        feeder = asyncio.create_task(deliver_late())
        ok = await link_caught_up(v, 2.4, 2.0)
        await feeder
        return ok

    assert asyncio.run(main()) and v.link.newest >= 2.4 - 1.5 / 50 and v.link.loss() == 0.0
    stalled = StreamingVehicle()
    stalled.link.on_message(1.2)  # one message, then nothing: the wall limit ends the wait
    assert asyncio.run(link_caught_up(stalled, 2.4, 0.05)) is False
    silent = StreamingVehicle()  # nothing of the stream at all: it has not started, no long wait
    w0 = time.monotonic()
    assert asyncio.run(link_caught_up(silent, 2.4, 30.0)) is False and time.monotonic() - w0 < 5.0
