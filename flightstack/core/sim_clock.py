"""The client side of the sim bridge's lockstep clock (pure: no zenoh, no asyncio).

In simulation the bridge owns time. It publishes a tick on ``MocapConfig.clock_key``
(``sim/clock``) every mocap frame (100 Hz of simulated time by default), *after* the mocap
samples of that frame, on the same Zenoh session. A flight stack that wants lockstep answers each
tick on ``<clock_key>/ack`` (``sim/clock/ack``) once it has done all the work that tick calls
for, *including sending the MAVLink setpoints it decided on* (send first, ack after: UDP on
loopback is delivered at once, so the bridge finds the setpoint in its socket when it sees the
ack and applies it at the same simulated time in every run; that is what makes a seed
reproducible with a CPU hog beside it).

The protocol (bridge side in ``sim_px4_bridge/lockstep.py``):

1. The bridge runs free (paced by ``--speed``) until the first ack arrives: lockstep is then
   *engaged*. A flight stack needs no other handshake; a bare MAVSDK test never acks and the
   bridge never waits for it. Tick 0 (t = 0) comes before the first physics step; started with
   ``--wait-for-ack S`` the bridge holds at t = 0 (re-sending tick 0 every 0.25 s) until the
   first ack, so a reproducible mission starts at the same simulated instant every run.
2. Engaged, the bridge publishes tick N and does not step physics past tick N's time until an
   ack with ``step >= N`` arrives. MAVLink (commands, params, heartbeats on the wall clock) is
   served while it waits, so a flight stack may await ``action.arm()`` before acking.
3. If no ack comes within the bridge's ``--lockstep-timeout`` (wall seconds, default 5), the
   bridge logs it (``lockstep: no ack for tick N ...``), counts it in its 1 Hz summary and
   disengages (runs free) until the next ack re-engages it.
4. A flight stack leaving (shutdown) sends an ack with ``FLAG_ACK_LEAVING``: the bridge
   disengages at once without waiting for the timeout.
5. Acks may be batched (an ack of step N covers all ticks up to N). For reproducibility, do
   not ack a tick while a MAVLink command decided at that tick is still unsent (await the
   MAVSDK call, e.g. ``action.arm()``, then ack: the bridge answers commands while waiting).
6. *Acks by UDP.* The bridge also takes acks as UDP datagrams (the same 20 bytes, one ack a
   datagram) on a loopback port of its own, which every frame message names (the item on
   ``<clock_key>/ack/udp``, ``ack_udp_key``, before the tick: ``b"udp/127.0.0.1:PORT"``,
   ``decode_ack_address``) and its ready report gives (``ack_udp_port``). A frame client that
   reads it may send its acks there instead of on ``<clock_key>/ack``: the bridge waits on that
   socket itself, so an ack is one datagram from the stack's loop to the bridge's ``select``
   (no Zenoh hop, no callback thread), and a setpoint sent before it (UDP on loopback, delivered
   within ``sendto``) is in the bridge's MAVLink socket before the ack is in its ack socket. Use
   one path from the first ack on (a leaving ack by UDP must not overtake a Zenoh ack still on
   its way). Acks on ``<clock_key>/ack`` are accepted too, from any client.

A lockstep stack takes the ticks (and the frame's samples and ground truth) from the frame
messages on ``<clock_key>/frame`` (below): the same payloads, one message a frame.

Payloads (little-endian):

* tick (``sim/clock``), 28 bytes ``<2sBBQdd``: ``b"CK"``, version 1, flags (bit 0
  ``FLAG_TICK_LOCKSTEP``: the bridge is waiting for acks; bit 1 ``FLAG_TICK_FINAL``: the bridge
  is shutting down), step (u64, physics steps since start), t (f64, sim seconds), speed (f64,
  the ``--speed`` target, 0 = as fast as possible).
* ack (``sim/clock/ack``, or a UDP datagram to the announced port), 20 bytes ``<2sBBQd``:
  ``b"CA"``, version 1, flags (bit 0 ``FLAG_ACK_LEAVING``), step (u64, the tick's step), t (f64,
  the tick's time).
* the UDP ack address (an item of the frame messages only, key ``<clock_key>/ack/udp``): ASCII
  ``udp/<host>:<port>``, the host a loopback address.

Use in the flight stack (a Zenoh callback runs on a Zenoh thread: hand ticks to the loop)::

    clock = SimClock()
    def on_tick(sample):                      # Zenoh thread
        loop.call_soon_threadsafe(handle, sample.payload.to_bytes())
    async def handle(raw):                    # asyncio loop
        tick = clock.on_tick(raw)             # clock.now() is tick.t from here on
        await control_step(tick.t)            # mocap of this frame was delivered before the tick
        ack_pub.put(encode_ack(tick))         # after the setpoints were sent
"""

from __future__ import annotations

import json
import struct
import threading
from dataclasses import dataclass

import orjson

