"""Helpers to run a bridge in a subprocess and talk to it, for tests and benchmarks.

Why here and not in ``tests/``: the benchmark (``benchmarks/bridge_speed.py``) and the
flight stack's integration tests need the same things: free loopback ports (several workers
run tests at once on one machine, so nothing may use the fixed PX4 ports), a bridge process
that is started, awaited and stopped cleanly, and a vision forwarder that does what the flight
stack's estimator bridge does (Zenoh mocap in, MAVSDK ``VISION_POSITION_ESTIMATE`` out).
"""

from __future__ import annotations

import asyncio
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flightstack.core.frames import enu_to_ned, quat_enu_flu_to_ned_frd, quat_to_euler
from sim_px4_bridge.sitl.ports import free_ports  # re-exported for the tests (in __all__)

__all__ = ["free_ports", "BridgePorts", "BridgeProcess", "VisionForwarder", "REPO_ROOT"]

REPO_ROOT = Path(__file__).resolve().parents[2]


@dataclass
class BridgePorts:
    listen: int
    send: int
    zenoh: int

    @classmethod
    def pick(cls) -> "BridgePorts":
        a, b, c = free_ports(3)
        return cls(a, b, c)

    @property
    def mavsdk_url(self) -> str:
        return f"udpin://127.0.0.1:{self.send}"

    @property
    def zenoh_endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.zenoh}"


@dataclass
class BridgeProcess:
    """``sim-px4-bridge`` in a subprocess on its own ports; a context manager."""

    config: str = "mission_configs/nominal.toml"
    speed: float = 1.0
    seed: int = 0
    extra: list[str] = field(default_factory=list)
    ports: BridgePorts = field(default_factory=BridgePorts.pick)
    proc: subprocess.Popen | None = None
    lines: list[str] = field(default_factory=list)

    def args(self) -> list[str]:
        return [sys.executable, "-u", "-m", "sim_px4_bridge.cli", "--config", str(REPO_ROOT / self.config),
                "--speed", str(self.speed), "--seed", str(self.seed),
                "--mavlink-listen-port", str(self.ports.listen), "--mavlink-send-port", str(self.ports.send),
                "--zenoh-endpoint", self.ports.zenoh_endpoint, *self.extra]

    def start(self, timeout: float = 30.0) -> "BridgeProcess":
        env = dict(os.environ)
        self.proc = subprocess.Popen(self.args(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     cwd=REPO_ROOT, env=env, bufsize=1)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        self.wait_for(r"vehicle on the launch stand", timeout)
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, pattern: str, timeout: float = 10.0) -> str:
        """The first output line matching ``pattern`` (regex), waiting up to ``timeout`` s."""
        rx = re.compile(pattern)
        end = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < end:
            while seen < len(self.lines):
                if rx.search(self.lines[seen]):
                    return self.lines[seen]
                seen += 1
            if self.proc is not None and self.proc.poll() is not None and seen >= len(self.lines):
                time.sleep(0.05)
                if seen >= len(self.lines):
                    break
            time.sleep(0.02)
        raise TimeoutError(f"bridge output never matched {pattern!r}; output:\n" + "\n".join(self.lines[-40:]))

    def count(self, pattern: str) -> int:
        rx = re.compile(pattern)
        return sum(1 for line in list(self.lines) if rx.search(line))

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(2.0)
        return self.proc.returncode

    def __enter__(self) -> "BridgeProcess":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class VisionForwarder:
    """What the flight stack's estimator bridge does: mocap from Zenoh to MAVSDK vision.

    Subscribes to the drone's mocap key and sends each fresh sample (at most ``rate_hz``) as a
    VISION_POSITION_ESTIMATE in NED. ``enabled = False`` stops sending (vision loss).
    """

    def __init__(self, system: Any, zenoh_endpoint: str, key: str = "mocap/drone/pose", rate_hz: float = 50.0) -> None:
        from mavsdk.asyncio.plugins.mocap import MocapAsync

        from flightstack.core.mocap_codec import decode
        from flightstack.core.zenoh_config import connect_config, open_session

        self.mocap = MocapAsync(system)
        self._decode = decode
        self.session = open_session(connect_config(zenoh_endpoint))
        self.latest = None
        self.received = 0
        self.enabled = True
        self.rate_hz = rate_hz
        self.sub = self.session.declare_subscriber(key, self._on_sample)
        self._task: asyncio.Task | None = None

    def _on_sample(self, sample: Any) -> None:  # Zenoh thread: only store
        self.latest = self._decode(sample.payload.to_bytes())
        self.received += 1

    async def _run(self) -> None:
        from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate

        last_seq = -1
        while True:
            s = self.latest
            if self.enabled and s is not None and s.seq != last_seq and s.is_finite:
                last_seq = s.seq
                n, e, d = enu_to_ned(s.position)
                r, p, y = quat_to_euler(quat_enu_flu_to_ned_frd(s.quat))
                await self.mocap.set_vision_position_estimate(VisionPositionEstimate(
                    0, PositionBody(n, e, d), AngleBody(r, p, y), Covariance([math.nan]), 0))
            await asyncio.sleep(1.0 / self.rate_hz)

    def start(self) -> "VisionForwarder":
        self._task = asyncio.get_running_loop().create_task(self._run())
        return self

    async def close(self) -> None:
        if self._task is not None:
            self._task.cancel()
            try:
                await self._task
            except (asyncio.CancelledError, Exception):
                pass
        self.sub.undeclare()
        self.session.close()


class PymavlinkVision:
    """A vision sender that does not depend on MAVSDK: Zenoh mocap in, pymavlink
    VISION_POSITION_ESTIMATE out (to the bridge's listen port), on its own thread.

    Tests use it where a MAVSDK instance is shut down on purpose (offboard loss) and the
    estimate must stay valid.
    """

    def __init__(self, ports: BridgePorts, key: str = "mocap/drone/pose", rate_hz: float = 50.0) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil

        from flightstack.core.mocap_codec import decode
        from flightstack.core.zenoh_config import connect_config, open_session

        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports.listen}", source_system=255,
                                               source_component=197)
        self._decode = decode
        self.session = open_session(connect_config(ports.zenoh_endpoint))
        self.latest = None
        self.enabled = True
        self.sent = 0
        self.rate_hz = rate_hz
        self.sub = self.session.declare_subscriber(key, lambda s: setattr(self, "latest", self._decode(s.payload.to_bytes())))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last = -1
        while not self._stop.wait(1.0 / self.rate_hz):
            s = self.latest
            if not self.enabled or s is None or s.seq == last or not s.is_finite:
                continue
            last = s.seq
            n, e, d = enu_to_ned(s.position)
            r, p, y = quat_to_euler(quat_enu_flu_to_ned_frd(s.quat))
            self.conn.mav.vision_position_estimate_send(int(s.t_capture * 1e6), n, e, d, r, p, y)
            self.sent += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sub.undeclare()
        self.session.close()
        self.conn.close()
