"""The IO loop around the state machine: preflight, takeoff/hold, approach, wrapping, descent, hanging.

How it is put together:

* ``StateMachine`` (pure) decides; this module measures (``Context``), fires events and carries
  out the commands the table returns. It never arms, disarms or changes the stream on its own.
* One control step per tick. The default ticker is **mocap-triggered**: a step runs right after
  a drone sample arrives, decimated to ``approach.setpoint_hz``, with a watchdog that runs the
  step anyway when mocap stops (so the hold keeps streaming and the health check sees the
  staleness). A setpoint therefore leaves a few hundred microseconds after the sample it used,
  not up to a period later. ``LockstepTicker`` runs a step on the bridge's ``sim/clock`` ticks and
  acks each tick after the setpoints of that tick were sent.
* Every step sends the setpoint of the machine's stream: POSITION (hold point, zero velocity),
  PATH (tau sampled at the step's time: position + velocity), ATTITUDE (the descent law) or
  nothing. MAVSDK's own 20 Hz re-send is not relied on: health is the mission's own check of
  mocap age, the flight mode by telemetry and the tracking error.
* ``in_air`` for the guards is conservative: once the vehicle has left the launch stand (PX4
  said in-air, or mocap saw it move), it counts as in the air until the end, whatever PX4's land
  detector says of a vehicle hanging on a tether.
* Wrapping: when the wrap count reaches the target the hold is kept ``[wrapping] settle_s`` while
  the weight winds on, moving at ``entry_speed_mps`` to the descent entry (level with the branch,
  ``flightstack.mission.descent.descent_entry_point``); only then does WRAPS_REACHED fire. A wrap that
  slips under the target meanwhile is a wrap timeout (hold).
* SIGINT/SIGTERM set a flag; the next step fires STOP, whose table row is the current phase's
  safe state (position hold in the air, never a disarm).
* **Commands are part of a step**: arm, the offboard switch (and its confirmation by telemetry),
  kill, disarm and offboard stop are awaited inside the step that decided them, before that
  step's tick is acked. In lockstep the bridge answers them while it waits, so each takes effect
  at the same simulated instant in every run, and the mission's clock is held meanwhile
  (``flightstack.adapters.clock.held``): nothing the mission decides depends on wall time, which is what
  makes a seed's outcome reproducible on a loaded machine. (The takeoff used to be a concurrent
  task polling on wall time: the arm and the climb started at load-dependent simulated times,
  and a command it left in flight at the end of a mission kept the process from exiting.)
* Health, every step in flight: mocap stale or non-finite, mocap *latency* (the freshest
  sample's age over ``approach.mocap_latency_window_s``, ``flightstack.mission.health``), the MAVLink
  link's loss (the requested attitude stream counted by the autopilot's timestamps), offboard by
  telemetry, the tracking error. Any of them aborts into the phase's safe state, named.
* After an abort in the air the hold streams for ``approach.abort_hold_s``, then offboard is
  stopped, which hands PX4 its own HOLD mode (verified by telemetry), and the mission ends.
"""

from __future__ import annotations

import asyncio
import inspect
import math
import signal
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from flightstack.adapters.clock import Clock, held, sample_age
from flightstack.mission.closed_loop import braking_point
from flightstack.mission.descent import DescentController, descent_entry_point, speed_from_branch, tether_holds
from flightstack.core.frames import rotate
from flightstack.mission.health import LatencyMonitor, link_problem
from flightstack.planning.planner import Plan, PlanError
from flightstack.mission.state_machine import Command, Context, Event, Phase, StateMachine, Stream
from flightstack.core.wraps import BranchAxis, WrapCounter, tether_line_contact

# flightstack.core.wraps is changing its update() signature (weight_vel instead of drone_pos/vel):
# follow whichever is installed.
_WRAP_API_WEIGHT_VEL = "weight_vel" in inspect.signature(WrapCounter.update).parameters

__all__ = ["Mission", "MissionResult", "MocapTicker", "LockstepTicker", "CheckItem"]


@dataclass(frozen=True)
class CheckItem:
    name: str
    ok: bool
    detail: str
    #: passed, but the operator should read it (``[WARN]``): it never stops a mission
    warning: bool = False

    def line(self) -> str:
        tag = "FAIL" if not self.ok else "WARN" if self.warning else "PASS"
        return f"[{tag}] {self.name}: {self.detail}"