__all__ = ["CLOCK_VERSION", "ClockTick", "ClockAck", "encode_tick", "decode_tick", "encode_ack",
           "decode_ack", "ack_key", "SimClock", "FLAG_TICK_LOCKSTEP", "FLAG_TICK_FINAL",
           "FLAG_ACK_LEAVING", "ClockDecodeError", "truth_key", "encode_truth", "decode_truth", "frame_key",
           "encode_frame", "decode_frame", "FRAME_VERSION", "ack_udp_key", "encode_ack_address",
           "decode_ack_address"]

CLOCK_VERSION = 1
FLAG_TICK_LOCKSTEP = 0x01
FLAG_TICK_FINAL = 0x02
FLAG_ACK_LEAVING = 0x01
_TICK = struct.Struct("<2sBBQdd")
_ACK = struct.Struct("<2sBBQd")


class ClockDecodeError(ValueError):
    """Not a clock payload of this version."""


@dataclass(frozen=True)
class ClockTick:
    step: int
    t: float
    speed: float = 1.0
    lockstep: bool = False
    final: bool = False


@dataclass(frozen=True)
class ClockAck:
    step: int
    t: float
    leaving: bool = False


def ack_key(clock_key: str) -> str:
    """Where acks go: ``<clock_key>/ack``."""
    return clock_key.rstrip("/") + "/ack"


def ack_udp_key(clock_key: str) -> str:
    """The frame item naming the bridge's UDP ack port: ``<clock_key>/ack/udp`` (rule 6)."""
    return ack_key(clock_key) + "/udp"


#: the hosts a UDP ack address may name: the bridge's acks never leave the machine
_LOOPBACK_HOSTS = ("127.0.0.1", "::1", "localhost")


def encode_ack_address(host: str, port: int) -> bytes:
    """The ``<clock_key>/ack/udp`` item's payload: ``b"udp/<host>:<port>"``."""
    return f"udp/{host}:{int(port)}".encode()


def decode_ack_address(data: bytes | bytearray | memoryview) -> tuple[str, int]:
    """``(host, port)`` of a ``<clock_key>/ack/udp`` item; ``ClockDecodeError`` unless it is
    ``udp/<loopback host>:<port>`` with a port in 1..65535."""
    try:
        text = bytes(data).decode("ascii")
    except UnicodeDecodeError:
        raise ClockDecodeError("UDP ack address is not ASCII") from None
    proto, _, addr = text.partition("/")
    host, _, port = addr.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if proto != "udp" or host not in _LOOPBACK_HOSTS or not port.isdigit() or not 0 < int(port) < 65536:
        raise ClockDecodeError(f"UDP ack address {text!r}: expected udp/<loopback host>:<port>")
    return host, int(port)


def encode_tick(tick: ClockTick) -> bytes:
    flags = (FLAG_TICK_LOCKSTEP if tick.lockstep else 0) | (FLAG_TICK_FINAL if tick.final else 0)
    return _TICK.pack(b"CK", CLOCK_VERSION, flags, tick.step, tick.t, tick.speed)


def decode_tick(data: bytes | bytearray | memoryview) -> ClockTick:
    b = bytes(data)
    if len(b) != _TICK.size:
        raise ClockDecodeError(f"clock tick of {len(b)} bytes, expected {_TICK.size}")
    magic, ver, flags, step, t, speed = _TICK.unpack(b)
    if magic != b"CK" or ver != CLOCK_VERSION:
        raise ClockDecodeError(f"clock tick magic {magic!r} version {ver}, expected b'CK' {CLOCK_VERSION}")
    return ClockTick(step=step, t=t, speed=speed, lockstep=bool(flags & FLAG_TICK_LOCKSTEP),
                     final=bool(flags & FLAG_TICK_FINAL))


def encode_ack(tick: ClockTick | ClockAck, leaving: bool = False) -> bytes:
    """The ack of a tick (or a ``ClockAck``); ``leaving`` tells the bridge to stop waiting."""
    leaving = leaving or (isinstance(tick, ClockAck) and tick.leaving)
    return _ACK.pack(b"CA", CLOCK_VERSION, FLAG_ACK_LEAVING if leaving else 0, tick.step, tick.t)


def decode_ack(data: bytes | bytearray | memoryview) -> ClockAck:
    b = bytes(data)
    if len(b) != _ACK.size:
        raise ClockDecodeError(f"clock ack of {len(b)} bytes, expected {_ACK.size}")
    magic, ver, flags, step, t = _ACK.unpack(b)
    if magic != b"CA" or ver != CLOCK_VERSION:
        raise ClockDecodeError(f"clock ack magic {magic!r} version {ver}, expected b'CA' {CLOCK_VERSION}")
    return ClockAck(step=step, t=t, leaving=bool(flags & FLAG_ACK_LEAVING))


