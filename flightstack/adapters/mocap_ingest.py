"""Mocap over Zenoh into the asyncio loop, and the drone's pose on to PX4 as a vision estimate.

Why this shape: Zenoh 1.10's Python API has no asyncio; a subscriber's callback runs on a Zenoh
thread. That callback does the least possible (copy the bytes, read the arrival time) and posts
the sample to the ingest's one inbox (``flightstack.adapters.loop_inbox``); decoding, validation
and the Kalman filter run on the loop, so the estimators need no locks. One inbox for every key
(the bodies, the clock ticks, the ground truth) keeps their arrival order, and a frame's samples
and its tick, published together, cost the loop one wake-up instead of one each. The session is
loopback-only (the bridge's
``flightstack.core.zenoh_config``): peer mode, no scouting, connect to the one endpoint.

In simulation on the bridge's clock (``--clock sim``: ``frames``) the ingest subscribes to one key,
the bridge's frame messages (``flightstack.core.sim_clock.frame_key``: a frame's samples, ground
truth and tick in one message, in their order), and hands each item to the same code its own
subscription would: one Zenoh callback and one wake-up of the loop a frame instead of four, on
Zenoh's low-latency transport (``flightstack.core.zenoh_config``). Onboard it is the keys one by one.
Where the frames name the bridge's UDP ack port (``sim_clock``, rule 6) the acks go there, one
``sendto`` on the loop thread each, instead of a Zenoh put: the tick's round trip has no Zenoh
hop and no callback thread on the way back (``benchmarks/mission_speed.py``).

The payload format and the lockstep clock protocol belong to the bridge
(``flightstack.core.mocap_codec``, ``flightstack.core.sim_clock``); this module imports them.
With ``[mocap] format = "ros2"`` the same ingest reads a lab's ROS 2 mocap driver instead: one
subscription per topic (``flightstack.adapters.ros2_mocap``: rmw_zenoh or zenoh-bridge-ros2dds
keys, CDR decoded by rosbags), each pose turned into the codec's ``MocapSample`` with its
``header.stamp`` mapped onto the stack's clock, and from there the same estimators.

PX4 needs the drone's pose to fly (EKF2 in vision mode): ``VisionForwarder`` sends new drone
samples at 30 to 50 Hz (``approach.vision_hz``) as VISION_POSITION_ESTIMATE, which EKF2 fuses
(ODOMETRY marked MOCAP and ATT_POS_MOCAP it does not). A sample is sent once: if mocap stops, the
vision stream stops with it and PX4 sees the loss instead of a frozen pose. The forwarder is
driven by the samples and rated on the injected clock, not by a wall-time sleep: in lockstep the
bridge's vision-validity timer (EKF2's 1 s no-aiding timeout) and its MAVLink loss draws see the
same estimates at the same simulated instants in every run, and a tick is not acked while an
estimate decided before it is still being sent (``MocapIngest.gate_acks``).
"""

from __future__ import annotations

import asyncio
import re
import socket
import time
from typing import Callable

from flightstack.adapters import ros2_mocap
from flightstack.adapters.clock import Clock
from flightstack.adapters.estimator import BodyEstimator, EstimatorSettings
from flightstack.adapters.loop_inbox import LoopInbox
from flightstack.core.mocap_codec import MocapDecodeError, decode
from flightstack.core.sim_clock import (ClockTick, SimClock, ack_key, ack_udp_key, decode_ack_address, decode_frame,
                                        decode_tick, decode_truth, encode_ack, frame_key, truth_key)
from flightstack.core.zenoh_config import connect_config, in_order, open_session

__all__ = ["MocapIngest", "VisionForwarder", "BODIES"]

BODIES = ("drone", "weight", "branch")

Listener = Callable[[str, BodyEstimator, bool, float], None]


