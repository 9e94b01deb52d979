"""The mission runner: the one IO loop around the transition table and the phase deciders.

How it is put together (the way PX4 keeps its failsafe policy and its flight tasks apart from the
commander and the mode manager that run them):

* ``StateMachine`` (``flightstack.mission.state_machine``, pure) holds the phase and the stream
  and is the one place for transitions. The phase deciders (``flightstack.mission.phases``, pure)
  decide each step of their phase from a ``StepInputs`` and return a ``PhaseOutput``. This module
  measures (the step's inputs, the guards' ``Context``), fires the deciders' events through the
  machine and carries out all the IO: the commands the table returns, the setpoints, the log. It
  never arms, disarms or changes the stream on its own.
* One control step per tick (``flightstack.mission.tickers``): by default right after a drone
  sample (``MocapTicker``), in simulation on the bridge's clock ticks (``LockstepTicker``).
* A step: a stop request or a lost vehicle link fires its event (``phases.abort.interrupt``); the
  take-off's launch runs when it is due; the current phase's decider decides; the setpoint of the
  machine's (possibly new) stream goes out: POSITION (the hold point, zero velocity; in the
  take-off the climb's), PATH (the approach's position + velocity), ATTITUDE (the descent law) or
  nothing. MAVSDK's own 20 Hz re-send is not relied on: health is the mission's own check of
  mocap age, the flight mode by telemetry and the tracking error
  (``phases.health_checks``): any of them aborts into the phase's safe state, named.
* ``in_air`` for the guards is conservative (``phases.takeoff.LaunchWatch``): once the vehicle has
  left the launch stand, it counts as in the air until the end, whatever PX4's land detector
  says of a vehicle hanging on a tether.
* SIGINT/SIGTERM set a flag; the next step fires STOP, whose table row is the current phase's
  safe state (position hold in the air, never a disarm).
* **Commands are part of a step**: arm, the offboard switch (and its confirmation by telemetry),
  kill, disarm and offboard stop are awaited inside the step that decided them, before that
  step's tick is acked. In lockstep the bridge answers them while it waits, so each takes effect
  at the same simulated instant in every run, and the mission's clock is held meanwhile
  (``flightstack.adapters.clock.held``): nothing the mission decides depends on wall time, which
  is what makes a seed's outcome reproducible on a loaded machine.
* The end (``phases.abort.MissionEnd``) is part of the step that reached it: hanging, the disarm
  is confirmed by telemetry; after an abort in the air the hold streams for
  ``approach.abort_hold_s``, then offboard is stopped, which hands PX4 its own HOLD mode
  (verified by telemetry), and the mission ends.
"""

from __future__ import annotations

import asyncio
import math
import signal
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from flightstack.adapters.clock import Clock, held, sample_age
from flightstack.adapters.estimator import Estimate
from flightstack.core.wraps import BranchAxis
from flightstack.mission.closed_loop import ClosedLoopApproach
from flightstack.mission.descent import DescentOutput, swing_damped_attitude
from flightstack.mission.health import LatencyMonitor
from flightstack.mission.inputs import MocapHealth, StepInputs, guard_context
from flightstack.mission.phases.abort import (UNKNOWN_NO_MOCAP, Ending, LetdownEnd, MissionEnd, TetheredLetdown,
                                              armed_on_the_stand, disarm_on_the_stand, interrupt, letdown_point)
from flightstack.mission.phases.approach import ClosedLoopPhase, OpenLoopApproach
from flightstack.mission.phases.descent import Descent, approach_direction, tilt_of, wraps_needed
from flightstack.mission.phases.motion import move_toward, pendulum_period
from flightstack.mission.phases.output import PhaseDecider, PhaseOutput
from flightstack.mission.phases.perch_check import PerchCheck
from flightstack.mission.phases.takeoff import LaunchWatch, Takeoff
from flightstack.mission.phases.wrapping import WrapTracker, Wrapping, entry_distance_m
from flightstack.mission.preflight import CheckItem
from flightstack.mission.state_machine import Command, Context, Event, Phase, StateMachine, Stream
from flightstack.mission.tickers import MocapTicker
from flightstack.planning.planner import Plan

__all__ = ["Mission", "MissionResult"]

#: below this height (m, world z) the vehicle is on the floor, as far as the stack's ends go
GROUND_Z_M = 0.15
STALE_IN_LETDOWN = "the mocap went stale in the letdown"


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