def move_toward(start: np.ndarray, end: np.ndarray, speed_mps: float, elapsed_s: float) -> np.ndarray:
    """A setpoint moving from ``start`` to ``end`` in a straight line at ``speed_mps``, ``elapsed_s``
    after it set off (then ``end``): the take-off's climb to the start point and the wrapping
    phase's move to the descent entry."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    dist = float(np.linalg.norm(end - start))
    if dist < 1e-6:
        return end
    return start + (end - start) * min(1.0, elapsed_s * speed_mps / dist)


@dataclass
class MissionResult:
    outcome: str  # "perched" or the abort reason
    phase: str
    disarmed: bool
    exit_code: int
    wraps_end_of_wrapping: float | None = None
    wraps_final: float = 0.0
    phase_times: dict[str, float] = field(default_factory=dict)
    approach_mean_speed: float | None = None
    hang_position: list[float] | None = None
    detail: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"outcome": self.outcome, "phase": self.phase, "disarmed": self.disarmed,
                "exit_code": self.exit_code, "wraps_end_of_wrapping": self.wraps_end_of_wrapping,
                "wraps_final": self.wraps_final, "phase_times": self.phase_times,
                "approach_mean_speed": self.approach_mean_speed, "hang_position": self.hang_position,
                **self.detail}


class MocapTicker:
    """Steps right after a drone sample, at most ``hz``; a watchdog steps anyway after 1.5 periods.

    Why a bare future and not ``asyncio.wait_for(event.wait())``: in Python 3.11 ``wait_for``
    wraps the wait in a new Task, so a sample's ``event.set()`` reached the mission three loop
    iterations later (the event's waiter, the inner task, the outer ``wait_for``), each one
    behind whatever else was queued (the weight's sample, clock ticks, telemetry). Here the
    drone sample's listener resolves the step's future itself: one hop. The watchdog is a
    ``call_later`` handle on the same future.
    """

    def __init__(self, ingest, hz: float) -> None:
        self.period = 1.0 / hz
        # every k-th drone sample (2 at 100 Hz mocap, 50 Hz setpoints): robust to samples that
        # arrive in bursts on a loaded machine, where a time-only rule skips steps
        self.k = max(1, round(ingest.cfg.mocap.rate_hz / hz))
        self._waiter: asyncio.Future | None = None
        self._last_step = -math.inf
        self._since = 0
        self.trigger_perf: float | None = None
        self._pending_perf: float | None = None
        ingest.listeners.append(self._on_sample)

    def _due(self, now_perf: float) -> bool:
        return self._since >= self.k or (self._since > 0 and now_perf - self._last_step >= 0.75 * self.period)

    def _on_sample(self, body: str, est, ok: bool, perf: float) -> None:
        if body == "drone" and ok:
            self._pending_perf = perf
            self._since += 1
            w = self._waiter
            if w is not None and not w.done() and self._due(time.perf_counter()):
                w.set_result(perf)

    @staticmethod
    def _watchdog(w: asyncio.Future) -> None:
        if not w.done():
            w.set_result(None)  # no fresh sample: step anyway, health sees the staleness

    async def wait(self) -> None:
        now = time.perf_counter()
        if self._due(now):  # samples came in while the last step ran
            trig = self._pending_perf
        else:
            loop = asyncio.get_running_loop()
            w = loop.create_future()
            self._waiter = w
            h = loop.call_later(max(0.0, self._last_step + 1.5 * self.period - now), self._watchdog, w)
            try:
                trig = await w
            finally:
                h.cancel()
                self._waiter = None
        self.trigger_perf = trig
        self._since = 0
        self._last_step = time.perf_counter()

    def done(self) -> None:
        pass


class LockstepTicker:
    """Steps on the bridge's clock ticks (every ``k``-th tick for the setpoint rate), acks each tick.

    A tick that is not a step is acked at once; a step's ticks are acked in ``done()``, after
    its setpoints were sent. Ticks are handed over by a bare future (see ``MocapTicker``), and
    the wait for one is bounded: after 2 s without a tick the step runs on wall time, so the
    health checks see a bridge that stopped.
    """

    def __init__(self, ingest, hz: float) -> None:
        self.ingest = ingest
        self.hz = hz
        self._ticks: list = []  # a few at most: the bridge waits for the acks
        self._waiter: asyncio.Future | None = None
        self.trigger_perf: float | None = None
        self._last_t = -math.inf
        self._pending: list = []
        ingest.tick_listeners.append(self._on_tick)

    def _on_tick(self, tick) -> None:
        self._ticks.append(tick)
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(True)

    @staticmethod
    def _timeout(w: asyncio.Future) -> None:
        if not w.done():
            w.set_result(False)

    async def wait(self) -> None:
        while True:
            if not self._ticks:
                loop = asyncio.get_running_loop()
                w = loop.create_future()
                self._waiter = w
                h = loop.call_later(2.0, self._timeout, w)
                try:
                    got = await w
                finally:
                    h.cancel()
                    self._waiter = None
                if not got:
                    self.trigger_perf = None
                    return  # the bridge stopped ticking: step on wall time so health sees it
            tick = self._ticks.pop(0)
            self._pending.append(tick)
            if tick.t - self._last_t >= 1.0 / self.hz - 1e-6:
                self._last_t = tick.t
                self.trigger_perf = self.ingest.last_arrival_perf.get("drone")
                return
            self.done()

    def done(self) -> None:
        for tick in self._pending:
            self.ingest.ack(tick)
        self._pending.clear()


class Mission:
    def __init__(self, cfg, vehicle, ingest, clock: Clock, plan: Plan, log, hover_thrust: float,
                 ticker=None, on_step: Callable[["Mission"], None] | None = None) -> None:
        self.cfg = cfg
        self.vehicle = vehicle
        self.ingest = ingest
        self.clock = clock
        self.plan = plan
        self.log = log
        self.hover_thrust = float(hover_thrust)
        self.ticker = ticker or MocapTicker(ingest, cfg.approach.setpoint_hz)
        self.on_step = on_step
        self.sm = StateMachine()
        self.branch = BranchAxis.from_point_axis(cfg.branch.position_m, cfg.branch.axis)
        self.wraps = WrapCounter(self.branch)
        self.yaw = math.radians(cfg.start.yaw_deg)
        self.hold_pos = np.asarray(cfg.start.position_m, float)
        self.goto_from: np.ndarray | None = None
        self.goto_t0 = 0.0
        self.t_phase = 0.0
        self.t_path0 = 0.0
        self.descent: DescentController | None = None
        self.last_descent = None
        self._wrapped_at: float | None = None  # when the wraps first reached the target (wrapping phase)
        self._entry_from: np.ndarray | None = None  # the move to the descent entry: from, to
        self._entry_to: np.ndarray | None = None
        self._entry_s = 0.0  # how long that move takes
        self._stop_requested = False
        self._sink_since: float | None = None
        self._took_off = False
        self._takeoff_stage = "idle"
        self._prestream_t0 = 0.0
        self._arm_accepted = False
        self._latency = {b: LatencyMonitor(cfg.approach.mocap_latency_window_s) for b in ("drone", "weight")}
        self._settle_since: float | None = None
        self._offboard_started = False
        self._count_wraps = False
        self._stand_pos: np.ndarray | None = None
        self.phase_times: dict[str, float] = {}
        self.wraps_end_of_wrapping: float | None = None
        self.latencies_ms: list[float] = []
        self.max_tracking_error = 0.0
        self.max_latency_s = 0.0  # mocap latency (health.LatencyMonitor), worst body, in flight
        self.max_link_loss = 0.0  # MAVLink attitude stream lost (health.StreamLossMonitor), in flight
        self.disarmed = False
        ingest.listeners.append(self._on_mocap)
        self._nan_base = {b: e.rejected.get("not_finite", 0) for b, e in ingest.est.items()}

    # ---------------------------------------------------------------- measurements
    def _drone(self):
        return self.ingest.est["drone"].estimate(self.clock.now())

    def _weight(self):
        return self.ingest.est["weight"].estimate(self.clock.now())

    def _on_mocap(self, body: str, est, ok: bool, perf: float) -> None:
        now = self.clock.now()
        s = est.last_sample
        if s is not None:
            self.log.log(f"/mocap/{body}", now, {"accepted": ok, "seq": s.seq, "t_capture": s.t_capture,
                                                   "position": s.position, "quat": s.quat,
                                                   "reject": None if ok else est.last_reject})
        if ok:
            e = est.estimate(now)
            self.log.log(f"/estimate/{body}", now, e.as_dict())
            if body == "weight" and self._count_wraps:
                d = self._drone()
                if d is not None:
                    contact = tether_line_contact(self.branch, d.position, e.position, self.cfg.branch.radius_m,
                                                  self.cfg.wrapping.contact_margin_m)
                    before = self.wraps.started
                    if _WRAP_API_WEIGHT_VEL:  # the sense from the weight's own motion at contact
                        self.wraps.update(e.position, contact, t=now, weight_vel=e.velocity)
                    else:
                        self.wraps.update(e.position, contact, d.position, d.velocity, now)
                    if self.wraps.started and not before:
                        self.log.log("/event", now, {"event": "tether_contact", "drone": d.position, "weight": e.position})
            if body == "drone" and self._stand_pos is not None and not self._took_off:
                if np.linalg.norm(np.asarray(e.position) - self._stand_pos) > 0.05:
                    self._took_off = True

    def context(self) -> Context:
        st = self.vehicle.state
        in_air = self._took_off or bool(st.in_air)
        if self._took_off is False and st.in_air:
            self._took_off = True
        holds = False
        d = self._drone()
        target = self._hold_target()
        if d is not None:
            holds = tether_holds(self.wraps.wraps, target, speed_from_branch(self.branch, d.position, d.velocity),
                                 self.cfg.descent.sink_rate_max_mps)
        return Context(armed=bool(st.armed), in_air=in_air, offboard=st.flight_mode == "OFFBOARD",
                       wraps=self.wraps.wraps, target_wraps=target, tether_holds=holds)

    def _hold_target(self) -> float:
        """Wraps needed: the full target to enter the descent; in it, the target less the slip
        margin (a wrap settles back once loaded: the recordings show 0.6 turns settling to 0.3)."""
        w = self.cfg.wrapping
        return w.target_wraps - w.slip_margin_turns if self.sm.phase is Phase.DESCENT else w.target_wraps

    # ---------------------------------------------------------------- events and commands
    async def fire(self, event: Event, detail: str = "") -> None:
        ctx = self.context()
        prev = self.sm.phase
        step = self.sm.handle(event, ctx, detail)
        now = self.clock.now()
        self.log.log("/phase", now, {"event": event.value, "from": prev.value, "to": step.next.value,
                                     "ignored": step.ignored, "reason": step.reason,
                                     "commands": [c.value for c in step.commands],
                                     "context": ctx.__dict__, "stream": self.sm.stream.value})
        if step.ignored:
            return
        if step.next is not prev:
            self.phase_times[step.next.value] = now
            self.t_phase = now
            print(f"[{now:9.3f}] {prev.value} -> {step.next.value}: {step.reason}", flush=True)
        for cmd in step.commands:
            await self._execute(cmd, event)

    async def _execute(self, cmd: Command, event: Event) -> None:
        now = self.clock.now()
        d = self._drone()
        here = np.asarray(d.position) if d is not None else self.hold_pos
        if cmd is Command.BEGIN_TAKEOFF:
            self.hold_pos = here.copy()
            self._stand_pos = here.copy()
            self._takeoff_stage = "prestream"
            self._prestream_t0 = now
        elif cmd is Command.FOLLOW_PATH:
            self.t_path0 = now
            self._count_wraps = True
        elif cmd is Command.HOLD_POSITION:
            if event is Event.PATH_DONE:
                self.hold_pos = self.plan.trajectory.grid_pos[-1].copy()
            else:
                self.hold_pos = here.copy()
            self.goto_from = None
        elif cmd is Command.START_DESCENT:
            approach_dir = self.plan.trajectory.grid_pos[-1] - self.plan.trajectory.grid_pos[0]
            self.descent = DescentController(self.cfg, self.hover_thrust, self.yaw, tuple(approach_dir))
            self.descent.start(now)
        elif cmd is Command.KILL:
            try:
                await self.vehicle.kill()
            except Exception as exc:
                self.log.log("/event", now, {"event": "kill_failed", "error": str(exc)})
        elif cmd is Command.DISARM:
            try:
                await self.vehicle.disarm()
            except Exception as exc:
                self.log.log("/event", now, {"event": "disarm_failed", "error": str(exc)})
        elif cmd is Command.STOP_STREAM:
            if self._offboard_started:
                try:
                    await self.vehicle.offboard_stop()  # stops MAVSDK's 20 Hz re-send too
                except Exception as exc:
                    self.log.log("/event", now, {"event": "offboard_stop_failed", "error": str(exc)})
        self.log.log("/event", now, {"event": "command", "command": cmd.value})

    # ---------------------------------------------------------------- takeoff (sequenced)
    async def _takeoff_sequence(self, now: float) -> None:
        """Pre-stream the hold for ``prestream_s``, then, in this one step: arm, switch to offboard,
        confirm OFFBOARD by telemetry, start the climb. Awaited inside the step (see the module
        doc): in lockstep the bridge answers while it holds this tick."""
        a = self.cfg.approach
        if self._takeoff_stage != "prestream" or now - self._prestream_t0 < a.prestream_s - 1e-9:
            return
        self._takeoff_stage = "arming"
        if not self.vehicle.state.armed:
            try:
                await self.vehicle.arm()
            except Exception as exc:
                await self.fire(Event.ARM_DENIED, str(exc))
                return
            self._arm_accepted = True
            # armed by telemetry before going on, so an abort's guards see it (a denied offboard
            # must disarm on the stand): heartbeats, wall time, this tick held
            await self._wait_wall(lambda: self.vehicle.state.armed is True, a.mode_confirm_s)
        self._takeoff_stage = "offboard"
        try:
            await self.vehicle.offboard_start()
            self._offboard_started = True
        except Exception as exc:
            self._offboard_started = True  # MAVSDK may still stream: stop it on the way out
            await self.fire(Event.OFFBOARD_DENIED, str(exc))
            return
        # flight mode by telemetry (heartbeats, which PX4 sends at once on a mode change): wall
        # time, while this tick is held (simulated time stands still until it is acked)
        if not await self._wait_wall(lambda: self.vehicle.state.flight_mode == "OFFBOARD", a.mode_confirm_s):
            await self.fire(Event.OFFBOARD_DENIED, f"flight mode {self.vehicle.state.flight_mode} "
                                                   f"{a.mode_confirm_s:g} s after the offboard switch was accepted")
            return
        self.goto_from = self.hold_pos.copy()
        self.goto_t0 = now
        self._takeoff_stage = "goto"

    @staticmethod
    async def _wait_wall(pred: Callable[[], bool], timeout_s: float) -> bool:
        w0 = time.monotonic()
        while not pred():
            if time.monotonic() - w0 > timeout_s:
                return False
            await asyncio.sleep(0.01)
        return True

    def _takeoff_setpoint(self, now: float) -> np.ndarray:
        if self.goto_from is None:
            return self.hold_pos
        start = np.asarray(self.plan.trajectory.grid_pos[0])
        return move_toward(self.goto_from, start, self.cfg.approach.takeoff_speed_mps, now - self.goto_t0)

    # ---------------------------------------------------------------- the control step
    def _observe(self, now: float) -> None:
        """Every step: the newest sample's age per body, for the latency monitors."""
        for b, m in self._latency.items():
            e = self.ingest.est.get(b)
            if e is not None and e.ready:
                m.on_step(now, sample_age(now, e.t_last))

    def _health(self, now: float, bodies: tuple[str, ...], offboard: bool, sp: np.ndarray | None) -> str | None:
        a = self.cfg.approach
        lim = a.mocap_timeout_s
        for b in bodies:
            e = self.ingest.est[b]
            # a sample flagged valid but not finite is a broken sensor, not noise: the estimator
            # drops it, and the mission stops rather than fly on a source that emits NaN
            bad = e.rejected.get("not_finite", 0) - self._nan_base.get(b, 0)
            if bad > 0:
                return f"mocap {b}: {bad} non-finite (NaN) sample(s) rejected since the mission began: sensor fault"
            age = e.age(now)
            if age > lim:
                return f"mocap {b} stale: last sample {age:.3f} s old (limit {lim} s)"
            lat = self._latency[b].latency(now) if b in self._latency else None
            if lat is not None:
                self.max_latency_s = max(self.max_latency_s, lat)
            if lat is not None and lat > a.mocap_latency_max_s:
                return (f"mocap {b} latency {lat * 1e3:.0f} ms > {a.mocap_latency_max_s * 1e3:.0f} ms "
                        f"(freshest sample over the last {a.mocap_latency_window_s:g} s)")
        if getattr(self.vehicle, "link_stream_hz", None) is not None:
            loss, problem = link_problem(self.vehicle.link, a.link_loss_max)
            if loss is not None:
                self.max_link_loss = max(self.max_link_loss, loss)
            if problem:
                return problem
        if offboard and self.vehicle.state.flight_mode != "OFFBOARD":
            return f"vehicle not in offboard by telemetry (flight mode {self.vehicle.state.flight_mode})"
        if sp is not None:
            d = self._drone()
            if d is not None:
                err = self._tracking_error(now, np.asarray(d.position), sp)
                self.max_tracking_error = max(self.max_tracking_error, err) if self.sm.phase in (
                    Phase.APPROACH, Phase.WRAPPING) else self.max_tracking_error
                if err > self.cfg.approach.tracking_error_max_m:
                    return f"tracking error {err:.3f} m > {self.cfg.approach.tracking_error_max_m} m"
        return None

    def _tracking_error(self, now: float, pos: np.ndarray, sp: np.ndarray) -> float:
        """Distance to the setpoint, or on the path to its last ``tracking_lag_s`` (lag allowed).

        PX4 tracks a 2 m/s path a few tenths of a second behind; what the check must catch is a
        vehicle off the path or further behind than that, not the controller's normal lag.
        """
        err = float(np.linalg.norm(pos - sp))
        if self.sm.phase is Phase.APPROACH and self.cfg.approach.tracking_lag_s > 0:
            tr = self.plan.trajectory
            t = now - self.t_path0
            lo = max(0.0, t - self.cfg.approach.tracking_lag_s)
            for s in np.linspace(lo, max(lo, t), 16):
                p, _ = tr.sample(s)
                err = min(err, float(np.linalg.norm(pos - p)))
        return err

    async def step(self) -> None:
        now = self.clock.now()
        ph = self.sm.phase
        a = self.cfg.approach
        if self._stop_requested and not self.sm.terminal:
            self._stop_requested = False
            await self.fire(Event.STOP, "signal received")
            ph = self.sm.phase
        if ph in (Phase.TAKEOFF, Phase.APPROACH, Phase.WRAPPING, Phase.DESCENT) and self.vehicle._system is not None:
            if not self.vehicle._system.is_connected():
                await self.fire(Event.LINK_LOST, "no heartbeat from the vehicle for 3 s")
                ph = self.sm.phase

        sp_pos = sp_vel = None
        self._observe(now)
        if ph is Phase.TAKEOFF:
            await self._takeoff_sequence(now)
            ph = self.sm.phase
        if ph is Phase.TAKEOFF:
            sp_pos = self._takeoff_setpoint(now)
            flying_offboard = self._takeoff_stage == "goto"
            why = self._health(now, ("drone",), flying_offboard, sp_pos if flying_offboard else None)
            if why:
                await self.fire(Event.HEALTH_FAILED, why)
            elif flying_offboard:
                d = self._drone()
                start = np.asarray(self.plan.trajectory.grid_pos[0])
                close = d is not None and np.linalg.norm(np.asarray(d.position) - start) <= a.settle_tolerance_m \
                    and np.linalg.norm(d.velocity) < 0.2
                if close:
                    self._settle_since = now if self._settle_since is None else self._settle_since
                    if now - self._settle_since >= a.settle_time_s:
                        await self.fire(Event.AT_START, f"within {a.settle_tolerance_m} m for {a.settle_time_s} s")
                else:
                    self._settle_since = None
            if self.sm.phase is Phase.TAKEOFF and now - self.t_phase > a.takeoff_timeout_s:
                await self.fire(Event.TAKEOFF_TIMEOUT, f"{a.takeoff_timeout_s} s")
        elif ph is Phase.APPROACH and self.closed_loop is not None:  # closed-loop hook (see _closed_loop_step)
            await self._closed_loop_step(now)
        elif ph is Phase.APPROACH:
            t = now - self.t_path0
            p, v = self.plan.trajectory.sample(t)
            sp_pos, sp_vel = p, v
            why = self._health(now, ("drone", "weight"), True, p)
            if why:
                await self.fire(Event.HEALTH_FAILED, why)
            elif t >= self.plan.trajectory.duration:
                await self.fire(Event.PATH_DONE, f"{self.plan.trajectory.duration:.3f} s")
        elif ph is Phase.WRAPPING:
            why = self._health(now, ("drone", "weight"), True, self.hold_pos)
            w = self.cfg.wrapping
            if why:
                await self.fire(Event.HEALTH_FAILED, why)
            elif self._wrapped_at is None and self.wraps.wraps >= w.target_wraps:
                # the target is reached: hold on while the weight winds on, moving to the descent
                # entry (flightstack/mission/descent.py says why)
                self._wrapped_at = now
                approach_dir = self.plan.trajectory.grid_pos[-1] - self.plan.trajectory.grid_pos[0]
                self._entry_from = self.hold_pos.copy()  # the side of the branch it holds (stops) on
                self._entry_to = np.clip(descent_entry_point(
                    self.branch, self._entry_from, w.entry_distance_fraction * self.cfg.tether.length_m,
                    tuple(approach_dir)), self.cfg.flight_volume.min_m, self.cfg.flight_volume.max_m)
                self._entry_s = float(np.linalg.norm(self._entry_to - self._entry_from)) / w.entry_speed_mps
                self.log.log("/event", now, {"event": "wrap_target_reached", "wraps": self.wraps.wraps,
                                             "entry": self._entry_to.tolist()})
                print(f"[{now:9.3f}] wrap target reached ({self.wraps.wraps:.2f} turns): settling "
                      f"{w.settle_s:g} s, moving to the descent entry {np.round(self._entry_to, 3).tolist()}", flush=True)
            elif self._wrapped_at is not None:
                self.hold_pos = move_toward(self._entry_from, self._entry_to, w.entry_speed_mps, now - self._wrapped_at)
                if now - self._wrapped_at >= max(w.settle_s, self._entry_s):
                    self.wraps_end_of_wrapping = self.wraps.wraps
                    if self.wraps.wraps >= w.target_wraps:
                        await self.fire(Event.WRAPS_REACHED, f"{self.wraps.wraps:.2f} turns after settling "
                                                             f"{now - self._wrapped_at:.2f} s at the descent entry")
                    else:
                        await self.fire(Event.WRAP_TIMEOUT, f"the wrap slipped to {self.wraps.wraps:.2f} turns "
                                                            f"while settling")
            elif now - self.t_phase > w.timeout_s:
                await self.fire(Event.WRAP_TIMEOUT, f"{self.wraps.wraps:.2f} turns after {w.timeout_s} s")
        elif ph is Phase.DESCENT:
            d = self._drone()
            why = self._health(now, ("drone", "weight"), True, None)
            if not why and d is not None:
                # the wrap slipped, or the vehicle keeps falling (faster than the sink limit for
                # sink_time_s, not a transient as the tether takes the load): back to a position
                # hold at once, not at the end of the descent
                lim = self.cfg.descent.sink_rate_max_mps
                away = speed_from_branch(self.branch, d.position, d.velocity)
                falling = away > lim
                self._sink_since = (self._sink_since if self._sink_since is not None else now) if falling else None
                slipped = self.wraps.wraps < self._hold_target()
                if slipped or (falling and now - self._sink_since >= self.cfg.descent.sink_time_s):
                    why = (f"tether not holding: {self.wraps.wraps:.2f} turns (at least {self._hold_target():.2f}), "
                           f"moving away from the branch at {away:.2f} m/s (limit {lim} for "
                           f"{self.cfg.descent.sink_time_s} s)")
            if why:
                await self.fire(Event.HEALTH_FAILED, why)
            elif d is not None:
                tilt = None
                if d.quat is not None:
                    zb = rotate(d.quat, (0.0, 0.0, 1.0))
                    tilt = math.acos(max(-1.0, min(1.0, zb[2])))
                out = self.descent.update(now, d.position, tilt, d.velocity)
                self.last_descent = out
                self.log.log("/descent", now, {"thrust": out.thrust, "thrust_fraction": out.thrust_fraction,
                                               "tilt_cmd": out.tilt, "tilt_meas": tilt, "tension_n": out.tension_n,
                                               "clearance_m": out.clearance_m, "direction": out.direction,
                                               "wraps": self.wraps.wraps})
                if out.done:
                    await self.fire(Event.DESCENT_DONE, out.done_reason)
                elif out.timed_out:
                    await self.fire(Event.HEALTH_FAILED, f"descent: no end criterion after {self.cfg.descent.timeout_s} s")
        # ---- send the setpoint of the (possibly new) stream
        stream = self.sm.stream
        if stream is Stream.POSITION and self.sm.phase is not Phase.TAKEOFF:
            sp_pos, sp_vel = self.hold_pos, np.zeros(3)
        elif stream is Stream.POSITION:
            sp_pos = self._takeoff_setpoint(now)
            sp_vel = np.zeros(3)
        elif stream is Stream.PATH and self.closed_loop is not None:  # closed-loop hook
            sp_pos, sp_vel = self._closed_loop_setpoint()
        elif stream is Stream.PATH:
            sp_pos, sp_vel = self.plan.trajectory.sample(now - self.t_path0)
        if stream in (Stream.POSITION, Stream.PATH):
            acc = self.plan.trajectory.acceleration(now - self.t_path0) \
                if stream is Stream.PATH and self.closed_loop is None else None
            await self._send_position(now, sp_pos, sp_vel, acc)
        elif stream is Stream.ATTITUDE and self.last_descent is not None:
            await self._send_attitude(now, self.last_descent)
        elif stream is Stream.ATTITUDE and self.descent is not None:
            d = self._drone()
            out = self.descent.update(now, d.position if d else self.hold_pos)
            self.last_descent = out
            await self._send_attitude(now, out)
        if self.on_step is not None:
            self.on_step(self)

    # ---------------------------------------------------------------- closed-loop approach hook
    # (``flightstack run --closed-loop``; the logic is flightstack/mission/closed_loop.py, pure). Set
    # ``mission.closed_loop`` to a ``ClosedLoopApproach`` before ``run()``: in the approach the
    # policy is queried on the live estimate each waypoint interval and its waypoint streamed,
    # under the same health watch as the path (mocap stale / NaN / latency, link, offboard),
    # with the tracking error taken to the commanded waypoints instead of the open-loop path.
    closed_loop = None

    async def _closed_loop_step(self, now: float) -> None:
        cl = self.closed_loop
        d = self._drone()
        why = self._health(now, ("drone", "weight"), True, None)
        if not why:
            try:
                sp, new = cl.update(now - self.t_path0, d.position if d is not None else None, self.wraps.wraps)
            except PlanError as exc:
                why = f"closed-loop policy: {exc}"
            else:
                if new:
                    self.log.log("/closed_loop", now, sp.as_dict())
                if d is not None and not cl.done:
                    err = cl.tracking_error(d.position)
                    self.max_tracking_error = max(self.max_tracking_error, err)
                    lim = self.cfg.approach.tracking_error_max_m
                    if err > lim:
                        why = f"tracking error {err:.3f} m > {lim} m (closed loop: to the commanded waypoints)"
        if why:
            await self.fire(Event.HEALTH_FAILED, why)
        elif cl.done:
            # hold where the drone stops: the last waypoint can be metres ahead (the policy's
            # waypoints are targets), and a hold there would be a flight with the tracking check on it
            hold = (np.clip(braking_point(d.position, d.velocity, self.cfg.wrapping.hold_brake_mps2),
                            self.cfg.flight_volume.min_m, self.cfg.flight_volume.max_m)
                    if d is not None else cl.hold_point)
            await self.fire(Event.PATH_DONE, f"closed loop: {cl.done_reason}")
            if self.sm.phase is Phase.WRAPPING and hold is not None:
                self.hold_pos = np.asarray(hold, dtype=float)  # not the open-loop plan's end

    def _closed_loop_setpoint(self) -> tuple[np.ndarray, np.ndarray]:
        sp = self.closed_loop.current
        if sp is None:  # not queried yet (no estimate): hold where the approach began
            return self.hold_pos, np.zeros(3)
        return np.asarray(sp.position), np.asarray(sp.velocity)
    # ---------------------------------------------------------------- end of the closed-loop hook

    def _record_latency(self) -> None:
        """The trigger sample's arrival (Zenoh thread) -> this step resumed after the setpoint call
        returned. With setpoints on their own executor that includes the hop back to the loop;
        ``benchmarks/flightstack_latency.py`` reports it beside the packet's own send time."""
        trig = getattr(self.ticker, "trigger_perf", None)
        if trig is not None:
            self.latencies_ms.append((time.perf_counter() - trig) * 1e3)

    async def _send_position(self, now: float, p, v, acc=None) -> None:
        try:
            await self.vehicle.set_position_velocity(p, v, self.yaw, acc)
        except Exception as exc:
            self.log.log("/event", now, {"event": "setpoint_failed", "error": str(exc)})
            return
        self._record_latency()
        self.log.log("/setpoint", now, {"kind": "position_velocity", "position": p, "velocity": v, "acceleration": acc, "yaw": self.yaw,
                                        "phase": self.sm.phase.value})

    async def _send_attitude(self, now: float, out) -> None:
        try:
            await self.vehicle.set_attitude(out.attitude, out.thrust)
        except Exception as exc:
            self.log.log("/event", now, {"event": "setpoint_failed", "error": str(exc)})
            return
        self._record_latency()
        self.log.log("/setpoint", now, {"kind": "attitude", "attitude": out.attitude, "thrust": out.thrust,
                                        "phase": self.sm.phase.value})

    # ---------------------------------------------------------------- the whole mission
    def request_stop(self) -> None:
        self._stop_requested = True

    def install_signal_handlers(self) -> None:
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                loop.add_signal_handler(sig, self.request_stop)
            except (NotImplementedError, RuntimeError):
                pass

    async def run(self, preflight: list[CheckItem] | None = None) -> MissionResult:
        self.phase_times[Phase.PREFLIGHT.value] = self.clock.now()
        failed = [c for c in (preflight or []) if not c.ok]
        if failed:
            await self.fire(Event.PREFLIGHT_FAILED, "; ".join(f"{c.name}: {c.detail}" for c in failed))
        else:
            await self.fire(Event.PREFLIGHT_OK)
        self._abort_t: float | None = None
        self._release_preflight_hold()
        with held(self.clock):
            finished = await self._finish()  # a failed preflight: nothing to step
        while not finished:
            await self.ticker.wait()
            with held(self.clock):  # the step's tick is acked after it: the bridge waits for it
                await self.step()
                # the end of the mission is part of the step that reached it: its commands
                # (offboard stop, disarm) go out before this tick's ack, so a lockstep bridge
                # applies them at the same simulated instant in every run (they used to follow
                # the ack and raced the bridge's next tick)
                finished = await self._finish()
            if not finished:
                self.ticker.done()
            # the last step's tick stays unacked: a lockstep bridge holds there until the stack's
            # leaving ack at close (``MocapIngest.close``; a simulated mission's tail first:
            # ``SimHooks.after_mission``), so the log ends at the same tick every run
        return self._result()

    async def _finish(self) -> bool:
        """Carry out the end of the mission if the state machine is there; True: the mission ended."""
        if self.sm.phase is Phase.HANGING:
            await self._confirm_disarm()
            return True
        if self.sm.phase is Phase.ABORT:
            if self.sm.stream is Stream.NONE:
                await self._disarm_on_the_stand()
                return True
            now = self.clock.now()
            self._abort_t = now if self._abort_t is None else self._abort_t
            if now - self._abort_t >= self.cfg.approach.abort_hold_s:
                await self._hand_over_to_px4_hold()
                return True
        return False

    def _release_preflight_hold(self) -> None:
        """A lockstep preflight leaves the bridge held at its last tick (``flightstack.mission.preflight``):
        ack it, so the mission's first step is on the next tick, the same one in every run."""
        release = getattr(self.clock, "release_held_tick", None)
        tick = release() if release is not None else None
        if tick is not None:
            self.ingest.ack(tick)

    async def _confirm_disarm(self) -> None:
        # armed comes with heartbeats (wall clock): wall time, with the bridge held
        await self._wait_wall(lambda: self.vehicle.state.armed is False, 5.0)
        self.disarmed = self.vehicle.state.armed is False
        self.log.log("/event", self.clock.now(), {"event": "disarm_confirmed" if self.disarmed else "disarm_unconfirmed"})

    async def _disarm_on_the_stand(self) -> None:
        """An abort that left the stream off never flew: if PX4 accepted an arm and telemetry does
        not show it disarmed yet, disarm (on the ground; PX4 refuses a plain disarm in the air)."""
        st = self.vehicle.state
        if self._arm_accepted and not self._took_off and not st.in_air and st.armed is not False:
            if await self._wait_wall(lambda: self.vehicle.state.armed is False, 1.0):
                return
            try:
                await self.vehicle.disarm()
            except Exception as exc:
                self.log.log("/event", self.clock.now(), {"event": "disarm_failed", "error": str(exc)})

    async def _hand_over_to_px4_hold(self) -> None:
        now = self.clock.now()
        st = self.vehicle.state
        if st.armed and not self._took_off and not st.in_air:
            # armed on the ground at the end of an abort hold: disarm on the ground
            try:
                await self.vehicle.disarm()
            except Exception as exc:
                self.log.log("/event", now, {"event": "disarm_failed", "error": str(exc)})
        if self._offboard_started:
            try:
                await self.vehicle.offboard_stop()
            except Exception as exc:
                self.log.log("/event", now, {"event": "offboard_stop_failed", "error": str(exc)})
            w0 = time.monotonic()
            while self.vehicle.state.flight_mode == "OFFBOARD" and time.monotonic() - w0 < 3.0:
                await asyncio.sleep(0.05)
        self.log.log("/event", self.clock.now(), {"event": "handed_to_px4", "flight_mode": self.vehicle.state.flight_mode,
                                                  "armed": self.vehicle.state.armed})

    def _result(self) -> MissionResult:
        d = self._drone()
        perched = self.sm.phase is Phase.HANGING and self.disarmed
        outcome = "perched" if perched else (self.sm.abort_reason or f"ended in {self.sm.phase.value} without disarm")
        return MissionResult(
            outcome=outcome, phase=self.sm.phase.value, disarmed=self.vehicle.state.armed is False,
            exit_code=0 if perched else 1, wraps_end_of_wrapping=self.wraps_end_of_wrapping,
            wraps_final=self.wraps.wraps, phase_times=self.phase_times,
            approach_mean_speed=self.plan.trajectory.mean_speed,
            hang_position=list(d.position) if d is not None else None,
            detail={"max_tracking_error_m": self.max_tracking_error,
                    "setpoints_sent": self.vehicle.setpoints_sent,
                    "setpoints_unconfirmed": getattr(self.vehicle, "setpoints_unconfirmed", 0),
                    "max_mocap_latency_s": round(self.max_latency_s, 4),
                    "max_link_loss": round(self.max_link_loss, 3)})
