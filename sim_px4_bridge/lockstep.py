"""The bridge's clock: pacing to ``--speed`` and the lockstep handshake with a flight stack.

The bridge owns time. Physics, the PX4 emulation, MAVLink telemetry and mocap advance together
in fixed steps of ``1 / physics_hz`` simulated seconds. Each mocap frame (every capture time of
``[mocap] rate_hz``, 100 Hz nominal, plus ``[mocap] latency_s``: the step its samples are
released, ``sim_px4_bridge.mocap_publisher.MocapStream.step``) the bridge publishes a *tick* on
``[mocap] clock_key`` (``sim/clock``), after that frame's mocap samples, on the same Zenoh session,
and then the whole frame (samples, ground truth, tick) once more as one message on
``<clock_key>/frame``: a flight stack in lockstep subscribes to that one key, so a frame costs it
one Zenoh callback and one hand-over to its loop (``flightstack.adapters.mocap_ingest``, ``frames``).

Protocol (the client side, payload formats and a helper are in ``flightstack/core/sim_clock.py``):

1. *Free running.* Until a flight stack acks, the bridge runs paced by ``--speed`` and ticks
   carry ``lockstep = False``. A MAVSDK script that never acks is never waited for. Tick 0
   (t = 0, with the mocap of t = 0) is published before the first step; with
   ``--wait-for-ack S`` the bridge holds at t = 0, re-announcing tick 0 every 0.25 s and at
   once when a subscriber on the clock key appears (Zenoh's matching status), until the first
   ack (or S wall seconds): then every run starts at the same simulated instant.
2. *Engaged.* The first ack on ``<clock_key>/ack`` (``sim/clock/ack``) engages lockstep. From
   then on, after publishing tick N the bridge does not step physics until it holds an ack with
   ``step >= N``. The flight stack acks a tick only after it has sent the MAVLink setpoints that
   the tick's data called for; the bridge reads its MAVLink socket after seeing the ack, so a
   setpoint always takes effect at the same simulated time, run after run, however loaded the
   machine is (reproducible from a seed).
3. While waiting the bridge keeps serving MAVLink (commands, parameters, heartbeats on the wall
   clock), so a flight stack may await ``action.arm()`` before it acks.
4. *Timeout.* No ack within ``--lockstep-timeout`` wall seconds (default 5): the bridge logs
   ``lockstep: no ack for tick N within T s; running free``, counts it (``timeouts`` in the
   1 Hz summary and the stats) and disengages until the next ack re-engages it.
5. *Leaving.* An ack with ``FLAG_ACK_LEAVING`` disengages at once.
6. *Acks by UDP.* Acks also come as UDP datagrams (the same 20 bytes) to a loopback port the
   bridge binds for them (``LockstepServer(udp_port=0)``: a free one; ``sim-px4-bridge
   --no-udp-acks``: none). Each frame message names it (the ``<clock_key>/ack/udp`` item before
   the tick, ``flightstack.core.sim_clock.encode_ack_address``), and so does the ready report
   (``ack_udp_port``). The bridge's ``select`` waits on that socket directly, so a UDP ack wakes
   it with no Zenoh hop and no hand-over from a callback thread; a Zenoh ack wakes it through
   ``wake_fd``. Both are the same ack, handled the same way; a lockstep flight is the same
   with either (``tests/integration/test_bridge_lockstep.py``).

For a reproducible mission the flight stack must make everything it sends a function of the
ticks it has seen, and must not ack a tick while a MAVLink command it decided on at that tick
is still unsent (awaiting a MAVSDK command's result before acking is the simple rule: the
bridge answers commands while it waits). Acks may be batched: an ack of step N covers every
tick up to N.

Pacing: with ``--speed S > 0`` simulated time never runs ahead of ``S x`` the wall time since
the run (re)anchored; when the bridge falls more than ``REANCHOR_S`` behind (a slow machine, a
lockstep wait) it re-anchors instead of rushing to catch up. ``--speed 0`` runs as fast as it
can. Lockstep only ever slows the bridge down: it never runs faster than ``--speed``.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from typing import Any, Callable

from flightstack.core.sim_clock import ClockTick, ack_key, decode_ack, encode_tick
from flightstack.core.zenoh_config import in_order

__all__ = ["Pacer", "LockstepServer", "REANCHOR_S"]

REANCHOR_S = 0.1


class Pacer:
    """Maps simulated time to the wall time it may be reached at (``speed`` x real time)."""

    def __init__(self, speed: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.speed = speed
        self.clock = clock
        self._wall0: float | None = None
        self._sim0 = 0.0
        self.reanchors = 0

    def anchor(self, t_sim: float) -> None:
        self._wall0 = self.clock()
        self._sim0 = t_sim

    def wall_offset_s(self) -> float:
        """Wall clock minus simulated time at speed 1 (0 before the first anchor): what turns a
        simulated instant into the wall instant it is paced to."""
        return 0.0 if self._wall0 is None else self._wall0 - self._sim0

    def wait_s(self, t_sim_next: float) -> float:
        """Wall seconds to wait before stepping to ``t_sim_next`` (0: go now)."""
        if self.speed <= 0.0:
            return 0.0
        if self._wall0 is None:
            self.anchor(t_sim_next)
            return 0.0
        due = self._wall0 + (t_sim_next - self._sim0) / self.speed
        now = self.clock()
        if now - due > REANCHOR_S:  # far behind: do not sprint to catch up
            self.reanchors += 1
            self.anchor(t_sim_next)
            return 0.0
        return max(0.0, due - now)


class LockstepServer:
    """The bridge side of the handshake. ``on_ack`` may be called from a Zenoh thread.

    ``wake_fd`` becomes readable when a Zenoh ack arrives, so the bridge's ``select`` on its
    MAVLink socket wakes at once. With ``udp_port`` (0: any free one) acks also come as UDP
    datagrams to ``127.0.0.1:ack_port``: the bridge selects on ``ack_fd`` too and reads them with
    ``read_udp_acks`` on its own thread.
    """

    def __init__(self, timeout_s: float = 5.0, enabled: bool = True,
                 log: Callable[[str], None] = print, udp_port: int | None = None) -> None:
        self.timeout_s = timeout_s
        self.enabled = enabled
        self.log = log
        self._lock = threading.Lock()
        self.engaged = False
        self.acked_step = -1
        self.acks = 0
        self.timeouts = 0
        self.wait_wall_s = 0.0
        self.waits = 0
        self.bad_acks = 0
        self._r, self._w = os.pipe()
        os.set_blocking(self._r, False)
        os.set_blocking(self._w, False)
        self._waiting_since: float | None = None
        self._waiting_step = -1
        #: the UDP ack socket (None: Zenoh acks only), and the acks that came by it
        self._udp: socket.socket | None = None
        self.udp_acks = 0
        if udp_port is not None:
            self._udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                self._udp.bind(("127.0.0.1", udp_port))
            except OSError:
                self._udp.close()
                raise
            self._udp.setblocking(False)

    @property
    def wake_fd(self) -> int:
        return self._r

    @property
    def ack_port(self) -> int | None:
        """The loopback UDP port acks may come to (None: Zenoh acks only)."""
        return None if self._udp is None else self._udp.getsockname()[1]

    @property
    def ack_fd(self) -> int | None:
        """The UDP ack socket's descriptor, for the bridge's ``select`` (None: no UDP acks)."""
        return None if self._udp is None else self._udp.fileno()

    def read_udp_acks(self) -> int:
        """Handle every ack datagram waiting on the UDP socket (the bridge's thread); how many."""
        n = 0
        sock = self._udp
        if sock is None:
            return 0
        while True:
            try:
                data = sock.recv(64)
            except (BlockingIOError, InterruptedError):
                return n
            except OSError:  # e.g. a refused datagram reported on the socket: nothing to read
                return n
            self.udp_acks += 1
            self._handle(data, "by UDP")
            n += 1

    def on_ack(self, data: bytes) -> None:
        """A Zenoh ack (on Zenoh's thread): handled, and the bridge's ``select`` woken."""
        self._handle(data, "on Zenoh")
        self.wake()

    def _handle(self, data: bytes, via: str) -> None:
        try:
            ack = decode_ack(data)
        except ValueError:
            self.bad_acks += 1
            return
        with self._lock:
            self.acks += 1
            if ack.leaving:
                if self.engaged:
                    self.log(f"lockstep: flight stack left at step {ack.step}; running free")
                self.engaged = False
            else:
                if not self.engaged and self.enabled:
                    self.engaged = True
                    self.log(f"lockstep: engaged (first ack for step {ack.step}, t={ack.t:.3f} s, {via})")
                self.acked_step = max(self.acked_step, ack.step)

    def wake(self) -> None:
        """Make ``wake_fd`` readable (from any thread): the bridge's ``select`` returns at once."""
        try:
            os.write(self._w, b"w")
        except (BlockingIOError, OSError):
            pass

    def drain_wake(self) -> None:
        try:
            while os.read(self._r, 4096):
                pass
        except (BlockingIOError, OSError):
            pass

    def must_wait(self, step: int, now: float) -> bool:
        """Whether the bridge must hold before stepping past tick ``step`` (handles the timeout)."""
        with self._lock:
            if not self.engaged or self.acked_step >= step:
                if self._waiting_since is not None:
                    self.wait_wall_s += now - self._waiting_since
                    self._waiting_since = None
                return False
            if self._waiting_since is None or self._waiting_step != step:
                if self._waiting_since is not None:
                    self.wait_wall_s += now - self._waiting_since
                self._waiting_since = now
                self._waiting_step = step
                self.waits += 1
                return True
            if now - self._waiting_since > self.timeout_s:
                self.timeouts += 1
                self.engaged = False
                self.wait_wall_s += now - self._waiting_since
                self._waiting_since = None
                self.log(f"lockstep: no ack for tick {step} within {self.timeout_s:g} s; running free "
                         f"until the flight stack acks again (timeouts: {self.timeouts})")
                return False
            return True

    def tick_payload(self, step: int, t: float, speed: float, final: bool = False) -> bytes:
        with self._lock:
            engaged = self.engaged
        return encode_tick(ClockTick(step=step, t=t, speed=speed, lockstep=engaged, final=final))

    def close(self) -> None:
        for fd in (self._r, self._w):
            try:
                os.close(fd)
            except OSError:
                pass
        if self._udp is not None:
            self._udp.close()


def subscribe_acks(session: Any, clock_key: str, server: LockstepServer) -> Any:
    """Declare the ack subscriber on a Zenoh session (the callback runs on a Zenoh thread)."""
    return session.declare_subscriber(ack_key(clock_key), in_order(lambda sample: server.on_ack(sample.payload.to_bytes())))
