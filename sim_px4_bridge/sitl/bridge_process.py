"""The one bridge launcher: ``sim-px4-bridge`` in a subprocess, started, read and stopped.

Why one: ``sim-mission`` (``sim_px4_bridge.sitl.mission``), the integration tests and the
benchmarks all need the same things: free loopback ports (several runs share one machine, so
nothing may use the fixed PX4 ports), a bridge process that is started, awaited and stopped
cleanly, its output kept (and, for a mission, written to a log file as it comes), and its
readiness and result read from its structured reports (``sim_px4_bridge.cli.parse_report``),
never from its human-readable lines.

Vision for a test that drives MAVSDK itself: the onboard ``VisionForwarder``
(``flightstack.adapters.mocap_ingest``) with ``MavsdkVision`` as its vehicle (``start_vision``).
``PymavlinkVision`` is a different client on purpose (pymavlink, no MAVSDK).
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any, Sequence

from flightstack.core.frames import enu_to_ned, quat_enu_flu_to_ned_frd, quat_to_euler
from flightstack.core.mocap_codec import decode
from flightstack.core.zenoh_config import connect_config, open_session
from sim_px4_bridge.report import parse_report
from sim_px4_bridge.sitl.ports import free_ports  # re-exported for the tests (in __all__)

if TYPE_CHECKING:  # the ingest pulls in the stack's estimators (seconds of imports): a launcher needs none
    from flightstack.adapters.mocap_ingest import MocapIngest, VisionForwarder

__all__ = ["free_ports", "BridgePorts", "BridgeProcess", "BridgeNotReady", "MavsdkVision", "VisionLink",
           "start_vision", "PymavlinkVision", "REPO_ROOT"]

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


class BridgeNotReady(TimeoutError):
    """The bridge exited, or sent no ``ready`` report in time (the message ends with its output)."""


@dataclass
class BridgeProcess:
    """``sim-px4-bridge`` in a subprocess on its own ports; a context manager.

    The options a caller sets are the bridge's own (``sim_px4_bridge.cli``); ``extra`` carries
    any other command-line option. ``config`` and ``faults`` are relative to the repository (or
    absolute): the bridge runs with the repository as its working directory.
    ``log_path``: every output line is also written there as it comes (flushed per line, so the
    file is complete up to a kill). ``own_session``: the bridge gets its own session, so a
    Ctrl-C in the terminal reaches only the caller, which then stops the bridge itself.
    """

    config: str | Path = "mission_configs/nominal.toml"
    speed: float = 1.0
    seed: int = 0
    faults: str | Path | None = None
    gui: bool = False
    exit_on_disarm: bool = False
    wait_for_ack_s: float = 0.0
    lockstep_timeout_s: float | None = None  # None: the bridge's default
    quiet: bool = False
    extra: list[str] = field(default_factory=list)
    ports: BridgePorts = field(default_factory=BridgePorts.pick)
    log_path: Path | None = None
    own_session: bool = False
    proc: subprocess.Popen | None = None
    #: every output line, as read (reports included)
    lines: list[str] = field(default_factory=list)
    #: the structured reports, in order (``{"bridge": "ready" | "exit", ...}``)
    reports: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._reader: threading.Thread | None = None
        self._ready = threading.Event()  # set by the ready report, or by the end of the output
        self._log: IO[str] | None = None

    # ---- the command
    def args(self) -> list[str]:
        cmd = [sys.executable, "-u", "-m", "sim_px4_bridge.cli", "--config", str(REPO_ROOT / self.config),
               "--speed", str(self.speed), "--seed", str(self.seed),
               "--mavlink-listen-port", str(self.ports.listen), "--mavlink-send-port", str(self.ports.send),
               "--zenoh-endpoint", self.ports.zenoh_endpoint]
        if self.faults is not None:
            cmd += ["--faults", str(REPO_ROOT / self.faults)]
        if self.gui:
            cmd.append("--gui")
        if self.exit_on_disarm:
            cmd.append("--exit-on-disarm")
        if self.wait_for_ack_s > 0.0:
            cmd += ["--wait-for-ack", f"{self.wait_for_ack_s:g}"]
        if self.lockstep_timeout_s is not None:
            cmd += ["--lockstep-timeout", f"{self.lockstep_timeout_s:g}"]
        if self.quiet:
            cmd.append("--quiet")
        return cmd + list(self.extra)

    # ---- start
    def start(self, timeout: float = 30.0) -> "BridgeProcess":
        """Start the bridge and return once it reported ``ready``; on failure stop it and raise
        ``BridgeNotReady``."""
        return self.spawn().wait_ready(timeout)

    def spawn(self) -> "BridgeProcess":
        """Start the bridge process and return at once (its boot takes about a second: a caller
        can prepare its own side meanwhile); ``wait_ready`` then waits for its ``ready`` report."""
        if self.log_path is not None:
            Path(self.log_path).parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.log_path, "w", encoding="utf-8")
        self.proc = subprocess.Popen(self.args(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     cwd=REPO_ROOT, env=dict(os.environ), bufsize=1,
                                     start_new_session=self.own_session)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        return self

    def wait_ready(self, timeout: float = 30.0) -> "BridgeProcess":
        """Return once the spawned bridge reported ``ready``; if it exits or sends no such
        report within ``timeout`` s, stop it and raise ``BridgeNotReady``."""
        self._ready.wait(timeout)
        if self.ready is None:
            self.stop()
            raise BridgeNotReady(f"the bridge sent no ready report within {timeout:g} s (exit {self.proc.returncode}); "
                                 "output:\n" + "\n".join(self.lines[-40:]))
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        try:
            for raw in self.proc.stdout:
                line = raw.rstrip("\n")
                self.lines.append(line)
                if self._log is not None:
                    self._log.write(raw)
                    self._log.flush()
                rep = parse_report(line)
                if rep is not None:
                    self.reports.append(rep)
                    if rep["bridge"] == "ready":
                        self._ready.set()
        finally:
            self._ready.set()  # no more output: whoever waits for readiness stops waiting

    # ---- reports
    def report(self, kind: str) -> dict[str, Any] | None:
        """The last report of ``kind`` (``ready``, ``exit``) read so far, or None."""
        for rep in reversed(self.reports):
            if rep["bridge"] == kind:
                return rep
        return None

    @property
    def ready(self) -> dict[str, Any] | None:
        return self.report("ready")

    @property
    def exit_report(self) -> dict[str, Any] | None:
        """Where the bridge's run ended; complete once ``stop`` or ``wait`` returned (None: it
        was killed, or it did not get that far)."""
        return self.report("exit")

    # ---- the human-readable log
    def wait_for(self, pattern: str, timeout: float = 10.0) -> str:
        """The first output line matching ``pattern`` (regex), waiting up to ``timeout`` s. For
        tests of what the bridge logs (its PX4-like messages), not for its state."""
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

    # ---- the process
    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait(self, timeout: float) -> int | None:
        """Wait up to ``timeout`` s for the bridge to exit by itself (``--duration``,
        ``--exit-on-disarm``); its return code, with all its output read, or None if it still runs."""
        if self.proc is None:
            return None
        try:
            self.proc.wait(max(0.0, timeout))
        except subprocess.TimeoutExpired:
            return None
        self._finish_reading()
        return self.proc.returncode if self.proc is not None else None

    def kill(self) -> None:
        """SIGKILL: vehicle, mocap and clock vanish at once (a fault scenario)."""
        if self.proc is not None:
            try:
                self.proc.kill()
            except OSError:
                pass

    def stop(self, timeout: float = 10.0) -> int:
        """SIGTERM (the bridge then sends its final tick and exit report), SIGKILL after
        ``timeout`` s; returns the exit code once all its output is read."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._finish_reading()
        return self.proc.returncode

    def _finish_reading(self, timeout: float = 5.0) -> None:
        if self._reader is not None:
            self._reader.join(timeout)
        if self._log is not None and (self._reader is None or not self._reader.is_alive()):
            self._log.close()
            self._log = None

    def __enter__(self) -> "BridgeProcess":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


