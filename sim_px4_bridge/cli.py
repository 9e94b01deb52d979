"""``sim-px4-bridge``: the simulated vehicle, as PX4 over MAVLink and a Vicon over Zenoh.

Usage::

    sim-px4-bridge --config mission_configs/nominal.toml [--speed X] [--seed N] [--gui]
                   [--faults FILE] [--exit-on-disarm] [--duration S]
                   [--mavlink-listen-port 14580] [--mavlink-send-port 14540]
                   [--zenoh-endpoint tcp/127.0.0.1:7447] [--lockstep-timeout 5] [--no-lockstep]
                   [--wait-for-ack S] [--no-udp-acks] [--mocap-clock sim|monotonic] [--stats-out FILE]
                   [--quiet]

It starts the PyBullet world (``sim_px4_bridge.world.perching_world``), the PX4 emulation
(``px4_emulation``), the MAVLink endpoint (``mavlink_endpoint``), the mocap publisher
(``mocap_publisher``) and the lockstep clock (``lockstep``), prints where it listens, then a
one-line state summary at 1 Hz of wall time, and runs until Ctrl-C / SIGTERM, until
``--duration`` simulated seconds have passed, or (``--exit-on-disarm``) ``--exit-delay``
simulated seconds (default 2) after the vehicle disarms having been armed, so the final line
shows where it came to rest.

Reports (what a program reads; the other lines are for people and may change): two lines on
stdout are one JSON object each, marked by the key ``"bridge"`` (``REPORT_KEY``, read with
``parse_report``):

* ``{"bridge": "ready", ...}`` once the bridge listens and the vehicle stands on the launch stand
  (before any ``--wait-for-ack`` wait): its MAVLink ports and MAVSDK URL, its Zenoh endpoint and
  clock key, config, seed, speed, physics rate, the stand and the faults;
* ``{"bridge": "exit", ...}``, always the last line: ``t``, ``pos`` (x, y, z), ``wraps``,
  ``armed``, ``mode``, ``diverged`` and ``diverged_at`` (the world's tether integration blew up
  during the run, ``PerchingWorld.diverged``, and the outcome is not physical), ``disarmed_at``,
  ``steps``, ``rtf`` and ``lockstep_timeouts``. The ready report's ``ack_udp_port`` is the
  loopback UDP port lockstep acks may also come to (``sim_px4_bridge.lockstep``, rule 6; None with
  ``--no-udp-acks``). The human-readable
  ``sim-px4-bridge: exit t=<s> pos=(x, y, z) wraps=<w> ... diverged=<0|1>`` comes just before it.

Where things are (defaults from the mission config, overridable on the command line):

* MAVLink: listens on UDP ``127.0.0.1:14580`` and sends to ``127.0.0.1:14540`` (PX4 SITL's
  offboard-API link); connect MAVSDK with ``udpin://127.0.0.1:14540`` (``[mavlink]
  connect_url``); a pymavlink ground station can use ``udpout:127.0.0.1:14580``. System 1,
  component 1.
* Zenoh: the bridge *listens* on ``[mocap] zenoh_endpoint`` (``tcp/127.0.0.1:7447``), peer
  mode, multicast and gossip scouting off (``flightstack.core.zenoh_config``); consumers connect.
  Keys: ``mocap/drone/pose``, ``mocap/weight/pose`` (``rate_hz``), ``mocap/branch/pose``
  (1 Hz), payload ``flightstack.core.mocap_codec``; ``sim/clock`` ticks and ``sim/clock/ack`` acks
  (``flightstack.core.sim_clock``; protocol in ``sim_px4_bridge.lockstep``); ``sim/truth``: the world's
  ground truth (JSON, ``flightstack.core.sim_clock.decode_truth``) at every mocap frame, before its tick,
  for the flight log; ``sim/clock/frame``: each frame's messages (its samples, truth and tick, in
  that order, each with its key and bytes) again as one message (``flightstack.core.sim_clock.encode_frame``),
  which a lockstep flight stack takes instead of the keys one by one; each frame also names the
  UDP port acks may come to instead (its ``sim/clock/ack/udp`` item, before the tick). The frame
  and ack messages are ``express``, and the bridge offers Zenoh's low-latency transport to a
  consumer that asks for it (``flightstack.core.zenoh_config``).
* Time: ``--speed 1`` (default) paces to the wall clock, ``--speed 4`` runs 4x, ``--speed 0``
  as fast as possible; a flight stack that acks ticks holds the bridge in lockstep. With
  ``--wait-for-ack S`` simulated time stays at 0 (tick 0 re-announced every 0.25 s, and at once
  when a clock subscriber appears) until the flight stack's first ack, so a mission starts at the same simulated instant in every run:
  use it for reproducible runs. ``--mocap-clock monotonic`` (with ``--no-lockstep`` at ``--speed
  1`` only) stamps the mocap samples on this machine's monotonic clock instead of simulated time,
  as a lab's mocap on the companion computer is stamped (``flightstack.core.mocap_codec``): a
  flight stack on its onboard clock, which subscribes to no simulation clock, then reads them as
  it would onboard (``benchmarks/flightstack_latency.py`` measures the onboard stack that way).

Start state: the vehicle rests on a *launch stand* at ``[start] position_m`` with its tether
hanging, disarmed, in HOLD, landed (EXTENDED_SYS_STATE ON_GROUND). Physics is frozen while it
stands (the stand holds it); arming and switching to OFFBOARD (or NAV_TAKEOFF) releases it with
the motors at hover thrust and the world's controller cleared. The stand is HOME.

The seed (``--seed``, default ``[sim] seed``) seeds the world, the mocap noise and dropouts,
and the MAVLink drop faults.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import select
import signal
import sys
import time
from pathlib import Path
from typing import Any, Sequence

from flightstack.core.config import MissionConfig, load_config
from flightstack.core.errors import ConfigError
from flightstack.core.frames import quat_to_euler
from flightstack.core.sim_clock import ack_udp_key, encode_ack_address, encode_frame, encode_truth, frame_key, truth_key
from flightstack.core.zenoh_config import listen_config, open_session
from sim_px4_bridge.faults import FaultError, FaultSchedule, load_faults
from sim_px4_bridge.lockstep import LockstepServer, Pacer, subscribe_acks
from sim_px4_bridge.px4.mavlink_endpoint import Px4MavlinkServer, UdpLink
from sim_px4_bridge.mocap_publisher import BodyPoses, MocapStream, ZenohMocapPublisher
from sim_px4_bridge.perch import PerchTracker
from sim_px4_bridge.px4.control import AttitudeTarget
from sim_px4_bridge.px4.emulation import Px4Emulation, VehicleState
from sim_px4_bridge.report import report_line

__all__ = ["Bridge", "main", "build_parser"]

#: ``--mocap-clock``: what the mocap samples are stamped on
MOCAP_CLOCKS = ("sim", "monotonic")
MONOTONIC_NEEDS = ("--mocap-clock monotonic needs --no-lockstep and --speed 1 "
                   "(simulated time must be wall time for its stamps to be)")
@contextlib.contextmanager
def _without_scipy_linalg():
    """``scipy.linalg`` cannot be imported inside (when no one has imported it yet). numba's first
    compile or cache load (the world's kernel warm-up, in ``Bridge``) checks for a BLAS by
    importing ``scipy.linalg``: 0.2 to 0.3 s of the bridge's boot, for kernels that use no linear
    algebra. Without it numba notes "no BLAS" and loads the same kernels; a kernel that did call
    ``np.dot`` or ``np.linalg`` would fail to compile with numba's "scipy 0.16+ is required for
    linear algebra"."""
    if "scipy.linalg" in sys.modules:
        yield
        return
    sys.modules["scipy.linalg"] = None  # type: ignore[assignment]  # import scipy.linalg -> ImportError
    try:
        yield
    finally:
        if sys.modules.get("scipy.linalg", 0) is None:
            del sys.modules["scipy.linalg"]


def _log(msg: str) -> None:
    print(f"sim-px4-bridge: {msg}", flush=True)


def _report(kind: str, fields: dict[str, Any]) -> None:
    print(report_line(kind, fields), flush=True)


class Bridge:
    """One running bridge: world, emulation, MAVLink, mocap and clock, stepped together."""

    def __init__(self, cfg: MissionConfig, speed: float = 1.0, seed: int | None = None, gui: bool = False,
                 faults: FaultSchedule | None = None, listen_port: int | None = None, send_port: int | None = None,
                 zenoh_endpoint: str | None = None, lockstep_timeout: float = 5.0, lockstep: bool = True,
                 quiet: bool = False, record_setpoints: bool = False, mocap_clock: str = "sim",
                 udp_acks: bool = True) -> None:
        from sim_px4_bridge.world.perching_world import PerchingWorld  # pybullet (optional sim extra) only here

        if mocap_clock not in MOCAP_CLOCKS:  # before anything is built or bound
            raise ValueError(f"mocap clock {mocap_clock!r}: one of {', '.join(MOCAP_CLOCKS)}")
        if mocap_clock == "monotonic" and (lockstep or speed != 1.0):
            raise ValueError(MONOTONIC_NEEDS)

        self.faults = faults or FaultSchedule()
        off = self.faults.branch_offset()
        if any(off):
            cfg = cfg.replace(branch={"position_m": [a + b for a, b in zip(cfg.branch.position_m, off)]})
        self.cfg = cfg
        self.speed = speed
        self.seed = cfg.sim.seed if seed is None else seed
        self.quiet = quiet
        self.world = PerchingWorld(cfg, seed=self.seed, gui=gui)
        self.stand = tuple(float(v) for v in cfg.start.position_m)
        self.stand_yaw = math.radians(cfg.start.yaw_deg)
        self.ws = self._reset_world(armed=False)
        self.dt = self.world.dt
        self.emu = Px4Emulation(self.world.params, home=self.stand, home_yaw=self.stand_yaw, log=_log)
        mc = cfg.mavlink
        self.listen_port = listen_port or mc.bridge_listen_port
        self.send_port = send_port or mc.bridge_send_port
        self.link = UdpLink(self.listen_port, self.send_port, seed=self.seed)
        self.record_setpoints = record_setpoints
        self.setpoint_log: list[tuple[float, float, tuple]] = []  # (wall received, wall applied, key)
        self._sp_received: dict[tuple, float] = {}
        self.server = Px4MavlinkServer(self.link, self.emu, self.world.params, self.world.set_params,
                                       (mc.origin_lat_deg, mc.origin_lon_deg, mc.origin_alt_m), log=_log,
                                       on_setpoint=self._on_setpoint if record_setpoints else None)
        m = cfg.mocap
        self.zenoh_endpoint = zenoh_endpoint or m.zenoh_endpoint
        self.session = open_session(listen_config(self.zenoh_endpoint))
        self.mocap = MocapStream(m, cfg.branch.position_m, cfg.branch.axis, seed=self.seed, faults=self.faults)
        self.publisher = ZenohMocapPublisher(self.session, [m.drone_key, m.weight_key, m.branch_key])
        self.clock_pub = self.session.declare_publisher(m.clock_key)
        #: a clock subscriber appeared (Zenoh matching status): while held at t = 0 (``--wait-for-ack``)
        #: frame 0 is announced again at once, not at the next 0.25 s re-announcement
        self._clock_matched = False
        # ground truth for the flight log (sim only: flightstack logs it on /truth when present)
        self._truth_key = truth_key(m.clock_key)
        self.truth_pub = self.session.declare_publisher(self._truth_key)
        #: the frame's messages, each also on its own key, as one message (``sim_clock.encode_frame``):
        #: what a lockstep flight stack subscribes to (one callback a frame instead of four)
        #: ``express``: out at once, not held for Zenoh's batching (the stack waits for nothing else)
        self.frame_pub = self.session.declare_publisher(frame_key(m.clock_key), express=True)
        self._frame_items: list[tuple[str, bytes]] = []
        #: this frame's samples and truth for their own keys, put after the frame message
        self._key_items: list[tuple[str, bytes]] = []
        #: acks by UDP too (``lockstep``, rule 6): a free loopback port, named in every frame
        self.lockstep = LockstepServer(timeout_s=lockstep_timeout, enabled=lockstep, log=_log,
                                       udp_port=0 if udp_acks else None)
        self.ack_sub = subscribe_acks(self.session, m.clock_key, self.lockstep)
        port = self.lockstep.ack_port
        self._ack_item = None if port is None else (ack_udp_key(m.clock_key), encode_ack_address("127.0.0.1", port))
        #: what the bridge's ``select`` waits on: its MAVLink socket, the Zenoh acks' wake pipe, the UDP acks
        self._wake_fd, self._ack_fd = self.lockstep.wake_fd, self.lockstep.ack_fd
        self._wait_fds = [self.link.fileno(), self._wake_fd] + ([] if port is None else [self._ack_fd])
        self.clock_match = self.clock_pub.declare_matching_listener(self._on_clock_match)
        self.frame_match = self.frame_pub.declare_matching_listener(self._on_clock_match)
        self.pacer = Pacer(speed)
        #: the perch definition's per-step parts (closest hull approach, fouling) over the armed
        #: flight to the descent, judged at the exit (``sim_px4_bridge.perch``: the env's and perch-eval's rule)
        self.perch = PerchTracker.for_config(cfg)
        self._drone_hit = False  # the hull touched the branch or the floor while armed in the air
        #: the descent began (the first attitude setpoint): the perch definition's per-step parts
        #: cover the flight up to it, as the env's episode does (in the hang the cord runs past the
        #: hull by design; the descent is judged by where it ends)
        self._descending = False
        self._fouled_at: float | None = None  # when the weight or the cord first touched the drone
        #: steps the perch definition has not looked at yet (``_observe_steps``)
        self._unobserved: list[tuple[Any, Any, Any, float]] = []
        #: mocap stamps on the monotonic clock (``--mocap-clock monotonic``)
        self.mocap_monotonic = mocap_clock == "monotonic"
        self.step_n = 0
        self.t = 0.0
        self.pending_tick: int | None = None
        self.stop = False
        self._target: Any = None
        self._diverged_at: float | None = None
        self._wall0 = time.monotonic()
        self._next_summary = self._wall0 + 1.0
        self._summary_t = (self._wall0, 0.0)
        self.stats: dict[str, Any] = {}
        self._update_telemetry()
        # frame 0: the mocap at t = 0 and tick 0, so a flight stack can ack before anything moves
        payloads, _ = self.mocap.step(BodyPoses(0.0, self.ws.drone_pos, self.ws.drone_quat, self.ws.weight_pos))
        self._frame0 = payloads
        self._publish_mocap(payloads)
        self._publish_tick()

    def _reset_world(self, armed: bool):
        self._bar_friction = None  # the rebuilt world has the config's
        return self.world.reset(seed=self.seed, drone_pos=self.stand, yaw=self.stand_yaw, armed=armed, hold=False)

    def _on_clock_match(self, status: Any) -> None:
        """Zenoh's thread: a subscriber on the clock key appeared (or the last one left)."""
        if status.matching:
            self._clock_matched = True
            self.lockstep.wake()

    def _publish_mocap(self, payloads: list[tuple[str, bytes]], now: bool = False) -> None:
        """Mocap samples into the next frame message, and on their keys: ``now``, or (samples
        of a frame's own step) right after that frame (``_publish_tick``)."""
        self._frame_items.extend(payloads)
        if now:
            self.publisher.put(payloads)
        else:
            self._key_items.extend(payloads)

    def _publish_tick(self, final: bool = False) -> None:
        """The frame message (the samples and the truth since the last one, the UDP ack address,
        and this tick), then the same samples, truth and tick on their own keys, in that order.
        The frame first: it is what a lockstep flight stack waits for, and the puts on the keys
        (which only other clients take) go out while it works."""
        tick = self.lockstep.tick_payload(self.step_n, self.t, self.speed, final=final)
        if self._ack_item is not None:
            self._frame_items.append(self._ack_item)
        self._frame_items.append((self.cfg.mocap.clock_key, tick))
        self.frame_pub.put(encode_frame(self._frame_items))
        self._frame_items.clear()
        if self._key_items:
            truth_key = self._truth_key
            for key, data in self._key_items:
                if key == truth_key:
                    self.truth_pub.put(data)
                else:
                    self.publisher.put(((key, data),))
            self._key_items.clear()
        self.clock_pub.put(tick)
        if not final:
            self.pending_tick = self.step_n

    # ---- setpoint latency instrumentation (benchmark) ------------------------------------------
    @staticmethod
    def _key(target: Any) -> tuple:
        return tuple(round(v, 5) for v in _flatten(target))

    def _on_setpoint(self, target: Any) -> None:
        k = self._key(target)
        if k not in self._sp_received:
            self._sp_received[k] = time.monotonic()

    # ---- one physics step ----------------------------------------------------------------------
    def _update_telemetry(self) -> None:
        tel, ws = self.server.tel, self.ws
        tel.t, tel.pos, tel.vel, tel.quat, tel.rate = self.t, ws.drone_pos, ws.drone_vel, ws.drone_quat, ws.drone_rate

    def physics_step(self) -> None:
        ws, emu, world = self.ws, self.emu, self.world
        if self.faults.faults:  # a scenario's bridge-side faults now (none: what the calls would give)
            self.link.drop_rate = self.faults.mavlink_drop_rate(self.t)
            emu.arming_block = self.faults.arming_denied(self.t)
            emu.offboard_block = self.faults.offboard_denied(self.t)
            mu = self.faults.bar_friction(self.t)
            if mu != self._bar_friction:
                world.set_bar_friction(mu)
                self._bar_friction = mu
        thrust = world.controller.last_thrust if (world.armed and self._target is not None) else 0.0
        vs = VehicleState(ws.drone_pos, ws.drone_vel, quat_to_euler(ws.drone_quat)[2], thrust)
        on_stand = emu.on_stand
        target = emu.update(self.t, vs, self.dt)
        if on_stand and not emu.on_stand:  # released from the stand: hand over at hover
            if self.faults.release_t is None:
                self.faults.release_t = self.t  # from_release fault times count from here
            self.ws = ws = self._reset_world(armed=True)
            self._target = None
        if emu.armed and not world.armed:
            world.arm()
        elif not emu.armed and world.armed:
            world.disarm()
        if target is not self._target:
            world.set_target(target)
            self._target = target
            if self.record_setpoints and target is not None:
                k = self._key(target)
                t_rx = self._sp_received.pop(k, None)
                if t_rx is not None and len(self.setpoint_log) < 200000:
                    self.setpoint_log.append((t_rx, time.monotonic(), k))
        if not emu.on_stand:
            self.ws = ws = world.step()
            if isinstance(self._target, AttitudeTarget):
                self._descending = True
            if emu.armed and not ws.diverged and not self._descending:
                # the perch definition's look at this step, taken while the bridge next waits
                # (``_observe_steps``): the same steps in the same order, off the lockstep's
                # critical path (the cord nodes are the solver's own array: copied)
                self._unobserved.append((ws.drone_pos, ws.weight_pos, world.tether_positions().copy(), self.t + self.dt))
                if len(self._unobserved) >= 64:
                    self._observe_steps()
                self._drone_hit = self._drone_hit or bool(ws.drone_contact)
            if getattr(ws, "diverged", False) and self._diverged_at is None:
                self._diverged_at = self.t
                _log(f"world: the tether's integration diverged at t={self.t:.3f} s (PerchingWorld.diverged): "
                     "from here on the state is not physical")
        self.step_n += 1
        self.t = self.step_n * self.dt
        self._update_telemetry()
        self.server.sim_tick(self.t)
        if self.mocap_monotonic:
            self.mocap.stamp_offset_s = self.pacer.wall_offset_s()
        payloads, frame = self.mocap.step(BodyPoses(self.t, ws.drone_pos, ws.drone_quat, ws.weight_pos))
        if payloads:
            self._publish_mocap(payloads, now=not frame)
        if frame:
            self._publish_truth()
            self._publish_tick()

    def _observe_steps(self) -> None:
        """The perch definition's per-step parts (closest hull approach, fouling) for the steps
        stepped since the last call, in order; each fouling dated at its step's end."""
        for drone_pos, weight_pos, nodes, t_end in self._unobserved:
            self.perch.observe(drone_pos, weight_pos, nodes)
            if self.perch.fouled and self._fouled_at is None:
                self._fouled_at = t_end
        self._unobserved.clear()

    def _publish_truth(self) -> None:
        """The world's state at this frame, before its tick (so a logger has it for that tick)."""
        ws = self.ws
        rec = {"t": self.t, "step": self.step_n, "drone_pos": ws.drone_pos, "drone_vel": ws.drone_vel,
               "drone_quat": ws.drone_quat, "weight_pos": ws.weight_pos, "wraps": ws.wraps,
               "tether_contact": bool(ws.tether_contact), "drone_contact": bool(ws.drone_contact),
               "armed": bool(self.emu.armed), "mode": self.emu.mode.value, "thrust": float(ws.thrust),
               "on_stand": bool(self.emu.on_stand), "diverged": self._diverged_at is not None}
        try:
            data = encode_truth(rec)
        except Exception:
            return
        self._frame_items.append((self._truth_key, data))
        self._key_items.append((self._truth_key, data))  # on its key after the frame (``_publish_tick``)

    # ---- the loop ------------------------------------------------------------------------------
    def banner(self) -> None:
        m = self.cfg.mocap
        _log(f"MAVLink udp listen 127.0.0.1:{self.listen_port}, send 127.0.0.1:{self.send_port} "
             f"(MAVSDK: udpin://127.0.0.1:{self.send_port}), sysid 1 compid 1")
        udp = self.lockstep.ack_port
        _log(f"Zenoh listen {self.zenoh_endpoint} (peer, no scouting); mocap {m.drone_key} {m.weight_key} "
             f"@ {m.rate_hz:g} Hz, {m.branch_key} @ 1 Hz; clock {m.clock_key}, acks {m.clock_key}/ack"
             + ("" if udp is None else f" or UDP 127.0.0.1:{udp}"))
        _log(f"config {self.cfg.source}, seed {self.seed}, speed {self.speed:g}"
             f"{' (as fast as possible)' if self.speed <= 0 else ''}, physics {1 / self.dt:g} Hz, "
             f"faults: {self.faults.describe()}")
        _log(f"vehicle on the launch stand at {tuple(round(v, 3) for v in self.stand)}, disarmed, HOLD")

    def ready_report(self) -> dict[str, Any]:
        """Where the bridge listens and what it simulates (the ``ready`` report's fields)."""
        m = self.cfg.mocap
        return {"mavlink_listen_port": self.listen_port, "mavlink_send_port": self.send_port,
                "mavsdk_url": f"udpin://127.0.0.1:{self.send_port}", "zenoh_endpoint": self.zenoh_endpoint,
                "clock_key": m.clock_key, "config": str(self.cfg.source), "seed": self.seed, "speed": self.speed,
                "physics_hz": 1 / self.dt, "stand_m": [float(v) for v in self.stand],
                "faults": self.faults.describe(), "ack_udp_port": self.lockstep.ack_port}

    def _wait(self, timeout: float) -> None:
        if self._unobserved:  # work that waits for nothing, done while the flight stack works
            self._observe_steps()
        try:
            r, _, _ = select.select(self._wait_fds, [], [], max(0.0, timeout))
        except (InterruptedError, ValueError):
            return
        for fd in r:
            if fd == self._wake_fd:
                self.lockstep.drain_wake()
            elif fd == self._ack_fd:
                self.lockstep.read_udp_acks()

    def summary_line(self, now: float) -> str:
        w0, t0 = self._summary_t
        rtf = (self.t - t0) / (now - w0) if now > w0 else 0.0
        self._summary_t = (now, self.t)
        p = self.ws.drone_pos
        ls = self.lockstep
        return (f"t={self.t:8.2f} rtf={rtf:5.2f} mode={self.emu.mode.value:<9} armed={int(self.emu.armed)} "
                f"landed={int(self.emu.landed)} pos=({p[0]:+.2f},{p[1]:+.2f},{p[2]:+.2f}) wraps={self.ws.wraps:+.2f} "
                f"vision={'ok' if self.emu.pos_valid() else 'stale'} lockstep={'on' if ls.engaged else 'off'} "
                f"timeouts={ls.timeouts}")

    def run(self, duration: float | None = None, exit_on_disarm: bool = False, exit_delay: float = 2.0,
            wait_for_ack_s: float = 0.0) -> int:
        """The loop; ``wait_for_ack_s`` > 0 holds simulated time at 0 until a flight stack acks
        tick 0 (re-announced every 0.25 s, and at once when a clock subscriber appears, with the
        mocap of t = 0, the same samples and sequence numbers), at most that many wall seconds."""
        self.banner()
        _report("ready", {**self.ready_report(), "wait_for_ack_s": wait_for_ack_s})
        if wait_for_ack_s > 0.0:
            _log(f"waiting up to {wait_for_ack_s:g} s for a flight stack to ack tick 0 on "
                 f"{self.cfg.mocap.clock_key}/ack")
            end = time.monotonic() + wait_for_ack_s
            next_announce = 0.0
            while not self.stop and not self.lockstep.engaged and time.monotonic() < end:
                now = time.monotonic()
                # late subscribers: frame 0 again (same samples, same seq), every 0.25 s and at
                # once when one appears
                if now >= next_announce or self._clock_matched:
                    self._clock_matched = False
                    next_announce = now + 0.25
                    self._publish_mocap(self._frame0)
                    self._publish_tick()
                self.server.poll(self.t)
                self.server.wall_tick(now)
                self._wait(0.05)
            if not self.lockstep.engaged:
                _log(f"no flight stack acked within {wait_for_ack_s:g} s; running free")
            self.pacer.anchor(self.t)
        stepped = False
        while not self.stop:
            now = time.monotonic()
            if not stepped:  # right after a step the read before the next step (below) is enough:
                self.server.poll(self.t)  # the same simulated time, nothing handled in between
            stepped = False
            self.server.wall_tick(now)
            if now >= self._next_summary:
                self._next_summary = now + 1.0
                if not self.quiet:
                    _log(self.summary_line(now))
            if duration is not None and self.t >= duration - 1e-9:
                break
            if exit_on_disarm and self.emu.disarmed_at is not None and self.t - self.emu.disarmed_at >= exit_delay:
                _log(f"mission end: disarmed at t={self.emu.disarmed_at:.2f} s")
                break
            if self.pending_tick is not None and self.lockstep.must_wait(self.pending_tick, now):
                self._wait(0.05)
                continue
            w = self.pacer.wait_s(self.t + self.dt)
            if w > 0.0:
                self._wait(min(w, 0.05))
                continue
            # read MAVLink once more right before the step: an ack that arrived after the poll at
            # the top of this pass released the tick, and the flight stack sent that tick's
            # setpoint before its ack, so the setpoint is waiting in the socket now; without this
            # read it would take effect one physics step late, depending on thread timing
            self.server.poll(self.t)
            self.physics_step()
            stepped = True
        return 0

    def exit_report(self) -> dict[str, Any]:
        """Where the run ended (the ``exit`` report's fields). Times, positions and wraps are
        rounded as the human-readable exit line prints them (1 ms, 0.1 mm, 0.001 turn): what a
        reader compares across runs of a seed is the same with either."""
        p = self.ws.drone_pos
        wall = time.monotonic() - self._wall0
        return {"t": round(self.t, 3), "pos": [round(float(v), 4) for v in p], "wraps": round(float(self.ws.wraps), 3),
                "armed": bool(self.emu.armed), "mode": self.emu.mode.value,
                "diverged": self._diverged_at is not None,
                "diverged_at": None if self._diverged_at is None else round(self._diverged_at, 3),
                "disarmed_at": None if self.emu.disarmed_at is None else round(self.emu.disarmed_at, 3),
                "steps": self.step_n, "rtf": round(self.t / wall if wall > 0 else 0.0, 2),
                "lockstep_timeouts": self.lockstep.timeouts, "perch": self.perch_verdict()}

    def perch_verdict(self) -> dict[str, Any]:
        """The perch definition's sub-criteria of the run so far (``PerchVerdict`` without the
        descent, which the run itself flew: its hang is judged from ``pos`` after the disarm)."""
        self._observe_steps()
        ws = self.ws
        v = self.perch.verdict(float(ws.wraps), self.world.tether_positions(), ws.weight_pos,
                               collision=self._drone_hit, physics_fault=False, diverged=self._diverged_at is not None)
        return {"on_bar": v.on_bar, "clearance": v.clearance, "no_fouling": v.no_fouling,
                "min_hull_axis_m": round(v.min_hull_axis_m, 4) if math.isfinite(v.min_hull_axis_m) else None,
                "body_contact": self._drone_hit,
                "cord_axis_min_m": round(v.cord_axis_min_m, 4), "weight_axis_m": round(v.weight_axis_m, 4),
                "fouled_at": None if self._fouled_at is None else round(self._fouled_at, 3)}

    def final_line(self) -> str:
        r = self.exit_report()
        x, y, z = r["pos"]
        return (f"exit t={r['t']:.3f} pos=({x:.4f}, {y:.4f}, {z:.4f}) wraps={r['wraps']:.3f} "
                f"armed={int(r['armed'])} mode={r['mode']} rtf={r['rtf']:.2f} "
                f"lockstep_timeouts={r['lockstep_timeouts']} diverged={int(r['diverged'])}")

    def collect_stats(self) -> dict[str, Any]:
        wall = time.monotonic() - self._wall0
        ls, link = self.lockstep, self.link
        p = self.ws.drone_pos
        return {
            "t_sim": self.t, "wall_s": wall, "rtf": self.t / wall if wall > 0 else 0.0, "steps": self.step_n,
            "final_pos": list(p), "wraps": self.ws.wraps, "diverged_at": self._diverged_at, "armed": self.emu.armed, "mode": self.emu.mode.value,
            "events": self.emu.events,
            "lockstep": {"acks": ls.acks, "udp_acks": ls.udp_acks, "timeouts": ls.timeouts, "waits": ls.waits,
                         "wait_wall_s": ls.wait_wall_s},
            "mavlink": {"rx_packets": link.rx_packets, "rx_messages": link.rx_messages, "rx_bad": link.rx_bad,
                        "tx_messages": link.tx_messages, "dropped": link.dropped,
                        "unhandled": self.server.unhandled, "setpoints": self.server.setpoints_received,
                        "commands": self.server.commands},
            "mocap": {"published": self.mocap.published, "suppressed": self.mocap.suppressed},
            "setpoint_log": self.setpoint_log,
        }

    def close(self) -> None:
        for obj in (self.clock_match, self.frame_match, self.ack_sub, self.clock_pub, self.frame_pub, self.truth_pub):
            try:
                obj.undeclare()
            except Exception:
                pass
        self.publisher.close()
        try:
            self.session.close()
        except Exception:
            pass
        self.lockstep.close()
        self.link.close()
        self.world.close()


def _flatten(target: Any) -> list[float]:
    out: list[float] = []
    for name in ("position", "velocity", "acceleration", "attitude"):
        v = getattr(target, name, None)
        if v is not None:
            out.extend(float(x) for x in v)
    for name in ("yaw", "thrust"):
        v = getattr(target, name, None)
        if v is not None:
            out.append(float(v))
    return out


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sim-px4-bridge", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", required=True, help="mission TOML (e.g. mission_configs/nominal.toml)")
    ap.add_argument("--speed", type=float, default=1.0, help="simulated seconds per wall second (0: unpaced)")
    ap.add_argument("--seed", type=int, default=None, help="seed of world, mocap noise and faults ([sim] seed)")
    ap.add_argument("--gui", action="store_true", help="PyBullet GUI")
    ap.add_argument("--faults", default=None, help="fault scenario TOML (sim_px4_bridge.faults)")
    ap.add_argument("--exit-on-disarm", action="store_true", help="exit after the vehicle disarms having armed")
    ap.add_argument("--exit-delay", type=float, default=2.0, help="simulated s to run on after that disarm")
    ap.add_argument("--duration", type=float, default=None, help="exit after this many simulated seconds")
    ap.add_argument("--mavlink-listen-port", type=int, default=None, help="UDP port the bridge receives on")
    ap.add_argument("--mavlink-send-port", type=int, default=None, help="UDP port the bridge sends to")
    ap.add_argument("--zenoh-endpoint", default=None, help="loopback endpoint the bridge listens on")
    ap.add_argument("--lockstep-timeout", type=float, default=5.0, help="wall s to wait for an ack")
    ap.add_argument("--no-lockstep", action="store_true", help="never wait for acks")
    ap.add_argument("--wait-for-ack", type=float, default=0.0, metavar="S",
                    help="hold simulated time at 0 until a flight stack acks tick 0 (at most S wall s); "
                         "use it for reproducible missions")
    ap.add_argument("--no-udp-acks", action="store_true",
                    help="take lockstep acks on Zenoh only (no UDP ack port is bound or announced)")
    ap.add_argument("--mocap-clock", choices=MOCAP_CLOCKS, default="sim",
                    help="the mocap samples' time stamps: simulated time, or this machine's monotonic clock "
                         "as onboard (with --no-lockstep --speed 1 only)")
    ap.add_argument("--stats-out", default=None, help="write run statistics (JSON) here at exit")
    ap.add_argument("--quiet", action="store_true", help="no 1 Hz summary lines")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = load_config(args.config)
        faults = load_faults(args.faults)
    except (ConfigError, FaultError) as exc:
        print(f"sim-px4-bridge: {exc}", file=sys.stderr)
        return 2
    if args.speed < 0 or not math.isfinite(args.speed):
        print("sim-px4-bridge: --speed must be >= 0 (0 = as fast as possible)", file=sys.stderr)
        return 2
    if args.mocap_clock == "monotonic" and not (args.no_lockstep and args.speed == 1.0):
        print(f"sim-px4-bridge: {MONOTONIC_NEEDS}", file=sys.stderr)
        return 2
    try:
        with _without_scipy_linalg():
            bridge = Bridge(cfg, speed=args.speed, seed=args.seed, gui=args.gui, faults=faults,
                            listen_port=args.mavlink_listen_port, send_port=args.mavlink_send_port,
                            zenoh_endpoint=args.zenoh_endpoint, lockstep_timeout=args.lockstep_timeout,
                            lockstep=not args.no_lockstep, quiet=args.quiet, record_setpoints=bool(args.stats_out),
                            mocap_clock=args.mocap_clock, udp_acks=not args.no_udp_acks)
    except (OSError, ValueError) as exc:
        print(f"sim-px4-bridge: cannot start: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # zenoh raises its own ZError when the endpoint is taken
        print(f"sim-px4-bridge: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2

    def _stop(signum: int, frame: object) -> None:
        bridge.stop = True

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    rc = 1
    try:
        rc = bridge.run(duration=args.duration, exit_on_disarm=args.exit_on_disarm, exit_delay=args.exit_delay,
                        wait_for_ack_s=args.wait_for_ack)
    finally:
        try:
            bridge._publish_tick(final=True)
        except Exception:
            pass
        if args.stats_out:
            Path(args.stats_out).write_text(json.dumps(bridge.collect_stats()))
        _log(bridge.final_line())
        _report("exit", bridge.exit_report())
        bridge.close()
    return rc


def _exit(rc: int) -> None:
    """Leave at once once everything is written and closed: the interpreter's own finalization
    (numba, PyBullet, Zenoh's runtime) takes about 0.3 s, which a launcher waiting for the
    process to end (``BridgeProcess.wait``) would spend at the end of every mission."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(rc)


if __name__ == "__main__":  # ``python -m sim_px4_bridge.cli``, as BridgeProcess starts it
    _exit(main())
