"""The closed-loop approach: the policy queried on the live estimate, one waypoint per interval. Pure.

Why it exists beside the open-loop plan (``flightstack.planning.planner``): the policy was trained closed
loop. In ``PerchingEnv`` every ``waypoint_interval_s`` it sees where the drone *is* (mocap), the
wrap count and the progress ``eta = k / max_steps``, and its waypoint is tracked by PX4 for one
interval. The open-loop rollout feeds it its own previous waypoint as the position instead,
which is a different input from the one it learnt on. ``flightstack run --closed-loop`` flies it
the way it was trained: this module decides, on each control step, which waypoint is current.

What it does, per control step (``ClosedLoopApproach.update``):

* the waypoint index is ``k = floor(t / interval)``, ``t`` the time since the approach began on
  the injected clock. When ``k`` moves on, the policy is queried once with the observation of
  its contract's ``observation_mode``, made by the env's own builder
  (``flightstack.core.policy_contract.policy_observation``): ``[x, y, z, wraps, min(1, k / max_steps)]``,
  the drone's estimated position (for a path policy in its frame: translated as the branch is,
  ``flightstack.core.policy_frame``), the live wrap count, the progress, and for ``"path"`` the
  path's own velocity after them (the step flown to the current waypoint over the interval, zero
  before the first). With a 50 Hz step and a 0.05 s interval a query falls on every second
  or third step (the steps at 0, 0.06, 0.10, 0.16, 0.20 s ...): ``eta`` stays exact, the
  waypoint starts up to one step late. When steps were missed (a stall), the skipped indices
  are counted, not queried late.
* the waypoint is checked exactly as in the open-loop plan (``planner.check_waypoint``: three
  finite numbers inside the flight volume); a failure raises ``PlanError`` naming the waypoint,
  and the mission turns it into a health failure (hold), as it does for every other fault.
* the setpoint is the waypoint with the env's velocity feed-forward, held for the interval:
  ``reach`` = (waypoint - position) / interval, ``difference`` = (waypoint - previous waypoint)
  / interval, clipped to ``waypoint_velocity_ff_max_mps``: the env's own rule
  (``flightstack.core.waypoint_ff``, which the env imports), with the mode and clip the policy was
  trained with (its metadata's ``trained.training``; the mission config's ``[training]`` only
  for a policy without one, e.g. the scripted stand-in).
* with an ``"offset"`` policy (its metadata's ``action_mode``; ``flightstack.core.waypoint_step``)
  the policy's output is an action, not a place: the waypoint is the previous one (the approach's
  start for the first) plus the bounded step the env's rule makes of it, kept inside the policy's
  box, and the setpoint carries the path's own velocity (step / interval) and acceleration
  (change of step / interval^2) as feed-forward, exactly what the env flew. One step per query:
  a stalled loop slows the path down, it never makes a longer step. The callable is asked for the
  action (``OnnxPolicy.action``; a plain callable must return the action itself).
* it is done after ``n_waypoints`` intervals (by default the policy's horizon, ``max_steps``),
  or as soon as the wrap count reaches ``target_wraps`` (the wrapping phase takes over from
  there). The mission then holds where the drone is, not at the last waypoint, which can be
  metres ahead (``hold_point`` is the fallback when there is no estimate).

Tracking error (``tracking_error``): the policy's waypoints are targets, not points of a path:
the bundled policy asks for a point 3.6 m ahead from the start and PX4 flies there at the
feed-forward's 4 m/s over many intervals (measured in the first closed-loop mission: a polyline
through the waypoints was 2.9 m from a drone that was flying exactly as commanded). So each
query's commanded course is the leg from where the drone was (its observation) to the waypoint,
and the error is the distance to the nearest of the legs commanded over the last ``lag_s``
(PX4 lags a few tenths of a second, as on the open-loop path): it catches a vehicle off its
commanded course, not one that has not arrived yet. An offset policy's waypoints are a path,
so there the error is the distance to that path's last ``lag_s`` (``commanded_path_error``): a
vehicle that falls further behind its path than PX4's lag is not flying it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from flightstack.core.policy_contract import OBSERVATION_MODES, PATH_OBSERVATION_MODES, policy_observation, task_progress
from flightstack.core.policy_frame import PolicyFrame
from flightstack.planning.planner import PlanError, check_action, check_waypoint
from flightstack.core.waypoint_ff import FF_MODES, feedforward_settings, waypoint_feedforward
from flightstack.core.waypoint_step import ACTION_MODES, StepLimits, next_waypoint, path_feedforward

__all__ = ["ClosedLoopSettings", "ClosedLoopApproach", "ClosedLoopSetpoint", "braking_point", "commanded_path_error",
           "distance_to_polyline", "lag_steps"]

PolicyFn = Callable[[np.ndarray], np.ndarray]


def braking_point(position: Sequence[float], velocity: Sequence[float], decel_mps2: float) -> np.ndarray:
    """Where a vehicle at ``position`` moving at ``velocity`` stops braking at ``decel_mps2``.

    Why: the closed-loop approach ends on the wrap count, with the vehicle at up to 2 m/s; a hold
    where it *is* leaves it overshooting by v^2 / 2a (0.47 m at 1.9 m/s), which the tracking check
    reads as a fault (measured: 0.61 m > 0.6 m, an abort in the wrapping phase of a perching
    flight). PX4's own hold likewise brakes to a stop and holds there.
    """
    p = np.asarray(position, float)
    v = np.asarray(velocity, float)
    return p + v * (float(np.linalg.norm(v)) / (2.0 * decel_mps2))


@dataclass(frozen=True)
class ClosedLoopSettings:
    interval_s: float  # one waypoint per interval (the policy's waypoint_interval_s)
    max_steps: int  # the horizon that eta is a fraction of
    n_waypoints: int  # how many waypoints the approach flies
    ff_mode: str = "reach"
    ff_max_mps: float = 4.0
    volume_min: tuple[float, float, float] = (-math.inf,) * 3
    volume_max: tuple[float, float, float] = (math.inf,) * 3
    target_wraps: float | None = None  # end the approach early at this wrap count
    lag_s: float = 0.3
    action_mode: str = "box"  # "offset": the policy's output is a step action (module doc)
    step_limits: StepLimits | None = None  # the step rule's bounds (offset)
    box_min: tuple[float, float, float] = (-math.inf,) * 3  # offset: the waypoints stay in the policy's box
    box_max: tuple[float, float, float] = (math.inf,) * 3
    observation_mode: str = "paper"  # what the policy is fed (policy_contract.observation_layout)
    frame: PolicyFrame = PolicyFrame()  # the policy's frame in this mission (flightstack.core.policy_frame)
    tether_length_m: float | None = None  # the mission's tether (what "path_tether" feeds)

    def __post_init__(self) -> None:
        if not (self.interval_s > 0 and self.max_steps >= 1 and self.n_waypoints >= 1):
            raise ValueError(f"closed loop: interval {self.interval_s} s, max_steps {self.max_steps}, "
                             f"n_waypoints {self.n_waypoints}: all must be positive")
        if self.ff_mode not in FF_MODES:
            raise ValueError(f"closed loop: feed-forward mode {self.ff_mode!r}: one of {', '.join(FF_MODES)}")
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"closed loop: action mode {self.action_mode!r}: one of {', '.join(ACTION_MODES)}")
        if self.observation_mode not in OBSERVATION_MODES:
            raise ValueError(f"closed loop: observation mode {self.observation_mode!r}: one of "
                             f"{', '.join(OBSERVATION_MODES)}")
        if self.observation_mode in PATH_OBSERVATION_MODES and self.action_mode != "offset":
            raise ValueError("closed loop: the path observation needs an offset policy (its path's velocity)")
        if self.observation_mode == "path_tether" and not (self.tether_length_m is not None and self.tether_length_m > 0):
            raise ValueError(f"closed loop: the path_tether observation needs the mission's tether length "
                             f"(got {self.tether_length_m!r})")
        if self.action_mode == "offset" and self.step_limits is None:
            raise ValueError("closed loop: an offset policy needs its step limits (waypoint_step_max_m, "
                             "waypoint_accel_max_mps2)")

    @staticmethod
    def from_config(cfg, policy=None, n_waypoints: int | None = None) -> "ClosedLoopSettings":
        """Timing and feed-forward (mode, clip) from the policy's own contract when it has one (an
        ``OnnxPolicy``), else the config's ``[training]``; the mission's flight volume, wrap target
        and tracking lag; the observation mode from the contract (a plain callable: its own
        ``observation_mode`` attribute, else the config's ``[training]``)."""
        contract = getattr(policy, "contract", None)
        interval = contract.waypoint_interval_s if contract is not None else cfg.training.waypoint_interval_s
        horizon = contract.max_steps if contract is not None else cfg.training.max_steps
        ff_mode, ff_max, _src = feedforward_settings(cfg, contract)
        if contract is not None:  # a contract of before the action modes holds a box policy
            mode = getattr(contract, "action_mode", "box")
            obs_mode = getattr(contract, "observation_mode", "paper")
            limits = contract.step_limits if mode == "offset" else None
            frame = PolicyFrame.for_mission(contract, cfg)
            box = (frame.box(contract.box_min_m, contract.box_max_m) if mode == "offset"
                   else ((-math.inf,) * 3, (math.inf,) * 3))
        else:  # a policy without a contract says what it names (scripted_policy: places), else the config
            tc = cfg.training
            mode = str(getattr(policy, "action_mode", tc.action_mode))
            obs_mode = str(getattr(policy, "observation_mode", tc.observation_mode if mode == "offset" else "paper"))
            limits = StepLimits.from_training(tc, float(interval)) if mode == "offset" else None
            box = (tuple(tc.action_min_m), tuple(tc.action_max_m))
            frame = PolicyFrame()
        return ClosedLoopSettings(
            interval_s=float(interval), max_steps=int(horizon), n_waypoints=int(n_waypoints or horizon),
            ff_mode=ff_mode, ff_max_mps=ff_max,
            volume_min=tuple(cfg.flight_volume.min_m), volume_max=tuple(cfg.flight_volume.max_m),
            target_wraps=float(cfg.wrapping.target_wraps), lag_s=float(cfg.approach.tracking_lag_s),
            action_mode=mode, step_limits=limits, box_min=box[0], box_max=box[1], observation_mode=obs_mode,
            frame=frame, tether_length_m=float(cfg.tether.length_m))


@dataclass(frozen=True)
class ClosedLoopSetpoint:
    """One policy query and the setpoint made of it (what the flight log records)."""

    k: int  # waypoint index: the policy's k-th step
    t: float  # time since the approach began when it was queried
    observation: tuple[float, ...]  # what the policy was fed (x, y, z, wraps, eta[, path_vx, path_vy, path_vz])
    position: tuple[float, float, float]  # the policy's waypoint
    velocity: tuple[float, float, float]  # the feed-forward sent with it
    skipped: int = 0  # indices passed over since the previous query (late steps)
    acceleration: tuple[float, float, float] | None = None  # offset: the path's acceleration feed-forward

    def as_dict(self) -> dict:
        d = {"k": self.k, "t": self.t, "observation": list(self.observation), "waypoint": list(self.position),
             "velocity": list(self.velocity), "skipped": self.skipped}
        if self.acceleration is not None:
            d["acceleration"] = list(self.acceleration)
        return d


@dataclass
class ClosedLoopApproach:
    """The closed-loop approach's state; ``update`` on each control step."""

    policy: PolicyFn
    settings: ClosedLoopSettings
    start: Sequence[float] | None = None  # where the approach began (default: the first estimate)
    current: ClosedLoopSetpoint | None = None
    history: list[ClosedLoopSetpoint] = field(default_factory=list)
    done: bool = False
    done_reason: str = ""
    step: tuple[float, float, float] = (0.0, 0.0, 0.0)  # offset: the last step of the path (zero: at rest)

    def __post_init__(self) -> None:
        offset = self.settings.action_mode == "offset"
        self._query: PolicyFn = getattr(self.policy, "action", self.policy) if offset else self.policy

    def update(self, t: float, position: Sequence[float] | None, wraps: float) -> tuple[ClosedLoopSetpoint | None, bool]:
        """(the current setpoint, whether it is new this step); ``done`` says the approach ended.

        ``t``: seconds since the approach began; ``position``: the drone's estimate (world ENU);
        ``wraps``: the live wrap count. Raises ``PlanError`` for a waypoint that is not finite or
        outside the flight volume, or when there is no estimate to query with.
        """
        s = self.settings
        if self.done:
            return self.current, False
        k = max(0, int(math.floor(t / s.interval_s + 1e-9)))
        if self.current is not None and k <= self.current.k:
            return self.current, False
        if k >= s.n_waypoints:
            return self._finish(f"{s.n_waypoints} waypoints flown ({s.n_waypoints * s.interval_s:.2f} s)")
        if s.target_wraps is not None and wraps >= s.target_wraps:
            return self._finish(f"{wraps:.2f} turns reached (target {s.target_wraps:g}) at waypoint {k}")
        if position is None:
            raise PlanError(f"closed loop: no drone estimate to query waypoint {k + 1} with")
        pos = np.asarray(position, dtype=float).reshape(3)
        if not np.all(np.isfinite(pos)):
            raise PlanError(f"closed loop: drone estimate {pos.tolist()} is not finite at waypoint {k + 1}")
        if self.start is None:
            self.start = tuple(float(v) for v in pos)
        # the env's observation (one builder); the previous step is the one flown to the current waypoint
        prev = self.current.position if self.current is not None else self.start
        obs = np.array(policy_observation(s.observation_mode, s.frame.to_policy(pos), float(wraps),
                                          task_progress(k, s.max_steps), self.step, s.interval_s,
                                          s.tether_length_m, s.frame.to_policy(prev)))
        acc = None
        if s.action_mode == "offset":
            # the env's rule (PerchingEnv.action_to_waypoint and its feed-forward), on the live estimate
            wp, step = next_waypoint(check_action(self._query(obs), k + 1), prev, self.step, s.step_limits,
                                     s.box_min, s.box_max)
            wp = check_waypoint(wp, k + 1, s.volume_min, s.volume_max)
            vff, acc = path_feedforward(step, self.step, s.interval_s, s.step_limits.accel_feedforward)
            self.step = step
        else:
            wp = check_waypoint(self.policy(obs), k + 1, s.volume_min, s.volume_max)
            vff = waypoint_feedforward(wp, pos, prev, s.interval_s, s.ff_mode, s.ff_max_mps)
        skipped = k - (self.current.k + 1) if self.current is not None else k
        sp = ClosedLoopSetpoint(k, float(t), tuple(float(v) for v in obs), tuple(float(v) for v in wp),
                                tuple(float(v) for v in vff), int(skipped), acc)
        self.current = sp
        self.history.append(sp)
        return sp, True

    def _finish(self, why: str) -> tuple[ClosedLoopSetpoint | None, bool]:
        self.done = True
        self.done_reason = why
        return self.current, False

    @property
    def hold_point(self) -> tuple[float, float, float] | None:
        """The last waypoint (the start if none was flown): the hold when there is no estimate."""
        if self.current is not None:
            return self.current.position
        return None if self.start is None else tuple(self.start)

    def tracking_error(self, position: Sequence[float]) -> float:
        """A box policy: distance from ``position`` to the nearest leg (observed position ->
        waypoint) commanded over the last ``lag_s``; an offset policy: to its path over the last
        ``lag_s`` (``commanded_path_error``). See the module doc; 0 before the first query."""
        if self.current is None:
            return 0.0
        p = np.asarray(position, float)
        n_back = lag_steps(self.settings.lag_s, self.settings.interval_s)
        if self.settings.action_mode == "offset":
            path = [self.start] + [sp.position for sp in self.history[-(n_back + 1):]]
            return commanded_path_error(p, path, n_back)
        return min(distance_to_polyline(p, [np.asarray(sp.observation[:3], float), np.asarray(sp.position, float)])
                   for sp in self.history[-n_back:])


def lag_steps(lag_s: float, interval_s: float) -> int:
    """Waypoints commanded over the last ``lag_s`` (the current one included)."""
    return int(math.ceil(lag_s / interval_s)) + 1


def commanded_path_error(position: Sequence[float], path: Sequence[Sequence[float]], n_back: int) -> float:
    """Distance from ``position`` to the path's last ``n_back`` legs (``path``: the start, then
    every waypoint commanded so far, the current one last).

    Why the path, for an offset policy: its waypoints *are* a path, flown as PX4 flies a trajectory
    setpoint; a vehicle that cannot keep up (a path faster or sharper than it can fly) falls
    behind it, and the leg from where the vehicle was to the waypoint would hide that (the vehicle
    is always on it). The last ``lag_s`` of the path are allowed, as on the open-loop path.
    The env's evaluation measures its episodes with this same function (``perch-eval``'s
    ``max_tracking_error_m``)."""
    p = np.asarray(position, float)
    pts = [np.asarray(q, float) for q in path[-(n_back + 1):]]
    return distance_to_polyline(p, pts)


def distance_to_polyline(p: np.ndarray, pts: Sequence[np.ndarray]) -> float:
    """Shortest distance from point ``p`` to the polyline through ``pts`` (one point: to it)."""
    if len(pts) == 1:
        return float(np.linalg.norm(p - pts[0]))
    best = math.inf
    for a, b in zip(pts[:-1], pts[1:]):
        ab = b - a
        L2 = float(ab @ ab)
        u = 0.0 if L2 <= 0.0 else min(1.0, max(0.0, float((p - a) @ ab) / L2))
        best = min(best, float(np.linalg.norm(p - (a + u * ab))))
    return best
