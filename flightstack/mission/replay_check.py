"""The live wrap check on real data: the stack's own ingest, estimators and wrap counter fed a
recording through the replayer (a separate process, Zenoh on loopback), against the offline
count of the same frames, and the mocap health the stack measured meanwhile.

Why both counts go through ``wrap_step``: the wrap count is the mission's rule (``Mission._on_mocap``
in ``flightstack.mission.runner``): at every accepted weight sample, contact is the straight
drone-weight line within ``[branch] radius_m + [wrapping] contact_margin_m`` of the branch axis
(``tether_line_contact``), and ``WrapCounter.update`` takes the weight's position, with its
velocity fixing the sense at first contact. Live, the positions and velocities are the
estimators' (what the mission uses); offline they are the raw frames (``offline_wraps``: the
latest tracked drone frame, the weight's finite difference over ``sense_window_s``). The two
agree when the ingest and the estimators neither lose nor distort what the mocap delivered.

Health, as the mission watches it in flight (``Mission._health``) and the preflight before it
(``check_mocap``): ``StreamWatch`` steps at the mission's setpoint rate and records each body's
sample age, rate and latency (``LatencyMonitor``: the freshest sample's age over a window).
"""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from flightstack.adapters.clock import MonotonicClock, sample_age
from flightstack.adapters.mocap_ingest import MocapIngest
from flightstack.adapters.mocap_recording import Frame, load_recording
from flightstack.core.config import load_config
from flightstack.core.wraps import BranchAxis, WrapCounter, tether_line_contact
from flightstack.mission.health import LatencyMonitor
from flightstack.mission.preflight import PreflightResult, check_mocap

__all__ = ["wrap_step", "WrapWatch", "offline_wraps", "StreamWatch", "LiveResult", "run_live", "free_port"]


def wrap_step(counter: WrapCounter, branch: BranchAxis, cfg, drone_pos, weight_pos, weight_vel, t: float) -> bool:
    """One weight sample into ``counter`` by the mission's rule; returns the contact verdict."""
    contact = tether_line_contact(branch, drone_pos, weight_pos, cfg.branch.radius_m, cfg.wrapping.contact_margin_m)
    counter.update(weight_pos, contact, t=t, weight_vel=weight_vel)
    return contact


class WrapWatch:
    """An ingest listener that counts wraps from the estimates, as the mission does."""

    def __init__(self, cfg, ingest: MocapIngest) -> None:
        self.cfg = cfg
        self.ingest = ingest
        self.branch = BranchAxis.from_point_axis(cfg.branch.position_m, cfg.branch.axis)
        self.counter = WrapCounter(self.branch)
        self.contact_capture_t: float | None = None  # the weight sample's t_capture at first contact
        ingest.listeners.append(self.on_mocap)

    def on_mocap(self, body: str, est, ok: bool, perf: float) -> None:
        if not ok or body != "weight":
            return
        now = self.ingest.clock.now()
        d = self.ingest.est["drone"].estimate(now)
        if d is None:
            return
        e = est.estimate(now)
        before = self.counter.started
        wrap_step(self.counter, self.branch, self.cfg, d.position, e.position, e.velocity, now)
        if self.counter.started and not before:
            self.contact_capture_t = e.t


def offline_wraps(frames: Sequence[Frame], cfg, sense_window_s: float = 0.02) -> WrapCounter:
    """The wrap count of the raw frames (see the module docstring); untracked frames are skipped."""
    branch = BranchAxis.from_point_axis(cfg.branch.position_m, cfg.branch.axis)
    counter = WrapCounter(branch)
    drone = None
    hist_t: list[float] = []
    hist_p: list[tuple[float, float, float]] = []
    for f in frames:
        if f.position is None:
            continue
        if f.body == "drone":
            drone = f.position
            continue
        if f.body != "weight" or drone is None:
            continue
        hist_t.append(f.t)
        hist_p.append(f.position)
        vel = None
        if not counter.started:
            j = max(0, int(np.searchsorted(hist_t, f.t - sense_window_s, side="right")) - 1)
            dt = f.t - hist_t[j]
            if dt > 0:
                vel = tuple((np.asarray(f.position) - np.asarray(hist_p[j])) / dt)
        wrap_step(counter, branch, cfg, drone, f.position, vel, f.t)
    return counter


@dataclass
class BodyHealth:
    ages: list[float] = field(default_factory=list)
    rates: list[float] = field(default_factory=list)
    latencies: list[float] = field(default_factory=list)


