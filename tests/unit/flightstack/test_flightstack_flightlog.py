"""The flight log's batched writer: every record, in order, and all of it in the file at close."""

from __future__ import annotations

import threading
import time

from mcap.reader import make_reader

from flightstack.adapters import flightlog
from flightstack.adapters.flightlog import FlightLog, read_log


def file_order(path) -> list[tuple[str, dict]]:
    """Records in the order they were written (not re-sorted by log time)."""
    import json

    with open(path, "rb") as f:
        return [(ch.topic, json.loads(m.data)) for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def test_every_record_is_in_the_file_at_close_in_the_order_logged(tmp_path):
    """Three threads log as fast as they can (far past WAKE_AT: bursts wake the writer early) and
    the log is closed the moment they are done: every record is there, each thread's in its own
    order, and a record logged after close is not."""
    path = tmp_path / "f.mcap"
    log = FlightLog(path)
    n = 3 * flightlog.WAKE_AT + 17

    def writer(name: str) -> None:
        for i in range(n):
            log.log(f"/{name}", 1.0, {"i": i})  # one log time: only the writer's order orders them

    threads = [threading.Thread(target=writer, args=(k,)) for k in ("a", "b")]
    for th in threads:
        th.start()
    writer("c")
    for th in threads:
        th.join()
    t0 = time.perf_counter()
    log.close()
    closed_in = time.perf_counter() - t0
    log.log("/late", 2.0, {"i": -1})  # after close: dropped, no error
    log.close()  # idempotent
    recs = file_order(path)
    assert log.count == 3 * n == len(recs)
    for name in ("a", "b", "c"):
        assert [r["i"] for topic, r in recs if topic == f"/{name}"] == list(range(n))
    assert not any(topic == "/late" for topic, _ in recs)
    assert closed_in < 5.0
    assert [r["i"] for _t, r in read_log(path)][:1] == [0]  # a finished, readable MCAP


def test_a_trickle_is_written_within_the_batch_period_and_complete_at_close(tmp_path):
    """At mission rates (a record every few ms) nothing waits longer than a batch period or so,
    and the last records before close are in the file."""
    path = tmp_path / "f.mcap"
    log = FlightLog(path)
    for i in range(30):
        log.log("/setpoint", i * 0.02, {"i": i})
        time.sleep(0.002)
    deadline = time.monotonic() + 5.0
    while log.count < 30 and time.monotonic() < deadline:  # the writer's next drain
        time.sleep(flightlog.WAKE_EVERY_S / 4)
    assert log.count == 30
    log.log("/phase", 1.0, {"event": "end"})
    log.close()
    recs = file_order(path)
    assert [r.get("i") for _t, r in recs[:30]] == list(range(30))
    assert recs[-1] == ("/phase", {"t": 1.0, "event": "end"})