class MocapIngest:
    """Subscribes ``mocap/<body>/pose`` for each body (and optionally ``sim/clock``), or with
    ``[mocap] format = "ros2"`` each body's ROS 2 topic (``ros2_mocap.routes``)."""

    def __init__(self, cfg, clock: Clock, bodies: tuple[str, ...] = BODIES, sim_clock: SimClock | None = None,
                 connect_timeout_ms: int = 3000, frames: bool = False) -> None:
        self.cfg = cfg
        self.clock = clock
        self.keys = {"drone": cfg.mocap.drone_key, "weight": cfg.mocap.weight_key, "branch": cfg.mocap.branch_key}
        self.bodies = bodies
        #: the ROS 2 subscriptions (empty: the project's codec on ``keys``)
        self.routes = ros2_mocap.routes(cfg.mocap, bodies) if cfg.mocap.format == "ros2" else []
        for r in self.routes:
            self.keys.update({b: r.key for b in r.bodies.values()})
        self._ros2_seq = dict.fromkeys(bodies, 0)  # ROS 2 headers carry no sequence number
        settings = EstimatorSettings.from_config(cfg)
        self.est: dict[str, BodyEstimator] = {b: BodyEstimator(b, settings) for b in bodies}
        self.sim_clock = sim_clock
        self.listeners: list[Listener] = []
        self.tick_listeners: list[Callable[[ClockTick], None]] = []
        self.connect_timeout_ms = connect_timeout_ms
        self._session = None
        self._subs: list = []
        self._ack_pub = None
        self._loop: asyncio.AbstractEventLoop | None = None
        #: what the Zenoh threads hand over, in arrival order (made with the loop, in ``start``)
        self.inbox: LoopInbox | None = None
        #: wall-clock (perf_counter) arrival of each body's latest sample on the Zenoh thread
        self.last_arrival_perf: dict[str, float] = {}
        #: when the loop picked that sample up (the thread hand-off ends) and when its filter
        #: update was done (listeners start): the benchmark's latency breakdown reads these
        self.last_pickup_perf: dict[str, float] = {}
        self.last_ingested_perf: dict[str, float] = {}
        self.samples_in = 0
        #: ack every tick as it arrives (lockstep before the mission's ticker takes over: the
        #: preflight sends no setpoints, and a bridge started with ``--wait-for-ack`` holds
        #: simulated time at 0 until the first ack, so the preflight must ack to see time move)
        self.auto_ack = False
        #: sends still in flight that acks wait for (``gate_acks``), and the acks held back by them
        self._ack_gates: set[asyncio.Future] = set()
        self._deferred_acks: list[tuple[ClockTick, bool]] = []
        self._acks_sent = 0
        #: ticks seen (the first one resets the estimators: see ``_on_tick``) and its time
        self.ticks_in = 0
        self.first_tick_t: float | None = None
        #: simulation only: take the bridge's frame messages (``sim_clock.frame_key``: a frame's
        #: samples, truth and tick in one message, in their order) instead of a subscription per
        #: key; the same samples and ticks, handled the same way, with one callback a frame
        self.frames = bool(frames) and sim_clock is not None and cfg.mocap.format != "ros2"
        self._truth_callback: Callable[[bytes], None] | None = None
        self._frame_bodies = {self.keys[b]: b for b in bodies}
        self._truth_key = truth_key(cfg.mocap.clock_key)
        #: acks by UDP (``sim_clock`` rule 6): the frames' ``<clock_key>/ack/udp`` item, the address
        #: it names (None: acks on Zenoh) and the socket they leave by
        self._ack_udp_key = ack_udp_key(cfg.mocap.clock_key)
        self._ack_udp_item: bytes | None = None
        self.ack_udp_addr: tuple[str, int] | None = None
        self._ack_sock: socket.socket | None = None

    # ---------------------------------------------------------------- lifecycle
    def _connect_problem(self, exc: BaseException) -> str:
        """One line for a Zenoh session that did not open: the endpoint and the keys this ingest
        wanted, and Zenoh's reason without the Rust source location it appends."""
        keys = list(dict.fromkeys(self.keys[b] for b in self.bodies))
        if self.sim_clock is not None:
            keys.append(self.cfg.mocap.clock_key)
        want = f"(keys {', '.join(keys)})"
        endpoint = self.cfg.mocap.zenoh_endpoint
        reason = re.sub(r"\s+at \S+\.rs:\d+\.?\s*$", "", str(exc).strip())
        if "Timeout" in reason or "Unable to connect" in reason:
            return (f"nothing answers on Zenoh {endpoint} within {self.connect_timeout_ms / 1000:g} s {want}: "
                    "is the bridge or the mocap publisher running?")
        return f"cannot open a Zenoh session to {endpoint} {want}: {reason}"

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.inbox = LoopInbox(self._loop)
        conf = connect_config(self.cfg.mocap.zenoh_endpoint, self.connect_timeout_ms, low_latency=self.frames)
        try:
            self._session = await self._loop.run_in_executor(None, open_session, conf)
        except Exception as exc:
            raise ConnectionError(self._connect_problem(exc)) from None
        if self.frames:
            self._subs.append(self._session.declare_subscriber(frame_key(self.cfg.mocap.clock_key),
                                                               in_order(self._frame_handler)))
            self._ack_pub = self._session.declare_publisher(ack_key(self.cfg.mocap.clock_key), express=True)
            return
        if self.routes:
            ros2_mocap.prepare()  # before the first sample: its decode would otherwise build the type store
            for r in self.routes:
                self._subs.append(self._session.declare_subscriber(r.key, in_order(self._ros2_handler(r))))
        else:
            for body in self.bodies:
                self._subs.append(self._session.declare_subscriber(self.keys[body], in_order(self._handler(body))))
        if self.sim_clock is not None:
            ck = self.cfg.mocap.clock_key
            self._subs.append(self._session.declare_subscriber(ck, in_order(self._tick_handler)))
            self._ack_pub = self._session.declare_publisher(ack_key(ck), express=True)

    def _handler(self, body: str):
        return self._hand_over(self._on_raw, body)

    def _ros2_handler(self, route: ros2_mocap.Ros2Route):
        return self._hand_over(self._on_ros2, route)

    def _hand_over(self, consume: Callable, key: object):
        """A Zenoh callback that copies the payload and posts ``consume(key, raw, perf)`` to the
        loop: the Zenoh thread does nothing else."""
        post = self.inbox.post

        def on_sample(sample) -> None:
            raw = sample.payload.to_bytes()
            post(consume, key, raw, time.perf_counter())

        return on_sample

    def subscribe_truth(self, callback: Callable[[dict], None]) -> None:
        """Simulation only: the bridge's ground truth (``sim/truth``) to ``callback`` on the loop."""
        def deliver(raw: bytes) -> None:
            try:
                rec = decode_truth(raw)
            except ValueError:
                return
            callback(rec)

        def on_truth(sample) -> None:  # Zenoh thread
            self.inbox.post(deliver, sample.payload.to_bytes())

        if self.frames:  # the frames carry it: delivered from them, in their order
            self._truth_callback = deliver
            return
        if self._session is not None:
            self._subs.append(self._session.declare_subscriber(truth_key(self.cfg.mocap.clock_key), in_order(on_truth)))

    def _tick_handler(self, sample) -> None:
        self.inbox.post(self._on_tick, sample.payload.to_bytes())

    def _frame_handler(self, sample) -> None:
        self.inbox.post(self._on_frame, sample.payload.to_bytes(), time.perf_counter())

    def _on_frame(self, raw: bytes, perf: float) -> None:
        """One frame message: its items in order, each as its own subscription would have it
        (a body's sample, the ground truth, the tick); keys this ingest does not take are skipped."""
        try:
            items = decode_frame(raw)
        except ValueError:
            return
        bodies = self._frame_bodies
        clock_key = self.cfg.mocap.clock_key
        for key, payload in items:
            body = bodies.get(key)
            if body is not None:
                self._on_raw(body, payload, perf)
            elif key == clock_key:
                self._on_tick(payload)
            elif key == self._truth_key and self._truth_callback is not None:
                self._truth_callback(payload)
            elif key == self._ack_udp_key and payload != self._ack_udp_item:
                self._on_ack_address(payload)

    def _on_ack_address(self, payload: bytes) -> None:
        """The bridge's UDP ack port, named in its frames: acks go there from now on, if it came
        before the first ack (one path for every ack: ``sim_clock`` rule 6). An address that is not
        a loopback one, or a socket that cannot be made, leaves the acks on Zenoh."""
        self._ack_udp_item = payload
        if self._acks_sent and self.ack_udp_addr is None:
            return  # acks already went by Zenoh: they stay there
        try:
            addr = decode_ack_address(payload)
            if self._ack_sock is None:
                self._ack_sock = socket.socket(socket.AF_INET6 if ":" in addr[0] else socket.AF_INET, socket.SOCK_DGRAM)
        except (ValueError, OSError):
            return
        self.ack_udp_addr = addr

    def _on_tick(self, raw: bytes) -> None:
        try:
            tick = self.sim_clock.on_tick(decode_tick(raw))
        except ValueError:
            return
        self.ticks_in += 1
        if self.ticks_in == 1 and self.clock is self.sim_clock:
            # samples so far were stamped before the time base existed (now() was 0): from the
            # first tick on, on the bridge's time. At the first tick exactly, not after a
            # wall-time wait, so a lockstep run's filters start on the same sample every run
            self.first_tick_t = tick.t
            self.reset_estimators()
        for f in self.tick_listeners:
            f(tick)
        if self.auto_ack:
            self.ack(tick)

    def ack(self, tick: ClockTick, leaving: bool = False) -> None:
        """Ack ``tick`` on ``<clock_key>/ack``, once every send gated by ``gate_acks`` is done
        (acks keep their order). A leaving ack goes at once, after the ones held back."""
        if self._ack_pub is None:
            return
        if self._ack_gates and not leaving:
            self._deferred_acks.append((tick, leaving))
            return
        self._flush_acks()
        self._send_ack(encode_ack(tick, leaving=leaving))

    def _send_ack(self, data: bytes) -> None:
        """One ack out: to the bridge's UDP ack port when it named one, else on ``<clock_key>/ack``."""
        self._acks_sent += 1
        addr = self.ack_udp_addr
        if addr is not None:
            try:
                self._ack_sock.sendto(data, addr)
                return
            except OSError:  # a bridge that went away; Zenoh says the same if it is still there
                pass
        self._ack_pub.put(data)

    def gate_acks(self, fut: asyncio.Future) -> None:
        """No ack leaves before ``fut`` is done: a MAVLink message decided before a tick's ack
        (the vision estimate of a sample that came before the tick) is on its way first, so a
        lockstep bridge sees it at the same simulated time in every run (``flightstack.core.sim_clock``,
        rule 5). The sender bounds ``fut`` in wall time; a failed send releases the acks too."""
        if fut.done():
            return
        self._ack_gates.add(fut)
        fut.add_done_callback(self._gate_done)

    def _gate_done(self, fut: asyncio.Future) -> None:
        self._ack_gates.discard(fut)
        if not self._ack_gates:
            self._flush_acks()

    def _flush_acks(self) -> None:
        pending, self._deferred_acks = self._deferred_acks, []
        if self._ack_pub is None:
            return
        for tick, leaving in pending:
            self._send_ack(encode_ack(tick, leaving=leaving))

    def _on_raw(self, body: str, raw: bytes, perf: float) -> None:
        picked = time.perf_counter()
        now = self.clock.now()
        try:
            s = decode(raw)
        except MocapDecodeError:
            s = None
        self._ingest(body, s, raw, now, perf, picked)

    def _on_ros2(self, route: ros2_mocap.Ros2Route, raw: bytes, perf: float) -> None:
        """One ROS 2 message (one pose, or an array of them) into the bodies it carries."""
        picked = time.perf_counter()
        now = self.clock.now()
        now_system_ns = time.time_ns()  # read with ``now``: the stamp's age maps it (ros2_mocap.to_sample)
        try:
            poses = ros2_mocap.decode(raw, route.message)
        except ros2_mocap.Ros2DecodeError as exc:
            for body in route.bodies.values():
                self._ingest(body, None, raw, now, perf, picked, why=f"{body}: {exc}")
            return
        for pose in poses:
            body = route.bodies.get(pose.name)
            if body is None:
                continue  # another body of the same array message
            self._ros2_seq[body] += 1
            self._ingest(body, ros2_mocap.to_sample(pose, now, now_system_ns, self._ros2_seq[body], body),
                         raw, now, perf, picked)

    def _ingest(self, body: str, s, raw: bytes, now: float, perf: float, picked: float,
                why: str | None = None) -> None:
        """A decoded sample (or ``None``: undecodable, ``why`` says why) into its estimator."""
        est = self.est[body]
        if s is not None and self.first_tick_t is not None and s.t_capture <= self.first_tick_t + 1e-9 \
                and self.clock is self.sim_clock:
            # captured before the time base (the estimators were reset at the first tick): a
            # bridge held at tick 0 re-sends frame 0 every 0.25 s of wall time until it is acked,
            # and how many of those came in must not change the filters or the log
            return
        if s is not None:
            ok = est.ingest(s, now)
        else:
            ok = est.reject_undecodable(why) if why is not None else est.ingest_bytes(raw, now)
        self.samples_in += 1
        self.last_arrival_perf[body] = perf
        self.last_pickup_perf[body] = picked
        self.last_ingested_perf[body] = time.perf_counter()
        for f in self.listeners:
            f(body, est, ok, perf)

    async def close(self) -> None:
        # subscriptions first, then the leaving ack: what a lockstep bridge publishes once it runs
        # free again must not reach the log (the log ends at the tick the stack held, every run)
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs.clear()
        last = self.sim_clock.last_tick if self.sim_clock is not None else None
        self._ack_gates.clear()  # leaving: nothing to wait for any more
        if self._ack_pub is not None and last is not None:
            try:
                self.ack(last, leaving=True)
            except Exception:
                pass
        if self._ack_pub is not None:
            try:
                self._ack_pub.undeclare()
            except Exception:
                pass
            self._ack_pub = None
        if self._ack_sock is not None:
            self._ack_sock.close()
            self._ack_sock = None
            self.ack_udp_addr = None
        if self._session is not None:
            sess, self._session = self._session, None
            await asyncio.get_running_loop().run_in_executor(None, sess.close)

    def reset_estimators(self) -> None:
        """Fresh estimators (after the time base was chosen: samples stamped on another are void)."""
        for b, e in list(self.est.items()):
            self.est[b] = BodyEstimator(b, e.settings)

    # ---------------------------------------------------------------- health
    def fresh(self, body: str, max_age: float) -> bool:
        e = self.est.get(body)
        return e is not None and e.age(self.clock.now()) <= max_age

    def health(self, max_age: float) -> list[str]:
        """Problems with the stream now (empty when every body is fresh and at rate)."""
        now = self.clock.now()
        out = []
        for b, e in self.est.items():
            if not e.ready:
                out.append(f"mocap {b}: no valid samples (rejected: {e.rejected})")
            elif b == "branch":
                continue  # static, published slowly: presence is enough
            elif e.age(now) > max_age:
                out.append(f"mocap {b}: stale, last sample {e.age(now):.3f} s old (limit {max_age} s)")
            elif not e.rate_ok(now):
                out.append(f"mocap {b}: rate {e.rate(now):.1f} Hz outside "
                           f"{e.settings.rate_hz * (1 - e.settings.rate_tolerance):.0f}-"
                           f"{e.settings.rate_hz * (1 + e.settings.rate_tolerance):.0f} Hz")
        return out


