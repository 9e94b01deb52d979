"""Mocap over Zenoh into the asyncio loop, and the drone's pose on to PX4 as a vision estimate.

Why this shape: Zenoh 1.10's Python API has no asyncio; a subscriber's callback runs on a Zenoh
thread. That callback does the least possible (copy the bytes, read the arrival time) and hands
the sample to the loop with ``call_soon_threadsafe``; decoding, validation and the Kalman filter
run on the loop, so the estimators need no locks. The session is loopback-only (the bridge's
``flightstack.zenoh_config``): peer mode, no scouting, connect to the one endpoint.

The payload format and the lockstep clock protocol belong to the bridge
(``flightstack.mocap_codec``, ``flightstack.sim_clock``); this module imports them.

PX4 needs the drone's pose to fly (EKF2 in vision mode): ``VisionForwarder`` sends the latest
new drone sample at 30 to 50 Hz (``approach.vision_hz``) as VISION_POSITION_ESTIMATE, which EKF2
fuses (ODOMETRY marked MOCAP and ATT_POS_MOCAP it does not). A sample is sent once: if mocap
stops, the vision stream stops with it and PX4 sees the loss instead of a frozen pose.
"""

from __future__ import annotations

import asyncio
import time
from typing import Callable

from flightstack.clock import Clock
from flightstack.estimator import BodyEstimator, EstimatorSettings
from flightstack.sim_clock import ClockTick, SimClock, ack_key, decode_tick, encode_ack
from flightstack.zenoh_config import connect_config, in_order, open_session

__all__ = ["MocapIngest", "VisionForwarder", "BODIES"]

BODIES = ("drone", "weight", "branch")

Listener = Callable[[str, BodyEstimator, bool, float], None]


class MocapIngest:
    """Subscribes ``mocap/<body>/pose`` for each body (and optionally ``sim/clock``)."""

    def __init__(self, cfg, clock: Clock, bodies: tuple[str, ...] = BODIES, sim_clock: SimClock | None = None,
                 connect_timeout_ms: int = 3000) -> None:
        self.cfg = cfg
        self.clock = clock
        self.keys = {"drone": cfg.mocap.drone_key, "weight": cfg.mocap.weight_key, "branch": cfg.mocap.branch_key}
        self.bodies = bodies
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

    # ---------------------------------------------------------------- lifecycle
    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        conf = connect_config(self.cfg.mocap.zenoh_endpoint, self.connect_timeout_ms)
        try:
            self._session = await self._loop.run_in_executor(None, open_session, conf)
        except Exception as exc:
            raise ConnectionError(f"mocap: cannot connect to zenoh at {self.cfg.mocap.zenoh_endpoint}: {exc}") from None
        for body in self.bodies:
            self._subs.append(self._session.declare_subscriber(self.keys[body], in_order(self._handler(body))))
        if self.sim_clock is not None:
            ck = self.cfg.mocap.clock_key
            self._subs.append(self._session.declare_subscriber(ck, in_order(self._tick_handler)))
            self._ack_pub = self._session.declare_publisher(ack_key(ck))

    def _handler(self, body: str):
        loop = self._loop

        def on_sample(sample) -> None:  # Zenoh thread: copy and hand over, nothing else
            raw = sample.payload.to_bytes()
            perf = time.perf_counter()
            try:
                loop.call_soon_threadsafe(self._on_raw, body, raw, perf)
            except RuntimeError:
                pass  # the loop is closed: shutting down

        return on_sample

    def subscribe_truth(self, callback: Callable[[dict], None]) -> None:
        """Simulation only: the bridge's ground truth (``sim/truth``) to ``callback`` on the loop."""
        from flightstack.sim_clock import decode_truth, truth_key

        loop = self._loop

        def on_truth(sample) -> None:  # Zenoh thread
            raw = sample.payload.to_bytes()
            try:
                loop.call_soon_threadsafe(lambda: callback(decode_truth(raw)))
            except (RuntimeError, ValueError):
                pass

        if self._session is not None:
            self._subs.append(self._session.declare_subscriber(truth_key(self.cfg.mocap.clock_key), in_order(on_truth)))

    def _tick_handler(self, sample) -> None:
        raw = sample.payload.to_bytes()
        try:
            self._loop.call_soon_threadsafe(self._on_tick, raw)
        except RuntimeError:
            pass

    def _on_tick(self, raw: bytes) -> None:
        try:
            tick = self.sim_clock.on_tick(decode_tick(raw))
        except ValueError:
            return
        for f in self.tick_listeners:
            f(tick)
        if self.auto_ack:
            self.ack(tick)

    def ack(self, tick: ClockTick, leaving: bool = False) -> None:
        if self._ack_pub is not None:
            self._ack_pub.put(encode_ack(tick, leaving=leaving))

    def _on_raw(self, body: str, raw: bytes, perf: float) -> None:
        picked = time.perf_counter()
        now = self.clock.now()
        est = self.est[body]
        ok = est.ingest_bytes(raw, now)
        self.samples_in += 1
        self.last_arrival_perf[body] = perf
        self.last_pickup_perf[body] = picked
        self.last_ingested_perf[body] = time.perf_counter()
        for f in self.listeners:
            f(body, est, ok, perf)

    async def close(self) -> None:
        last = self.sim_clock.last_tick if self.sim_clock is not None else None
        if self._ack_pub is not None and last is not None:
            try:
                self.ack(last, leaving=True)
            except Exception:
                pass
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs.clear()
        if self._ack_pub is not None:
            try:
                self._ack_pub.undeclare()
            except Exception:
                pass
            self._ack_pub = None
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


class VisionForwarder:
    """Sends each new drone sample to PX4 as a vision estimate, at most ``hz`` per second."""

    def __init__(self, ingest: MocapIngest, vehicle, hz: float, sleep=asyncio.sleep) -> None:
        self.ingest = ingest
        self.vehicle = vehicle
        self.period = 1.0 / hz
        self.sent = 0
        self._last_seq: int | None = None
        self._sleep = sleep

    async def step(self) -> bool:
        est = self.ingest.est.get("drone")
        s = est.last_sample if est is not None else None
        if s is None or not s.is_finite or s.seq == self._last_seq:
            return False
        self._last_seq = s.seq
        await self.vehicle.send_vision(s.position, s.quat)
        self.sent += 1
        return True

    async def run(self) -> None:
        while True:
            try:
                await self.step()
            except Exception:
                pass  # a refused estimate is retried with the next sample; health checks see the rest
            await self._sleep(self.period)
