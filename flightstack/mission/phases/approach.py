"""The approach phase: fly the plan's path (open loop) or the policy's live waypoints (closed loop).

Both stream PATH setpoints from FOLLOW_PATH on, under the full health check of
``health_checks.assess`` on both mocap bodies with offboard required, and end with PATH_DONE,
after which the wrapping phase holds position:

* ``OpenLoopApproach``: the planned path (``flightstack.planning.planner``) commanded as
  ``Trajectory.setpoint`` says (an optimised spline sampled at the step's time with its
  acceleration as feed-forward; a policy's timed path as the env flies it, each waypoint through
  the interval before it with its step's feed-forward); the tracking error allows PX4's lag along
  the path, and its limit allows the cord's pull once the cord is over the bar
  (``health_checks.approach_tracking_limit``, in both modes). Done when the wraps reach the target, as in closed loop (the rest of the path would
  only wind the cord on: the hold is where the drone stops braking), or when the path's duration
  has passed (the hold: the path's end).
* ``ClosedLoopPhase`` (``flightstack run --closed-loop``): ``flightstack.mission.closed_loop`` decides
  the waypoint on the live estimate each interval; the tracking error is taken to the commanded
  legs. Done when the policy's horizon is flown or the wraps reach the target; the hold is where
  the drone stops braking (the last waypoint can be metres ahead, and a hold there would be a
  flight with the tracking check on it).
"""

from __future__ import annotations

import numpy as np

from flightstack.mission.closed_loop import ClosedLoopApproach, braking_point
from flightstack.mission.inputs import StepInputs
from flightstack.mission.phases.health_checks import PathWindow, approach_tracking_limit, assess
from flightstack.mission.phases.output import Observed, PhaseOutput
from flightstack.mission.state_machine import Event
from flightstack.planning.optimiser import Trajectory
from flightstack.planning.planner import PlanError

__all__ = ["OpenLoopApproach", "ClosedLoopPhase", "hold_after_the_wrap"]

_BOTH = ("drone", "weight")


def hold_after_the_wrap(cfg, drone, fallback) -> np.ndarray:
    """Where the wrapping phase holds when an approach ends before its path does: where the drone
    stops braking at ``[wrapping] hold_brake_mps2`` (inside the flight volume), not the path's
    end, which can be metres ahead (a hold there would be a flight with the tracking check on
    it); ``fallback`` without an estimate."""
    if drone is None:
        return np.asarray(fallback, dtype=float).copy()
    fv = cfg.flight_volume
    return np.clip(braking_point(drone.position, drone.velocity, cfg.wrapping.hold_brake_mps2), fv.min_m, fv.max_m)


class OpenLoopApproach:
    def __init__(self, cfg, trajectory: Trajectory) -> None:
        self.cfg = cfg
        self.trajectory = trajectory
        self.t0 = 0.0  # when the path began (FOLLOW_PATH)

    def begin(self, now: float) -> None:
        self.t0 = now

    def setpoint(self, now: float, hold: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(position, velocity, acceleration feed-forward) to command at ``now``
        (``Trajectory.setpoint``: a policy's timed path as the env flies it)."""
        return self.trajectory.setpoint(now - self.t0)

    def update(self, inp: StepInputs) -> PhaseOutput:
        tr = self.trajectory
        t = inp.now - self.t0
        t_cmd = tr.commanded_time(t)  # the path up to what is commanded now (a timed path's next waypoint)
        p, _ = tr.sample(t_cmd)
        a = self.cfg.approach
        v = assess(inp, a, _BOTH, True, p, PathWindow(tr, t_cmd, a.tracking_lag_s),
                   tracking_limit_m=approach_tracking_limit(self.cfg, inp.wraps))
        if v.problem:
            return PhaseOutput(Event.HEALTH_FAILED, v.problem, observed=v.observed)
        target = self.cfg.wrapping.target_wraps
        if inp.wraps >= target:  # the wrap is made: the rest of the path would only wind it on
            return PhaseOutput(Event.PATH_DONE, f"{inp.wraps:.2f} turns reached (target {target:g}) at {t:.2f} s "
                               f"of the {tr.duration:.2f} s path", observed=v.observed,
                               then_hold_at=hold_after_the_wrap(self.cfg, inp.drone, tr.grid_pos[-1]))
        if t >= tr.duration:
            return PhaseOutput(Event.PATH_DONE, f"{tr.duration:.3f} s", then_hold_at=tr.grid_pos[-1].copy(),
                               observed=v.observed)
        return PhaseOutput(observed=v.observed)


class ClosedLoopPhase:
    """The closed-loop approach as a phase: ``ClosedLoopApproach`` under the health watch."""

    def __init__(self, cfg, loop: ClosedLoopApproach, path_end: np.ndarray) -> None:
        self.cfg = cfg
        self.loop = loop
        self.path_end = np.asarray(path_end)  # the hold when there is neither an estimate nor a waypoint
        self.t0 = 0.0

    def begin(self, now: float) -> None:
        self.t0 = now

    def setpoint(self, now: float, hold: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        sp = self.loop.current
        if sp is None:  # not queried yet (no estimate): hold where the approach began
            return hold, np.zeros(3), None
        acc = None if sp.acceleration is None else np.asarray(sp.acceleration)
        return np.asarray(sp.position), np.asarray(sp.velocity), acc

    def update(self, inp: StepInputs) -> PhaseOutput:
        cl = self.loop
        d = inp.drone
        v = assess(inp, self.cfg.approach, _BOTH, True)
        why = v.problem
        log: tuple = ()
        tracking = None
        if not why:
            try:
                sp, new = cl.update(inp.now - self.t0, d.position if d is not None else None, inp.wraps)
            except PlanError as exc:
                why = f"closed-loop policy: {exc}"
            else:
                if new:
                    log = (("/closed_loop", sp.as_dict()),)
                if d is not None and not cl.done:
                    tracking = cl.tracking_error(d.position)
                    lim = approach_tracking_limit(self.cfg, inp.wraps)
                    if tracking > lim:
                        to = ("the commanded path's last " f"{cl.settings.lag_s:g} s" if cl.settings.action_mode == "offset"
                              else "the commanded waypoints")
                        why = f"tracking error {tracking:.3f} m > {lim} m (closed loop: to {to})"
        observed = Observed(v.observed.latency_s, v.observed.link_loss, tracking)
        if why:
            return PhaseOutput(Event.HEALTH_FAILED, why, log=log, observed=observed)
        if cl.done:
            fallback = cl.hold_point if cl.hold_point is not None else self.path_end
            return PhaseOutput(Event.PATH_DONE, f"closed loop: {cl.done_reason}", log=log, observed=observed,
                               then_hold_at=hold_after_the_wrap(self.cfg, d, fallback))
        return PhaseOutput(log=log, observed=observed)
