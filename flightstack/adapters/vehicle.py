"""The MAVSDK 4.1 adapter: the only module that talks to PX4.

What it does and why (see docs/mavlink-zenoh-notes.md for the measured facts):

* Built on MAVSDK's native (ctypes) plugins, not the ``mavsdk.asyncio`` wrappers, for every call
  after discovery: the asyncio wrappers run each call on the loop's *default* executor, where a
  few unanswered 2 s commands stall a setpoint for about a second. Here setpoints have their own
  one-thread executor, the vision estimate its own, and commands (arm, offboard start/stop,
  kill, params) a third. Nothing blocking runs on the event loop.
* Those executors run **daemon** threads, every command is awaited with a timeout
  (``COMMAND_TIMEOUT_S``), and ``close()`` waits for the commands still in flight before it
  destroys MAVSDK. Why (measured here): a native MAVSDK command that is in flight when
  ``Mavsdk.destroy()`` runs never returns, and a ``concurrent.futures`` worker blocked in it is
  joined at interpreter exit, so the process printed its result and then hung for ever (the
  ``offboard_denied`` scenario's 240 s CI hang: the offboard stop after the denied start was
  still in flight when the mission ended).
* For ``udpin://`` URLs the adapter owns the UDP socket (``_RawUdpLink``: MAVSDK on a ``raw://``
  connection, bytes in and out through it, the same datagrams on the same port as MAVSDK's own
  udpin), and the position setpoint and vision streams are the stack's own frames
  (``flightstack.core.mavlink_wire``: the bytes MAVSDK would send, from the stack's component),
  sent on the loop thread with one ``sendto``: a setpoint has left when its call returns, with
  no executor hop, native call or MAVSDK send thread in between (50 setpoints and 40 vision
  estimates a second). The attitude setpoints (the descent, the letdown's load test) are the
  stack's frames too, with the quaternion MAVSDK derives from the Euler angles it is given
  (``mavlink_wire.mavsdk_attitude_quaternion``: MAVSDK's bytes, bit for bit): the simulated
  descents and their fault scenarios were measured with that quaternion. MAVSDK's own re-sends
  of its last offboard setpoint (20 Hz) are dropped at the socket while the stack streams, so
  PX4's offboard-loss failsafe sees the stack's stream; MAVSDK still gets the current setpoint
  before its offboard start, which it requires.
* Where MAVSDK owns the socket (other URLs) setpoints go through MAVSDK on their executor and are
  confirmed *sent* when the adapter can see them: MAVSDK 4.1's setpoint call returns before the
  datagram is on the wire (measured: 150 of 500 calls had not sent it yet when they returned), so
  in lockstep an ack right after the call could overtake the setpoint.
* Telemetry the stack does not read is turned off (``stop_unread_streams``:
  MAV_CMD_SET_MESSAGE_INTERVAL -1 through MAVSDK's ``set_rate_*(-1)``, or by message id where
  MAVSDK has no call; a rate of 0 leaves PX4's default on): PX4's onboard link sends ATTITUDE at
  100 Hz, HIGHRES_IMU and GLOBAL_POSITION_INT at 50, ODOMETRY at 30, VFR_HUD and TIMESYNC at 10,
  two thirds of its messages, and MAVSDK parses every one on the companion computer's CPU. The
  preflight reads LOCAL_POSITION_NED (30 Hz) once, to compare PX4's position with the mocap's,
  then turns it off too (``stop_preflight_streams``).
* Link quality: the stack requests ATTITUDE_QUATERNION at a known rate
  (``request_link_stream``) and counts it by the autopilot's own timestamps
  (``flightstack.mission.health.StreamLossMonitor``): ``link_loss()`` is the fraction lost.
* Telemetry arrives by the plugins' callbacks on MAVSDK's thread and is handed to the loop through
  a ``LoopInbox`` (in order, one wake-up a burst); ``state`` is a plain snapshot with the time of
  each update on the injected clock, so health checks can ask "how old is the flight mode".
* Flight mode comes from telemetry (heartbeats), never from ``offboard.is_active()``, which stays
  True for seconds after a refused start.
* ``action.arm_force()`` is never used: in 4.1.0 it sends the kill command. The forced disarm of a
  hanging vehicle is ``kill()`` (MAV_CMD_COMPONENT_ARM_DISARM p1=0 p2=21196), used only where the
  state machine commands it.
* World ENU <-> PX4 NED only through ``flightstack.core.frames``.
"""

from __future__ import annotations

import asyncio
import math
import queue
import socket
import struct
import threading
import time
from concurrent.futures import Executor, Future
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

from flightstack.adapters.clock import Clock
from flightstack.adapters.loop_inbox import LoopInbox
from flightstack.core.mavlink_wire import (SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED, Mav2Frames,
                                          mavsdk_attitude_quaternion)
from flightstack.mission.health import StreamLossMonitor
from flightstack.core.frames import (
    enu_to_ned,
    ned_to_enu,
    quat_enu_flu_to_ned_frd,
    quat_ned_frd_to_enu_flu,
    quat_to_euler,
    yaw_enu_to_ned,
)