class SimClock:
    """The flight stack's injected clock in simulation: the time of the latest tick.

    Thread-safe (``on_tick`` may be called from a Zenoh thread); ``now()`` never goes back.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._t = 0.0
        self._tick: ClockTick | None = None

    def on_tick(self, data: bytes | bytearray | memoryview | ClockTick) -> ClockTick:
        tick = data if isinstance(data, ClockTick) else decode_tick(data)
        with self._lock:
            if tick.t >= self._t:
                self._t = tick.t
                self._tick = tick
        return tick

    def now(self) -> float:
        with self._lock:
            return self._t

    @property
    def last_tick(self) -> ClockTick | None:
        with self._lock:
            return self._tick


# ---- frames (simulation only) -------------------------------------------------------------------
# Everything the bridge publishes at one mocap frame, in its order (the frame's mocap samples, its
# ground truth, its tick), also goes out as one message on ``<clock_key>/frame`` (``sim/clock/frame``):
# a flight stack in lockstep subscribes to that key alone and gets a frame in one Zenoh message,
# one callback and one hand-over to its loop instead of four. Each item keeps the key it has on
# its own and its bytes as they are there. Payload (little-endian): ``b"FR"``, version 1, the
# item count (u16), then per item the key's length (u8), the key (UTF-8), the payload's length
# (u32) and the payload.

FRAME_VERSION = 1
_FRAME_HEAD = struct.Struct("<2sBH")
_ITEM_LEN = struct.Struct("<I")


def frame_key(clock_key: str) -> str:
    """Where frames go: ``<clock_key>/frame``."""
    return clock_key.rstrip("/") + "/frame"


def encode_frame(items) -> bytes:
    """One frame's ``(key, payload)`` items, in order, as one payload."""
    parts = [_FRAME_HEAD.pack(b"FR", FRAME_VERSION, len(items))]
    for key, payload in items:
        k = key.encode()
        parts += (bytes((len(k),)), k, _ITEM_LEN.pack(len(payload)), payload)
    return b"".join(parts)


def decode_frame(data: bytes | bytearray | memoryview) -> list[tuple[str, bytes]]:
    """The ``(key, payload)`` items of a frame, in order; ``ClockDecodeError`` if it is not one."""
    b = bytes(data)
    if len(b) < _FRAME_HEAD.size:
        raise ClockDecodeError(f"frame of {len(b)} bytes")
    magic, ver, n = _FRAME_HEAD.unpack_from(b)
    if magic != b"FR" or ver != FRAME_VERSION:
        raise ClockDecodeError(f"frame magic {magic!r} version {ver}, expected b'FR' {FRAME_VERSION}")
    out, i = [], _FRAME_HEAD.size
    try:
        for _ in range(n):
            kl = b[i]
            key = b[i + 1:i + 1 + kl].decode()
            i += 1 + kl
            (ln,) = _ITEM_LEN.unpack_from(b, i)
            i += _ITEM_LEN.size
            if i + ln > len(b):
                raise ClockDecodeError("frame cut short")
            out.append((key, b[i:i + ln]))
            i += ln
    except (IndexError, struct.error, UnicodeDecodeError):
        raise ClockDecodeError("frame cut short") from None
    if i != len(b):
        raise ClockDecodeError(f"frame with {len(b) - i} bytes after its {n} items")
    return out


# ---- ground truth (simulation only) ------------------------------------------------------------
# The bridge publishes the world's true state on ``<clock_key parent>/truth`` (``sim/truth``) at
# every mocap frame, just before that frame's tick: JSON (not the compact mocap codec: it is for
# the flight log and post-mission checks, never for control). Keys: t, step, drone_pos, drone_vel,
# drone_quat (w, x, y, z), weight_pos, wraps, tether_contact, drone_contact, armed, mode, thrust,
# on_stand, diverged (the world's tether integration blew up: the state is not physical).


def truth_key(clock_key: str) -> str:
    """``sim/clock`` -> ``sim/truth``."""
    return clock_key.rstrip("/").rsplit("/", 1)[0] + "/truth"


def _listed(rec: dict) -> dict:
    """The record as it is encoded: every sequence a list of floats."""
    return {k: [float(x) for x in v] if isinstance(v, (list, tuple)) else v for k, v in rec.items()}


#: the slow path's encoder (NaN and infinity as ``json`` writes them), built once
_JSON = json.JSONEncoder(separators=(",", ":")).encode


def encode_truth(rec: dict) -> bytes:
    """Compact JSON of ``rec``. orjson (a few times ``json``'s speed: one record every frame) unless
    it would write ``null``, which it writes for NaN and infinity: then ``json``, which writes
    them as ``NaN`` / ``Infinity`` and reads them back as such (as a None value, too)."""
    r = _listed(rec)
    try:
        out = orjson.dumps(r, option=orjson.OPT_SERIALIZE_NUMPY)
    except TypeError:  # a value orjson does not take
        return _JSON(r).encode()
    return _JSON(r).encode() if b"null" in out else out


def decode_truth(data: bytes | bytearray | memoryview) -> dict:
    b = bytes(data)
    try:
        rec = orjson.loads(b)
    except orjson.JSONDecodeError:  # NaN / Infinity (``encode_truth``'s slow path), or not JSON
        try:
            rec = json.loads(b)
        except ValueError as exc:
            raise ClockDecodeError(f"truth record is not JSON: {exc}") from None
    if not isinstance(rec, dict) or "t" not in rec:
        raise ClockDecodeError("truth record without t")
    return rec
