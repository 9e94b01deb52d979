"""Flight logs as MCAP with JSON-schema channels (Foxglove opens them as they are).

Why a writer thread: file writes must not stall the 50 Hz setpoint loop; ``log`` only puts a
small tuple on a queue, the thread serialises and writes. Every message carries the injected
clock's time (``t``, s) as its log time, so a simulated mission's log is on sim time.

Why batched: a writer blocked in ``queue.get()`` is woken by every ``log`` (about 800 records/s
in a mission), and each wake-up takes the GIL from the loop to serialise one record. The writer
instead drains the queue every ``WAKE_EVERY_S`` (20 ms), or at once when ``WAKE_AT`` records
wait (a burst); a ``put`` wakes nobody. One queue and one writer: every record is written, in
the order it was logged, and ``close`` returns only after the last one is in the file.

Topics: ``/mocap/<body>`` (raw samples), ``/estimate/<body>``, ``/setpoint`` (every setpoint
sent: kind position/attitude), ``/telemetry`` (PX4 state updates), ``/phase`` (transitions with
their reasons), ``/descent`` (thrust, tilt, tension, clearance), ``/health``, ``/event``.
``read_log`` reads one back (tests); ``read_log_salvage`` reads what a crashed flight left (a
log cut short: every record up to the cut, and what is wrong, never an exception).
"""

from __future__ import annotations

import json
import math
import queue
import threading
from pathlib import Path
from typing import Any, Iterator

import orjson

__all__ = ["FlightLog", "read_log", "read_log_salvage", "NullLog", "LogUnreadable", "preload"]

#: the writer drains the queue this often (seconds) ...
WAKE_EVERY_S = 0.02
#: ... or as soon as this many records wait
WAKE_AT = 256

#: orjson's options for a record: numpy arrays and scalars as numbers, int dict keys as strings
#: (as ``json`` writes them); NaN and infinity become null, as ``_clean`` makes them
_ORJSON_OPTS = orjson.OPT_SERIALIZE_NUMPY | orjson.OPT_NON_STR_KEYS

#: the first bytes of every MCAP file
MCAP_MAGIC = b"\x89MCAP0\r\n"

_SCHEMA = json.dumps({"type": "object", "properties": {"t": {"type": "number"}}, "additionalProperties": True}).encode()


def _clean(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if hasattr(v, "tolist"):
        return _clean(v.tolist())
    if hasattr(v, "value") and hasattr(v, "name"):  # enums
        return v.value
    return v


def preload() -> None:
    """Import the MCAP writer now (about 40 ms with its compressors), not in the first
    ``FlightLog``: ``sim-mission`` does it while the bridge boots."""
    import mcap.writer  # noqa: F401  (the import is the point)


class FlightLog:
    def __init__(self, path: str | Path) -> None:
        from mcap.writer import Writer

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._w = Writer(self._f)
        self._w.start(profile="", library="flightstack")
        self._schema = self._w.register_schema(name="flightstack.Record", encoding="jsonschema", data=_SCHEMA)
        self._channels: dict[str, int] = {}
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._wake = threading.Event()
        self.count = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="fs-log", daemon=True)
        self._thread.start()

    def log(self, topic: str, t: float, data: dict[str, Any]) -> None:
        if not self._closed:
            self._q.put((topic, t, data))
            if self._q.qsize() >= WAKE_AT:
                self._wake.set()

    def _run(self) -> None:
        while True:
            self._wake.wait(WAKE_EVERY_S)
            self._wake.clear()
            if self._drain():
                return

    def _drain(self) -> bool:
        """Write every record queued now, in order; True once the close sentinel was reached."""
        while True:
            try:
                item = self._q.get_nowait()
            except queue.Empty:
                return False
            if item is None:
                return True
            self._write(*item)

    def _write(self, topic: str, t: float, data: dict[str, Any]) -> None:
        """One record to the MCAP file (writer thread only)."""
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._w.register_channel(topic=topic, message_encoding="json", schema_id=self._schema)
            self._channels[topic] = ch
        rec = {"t": t, **data}
        ns = max(0, int(t * 1e9)) if math.isfinite(t) else 0
        try:  # orjson: NaN and inf as null, numpy arrays, enums and tuples as JSON has them
            data_bytes = orjson.dumps(rec, option=_ORJSON_OPTS)
        except (orjson.JSONEncodeError, TypeError):  # what orjson refuses (an int over 64 bits, an odd type)
            data_bytes = json.dumps(_clean(rec), default=str).encode()
        self._w.add_message(ch, log_time=ns, publish_time=ns, data=data_bytes)
        self.count += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._q.put(None)
        self._wake.set()
        self._thread.join(timeout=10)
        if not self._thread.is_alive():
            self._drain()  # a record that raced close() (queued after the sentinel): one writer again
        self._w.finish()
        self._f.close()


class NullLog:
    def log(self, topic: str, t: float, data: dict[str, Any]) -> None:
        pass

    def close(self) -> None:
        pass


def read_log(path: str | Path) -> Iterator[tuple[str, dict[str, Any]]]:
    """(topic, record) for every message of a flight log, in log order."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            yield channel.topic, json.loads(message.data)


class LogUnreadable(ValueError):
    """Not an MCAP flight log at all (nothing could be read from it)."""


def read_log_salvage(path: str | Path) -> tuple[list[tuple[str, dict[str, Any]]], str | None]:
    """(topic, record) for every message up to the end or the first damage, in file order, and
    None or what stopped the read (a truncated or damaged log: what a crashed flight leaves).
    Raises ``LogUnreadable`` if not one record could be read (not an MCAP file) and OSError if
    the file cannot be opened. Streamed, so it needs neither the summary nor the index a log
    gets only when it is closed."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    out: list[tuple[str, dict[str, Any]]] = []
    topics: dict[int, str] = {}
    n_records = 0
    problem: str | None = None
    with open(path, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise LogUnreadable("not an MCAP flight log (it does not begin with the MCAP magic bytes)")
        f.seek(0)
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                n_records += 1
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    out.append((topics.get(rec.channel_id, f"channel {rec.channel_id}"), json.loads(rec.data)))
        except Exception as exc:  # every way a cut or damaged file can end the stream
            problem = f"{type(exc).__name__}: {exc}".strip().rstrip(":") or type(exc).__name__
    if problem is not None and n_records == 0:
        raise LogUnreadable(f"not an MCAP flight log ({problem})")
    return out, problem