#: wall seconds one vision estimate may take to send before the acks it holds back go anyway
VISION_SEND_TIMEOUT_S = 0.5


class VisionForwarder:
    """Sends new drone samples to PX4 as vision estimates, at most ``hz`` per second of the
    ingest's injected clock.

    Sample-driven: each accepted drone sample is a candidate, and one is sent when the clock has
    reached the next send time (a schedule of ``1/hz`` steps, so 40 Hz on a 100 Hz mocap grid is
    40 Hz, not every third sample). Why not a wall-time loop (what it was): in a simulated
    mission the bridge's vision timeout and its MAVLink loss draws then saw a load-dependent set
    of estimates at load-dependent simulated times, so fault runs with a seed were not
    reproducible. Each send holds back the ingest's tick acks until it is done
    (``MocapIngest.gate_acks``). Onboard the clock is monotonic and the rule is the same.
    """

    def __init__(self, ingest: MocapIngest, vehicle, hz: float) -> None:
        self.ingest = ingest
        self.vehicle = vehicle
        self.period = 1.0 / hz
        self.sent = 0
        self.failed = 0
        self._last_seq: int | None = None
        self._next_t: float | None = None
        self._sending: set[asyncio.Future] = set()
        self._attached = False

    def due(self, now: float) -> bool:
        """Whether a sample at ``now`` (injected clock) is sent; advances the schedule if so."""
        eps = 1e-6 * self.period
        if self._next_t is not None and now < self._next_t - eps:
            return False
        # on schedule: the next slot; after a gap (no samples, a slow loop): a period from now
        nxt = None if self._next_t is None else self._next_t + self.period
        self._next_t = nxt if nxt is not None and nxt > now + eps else now + self.period
        return True

    def on_sample(self, body: str, est, ok: bool, perf: float) -> None:
        """An ingest listener (runs on the loop, before the sample's tick is handled)."""
        if body != "drone" or not ok:
            return
        s = est.last_sample  # accepted (``ok``): finite, the estimator rejects any other
        if s is None or s.seq == self._last_seq:
            return
        if not self.due(self.ingest.clock.now()):
            return
        self._last_seq = s.seq
        self._send(s.position, s.quat)

    def _send(self, position, quat) -> None:
        """Start one send; its end (done, refused, or ``VISION_SEND_TIMEOUT_S`` of wall time)
        releases the acks it holds back. No task of its own: the vehicle's send is a future (the
        adapter's: done already, or its executor's), its end seen by a callback."""
        fut = asyncio.ensure_future(self.vehicle.send_vision(position, quat))  # a future stays itself
        if fut.done():  # sent already (the adapter's own frame): nothing to hold the acks for
            self._count(not fut.cancelled() and fut.exception() is None)
            return
        loop = asyncio.get_running_loop()
        end = loop.create_future()  # what the acks and ``detach`` wait for

        def finish(ok: bool) -> None:
            if not end.done():
                self._count(ok)
                end.set_result(None)

        def done(f: asyncio.Future) -> None:
            timer.cancel()
            finish(not f.cancelled() and f.exception() is None)

        timer = loop.call_later(VISION_SEND_TIMEOUT_S, finish, False)
        fut.add_done_callback(done)
        self._sending.add(end)
        end.add_done_callback(self._sending.discard)
        self.ingest.gate_acks(end)

    def _count(self, ok: bool) -> None:
        if ok:
            self.sent += 1
        else:  # a refused or late estimate: the next sample is the retry, and the health checks
            self.failed += 1  # see the rest

    def attach(self) -> None:
        if not self._attached:
            self.ingest.listeners.append(self.on_sample)
            self._attached = True

    async def detach(self) -> None:
        """Stop forwarding and wait for the sends in flight (MAVSDK must not be closed under one)."""
        if self._attached:
            self.ingest.listeners.remove(self.on_sample)
            self._attached = False
        if self._sending:
            await asyncio.wait(set(self._sending), timeout=VISION_SEND_TIMEOUT_S + 0.5)

    async def run(self) -> None:
        """Forward until cancelled (a task the caller cancels before closing the vehicle)."""
        self.attach()
        try:
            await asyncio.Event().wait()
        finally:
            await self.detach()
