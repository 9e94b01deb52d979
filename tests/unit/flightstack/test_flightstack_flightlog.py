"""The flight log's batched writer: every record, in order, and all of it in the file at close."""

from __future__ import annotations

import random
import subprocess
import sys
import threading
import time

import pytest

from mcap.reader import make_reader

from flightstack.adapters import flightlog
from flightstack.adapters.flightlog import FlightLog, LogUnreadable, read_log, read_log_salvage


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


# ------------------------------------------------------------------------------ what a crashed flight leaves
N_RECS = 30000
def _a_log(path):
    """Enough records, hard to compress, for several of the writer's chunks (a crash loses the last)."""
    rng = random.Random(0)
    log = FlightLog(path)
    for k in range(N_RECS):
        log.log("/estimate/drone", 0.01 * k, {"position": [rng.random(), rng.random(), rng.random()],
                                               "note": "%032x" % rng.getrandbits(128)})
    log.close()
    return path


def test_salvage_reads_a_truncated_log_up_to_the_cut(tmp_path):
    whole = _a_log(tmp_path / "f.mcap")
    recs, damage = read_log_salvage(whole)
    assert len(recs) == N_RECS and damage is None
    data = whole.read_bytes()
    for frac in (0.5, 0.9):  # cut inside the data, as a crash leaves it
        cut = tmp_path / f"cut{frac}.mcap"
        cut.write_bytes(data[: int(len(data) * frac)])
        recs, damage = read_log_salvage(cut)
        assert damage is not None and 0 < len(recs) < N_RECS  # the chunks before the cut
        assert [r["t"] for _, r in recs] == [0.01 * k for k in range(len(recs))]
        assert all(t == "/estimate/drone" for t, _ in recs)


def test_salvage_refuses_a_file_that_is_not_mcap(tmp_path):
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello")
    with pytest.raises(LogUnreadable, match="MCAP magic"):
        read_log_salvage(bad)


def test_flightstack_log_on_bad_and_cut_logs_prints_one_line_not_a_traceback(tmp_path):
    whole = _a_log(tmp_path / "f.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello")
    for path, rc, words in ((bad, 2, "not an MCAP flight log"), (tmp_path / "none.mcap", 2, "no such file"),
                            (cut, 0, "the log ends early")):
        r = subprocess.run([sys.executable, "-m", "flightstack.app.cli", "log", str(path)], capture_output=True,
                           text=True, timeout=60)
        assert r.returncode == rc and "Traceback" not in r.stdout + r.stderr, r.stderr[-2000:]
        assert words in r.stdout and str(path) in r.stdout