__all__ = ["Vehicle", "VehicleError", "VehicleState", "DaemonExecutor", "COMMAND_TIMEOUT_S", "UNREAD_STREAMS",
           "UNREAD_MESSAGES", "PREFLIGHT_STREAMS", "preload", "MAVSDK_MODULES"]

#: wall seconds a MAVSDK command may take (MAVSDK's own ack timeout and retries are shorter);
#: past it the call is abandoned (its daemon thread cannot keep the process alive)
COMMAND_TIMEOUT_S = 10.0
#: wall seconds ``close()`` waits for commands still in flight before destroying MAVSDK
CLOSE_WAIT_S = 8.0
#: wall seconds a setpoint call waits for its datagram to leave (past it: counted, not an error)
SETPOINT_SENT_TIMEOUT_S = 0.2
#: PX4 streams nobody here reads, and the MAVSDK telemetry calls that set each one's rate (MAVSDK
#: asks for GLOBAL_POSITION_INT at the larger of its position and velocity_ned rates: both go)
UNREAD_STREAMS: dict[str, tuple[str, ...]] = {
    "ATTITUDE": ("set_rate_attitude_euler",),
    "HIGHRES_IMU": ("set_rate_imu",),
    "GLOBAL_POSITION_INT": ("set_rate_velocity_ned", "set_rate_position"),
    "ODOMETRY": ("set_rate_odometry",),
    "VFR_HUD": ("set_rate_fixedwing_metrics",),
}
#: PX4 streams nobody here reads that no MAVSDK telemetry call sets: turned off with
#: MAV_CMD_SET_MESSAGE_INTERVAL (their message ids) through MAVSDK's MAVLink-direct plugin.
#: TIMESYNC: PX4 sends it at 10 Hz on the onboard link; MAVSDK's time sync is off, so it only parses it
UNREAD_MESSAGES: dict[str, int] = {"TIMESYNC": 111}
#: streams only the preflight reads: turned off once it has (``stop_preflight_streams``).
#: LOCAL_POSITION_NED (30 Hz): PX4's local position, compared with the mocap's before arming
PREFLIGHT_STREAMS: dict[str, tuple[str, ...]] = {"LOCAL_POSITION_NED": ("set_rate_position_velocity_ned",)}


