"""Items posted from other threads run on the loop in posting order, a burst with one wake-up."""

from __future__ import annotations

import asyncio
import threading

from flightstack.adapters.loop_inbox import LoopInbox


def test_order_kept_across_threads_and_a_burst_wakes_the_loop_once():
    async def go():
        loop = asyncio.get_running_loop()
        inbox = LoopInbox(loop)
        got: list[tuple[int, int]] = []
        done = asyncio.Event()
        order: list[tuple[int, int]] = []
        lock = threading.Lock()

        def producer(k: int) -> None:
            for i in range(500):
                with lock:  # the posting order, as the threads interleave
                    order.append((k, i))
                    inbox.post(got.append, (k, i))
            inbox.post(lambda: None)

        threads = [threading.Thread(target=producer, args=(k,)) for k in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        inbox.post(done.set)
        await asyncio.wait_for(done.wait(), 5.0)
        return got, order, inbox.wakeups

    got, order, wakeups = asyncio.run(go())
    assert got == order and len(got) == 1500
    assert wakeups <= 3  # the loop sat in join() while they posted: one burst (1503 wake-ups one by one)