class StreamWatch:
    """The mission's mocap watch, stepped at a fixed rate: age, rate and latency per body."""

    def __init__(self, cfg, ingest: MocapIngest, bodies: Sequence[str] = ("drone", "weight")) -> None:
        self.cfg = cfg
        self.ingest = ingest
        self.bodies = tuple(bodies)
        self.latency = {b: LatencyMonitor(cfg.approach.mocap_latency_window_s) for b in self.bodies}
        self.health = {b: BodyHealth() for b in self.bodies}
        self.first_ready: dict[str, float] = {}

    def step(self) -> None:
        now = self.ingest.clock.now()
        for b in self.bodies:
            e = self.ingest.est[b]
            if not e.ready:
                continue
            self.first_ready.setdefault(b, now)
            h = self.health[b]
            h.ages.append(e.age(now))
            self.latency[b].on_step(now, sample_age(now, e.t_last))
            lat = self.latency[b].latency(now)
            if lat is not None:
                h.latencies.append(lat)
            if now - self.first_ready[b] >= e.settings.rate_window_s:  # a whole window: the rate is measured
                h.rates.append(e.rate(now))

    def summary(self) -> dict[str, dict]:
        a = self.cfg.approach
        out = {}
        for b, h in self.health.items():
            ages, rates, lats = (np.asarray(x, float) for x in (h.ages, h.rates, h.latencies))
            est = self.ingest.est[b]
            s = est.settings
            out[b] = {
                "rate_hz_median": round(float(np.median(rates)), 1) if rates.size else None,
                "rate_hz_min": round(float(rates.min()), 1) if rates.size else None,
                "rate_in_band": bool(rates.size) and bool(np.all((rates >= s.rate_hz * (1 - s.rate_tolerance))
                                                                 & (rates <= s.rate_hz * (1 + s.rate_tolerance)))),
                "age_ms_median": round(float(np.median(ages)) * 1e3, 1) if ages.size else None,
                "age_ms_max": round(float(ages.max()) * 1e3, 1) if ages.size else None,
                "stale_steps": int(np.sum(ages > a.mocap_timeout_s)),
                "latency_ms_max": round(float(lats.max()) * 1e3, 1) if lats.size else None,
                "latency_ok": bool(lats.size == 0 or lats.max() <= a.mocap_latency_max_s),
                "accepted": est.accepted, "rejected": dict(est.rejected),
            }
        return out


def free_port() -> int:
    """A free TCP port on loopback (the replayer listens there)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class LiveResult:
    wraps: float
    contact: bool
    preflight: list  # CheckItem of the preflight's mocap check over the first ``wait_s``
    health: dict[str, dict]
    replay: dict  # the replayer's summary line
    watch: WrapWatch | None = None

    @property
    def preflight_ok(self) -> bool:
        return all(i.ok for i in self.preflight)


async def run_live(config_path: str | Path, recording: str | Path, fmt: str | None = None,
                   start: float | None = None, end: float | None = None, speed: float = 1.0,
                   ros2_keys: str | None = None, preflight_s: float = 1.2, step_hz: float | None = None,
                   listeners: Sequence[Callable] = (), timeout_s: float = 120.0,
                   frames: int | None = None) -> LiveResult:
    """Replay ``recording`` (a process: ``flightstack replay-mocap``) into this process's ingest,
    with the wrap and stream watches attached and the preflight's mocap check on its first
    ``preflight_s``; returns when the replay is over. The stream watch steps from the first
    sample to the last of the replay's ``frames`` (default: counted from the recording here), so
    the silence after the end of a replay is not taken for stale mocap."""
    if frames is None:
        frames = len(load_recording(recording).window(start, end).frames)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg = load_config(config_path).replace(mocap={"zenoh_endpoint": endpoint})
    if fmt is not None:
        cfg = cfg.replace(mocap={"format": fmt})
    if ros2_keys is not None:
        cfg = cfg.replace(mocap={"ros2_keys": ros2_keys})
    cmd = [sys.executable, "-m", "flightstack.app.cli", "replay-mocap", str(recording), "--config", str(config_path),
           "--zenoh", endpoint, "--format", cfg.mocap.format, "--ros2-keys", cfg.mocap.ros2_keys,
           "--speed", str(speed), "--wait-for-subscribers", "20"]
    if start is not None:
        cmd += ["--start", str(start)]
    if end is not None:
        cmd += ["--end", str(end)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    ingest = MocapIngest(cfg, MonotonicClock(), connect_timeout_ms=10000)
    watch = WrapWatch(cfg, ingest)
    stream = StreamWatch(cfg, ingest)
    ingest.listeners.extend(listeners)
    res = PreflightResult()
    period = 1.0 / (step_hz or cfg.approach.setpoint_hz)
    try:
        t0 = time.monotonic()
        while True:  # the replayer listens once its imports are done: connect when it does
            try:
                await ingest.start()
                break
            except ConnectionError:
                if proc.poll() is not None or time.monotonic() - t0 > 30.0:
                    raise
                await asyncio.sleep(0.2)
        while ingest.samples_in == 0 and proc.poll() is None and time.monotonic() - t0 < timeout_s:
            await asyncio.sleep(0.005)
        pre = asyncio.create_task(check_mocap(cfg, ingest, res, wait_s=preflight_s))
        nxt = time.monotonic()
        while ingest.samples_in < frames and proc.poll() is None and time.monotonic() - t0 < timeout_s:
            stream.step()
            nxt += period
            await asyncio.sleep(max(0.0, nxt - time.monotonic()))
        await pre
        while proc.poll() is None and time.monotonic() - t0 < timeout_s:
            await asyncio.sleep(0.02)
    finally:
        await ingest.close()
        if proc.poll() is None:
            proc.terminate()
        out, err = proc.communicate(timeout=10)
    lines = [ln for ln in out.splitlines() if ln.startswith("{")]
    summary = json.loads(lines[-1]) if lines else {"ok": False, "stderr": err[-2000:]}
    if proc.returncode != 0 or not summary.get("ok", False):
        raise RuntimeError(f"replay-mocap exited {proc.returncode}: {err[-2000:]}")
    return LiveResult(watch.counter.wraps, watch.counter.started, list(res.items), stream.summary(), summary, watch)