class _RawUdpLink:
    """The UDP socket under MAVSDK (``raw://``), as ``udpin://host:port``: bound here, replying to
    whoever was heard last. It reports each outgoing setpoint message to a waiting matcher."""

    def __init__(self, host: str, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.peer: tuple[str, int] | None = None
        self._lock = threading.Lock()
        self._expect: tuple[int, Callable[[bytes], bool], asyncio.AbstractEventLoop, asyncio.Future] | None = None
        self._thread: threading.Thread | None = None
        self.closed = False
        #: MAVSDK's own setpoint messages dropped here (the stack streams its position setpoints
        #: itself; its attitude setpoints go through MAVSDK), counted in ``dropped_mavsdk_setpoints``
        self.drop_mavsdk: frozenset[int] = frozenset()
        #: the last datagram MAVSDK sent before any peer was heard (sent to the first one)
        self._held: bytes | None = None
        self.dropped_mavsdk_setpoints = 0

    def send_own(self, data: bytes) -> bool:
        """The stack's own frame, on the caller's thread; False if there is nobody to send to."""
        peer = self.peer
        if peer is None or self.closed:
            return False
        self.sock.sendto(data, peer)
        return True

    def start(self, deliver: Callable[[bytes], None]) -> None:
        """Deliver what arrives from now on to MAVSDK, on the receiver thread. What came in since
        the socket was bound (``Vehicle.open``) is dropped, as if the socket had been bound now;
        its sender is kept as the peer, and MAVSDK's held datagram (its heartbeat) goes there at
        once."""
        self._drop_backlog()

        def rx() -> None:
            while not self.closed:
                try:
                    data, addr = self.sock.recvfrom(65535)
                except OSError:
                    return
                if addr is None:  # the socket was shut down (close)
                    return
                first = self.peer is None
                self.peer = addr
                if first:
                    with self._lock:
                        held, self._held = self._held, None
                    if held is not None:  # MAVSDK's last word before anyone answered (its heartbeat)
                        try:
                            self.sock.sendto(held, addr)
                        except OSError:
                            pass
                if self.closed:
                    return
                try:
                    deliver(data)
                except Exception:  # MAVSDK destroyed under us: stop quietly
                    return

        self._thread = threading.Thread(target=rx, name="fs-mavlink-rx", daemon=True)
        self._thread.start()

    def _drop_backlog(self) -> None:
        self.sock.setblocking(False)
        try:
            while True:
                _, addr = self.sock.recvfrom(65535)
                self.peer = addr
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            return
        finally:
            self.sock.setblocking(True)
        if self.peer is not None:
            with self._lock:
                held, self._held = self._held, None
            if held is not None:
                try:
                    self.sock.sendto(held, self.peer)
                except OSError:
                    pass

    def send(self, data: bytes) -> None:
        """MAVSDK's thread: put the bytes on the wire (not its setpoints while the stack streams
        its own), then tell a waiting setpoint call."""
        peer = self.peer
        if peer is None or self.closed:
            if not self.closed:
                with self._lock:
                    # kept until the autopilot is heard: a udpin socket has nobody to send to yet,
                    # and MAVSDK's next heartbeat would come a second later (the autopilot greets a
                    # new peer at once: discovery in milliseconds)
                    self._held = bytes(data)
            return
        msgid, payload = _frame(data)
        if msgid in self.drop_mavsdk:
            self.dropped_mavsdk_setpoints += 1
            return
        try:
            self.sock.sendto(data, peer)
        except OSError:
            return
        if self._expect is None or msgid is None:
            return
        with self._lock:
            exp = self._expect
            if exp is None or exp[0] != msgid:
                return
            ok = exp[1](bytes(payload).ljust(64, b"\0"))  # MAVLink 2 trims trailing zero bytes
            if ok:
                self._expect = None
        if ok:
            exp[2].call_soon_threadsafe(lambda f=exp[3]: f.done() or f.set_result(True))

    def expect(self, msgid: int, match: Callable[[bytes], bool]) -> asyncio.Future:
        loop = asyncio.get_running_loop()
        fut = loop.create_future()
        with self._lock:
            self._expect = (msgid, match, loop, fut)
        return fut

    def cancel(self) -> None:
        with self._lock:
            self._expect = None

    def close(self) -> None:
        """Stop receiving (and join the receiver) before MAVSDK is destroyed: a delivery into a
        destroyed MAVSDK crashes the process."""
        self.closed = True
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        try:
            self.sock.close()
        except OSError:
            pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(2.0)


def _frame(data: bytes) -> tuple[int | None, bytes]:
    """The message id and payload of one MAVLink 2 or 1 frame ((None, b"") if it is not one)."""
    if len(data) >= 10 and data[0] == 0xFD:
        return data[7] | (data[8] << 8) | (data[9] << 16), data[10:10 + data[1]]
    if len(data) >= 8 and data[0] == 0xFE:
        return data[5], data[6:6 + data[1]]
    return None, b""


def _parse_udpin(url: str) -> tuple[str, int] | None:
    if not url.startswith("udpin://"):
        return None
    host, _, port = url[len("udpin://"):].rpartition(":")
    try:
        return (host or "0.0.0.0"), int(port)
    except ValueError:
        return None


class DaemonExecutor(Executor):
    """A minimal thread pool of daemon threads (``loop.run_in_executor`` accepts any Executor).

    ``ThreadPoolExecutor`` workers are joined at interpreter exit, so one native call that never
    returns keeps the process alive for ever; these are not joined."""

    def __init__(self, workers: int, name: str) -> None:
        self._q: "queue.SimpleQueue[tuple[Future, Callable[[], Any]] | None]" = queue.SimpleQueue()
        self._shutdown = False
        self._threads = [threading.Thread(target=self._work, name=f"{name}_{i}", daemon=True) for i in range(workers)]
        for t in self._threads:
            t.start()

    def _work(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            fut, fn = item
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except BaseException as exc:  # noqa: BLE001 - handed to the awaiting coroutine
                fut.set_exception(exc)

    def submit(self, fn, /, *args, **kwargs) -> Future:
        if self._shutdown:
            raise RuntimeError("executor shut down")
        fut: Future = Future()
        self._q.put((fut, (lambda: fn(*args, **kwargs))))
        return fut

    def shutdown(self, wait: bool = False, *, cancel_futures: bool = False) -> None:
        self._shutdown = True
        for _ in self._threads:
            self._q.put(None)


_LOG_ROUTED = False
#: MAVSDK's warning when the raw bytes' subscriber comes before the ``raw://`` connection
_RAW_SUBSCRIBED_FIRST = "No raw connection available. Subscription will only receive bytes after"


#: the MAVSDK modules ``Vehicle`` imports when it first needs them (``connect``, the streams'
#: commands, the setpoints MAVSDK sends)
MAVSDK_MODULES = ("mavsdk.asyncio", "mavsdk.logging", "mavsdk.plugins.action", "mavsdk.plugins.mocap",
                  "mavsdk.plugins.offboard", "mavsdk.plugins.param", "mavsdk.plugins.telemetry",
                  "mavsdk.plugins.mavlink_direct")


def preload() -> None:
    """Import MAVSDK now (about 40 ms, its native library's bindings and plugins), not in
    ``connect``: a caller with time to spare before it connects (``sim-mission`` while the
    bridge boots) takes them off the wait that follows."""
    import importlib

    for name in MAVSDK_MODULES:
        importlib.import_module(name)


def _route_mavsdk_log() -> None:
    """MAVSDK's own log goes to stdout by default, which would break the CLI's last JSON line:
    warnings and errors go to stderr, debug and info are dropped."""
    global _LOG_ROUTED
    if _LOG_ROUTED:
        return
    import sys

    from mavsdk.logging import LogLevel, log_subscribe

    def handler(level, message, file, line) -> bool:
        if message.startswith(_RAW_SUBSCRIBED_FIRST):
            return True  # the order ``Vehicle.connect`` chose on purpose (the raw link's subscriber first)
        if level >= LogLevel.WARN:
            print(f"mavsdk {level.name.lower()}: {message}", file=sys.stderr, flush=True)
        return True

    try:
        log_subscribe(handler)
        _LOG_ROUTED = True
    except Exception:
        pass


class VehicleError(RuntimeError):
    """A vehicle operation failed; the message names the operation and PX4's answer."""


@dataclass
class VehicleState:
    connected: bool = False
    armed: bool | None = None
    flight_mode: str = "UNKNOWN"
    in_air: bool | None = None
    landed_state: str = "UNKNOWN"
    position_enu: tuple[float, float, float] | None = None
    velocity_enu: tuple[float, float, float] | None = None
    attitude_enu_flu: tuple[float, float, float, float] | None = None
    updated: dict[str, float] = field(default_factory=dict)

    def age(self, key: str, now: float) -> float:
        t = self.updated.get(key)
        return math.inf if t is None else now - t

    def as_dict(self) -> dict[str, Any]:
        return {"connected": self.connected, "armed": self.armed, "flight_mode": self.flight_mode,
                "in_air": self.in_air, "landed_state": self.landed_state,
                "position_enu": self.position_enu, "velocity_enu": self.velocity_enu,
                "attitude_enu_flu": self.attitude_enu_flu}


class Vehicle:
    """One PX4 vehicle over MAVSDK. Create, ``await connect()``, use, ``await close()``."""

    def __init__(self, url: str, clock: Clock, on_telemetry: Callable[[str, dict], None] | None = None,
                 inline_setpoints: bool = False) -> None:
        self.url = url
        #: where MAVSDK owns the socket: its setpoint calls encode and send one datagram and wait
        #: for no answer; inline, they skip the executor's thread hop. Off by default (own
        #: executor). Where the adapter owns the socket the stack sends its own frames instead.
        self.inline_setpoints = inline_setpoints
        self.clock = clock
        self.state = VehicleState()
        self.on_telemetry = on_telemetry
        self._setpoint_pool = DaemonExecutor(1, "fs-setpoint")
        self._vision_pool = DaemonExecutor(1, "fs-vision")
        self._command_pool = DaemonExecutor(2, "fs-command")
        self._in_flight: set[asyncio.Future] = set()
        #: ATTITUDE_QUATERNION counted by its own timestamps: the link's quality
        self.link = StreamLossMonitor(50.0)
        self.link_stream_hz: float | None = None  # the rate requested, once it was accepted
        self._mavsdk = None
        self._raw: _RawUdpLink | None = None
        self.setpoints_unconfirmed = 0
        self._system = None
        self._plugins: dict[str, Any] = {}
        self._subs: list[tuple[Any, str, Any]] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self.setpoints_sent = 0
        #: the stack's own frames (where the adapter owns the socket), their target and time base
        self._frames: Mav2Frames | None = None
        self._target: tuple[int, int] = (1, 1)
        self._boot = time.monotonic()
        #: the last setpoint as a MAVSDK call: given to MAVSDK before its offboard start
        self._last_setpoint_call: Callable[[], Any] | None = None
        #: MAVSDK and the socket being made (``open``)
        self._opening: asyncio.Future | None = None
        #: resolved by the next telemetry update (``state_changed``)
        self._changed: asyncio.Future | None = None

    # ---------------------------------------------------------------- connection
    def open(self) -> asyncio.Future:
        """Make MAVSDK and, for a ``udpin://`` URL, bind the adapter's socket, without a byte to
        or from the autopilot yet: what ``connect`` needs before it can discover, done ahead of
        it (``flightstack run``'s preflight starts it before its mocap window). The native
        MAVSDK is built on a worker thread (tens of ms). Nothing is read from the socket until
        ``connect``, which drops what came in meanwhile (``_RawUdpLink.start``), so MAVSDK sees
        what it would have seen had the socket been bound there; only the sender is kept, so
        MAVSDK's first heartbeat reaches it at once (the autopilot greets a new peer: discovery
        in milliseconds, not at its next periodic message). Other URLs are connected in
        ``connect``: MAVSDK talks on them from the moment they are added. Returns the one
        opening's future (a failure is kept, and raised by ``connect``)."""
        if self._opening is None:
            self._opening = asyncio.ensure_future(self._open())
        return self._opening

    async def _open(self) -> None:
        from mavsdk.asyncio import ComponentType, Configuration, Mavsdk

        self._loop = asyncio.get_running_loop()
        _route_mavsdk_log()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = await self._loop.run_in_executor(self._command_pool, Mavsdk, cfg)
        udpin = _parse_udpin(self.url)
        native = getattr(self._mavsdk, "_mavsdk", None)
        if udpin is None or not hasattr(native, "subscribe_raw_bytes_to_be_sent"):
            return
        try:
            self._raw = _RawUdpLink(*udpin)
        except OSError as exc:
            raise VehicleError(f"vehicle: cannot open {self.url}: {exc}") from None
        # the outgoing bytes' subscriber first, then the connection: MAVSDK sends its first
        # heartbeat as the raw connection is added, and with no subscriber yet that send fails
        # ("mavsdk error: Sending message failed" on stderr, every run). MAVSDK notes the order
        # with a warning, which ``_route_mavsdk_log`` leaves out
        native.subscribe_raw_bytes_to_be_sent(self._raw.send)
        try:
            await self._mavsdk.add_any_connection("raw://")
        except Exception as exc:  # MavsdkConnectionError
            raise VehicleError(f"vehicle: cannot open {self.url}: {exc}") from None

    async def connect(self, timeout_s: float = 5.0) -> None:
        """Discover the autopilot on ``url``; raise ``VehicleError`` naming the URL on timeout."""
        await self.open()
        if self._raw is not None:
            self._raw.start(self._mavsdk._mavsdk.pass_received_raw_bytes)
        else:
            try:
                await self._mavsdk.add_any_connection(self.url)
            except Exception as exc:  # MavsdkConnectionError
                raise VehicleError(f"vehicle: cannot open {self.url}: {exc}") from None
        system = await self._mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            raise VehicleError(f"vehicle: no vehicle answered on {self.url} within {timeout_s:g} s "
                               "(no autopilot heartbeat: is the bridge or PX4 running, on that port?)")
        self._system = system._system  # the native system: plugins below are the native ones
        sysid = int(self._system.get_system_id())
        self._target = (sysid, 1)  # the autopilot (MAV_COMP_ID_AUTOPILOT1)
        if self._raw is not None:
            self._frames = Mav2Frames(sysid)  # the companion computer is a component of that system
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mocap import Mocap
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry

        raw = self._system
        self._plugins = {"telemetry": Telemetry(raw), "action": Action(raw), "offboard": Offboard(raw),
                         "mocap": Mocap(raw), "param": Param(raw)}
        self.state.connected = True
        self.state.updated["connected"] = self.clock.now()
        self._subscribe()

    def _subscribe(self) -> None:
        tel = self._plugins["telemetry"]
        inbox = LoopInbox(self._loop)  # a telemetry burst (one bridge or PX4 cycle) wakes the loop once

        def hand(key: str, convert: Callable[[Any], dict]):
            def cb(data, _ud=None):
                try:
                    values = convert(data)
                except Exception:  # a conversion bug must not kill MAVSDK's thread
                    return
                inbox.post(self._update, key, values)
            return cb

        def pv(d):
            p = d.position
            v = d.velocity
            return {"position_enu": ned_to_enu((p.north_m, p.east_m, p.down_m)),
                    "velocity_enu": ned_to_enu((v.north_m_s, v.east_m_s, v.down_m_s))}

        def att(q):
            return {"attitude_enu_flu": quat_ned_frd_to_enu_flu((q.w, q.x, q.y, q.z)),
                    "timestamp_s": float(getattr(q, "timestamp_us", 0) or 0) * 1e-6}

        for name, conv in [
            ("armed", lambda a: {"armed": bool(a)}),
            ("flight_mode", lambda m: {"flight_mode": getattr(m, "name", str(m))}),
            ("in_air", lambda a: {"in_air": bool(a)}),
            ("landed_state", lambda s: {"landed_state": getattr(s, "name", str(s))}),
            ("position_velocity_ned", pv),
            ("attitude_quaternion", att),
        ]:
            handle = getattr(tel, f"subscribe_{name}")(hand(name, conv))
            self._subs.append((tel, name, handle))

    def _update(self, key: str, values: dict) -> None:
        for k, v in values.items():
            if k == "timestamp_s":  # the autopilot's time_boot_ms: counts the link's losses
                if v > 0.0:
                    self.link.on_message(v)
                continue
            setattr(self.state, k, v)
        self.state.updated[key] = self.clock.now()
        if self.on_telemetry is not None:
            self.on_telemetry(key, values)
        changed = self._changed
        if changed is not None and not changed.done():
            changed.set_result(None)

    async def state_changed(self, timeout_s: float) -> None:
        """Return at the next telemetry update of ``state`` (on the loop), or after ``timeout_s``:
        a wait for a state by telemetry (armed, the flight mode) ends when it comes, not at the
        next poll."""
        if self._changed is None or self._changed.done():
            self._changed = asyncio.get_running_loop().create_future()
        await asyncio.wait({self._changed}, timeout=max(0.0, timeout_s))

    @property
    def connected(self) -> bool | None:
        """Whether MAVSDK still hears the autopilot's heartbeat (it gives up after 3 s without
        one); None before ``connect()`` found a vehicle. A plain read, for the mission's link
        check on every control step."""
        if self._system is None:
            return None
        return bool(self._system.is_connected())

    async def is_connected(self) -> bool:
        ok = self.connected is True
        if self._system is not None:
            self.state.connected = ok
        return ok

    async def close(self) -> None:
        """Unsubscribe, wait (at most ``CLOSE_WAIT_S``) for commands still in flight, destroy MAVSDK."""
        if self._opening is not None:  # an opening still under way ends first (its failure is connect's)
            await asyncio.wait({self._opening})
            if not self._opening.cancelled():
                self._opening.exception()  # retrieved: connect reported it, or nobody connected
        if self._in_flight:
            await asyncio.wait(set(self._in_flight), timeout=CLOSE_WAIT_S)
        for plugin, name, handle in self._subs:
            try:
                getattr(plugin, f"unsubscribe_{name}")(handle)
            except Exception:
                pass
        self._subs.clear()
        if self._raw is not None:
            self._raw.cancel()
            self._raw.close()
        if self._mavsdk is not None:
            try:
                self._mavsdk.destroy()
            except Exception:
                pass
        for pool in (self._setpoint_pool, self._vision_pool, self._command_pool):
            pool.shutdown(wait=False, cancel_futures=True)

    # ---------------------------------------------------------------- commands
    async def _command(self, what: str, fn: Callable[[], Any], timeout_s: float = COMMAND_TIMEOUT_S) -> Any:
        """One blocking MAVSDK call on the command threads, awaited at most ``timeout_s``.

        The call's future is tracked until the native call really returns (a cancelled or timed
        out await does not stop it), so ``close()`` can wait for it before destroying MAVSDK."""
        loop = asyncio.get_running_loop()
        fut = loop.run_in_executor(self._command_pool, fn)
        self._in_flight.add(fut)
        fut.add_done_callback(self._command_done)
        try:
            return await asyncio.wait_for(asyncio.shield(fut), timeout_s)
        except asyncio.TimeoutError:
            raise VehicleError(f"vehicle: {what} failed: no answer within {timeout_s:g} s") from None
        except Exception as exc:  # (CancelledError is not an Exception: a cancelled await propagates)
            raise VehicleError(f"vehicle: {what} failed: {exc}") from None

    def _command_done(self, fut: asyncio.Future) -> None:
        self._in_flight.discard(fut)
        if not fut.cancelled():
            fut.exception()  # retrieved: an abandoned (timed out) call's error is not "never retrieved"

    @property
    def commands_in_flight(self) -> int:
        return len(self._in_flight)

    async def request_link_stream(self, hz: float, window_s: float = 1.0) -> None:
        """Ask the autopilot for ATTITUDE_QUATERNION at ``hz`` (MAV_CMD_SET_MESSAGE_INTERVAL):
        the stream whose losses ``link_loss`` counts. Raises ``VehicleError`` if refused."""
        await self._command(f"setting the attitude stream to {hz:g} Hz",
                            lambda: self._plugins["telemetry"].set_rate_attitude_quaternion(float(hz)))
        self.link = StreamLossMonitor(hz, window_s)
        self.link_stream_hz = float(hz)

    async def _command_long(self, what: str, command: int, *params: float, timeout_s: float = COMMAND_TIMEOUT_S) -> int:
        """A COMMAND_LONG to the autopilot through MAVSDK's MAVLink-direct plugin, for commands
        MAVSDK has no call for; the ack's result (0: accepted, -1: no result in the ack).
        Raises ``VehicleError`` when no ack comes."""
        import json

        from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage

        if "mavlink_direct" not in self._plugins:
            self._plugins["mavlink_direct"] = MavlinkDirect(self._system)
        md = self._plugins["mavlink_direct"]
        sysid, compid = self._target
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        fields = {"target_system": sysid, "target_component": compid, "command": int(command), "confirmation": 0,
                  **{f"param{i + 1}": v for i, v in enumerate(p)}}
        ack = await self._command(what, lambda: md.send_command(
            MavlinkMessage("COMMAND_LONG", 0, 0, sysid, compid, json.dumps(fields))), timeout_s=timeout_s)
        try:
            return int(json.loads(ack.fields_json).get("result", -1))
        except (ValueError, TypeError, AttributeError):
            return -1

    async def request_heartbeat(self) -> bool:
        """Ask the autopilot for a HEARTBEAT now (MAV_CMD_REQUEST_MESSAGE 0, through MAVSDK's
        MAVLink-direct plugin): armed state and flight mode come only with heartbeats, 1 Hz on
        PX4, and the preflight need not wait up to a second for the first one after its
        subscriptions. True if the autopilot accepted; best effort (the 1 Hz one comes anyway)."""
        try:
            return await self._command_long("requesting a heartbeat", 512, 0.0, timeout_s=2.0) == 0
        except VehicleError:
            return False

    async def _stop_streams(self, streams: dict[str, tuple[str, ...]], messages: dict[str, int]) -> list[str]:
        """Turn off ``streams`` (MAVSDK telemetry rate calls, each given -1) and ``messages``
        (MAV_CMD_SET_MESSAGE_INTERVAL -1 by message id); returns the refusals, each with PX4's answer."""
        tel = self._plugins["telemetry"]

        async def stop(name: str, calls: tuple[str, ...]) -> str | None:
            try:
                for call in calls:
                    await self._command(f"turning off {name}", lambda c=call: getattr(tel, c)(-1.0))
            except VehicleError as exc:
                return f"{name}: {str(exc).removeprefix('vehicle: ')}"
            return None

        async def stop_message(name: str, msg_id: int) -> str | None:
            try:
                result = await self._command_long(f"turning off {name}", 511, float(msg_id), -1.0)
            except VehicleError as exc:
                return f"{name}: {str(exc).removeprefix('vehicle: ')}"
            return None if result == 0 else f"{name}: refused (MAV_RESULT {result})"

        refused = await asyncio.gather(*(stop(n, c) for n, c in streams.items()),
                                       *(stop_message(n, i) for n, i in messages.items()))
        return [r for r in refused if r is not None]

    async def stop_unread_streams(self) -> list[str]:
        """Turn off every stream of ``UNREAD_STREAMS`` and ``UNREAD_MESSAGES``; returns the ones
        the autopilot refused (each with PX4's answer). Not a safety matter: a refusal only costs
        CPU and bandwidth."""
        return await self._stop_streams(UNREAD_STREAMS, UNREAD_MESSAGES)

    async def stop_preflight_streams(self) -> list[str]:
        """Turn off ``PREFLIGHT_STREAMS`` once the preflight has read them; returns the refusals."""
        return await self._stop_streams(PREFLIGHT_STREAMS, {})

    def link_loss(self) -> float | None:
        """Fraction of the requested attitude stream lost over the last window (None: too early)."""
        return self.link.loss() if self.link_stream_hz is not None else None

    async def get_param_float(self, name: str) -> float:
        return float(await self._command(f"reading parameter {name}", lambda: self._plugins["param"].get_param_float(name)))

    async def set_param_float(self, name: str, value: float) -> None:
        await self._command(f"setting parameter {name}", lambda: self._plugins["param"].set_param_float(name, float(value)))

    async def get_param_int(self, name: str) -> int:
        return int(await self._command(f"reading parameter {name}", lambda: self._plugins["param"].get_param_int(name)))

    async def arm(self) -> None:
        await self._command("arm", lambda: self._plugins["action"].arm())

    async def disarm(self) -> None:
        await self._command("disarm", lambda: self._plugins["action"].disarm())

    async def kill(self) -> None:
        """PX4's forced disarm (MAV_CMD_COMPONENT_ARM_DISARM p2=21196): motors off, in the air too."""
        await self._command("kill (forced disarm)", lambda: self._plugins["action"].kill())

    async def land(self) -> None:
        """PX4's AUTO.LAND: descend at MPC_LAND_SPEED until its land detector declares landed, then
        disarm after COM_DISARM_LAND (needs a local position: the vision stream must go on)."""
        await self._command("land", lambda: self._plugins["action"].land())

    async def offboard_start(self) -> None:
        last = self._last_setpoint_call
        if self._frames is not None and last is not None:
            # MAVSDK starts offboard only once it has a setpoint of its own: the stack's last one
            # (its re-sends are dropped at the socket)
            await self._command("offboard start (MAVSDK's setpoint)", last)
        await self._command("offboard start", lambda: self._plugins["offboard"].start())

    async def offboard_stop(self) -> None:
        """Leave offboard; MAVSDK asks PX4 for HOLD and stops re-sending the last setpoint."""
        await self._command("offboard stop", lambda: self._plugins["offboard"].stop())

    # ---------------------------------------------------------------- setpoints
    async def set_position_velocity(self, pos_enu: Sequence[float], vel_enu: Sequence[float], yaw_enu: float,
                                    acc_enu: Sequence[float] | None = None) -> None:
        """Position + velocity (+ acceleration feed-forward when given) setpoint, world ENU in."""
        n, e, d = enu_to_ned(pos_enu)
        vn, ve, vd = enu_to_ned(vel_enu)
        yaw_deg = math.degrees(yaw_enu_to_ned(yaw_enu))
        acc = enu_to_ned(acc_enu) if acc_enu is not None else None
        off = self._plugins["offboard"]

        def call():
            # MAVSDK's objects are made only when MAVSDK sends: with the stack's own frames that is
            # once, at the offboard start, not at every control step
            from mavsdk.plugins.offboard import AccelerationNed, PositionNedYaw, VelocityNedYaw

            p = PositionNedYaw(n, e, d, yaw_deg)
            v = VelocityNedYaw(vn, ve, vd, yaw_deg)
            if acc is None:
                return off.set_position_velocity_ned(p, v)
            return off.set_position_velocity_acceleration_ned(p, v, AccelerationNed(*acc))

        if self._frames is not None:
            self._own_setpoint(self._frames.position_target(self._boot_ms(), self._target, (n, e, d), (vn, ve, vd),
                                                            math.radians(yaw_deg), acc), call)
            return
        want = struct.pack("<6f", n, e, d, vn, ve, vd)  # x y z vx vy vz, as the message carries them

        def match(payload: bytes) -> bool:
            return payload[4:28] == want

        await self._setpoint(call, (SET_POSITION_TARGET_LOCAL_NED, match))

    async def set_attitude(self, quat_enu_flu: Sequence[float], thrust: float) -> None:
        from mavsdk.plugins.offboard import Attitude

        q_ned = quat_enu_flu_to_ned_frd(quat_enu_flu)
        roll, pitch, yaw = quat_to_euler(q_ned)
        a = Attitude(math.degrees(roll), math.degrees(pitch), math.degrees(yaw), float(min(1.0, max(0.0, thrust))))
        off = self._plugins["offboard"]
        if self._frames is not None:
            # the stack's own frame, with the quaternion MAVSDK would derive from these angles
            q_mavsdk = mavsdk_attitude_quaternion(a.roll_deg, a.pitch_deg, a.yaw_deg)
            self._own_setpoint(self._frames.attitude_target(self._boot_ms(), self._target, q_mavsdk, a.thrust_value),
                               lambda: off.set_attitude(a))
            return
        want_thrust = struct.pack("<f", a.thrust_value)

        def match(payload: bytes) -> bool:  # q[4] then three rates, then thrust
            if payload[32:36] != want_thrust:
                return False
            q = struct.unpack_from("<4f", payload, 4)
            return abs(sum(x * y for x, y in zip(q, q_ned))) > 1.0 - 1e-4  # MAVSDK re-derives q from Euler

        await self._setpoint(lambda: off.set_attitude(a), (SET_ATTITUDE_TARGET, match))

    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._boot) * 1000.0)

    def _send_own(self, frame: bytes, what: str) -> None:
        """One of the stack's own frames out now, or ``VehicleError`` naming ``what`` was not sent."""
        try:
            sent = self._raw.send_own(frame)
        except OSError as exc:
            raise VehicleError(f"vehicle: {what} not sent: {exc}") from None
        if not sent:
            raise VehicleError(f"vehicle: {what} not sent: no autopilot heard on the link yet")

    def _own_setpoint(self, frame: bytes, mavsdk_call: Callable[[], Any]) -> None:
        """One of the stack's own setpoint frames out now (``mavsdk_call``: the same setpoint for
        MAVSDK, kept for its offboard start)."""
        self._send_own(frame, "setpoint")
        self._raw.drop_mavsdk = frozenset({SET_POSITION_TARGET_LOCAL_NED, SET_ATTITUDE_TARGET})
        self._last_setpoint_call = mavsdk_call
        self.setpoints_sent += 1

    async def _setpoint(self, fn: Callable[[], Any], sent: tuple[int, Callable[[bytes], bool]] | None = None) -> None:
        """One setpoint; with the adapter's own socket, returns once the datagram with these values left."""
        raw = self._raw
        waiter = raw.expect(*sent) if (raw is not None and sent is not None) else None
        try:
            if self.inline_setpoints:
                fn()
            else:
                await asyncio.get_running_loop().run_in_executor(self._setpoint_pool, fn)
        except Exception as exc:
            if waiter is not None:
                raw.cancel()
            raise VehicleError(f"vehicle: setpoint refused: {exc}") from None
        if waiter is not None and not waiter.done():
            # bounded by a timer on the waiter itself (``wait_for`` would make a task per setpoint)
            timer = asyncio.get_running_loop().call_later(SETPOINT_SENT_TIMEOUT_S,
                                                          lambda: waiter.done() or waiter.set_result(False))
            try:
                seen = await waiter
            finally:
                timer.cancel()
            if not seen:
                raw.cancel()
                self.setpoints_unconfirmed += 1
        self.setpoints_sent += 1

    def send_vision(self, pos_enu: Sequence[float], quat_enu_flu: Sequence[float]) -> asyncio.Future:
        """Forward a mocap pose as VISION_POSITION_ESTIMATE (EKF2 fuses it; MOCAP-marked odometry it
        does not): the stack's own frame, sent now, where the adapter owns the socket, else
        MAVSDK's call on the vision executor. Returns a future of the send (already done for the
        own frame): await it, or watch it as the forwarder does, without a task per send."""
        n, e, d = enu_to_ned(pos_enu)
        roll, pitch, yaw = quat_to_euler(quat_enu_flu_to_ned_frd(quat_enu_flu))
        loop = asyncio.get_running_loop()
        if self._frames is not None:  # the stack's own frame, sent now: a future already done
            fut = loop.create_future()
            try:
                self._send_own(self._frames.vision_position(time.time_ns() // 1000, (n, e, d), roll, pitch, yaw),
                               "vision estimate")
                fut.set_result(None)
            except VehicleError as exc:
                fut.set_exception(exc)
            return fut
        from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate

        msg = VisionPositionEstimate(0, PositionBody(n, e, d), AngleBody(roll, pitch, yaw), Covariance([math.nan]))
        mocap = self._plugins["mocap"]
        return loop.run_in_executor(self._vision_pool, lambda: mocap.set_vision_position_estimate(msg))
