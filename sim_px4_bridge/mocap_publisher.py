"""Vicon-like motion capture from the simulated world, published on Zenoh.

Why interpolated samples: physics runs at ``[sim] physics_hz`` (240 Hz nominal) and the mocap
at ``[mocap] rate_hz`` (100 Hz), which do not divide; a real Vicon samples on its own clock, so
each sample's pose is interpolated between the two physics steps around its capture time
``k / rate_hz`` (linear for positions, normalised linear for quaternions: steps are 4 ms apart).
The capture time in the payload is that exact time; a sample leaves ``latency_s`` (plus any
fault latency) later, on the first physics step at or after its release time, stamped with
that step's time as ``t_publish``. The frame (the bridge's clock tick, ``MocapStream.step``) is
that step of each sample index's configured release, so a stack stepping on ticks sees a
sample ``latency_s`` old, to one physics step, when it arrives.

Keys (from ``MocapConfig``): ``drone_key`` (``mocap/drone/pose``) and ``weight_key``
(``mocap/weight/pose``) at ``rate_hz``; ``branch_key`` (``mocap/branch/pose``) at 1 Hz. Payload:
``flightstack.core.mocap_codec`` (version 1). Noise: independent Gaussian position noise of
``noise_std_m`` per axis (orientation is not perturbed), from a generator seeded by the
bridge's seed, so runs repeat. ``dropout_prob``: each sample is independently not published
(its sequence number is still used, so the gap is visible). Fault scenarios add dropouts,
stops, half rate, latency, NaNs and frozen poses (``sim_px4_bridge.faults``).

``MocapStream`` is the pure part (testable without Zenoh); ``ZenohMocapPublisher`` puts its
output on a Zenoh session.
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass
from typing import Any, Sequence

from flightstack.core.config import MocapConfig
from flightstack.core.mocap_codec import MocapSample, encode, quat_for_branch_axis
from sim_px4_bridge.faults import FaultSchedule

__all__ = ["BodyPoses", "MocapStream", "ZenohMocapPublisher", "BRANCH_RATE_HZ"]

BRANCH_RATE_HZ = 1.0


@dataclass(frozen=True)
class BodyPoses:
    """The tracked bodies at one physics step (world ENU)."""

    t: float
    drone_pos: Sequence[float]
    drone_quat: Sequence[float]
    weight_pos: Sequence[float]


def _lerp(a: Sequence[float], b: Sequence[float], u: float) -> tuple[float, ...]:
    return tuple(x + (y - x) * u for x, y in zip(a, b))


def _nlerp(a: Sequence[float], b: Sequence[float], u: float) -> tuple[float, float, float, float]:
    if sum(x * y for x, y in zip(a, b)) < 0.0:
        b = [-y for y in b]
    q = _lerp(a, b, u)
    n = math.sqrt(sum(x * x for x in q)) or 1.0
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


class MocapStream:
    """Turns physics steps into (key, payload) pairs to publish at each step."""

    def __init__(self, cfg: MocapConfig, branch_pos: Sequence[float], branch_axis: Sequence[float],
                 seed: int = 0, faults: FaultSchedule | None = None) -> None:
        self.cfg = cfg
        self.period = 1.0 / cfg.rate_hz
        self.faults = faults or FaultSchedule()
        self.rng = random.Random(seed * 7919 + 17)
        self.branch_pos = tuple(float(v) for v in branch_pos)
        self.branch_quat = quat_for_branch_axis(tuple(branch_axis))
        self._k = 0  # next body sample index (capture time k * period)
        self._kf = 0  # next frame index (frame k: body sample k's release, k * period + latency_s)
        self._kb = 0  # next branch sample index
        self._seq = {"drone": 0, "weight": 0, "branch": 0}
        self._queue: list[tuple[float, int, str, MocapSample]] = []
        self._n = 0
        self._prev: BodyPoses | None = None
        self.published = {"drone": 0, "weight": 0, "branch": 0}
        self.suppressed = 0
        #: added to every stamp as it is encoded: 0 on simulated time; the wall clock's offset from
        #: it when the bridge stamps on the monotonic clock (``sim-px4-bridge --mocap-clock``)
        self.stamp_offset_s = 0.0
        #: per body, the pose a ``mocap_freeze`` fault repeats (None: not frozen)
        self._frozen: dict[str, tuple[tuple[float, ...], tuple[float, ...]] | None] = {}
        c = cfg
        self._key_of = {"drone": c.drone_key, "weight": c.weight_key, "branch": c.branch_key}

    def _keys(self) -> dict[str, str]:
        return self._key_of

    def _capture(self, body: str, t_cap: float, pos: Sequence[float], quat: Sequence[float], index: int) -> None:
        seq = self._seq[body]
        self._seq[body] = seq + 1
        faults = self.faults if self.faults.faults else None  # no scenario: none of its checks can hold
        if (faults is not None and faults.mocap_suppressed(body, t_cap, index)) or (
                self.cfg.dropout_prob > 0.0 and self.rng.random() < self.cfg.dropout_prob):
            self.suppressed += 1
            return
        sd = self.cfg.noise_std_m
        if faults is None:
            p = tuple(v + self.rng.gauss(0.0, sd) for v in pos) if sd > 0.0 else tuple(float(v) for v in pos)
            s = MocapSample(t_capture=t_cap, position=p, quat=tuple(quat), seq=seq)  # type: ignore[arg-type]
            self._n += 1
            heapq.heappush(self._queue, (t_cap + self.cfg.latency_s, self._n, body, s))
            return
        if self.faults.mocap_frozen(body, t_cap):  # the window's first pose, repeated without noise
            frozen = self._frozen.get(body)
            if frozen is None:
                frozen = self._frozen[body] = (tuple(float(v) for v in pos), tuple(float(v) for v in quat))
            p, quat = frozen
        elif self.faults.mocap_nan(body, t_cap):
            p = (math.nan, math.nan, math.nan)
        elif sd > 0.0:
            p = tuple(v + self.rng.gauss(0.0, sd) for v in pos)
        else:
            p = tuple(float(v) for v in pos)
        if body in self._frozen and not self.faults.mocap_frozen(body, t_cap):
            self._frozen[body] = None  # the window ended: a later one freezes its own first pose
        s = MocapSample(t_capture=t_cap, position=p, quat=tuple(quat), seq=seq)  # type: ignore[arg-type]
        release = t_cap + self.cfg.latency_s + self.faults.mocap_extra_latency(body, t_cap)
        self._n += 1
        heapq.heappush(self._queue, (release, self._n, body, s))

    def step(self, now: BodyPoses) -> tuple[list[tuple[str, bytes]], bool]:
        """Samples captured since the previous step, and those released by now.

        Returns ``(payloads, frame)``: ``frame`` is True when a frame's release time (a body
        capture time plus ``latency_s``) was crossed in this step: the bridge publishes a clock
        tick after these payloads, so a flight stack stepping on the ticks gets each sample at
        the step it is published, ``latency_s`` (to one physics step) after its capture. (With
        the tick at the capture instead, a sample released between two ticks waited for the
        next one: 15 ms was seen as 20 to 22.5 ms, 25 ms as 30 to 32.5 ms.) Without latency the
        release is the capture: the frame is the step a capture time was crossed, as before.
        """
        prev = self._prev if self._prev is not None else now
        self._prev = now
        frame = False
        eps = 1e-9
        while self._kf / self.cfg.rate_hz + self.cfg.latency_s <= now.t + eps:
            self._kf += 1
            frame = True
        while self._k / self.cfg.rate_hz <= now.t + eps:
            tk = self._k / self.cfg.rate_hz
            span = now.t - prev.t
            u = 1.0 if span <= 0.0 else min(1.0, max(0.0, (tk - prev.t) / span))
            self._capture("drone", tk, _lerp(prev.drone_pos, now.drone_pos, u),
                          _nlerp(prev.drone_quat, now.drone_quat, u), self._k)
            self._capture("weight", tk, _lerp(prev.weight_pos, now.weight_pos, u), (1.0, 0.0, 0.0, 0.0), self._k)
            self._k += 1
        while self._kb / BRANCH_RATE_HZ <= now.t + eps:
            self._capture("branch", self._kb / BRANCH_RATE_HZ, self.branch_pos, self.branch_quat, self._kb)
            self._kb += 1
        out: list[tuple[str, bytes]] = []
        keys = self._keys()
        q = self._queue
        while q and q[0][0] <= now.t + eps:
            _, _, body, s = heapq.heappop(q)
            off = self.stamp_offset_s
            s = MocapSample(t_capture=s.t_capture + off, position=s.position, quat=s.quat, seq=s.seq,
                            t_publish=max(now.t, s.t_capture) + off)
            out.append((keys[body], encode(s)))
            self.published[body] += 1
        return out, frame


class ZenohMocapPublisher:
    """Declares a publisher per key on a Zenoh session and puts payloads on them."""

    def __init__(self, session: Any, keys: Sequence[str]) -> None:
        self._pubs = {k: session.declare_publisher(k) for k in keys}

    def put(self, payloads: Sequence[tuple[str, bytes]]) -> None:
        for key, data in payloads:
            self._pubs[key].put(data)

    def close(self) -> None:
        for p in self._pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
        self._pubs.clear()