class MavsdkVision:
    """The vehicle side of the onboard ``VisionForwarder`` for a test that holds its own MAVSDK
    ``System``: ``send_vision`` as ``flightstack.adapters.vehicle.Vehicle.send_vision`` does it,
    through that system's Mocap plugin.

    Why not the ``Vehicle`` adapter itself: it opens its own MAVSDK connection, and these tests
    (and ``benchmarks/bridge_speed.py``) drive MAVSDK's plugins on a connection of their own;
    one ``udpin`` port cannot be opened twice. This is the only part that differs.
    """

    def __init__(self, system: Any) -> None:
        from mavsdk.asyncio.plugins.mocap import MocapAsync  # third-party, loaded where used: the launcher needs no MAVSDK

        self.mocap = MocapAsync(system)

    async def send_vision(self, pos_enu: Sequence[float], quat_enu_flu: Sequence[float]) -> None:
        from mavsdk.plugins.mocap import AngleBody, Covariance, PositionBody, VisionPositionEstimate  # as above

        n, e, d = enu_to_ned(pos_enu)
        roll, pitch, yaw = quat_to_euler(quat_enu_flu_to_ned_frd(quat_enu_flu))
        await self.mocap.set_vision_position_estimate(
            VisionPositionEstimate(0, PositionBody(n, e, d), AngleBody(roll, pitch, yaw), Covariance([float("nan")]), 0))


@dataclass
class VisionLink:
    """A running onboard vision path: the mocap ingest (drone only) and its ``VisionForwarder``."""

    ingest: MocapIngest
    forwarder: VisionForwarder

    async def stop(self) -> None:
        """The companion computer's vision stops (vision loss); the ingest stays open."""
        await self.forwarder.detach()

    async def close(self) -> None:
        await self.forwarder.detach()
        await self.ingest.close()


async def start_vision(cfg: Any, system: Any, zenoh_endpoint: str, hz: float = 50.0) -> VisionLink:
    """Forward the bridge's drone mocap to ``system`` as the flight stack does: ``MocapIngest``
    (validated samples) into ``VisionForwarder`` at ``hz``, on the monotonic clock (the bridge
    is not held in lockstep: nothing acks its ticks)."""
    from flightstack.adapters.clock import MonotonicClock  # deferred: the launcher loads no flight-stack module
    from flightstack.adapters.mocap_ingest import MocapIngest, VisionForwarder  # deferred: as above

    ingest = MocapIngest(cfg.replace(mocap={"zenoh_endpoint": zenoh_endpoint}), MonotonicClock(), bodies=("drone",))
    await ingest.start()
    fwd = VisionForwarder(ingest, MavsdkVision(system), hz)
    fwd.attach()
    return VisionLink(ingest, fwd)


class PymavlinkVision:
    """A vision sender that does not depend on MAVSDK: Zenoh mocap in, pymavlink
    VISION_POSITION_ESTIMATE out (to the bridge's listen port), on its own thread.

    Tests use it where a MAVSDK instance is shut down on purpose (offboard loss) and the
    estimate must stay valid.
    """

    def __init__(self, ports: BridgePorts, key: str = "mocap/drone/pose", rate_hz: float = 50.0) -> None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink import mavutil  # after MAVLINK20 is set: read at import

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