class Mission:
    """One perching mission: construct, then ``await run(preflight_items)`` -> ``MissionResult``.

    ``closed_loop``: a ``ClosedLoopApproach`` flies the approach on live estimates (``flightstack
    run --closed-loop``); None: the plan's open-loop path. ``on_step``: called after every step
    (the software-in-the-loop hooks read the phase and the descent from it).
    """

    def __init__(self, cfg, vehicle, ingest, clock: Clock, plan: Plan, log, hover_thrust: float,
                 ticker=None, on_step: Callable[["Mission"], None] | None = None,
                 closed_loop: ClosedLoopApproach | None = None) -> None:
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
        # the heading every setpoint holds from the stand on: the plan's (a path policy's trained one, to which
        # the vehicle turns as it leaves the stand), else the start's
        self.yaw = math.radians(cfg.start.yaw_deg if plan.yaw_deg is None else plan.yaw_deg)
        self.branch = BranchAxis.from_point_axis(cfg.branch.position_m, cfg.branch.axis)
        tr = plan.trajectory
        # the phase deciders (pure: flightstack.mission.phases)
        self.takeoff = Takeoff(cfg.approach, tr.grid_pos[0],
                               pendulum_period(cfg.tether.length_m + cfg.weight.radius_m, cfg.sim.gravity_mps2))
        self.approach: OpenLoopApproach | ClosedLoopPhase = (
            ClosedLoopPhase(cfg, closed_loop, tr.grid_pos[-1]) if closed_loop is not None else OpenLoopApproach(cfg, tr))
        self.wrapping = Wrapping(cfg, self.branch, tr)
        self.descent = Descent(cfg, self.branch, approach_direction(tr), self.hover_thrust, self.yaw)
        self.end = MissionEnd(cfg.approach.abort_hold_s)
        self._deciders: dict[Phase, PhaseDecider] = {Phase.TAKEOFF: self.takeoff, Phase.APPROACH: self.approach,
                                                     Phase.WRAPPING: self.wrapping, Phase.DESCENT: self.descent}
        # what the runner measures and keeps for them
        self.tether = WrapTracker(self.branch, cfg.branch.radius_m, cfg.wrapping.contact_margin_m)
        self.launch = LaunchWatch()
        self.hold_pos = np.asarray(cfg.start.position_m, float)  # the POSITION stream's hold point
        self.t_phase = 0.0  # when the current phase began
        self._latency = {b: LatencyMonitor(cfg.approach.mocap_latency_window_s) for b in ("drone", "weight")}
        self._nan_base = {b: e.rejected.get("not_finite", 0) for b, e in ingest.est.items()}
        self._stop_requested = False
        self._arm_accepted = False
        self._offboard_started = False
        # the record (MissionResult)
        self.phase_times: dict[str, float] = {}
        self.latencies_ms: list[float] = []
        self.max_tracking_error = 0.0
        #: the largest tracking error each phase saw (the per-phase limits are set from these)
        self.max_tracking_error_by_phase: dict[str, float] = {}
        #: the approach's largest step between consecutive position setpoints sent to PX4: the
        #: path flown as it is (a learned path steps at most [training] waypoint_step_max_m)
        self.max_approach_setpoint_step_m: float | None = None
        self._last_approach_setpoint: np.ndarray | None = None
        self.max_latency_s = 0.0  # mocap latency (health.LatencyMonitor), worst body, in flight
        self.max_link_loss = 0.0  # MAVLink attitude stream lost (health.StreamLossMonitor), in flight
        self.disarmed = False
        self._clear_move: tuple[float, np.ndarray, np.ndarray] | None = None  # a tethered abort's move clear of the branch
        #: how a tethered abort ended (``_land_tethered``): None if none did
        self.safe_end: dict[str, Any] | None = None
        #: PX4's COM_DISARM_LAND while the stack holds its auto-disarm off (None: PX4's own)
        self._com_disarm_land: float | None = None
        ingest.listeners.append(self._on_mocap)

    @property
    def closed_loop(self) -> ClosedLoopApproach | None:
        """The closed-loop approach flown, or None (the open-loop path)."""
        return self.approach.loop if isinstance(self.approach, ClosedLoopPhase) else None

    @property
    def tethered(self) -> bool:
        """In the air with the tether round the branch (``approach.tethered_wraps``): an abort's
        safe end is then the tethered letdown, not PX4's HOLD (``phases.abort``)."""
        return bool(self.launch.left and self.vehicle.state.armed is not False
                    and self.tether.wraps >= self.cfg.approach.tethered_wraps)

    # ---------------------------------------------------------------- measurements
    @property
    def last_descent(self) -> DescentOutput | None:
        """The descent law's latest output (None before the descent)."""
        return self.descent.last

    def drone_estimate(self) -> Estimate | None:
        """The drone's estimate now, on the mission's clock (None before its first sample)."""
        return self.ingest.est["drone"].estimate(self.clock.now())

    def _on_mocap(self, body: str, est, ok: bool, perf: float) -> None:
        """Every mocap sample (the ingest's listener): to the log, and to the wrap count and the
        launch watch."""
        now = self.clock.now()
        s = est.last_sample
        if s is not None:
            self.log.log(f"/mocap/{body}", now, {"accepted": ok, "seq": s.seq, "t_capture": s.t_capture,
                                                   "position": s.position, "quat": s.quat,
                                                   "reject": None if ok else est.last_reject})
        if not ok:
            return
        e = est.estimate(now)
        self.log.log(f"/estimate/{body}", now, e.as_dict())
        if body == "weight" and self.tether.counting:
            d = self.drone_estimate()
            if d is not None and self.tether.on_weight(now, d.position, e.position, e.velocity):
                self.log.log("/event", now, {"event": "tether_contact", "drone": d.position, "weight": e.position})
        if body == "drone":
            self.launch.on_drone(e.position)
            if self.launch.left and not est.freeze_check:
                for b in self.ingest.est.values():  # off the stand no body is still to the bit
                    b.freeze_check = True

    def context(self) -> Context:
        """The guards' facts, measured now."""
        st = self.vehicle.state
        self.launch.on_px4_in_air(st.in_air)
        return guard_context(armed=bool(st.armed), in_air=self.launch.left, flight_mode=st.flight_mode,
                             wraps=self.tether.wraps, target_wraps=wraps_needed(self.cfg.wrapping, self.sm.phase),
                             drone=self.drone_estimate(), branch=self.branch,
                             sink_rate_max_mps=self.cfg.descent.sink_rate_max_mps,
                             perch_confirmed=self.descent.confirmed if self.sm.phase is Phase.DESCENT else None)

    def _observe(self, now: float) -> None:
        """Every step: the newest sample's age per body, for the latency monitors."""
        for b, m in self._latency.items():
            e = self.ingest.est.get(b)
            if e is not None and e.ready:
                m.on_step(now, sample_age(now, e.t_last))

    def _inputs(self, now: float) -> StepInputs:
        """What the deciders see on this step."""
        mocap = {}
        for b, m in self._latency.items():
            e = self.ingest.est[b]
            mocap[b] = MocapHealth(e.age(now), e.rejected.get("not_finite", 0) - self._nan_base.get(b, 0), m.latency(now),
                                   e.rejected.get("frozen", 0))
        link = self.vehicle.link if getattr(self.vehicle, "link_stream_hz", None) is not None else None
        return StepInputs(now=now, t_phase=self.t_phase, drone=self.drone_estimate(), wraps=self.tether.wraps,
                          hold=self.hold_pos, mocap=mocap, flight_mode=self.vehicle.state.flight_mode, link=link,
                          drone_now=self.ingest.est["drone"].estimate(now, predict_to_now=True),
                          weight=self.ingest.est["weight"].estimate(now))

    # ---------------------------------------------------------------- events and commands
    async def fire(self, event: Event, detail: str = "", hold: np.ndarray | None = None) -> None:
        """Run ``event`` through the table and carry out its commands. ``hold``: where a
        HOLD_POSITION of this transition holds (None: where the drone is)."""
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
            await self._execute(cmd, hold)

    async def _execute(self, cmd: Command, hold: np.ndarray | None) -> None:
        now = self.clock.now()
        d = self.drone_estimate()
        here = np.asarray(d.position) if d is not None else self.hold_pos
        if cmd is Command.BEGIN_TAKEOFF:
            self.hold_pos = here.copy()
            self.launch.stand_at(here)
            self.takeoff.begin(now)
        elif cmd is Command.FOLLOW_PATH:
            # where the take-off holds it now (the approach's start, not the launch stand): the
            # closed loop's first step has no waypoint yet and holds this; the stand may be a metre
            # or more from the policy's start (from_policy_start)
            self.hold_pos = np.asarray(self.takeoff.setpoint(now, self.hold_pos), float).copy()
            self.approach.begin(now)
            self.tether.start()
        elif cmd is Command.HOLD_POSITION:
            self.hold_pos = np.asarray(hold, float).copy() if hold is not None else here.copy()
        elif cmd is Command.START_DESCENT:
            # the descent's end is the stack's call (the load test, then its kill): PX4's land
            # detector would take the vehicle hanging at low thrust for landed and disarm it first
            await self._px4_auto_disarm(False)
            self.descent.start(now)
        elif cmd is Command.KILL:
            await self._try(now, "kill", lambda: self.vehicle.kill())
        elif cmd is Command.DISARM:
            await self._try(now, "disarm", lambda: self.vehicle.disarm())
        elif cmd is Command.STOP_STREAM:
            if self._offboard_started:
                await self._try(now, "offboard_stop", lambda: self.vehicle.offboard_stop())  # stops MAVSDK's 20 Hz re-send too
        self.log.log("/event", now, {"event": "command", "command": cmd.value})

    async def _launch(self, now: float) -> None:
        """The take-off's launch, in this one step: arm, switch to offboard, confirm OFFBOARD by
        telemetry, start the climb. Awaited inside the step (see the module doc): in lockstep the
        bridge answers while it holds this tick."""
        a = self.cfg.approach
        self.takeoff.launching()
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
        self.takeoff.climb_from(now, self.hold_pos)

    async def _wait_wall(self, pred: Callable[[], bool], timeout_s: float) -> bool:
        """Until ``pred()`` (a vehicle state by telemetry) holds, at most ``timeout_s`` of wall time:
        looked at on every telemetry update (``Vehicle.state_changed``) and at least every 10 ms."""
        w0 = time.monotonic()
        changed = getattr(self.vehicle, "state_changed", None)
        while not pred():
            left = timeout_s - (time.monotonic() - w0)
            if left < 0.0:
                return False
            if changed is not None:
                await changed(min(left, 0.01))
            else:
                await asyncio.sleep(0.01)
        return True

    # ---------------------------------------------------------------- the control step
    async def step(self) -> None:
        now = self.clock.now()
        hit = interrupt(self.sm.phase, self._stop_requested, self.vehicle.connected)
        if hit is not None:
            if hit[0] is Event.STOP:
                self._stop_requested = False
            await self.fire(*hit)
        self._observe(now)
        if self.sm.phase is Phase.TAKEOFF and self.takeoff.launch_due(now):
            await self._launch(now)
        decider = self._deciders.get(self.sm.phase)
        if decider is not None:
            await self._carry_out(now, decider.update(self._inputs(now)))
        if self.sm.phase is Phase.ABORT and self.sm.stream is Stream.POSITION and self.tethered:
            self._move_clear_of_the_branch(now)
        await self._send_setpoint(now)
        if self.on_step is not None:
            self.on_step(self)

    def _move_clear_of_the_branch(self, now: float) -> None:
        """A tethered abort's hold moves, at the descent entry speed, to ``letdown_point``: where
        PX4's LAND can let it down without landing on the branch."""
        if self._clear_move is None:
            start = np.asarray(self.hold_pos, float).copy()
            end = letdown_point(self.branch, start, entry_distance_m(self.cfg), self.descent.approach_dir)
            self._clear_move = (now, start, end)
            self.log.log("/event", now, {"event": "tethered_abort_move", "from": start, "to": end,
                                         "wraps": self.tether.wraps})
        t0, start, end = self._clear_move
        self.hold_pos = move_toward(start, end, self.cfg.wrapping.entry_speed_mps, now - t0)

    async def _carry_out(self, now: float, out: PhaseOutput) -> None:
        """A decider's output, in the order ``PhaseOutput`` states."""
        o = out.observed
        if o.latency_s is not None:
            self.max_latency_s = max(self.max_latency_s, o.latency_s)
        if o.link_loss is not None:
            self.max_link_loss = max(self.max_link_loss, o.link_loss)
        if o.tracking_error_m is not None:
            ph = self.sm.phase.value
            if self.sm.phase is not Phase.TAKEOFF:  # the mission's figure: the approach and the wrapping
                self.max_tracking_error = max(self.max_tracking_error, o.tracking_error_m)
            self.max_tracking_error_by_phase[ph] = max(self.max_tracking_error_by_phase.get(ph, 0.0),
                                                       o.tracking_error_m)
        if out.move_hold_to is not None:
            self.hold_pos = out.move_hold_to
        for topic, record in out.log:
            self.log.log(topic, now, record)
        if out.notice:
            print(f"[{now:9.3f}] {out.notice}", flush=True)
        if out.event is not None:
            await self.fire(out.event, out.reason, out.then_hold_at)

    async def _send_setpoint(self, now: float) -> None:
        """The setpoint of the machine's stream (after this step's events)."""
        stream = self.sm.stream
        if stream is Stream.POSITION:
            sp = self.takeoff.setpoint(now, self.hold_pos) if self.sm.phase is Phase.TAKEOFF else self.hold_pos
            await self._send_position(now, sp, np.zeros(3))
        elif stream is Stream.PATH:
            p, v, acc = self.approach.setpoint(now, self.hold_pos)
            await self._send_position(now, p, v, acc)
        elif stream is Stream.ATTITUDE:
            d = self.drone_estimate()
            out = self.descent.setpoint(now, d.position if d is not None else self.hold_pos)
            if out is not None:
                await self._send_attitude(now, out)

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
        if self.sm.phase is Phase.APPROACH:
            q = np.asarray(p, float)
            if self._last_approach_setpoint is not None:
                step = float(np.linalg.norm(q - self._last_approach_setpoint))
                self.max_approach_setpoint_step_m = max(self.max_approach_setpoint_step_m or 0.0, step)
            self._last_approach_setpoint = q
        self.log.log("/setpoint", now, {"kind": "position_velocity", "position": p, "velocity": v, "acceleration": acc, "yaw": self.yaw,
                                        "phase": self.sm.phase.value})

    async def _send_attitude(self, now: float, out: DescentOutput) -> None:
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
        self._release_preflight_hold()
        with held(self.clock):
            finished = await self._finish()  # a failed preflight: nothing to step
        while not finished:
            await self.ticker.wait()
            with held(self.clock):  # the step's tick is acked after it: the bridge waits for it
                await self.step()
                # the end of the mission is part of the step that reached it: its commands
                # (offboard stop, disarm) go out before this tick's ack, so a lockstep bridge
                # applies them at the same simulated instant in every run
                finished = await self._finish()
            if not finished:
                self.ticker.done()
            # the last step's tick stays unacked: a lockstep bridge holds there until the stack's
            # leaving ack at close (``MocapIngest.close``; a simulated mission's tail first:
            # ``SimHooks.after_mission``), so the log ends at the same tick every run
        if self.sm.phase is Phase.HANGING:
            await self._record_after_disarm()
        return self._result()

    async def _tick_until(self, done: Callable[[float], str | None], max_s: float) -> tuple[str, float]:
        """Step the ticker on (no setpoints, no commands; the listeners go on logging the mocap and
        telemetry, and the vision stream goes on to PX4) until ``done(now)`` names a reason or
        ``max_s`` of mission time passed ("time"). On the mission's clock, so in lockstep it ends
        at the same tick every run (its last tick stays unacked, as the mission's did); bounded
        in wall time too ("no clock"), for a bridge that stopped ticking. (reason, mission time)."""
        t0 = now = self.clock.now()
        w_end = time.monotonic() + 3.0 * max_s + 5.0
        while max_s > 0.0:
            self.ticker.done()
            await self.ticker.wait()
            now = self.clock.now()
            why = done(now)
            if why:
                return why, now
            if now - t0 >= max_s - 1e-9:
                break
            if time.monotonic() > w_end:
                return "no clock", now
        return "time", now

    def _drone_fresh(self) -> bool:
        """The drone's newest sample is within ``approach.mocap_timeout_s``: the estimate says
        where the vehicle is now, not where it was when the mocap stopped."""
        return self.ingest.est["drone"].age(self.clock.now()) <= self.cfg.approach.mocap_timeout_s

    def _speed(self) -> float:
        e = self.drone_estimate()
        return math.inf if e is None or not self._drone_fresh() else math.sqrt(sum(v * v for v in e.velocity))

    async def _record_after_disarm(self) -> None:
        """After the kill the log records on until the vehicle is still (``record_still_mps`` for
        ``record_still_s``) or ``record_after_disarm_s`` passed: what happened to the vehicle after
        its motors were cut (a hang or a fall) is then in the log."""
        d = self.cfg.descent
        t0 = self.clock.now()
        still: list[float] = []

        def is_still(now: float) -> str | None:
            if self._speed() >= d.record_still_mps:
                still.clear()
                return None
            still.append(now)
            return "still" if now - still[0] >= d.record_still_s else None

        why, now = await self._tick_until(is_still, d.record_after_disarm_s)
        e = self.drone_estimate()
        sp = self._speed()
        self.log.log("/event", now, {"event": "recorded_after_disarm", "why": why, "after_s": round(now - t0, 4),
                                     "speed_mps": round(sp, 4) if math.isfinite(sp) else None,
                                     "position": None if e is None else e.position})

    def _where(self) -> str:
        """Where the stack's own estimate has the vehicle: hanging (below the branch, within the
        tether's reach, off the floor), on the ground, or elsewhere."""
        e = self.drone_estimate()
        if e is None:
            return "unknown"
        if not self._drone_fresh():
            return UNKNOWN_NO_MOCAP
        if e.position[2] <= GROUND_Z_M:
            return "on the ground"
        c = self.cfg
        reach = c.tether.length_m + abs(c.vehicle.tether_attach_m[2]) + c.descent.perch_reach_margin_m
        if self.branch.radial(e.position)[2] < 0.0 and self.branch.distance_to(e.position) <= reach:
            return "hanging"
        return "elsewhere"

    async def _land_tethered(self) -> None:
        """The safe end of a tethered abort (``phases.abort``): with a fresh estimate, the stack's
        own letdown (``_let_down``); without one, or if PX4 will not hand it the disarm, PX4's
        LAND (or its failsafe DESCEND), the vision stream going on, until PX4 disarms it."""
        if self._drone_fresh() and self._offboard_started and await self._let_down():
            return
        await self._px4_lands_tethered()

    async def _let_down(self) -> bool:
        """The stack's letdown (``phases.abort.TetheredLetdown``) until it disarms the vehicle (on
        the floor, or held by a tether the perch check confirms) or ``tethered_land_timeout_s``,
        then PX4's HOLD. PX4's auto-disarm is off meanwhile and restored after. False: PX4 would
        not take the parameter (nothing was changed; PX4's LAND goes on from there)."""
        a = self.cfg.approach
        now = self.clock.now()
        try:
            thr_min = await self.vehicle.get_param_float("MPC_THR_MIN")
        except Exception as exc:
            self.log.log("/event", now, {"event": "letdown_refused", "error": str(exc)})
            return False
        if not await self._px4_auto_disarm(False):
            return False
        old = self._com_disarm_land
        e = self.drone_estimate()
        wraps = self.tether.wraps
        print(f"[{now:9.3f}] tethered abort ({wraps:.2f} turns round the branch): the stack lets it down on the "
              f"tether at {a.tethered_letdown_mps:g} m/s (PX4's auto-disarm off until it ends)", flush=True)
        self.log.log("/event", now, {"event": "tethered_letdown", "wraps": wraps, "position": e.position,
                                     "com_disarm_land": old})
        letdown = TetheredLetdown(np.asarray(self.hold_pos, float), a.tethered_letdown_mps, a.tethered_letdown_lead_m,
                                  a.tethered_held_s, GROUND_Z_M, thr_min, self.hover_thrust,
                                  test_thrust_fraction=self.cfg.descent.load_test_fraction,
                                  test_ramp_s=self.cfg.descent.load_test_ramp_s,
                                  test_settle_s=self.cfg.descent.load_test_settle_s,
                                  test_hold_s=self.cfg.descent.load_test_hold_s)
        # a check of its own: the load test, not the descent's history, says whether the wrap holds now
        check = PerchCheck.for_mission(self.cfg, self.branch)
        newtons = self.cfg.total_mass_kg * self.cfg.sim.gravity_mps2 / self.hover_thrust  # per unit of PX4 thrust
        need = wraps_needed(self.cfg.wrapping, Phase.DESCENT)
        t0, end, why = now, None, ""
        w_end = time.monotonic() + 3.0 * a.tethered_land_timeout_s + 5.0
        while now - t0 < a.tethered_land_timeout_s - 1e-9 and time.monotonic() < w_end:
            self.ticker.done()
            await self.ticker.wait()
            now = self.clock.now()
            self._observe(now)  # the latency monitors, as every mission step
            if not self._drone_fresh():
                why = STALE_IN_LETDOWN
                break
            d = self.ingest.est["drone"].estimate(now, predict_to_now=True)
            lat = self._latency["drone"].latency(now)
            # the thrust the check's pull assumes: the load test's, else the least PX4's position control gives
            testing = letdown.test_t0 is not None
            thrust = letdown.thrust(now) if testing else thr_min
            sig = check.update(now, d, self.tether.wraps, need, thrust * newtons, tilt_of(d.quat) or 0.0, lat)
            step = letdown.update(now, d.position, d.velocity, self.vehicle.state.in_air,
                                  sig.agree if testing else sig.confirmed, settling=testing and sig.only_settling)
            self.log.log("/letdown", now, {"setpoint": step.setpoint, "thrust": step.thrust, "testing": testing,
                                           "perch": sig.as_dict()})
            if step.notice:
                print(f"[{now:9.3f}] {step.notice}", flush=True)
                self.log.log("/event", now, {"event": "letdown", "notice": step.notice, "perch": sig.as_dict()})
            if step.thrust is not None:
                # level, leaning against the swing the test's falling thrust starts (descent.swing_damped_attitude)
                att = swing_damped_attitude(self.branch, d.position, d.velocity, step.thrust * newtons, check.mass_kg,
                                            self.cfg.descent.swing_damping_per_s,
                                            math.radians(self.cfg.descent.tilt_max_deg), self.yaw)
                await self._try(now, "setpoint", lambda: self.vehicle.set_attitude(att, step.thrust))
                self.log.log("/setpoint", now, {"kind": "attitude", "thrust": step.thrust, "phase": self.sm.phase.value})
            else:
                await self._send_position(now, step.setpoint, step.velocity)
            if step.end is not None:
                end, why = step.end, step.why
                break
        where = at_disarm = self._where()
        if end is LetdownEnd.ON_THE_GROUND and self.vehicle.state.in_air is False:
            await self._try(now, "disarm", lambda: self.vehicle.disarm())
        elif end is not None:  # a load-tested hang, or still on the floor where PX4 did not see it land
            await self._try(now, "kill", lambda: self.vehicle.kill())
        disarmed = end is not None and await self._wait_wall(lambda: self.vehicle.state.armed is False, 5.0)
        if disarmed:
            await self._record_after_disarm()
            where = self._where()
            if at_disarm == "hanging" and where not in ("hanging", UNKNOWN_NO_MOCAP):
                where = f"fell after the stack's disarm ({where})"
            await self._px4_auto_disarm(True)  # else PX4 would take the hanging vehicle for landed (phases.abort)
        self.safe_end = {"kind": "tethered letdown", "letdown": "stack (offboard position)", "disarmed": disarmed,
                         "by": "the stack", "end": end.value if end else why or "time", "why": why,
                         "where": where, "where_at_disarm": at_disarm, "after_s": round(now - t0, 3),
                         "wraps": round(self.tether.wraps, 3), "flight_mode": self.vehicle.state.flight_mode,
                         "com_disarm_land_restored": disarmed, "load_tests_failed": letdown.caught}
        self.log.log("/event", now, {"event": "tethered_land_end", **self.safe_end})
        if disarmed:
            print(f"[{now:9.3f}] tethered letdown: disarmed by the stack ({why}), {where}", flush=True)
        elif why == STALE_IN_LETDOWN:
            print(f"[{now:9.3f}] tethered letdown: {why} ({where}): PX4's own letdown", flush=True)
            await self._px4_lands_tethered()  # no estimate: as if there had been none from the start
        else:
            print(f"[{now:9.3f}] tethered letdown: not disarmed after {now - t0:.1f} s ({where}): PX4's HOLD, "
                  "PX4's auto-disarm left off", flush=True)
            await self._hand_over_to_px4_hold(keep_auto_disarm_off=True)
        return True

    async def _px4_auto_disarm(self, on: bool) -> bool:
        """PX4's auto-disarm after landing (COM_DISARM_LAND) off (-1, the value kept) or back on.
        Off while the stack decides the disarm of a vehicle that PX4's land detector would take
        for landed on the tether (the descent's end, the tethered letdown). False: not done."""
        now = self.clock.now()
        try:
            if not on and self._com_disarm_land is None:
                old = await self.vehicle.get_param_float("COM_DISARM_LAND")
                await self.vehicle.set_param_float("COM_DISARM_LAND", -1.0)
                self._com_disarm_land = old
            elif on and self._com_disarm_land is not None:
                await self.vehicle.set_param_float("COM_DISARM_LAND", self._com_disarm_land)
                self._com_disarm_land = None
        except Exception as exc:
            self.log.log("/event", now, {"event": "com_disarm_land_failed", "on": on, "error": str(exc)})
            return False
        self.log.log("/event", now, {"event": "px4_auto_disarm", "on": on})
        return True

    async def _try(self, now: float, what: str, command: Callable[[], Any]) -> bool:
        """A vehicle command whose failure is logged as ``<what>_failed``, not raised: the step or
        the end of a mission goes on (the command is made inside, so a missing one is a failure too)."""
        try:
            await command()
        except Exception as exc:
            self.log.log("/event", now, {"event": f"{what}_failed", "error": str(exc)})
            return False
        return True

    async def _px4_lands_tethered(self) -> None:
        """PX4's LAND, the vision stream going on, until PX4 disarms it (on the tether or the
        floor) or ``tethered_land_timeout_s``; then PX4's HOLD. Offboard is left first (MAVSDK's
        stop asks for HOLD), then LAND is asked for."""
        a = self.cfg.approach
        await self._px4_auto_disarm(True)  # PX4's land detector ends this letdown: its disarm must be on
        now = self.clock.now()
        wraps = self.tether.wraps
        print(f"[{now:9.3f}] tethered abort ({wraps:.2f} turns round the branch): PX4 LAND lets it down on the "
              f"tether until PX4 disarms it", flush=True)
        self.log.log("/event", now, {"event": "tethered_land", "wraps": wraps, "position": self.drone_estimate().position
                                     if self.drone_estimate() is not None else None})
        if self._offboard_started:
            await self._try(now, "offboard_stop", lambda: self.vehicle.offboard_stop())
            self._offboard_started = False
        letdown = "PX4 LAND"
        try:
            await self.vehicle.land()
        except Exception as exc:
            self.log.log("/event", now, {"event": "land_failed", "error": str(exc),
                                         "flight_mode": self.vehicle.state.flight_mode})
            if self.vehicle.state.flight_mode not in ("LAND", "DESCEND"):
                self.safe_end = {"kind": "tethered land", "landed": False, "error": str(exc)}
                await self._hand_over_to_px4_hold()
                return
            # PX4 refuses LAND without a position estimate (the mocap stopped) and is already in
            # its own failsafe descent, DESCEND (which PX4 reports as AUTO.LAND: MAVSDK says LAND):
            # the same letdown without position, ended by the same land detector; waiting for its
            # disarm is the safe end, a HOLD would be refused
            letdown = "PX4 DESCEND (failsafe: no position estimate)"
            print(f"[{now:9.3f}] PX4 refused LAND ({exc}); its failsafe DESCEND lets it down instead", flush=True)
        why, t_end = await self._tick_until(lambda t: "disarmed" if self.vehicle.state.armed is False else None,
                                            a.tethered_land_timeout_s)
        where = at_disarm = self._where()
        if why == "disarmed":
            # as after a kill: record on until it is still, and say where it is then (a hold that
            # gave way once the motors stopped drops it: measured once in 40 latency missions)
            await self._record_after_disarm()
            where = self._where()
            if at_disarm == "hanging" and where not in ("hanging", UNKNOWN_NO_MOCAP):
                where = f"fell after PX4's disarm ({where})"
        self.safe_end = {"kind": "tethered land", "letdown": letdown, "disarmed": why == "disarmed", "where": where,
                         "where_at_disarm": at_disarm, "after_s": round(t_end - now, 3),
                         "wraps": round(self.tether.wraps, 3), "flight_mode": self.vehicle.state.flight_mode}
        self.log.log("/event", t_end, {"event": "tethered_land_end", **self.safe_end})
        print(f"[{t_end:9.3f}] tethered land: " + (f"disarmed by PX4, {where}" if why == "disarmed"
                                                   else f"not disarmed after {a.tethered_land_timeout_s} s ({where})"),
              flush=True)
        if why != "disarmed":
            await self._hand_over_to_px4_hold()

    async def _finish(self) -> bool:
        """Carry out the end of the mission if it is there (``MissionEnd``); True: it ended."""
        ending = self.end.update(self.sm.phase, self.sm.stream, self.clock.now(), self.tethered)
        if ending is Ending.CONFIRM_DISARM:
            await self._confirm_disarm()
        elif ending is Ending.DISARM_ON_THE_STAND:
            await self._disarm_on_the_stand()
        elif ending is Ending.HAND_OVER_TO_PX4:
            await self._hand_over_to_px4_hold()
        elif ending is Ending.LAND_TETHERED:
            await self._land_tethered()
        return ending is not None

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
        if self.disarmed:
            await self._px4_auto_disarm(True)

    async def _disarm_on_the_stand(self) -> None:
        st = self.vehicle.state
        if disarm_on_the_stand(self._arm_accepted, self.launch.left, st.in_air, st.armed):
            if await self._wait_wall(lambda: self.vehicle.state.armed is False, 1.0):
                return
            await self._try(self.clock.now(), "disarm", lambda: self.vehicle.disarm())

    async def _hand_over_to_px4_hold(self, keep_auto_disarm_off: bool = False) -> None:
        """PX4's HOLD from here; its auto-disarm back on unless ``keep_auto_disarm_off`` (a
        tethered vehicle the letdown could not end: PX4 would disarm it hanging)."""
        if not keep_auto_disarm_off:
            await self._px4_auto_disarm(True)
        now = self.clock.now()
        st = self.vehicle.state
        if armed_on_the_stand(self.launch.left, st.in_air, st.armed):
            await self._try(now, "disarm", lambda: self.vehicle.disarm())
        if self._offboard_started:
            await self._try(now, "offboard_stop", lambda: self.vehicle.offboard_stop())
            await self._wait_wall(lambda: self.vehicle.state.flight_mode != "OFFBOARD", 3.0)
        self.log.log("/event", self.clock.now(), {"event": "handed_to_px4", "flight_mode": self.vehicle.state.flight_mode,
                                                  "armed": self.vehicle.state.armed})

    def _result(self) -> MissionResult:
        d = self.drone_estimate()
        perched = self.sm.phase is Phase.HANGING and self.disarmed
        outcome = "perched" if perched else (self.sm.abort_reason or f"ended in {self.sm.phase.value} without disarm")
        return MissionResult(
            outcome=outcome, phase=self.sm.phase.value, disarmed=self.vehicle.state.armed is False,
            exit_code=0 if perched else 1, wraps_end_of_wrapping=self.wrapping.wraps_at_end,
            wraps_final=self.tether.wraps, phase_times=self.phase_times,
            # the open-loop plan's timed mean; a closed loop has no planned timing (its waypoints come live)
            approach_mean_speed=self.plan.trajectory.mean_speed if self.closed_loop is None else None,
            hang_position=list(d.position) if d is not None else None,
            detail={"max_tracking_error_m": self.max_tracking_error,
                    "max_tracking_error_by_phase_m": {k: round(v, 4) for k, v in
                                                      self.max_tracking_error_by_phase.items()},
                    "max_approach_setpoint_step_m": None if self.max_approach_setpoint_step_m is None
                    else round(self.max_approach_setpoint_step_m, 4),
                    "setpoints_sent": self.vehicle.setpoints_sent,
                    "setpoints_unconfirmed": getattr(self.vehicle, "setpoints_unconfirmed", 0),
                    "max_mocap_latency_s": round(self.max_latency_s, 4),
                    "max_link_loss": round(self.max_link_loss, 3),
                    # the stack's own verdict on where the vehicle ended (sim-mission checks it against the truth)
                    "stack_end": "perched" if perched else (
                        f"{self.safe_end['where']}, disarmed by {self.safe_end.get('by', 'PX4')}"
                        if self.safe_end and self.safe_end.get("disarmed")
                        else "armed" if self.vehicle.state.armed else "disarmed"),
                    "safe_end": self.safe_end})
