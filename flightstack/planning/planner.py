"""The approach plan: roll the policy out to a waypoint path, then time it (the paper's way).

Why open loop: the paper's policy plans the position path and the velocity optimiser times it;
the 20 waypoints of the approach are flown in about a second, faster than a closed loop on live
mocap could replan without fighting the tracking controller (the closed loop is the option
``flightstack run --closed-loop``, ``flightstack.mission.closed_loop``). The rollout feeds the policy the
observation of its contract (``observation_mode``), made by the env's own builder
(``flightstack.core.policy_contract.policy_observation``): ``[x, y, z, wraps, progress]`` with the
previous waypoint as the position (the optimiser's path passes through it), ``wraps = 0``
(nothing is wrapped before the tether meets the branch) and ``progress = k / max_steps`` (the
contract's horizon), and for ``"path"`` the path's velocity after them: the rollout's own previous
step over the interval (zero before the first), the step its own path made to that waypoint.

Where the rollout has the vehicle (``[approach] rollout_vehicle``): a path policy was trained on
the drone's measured position, which lags its own waypoints by up to half a metre on an agile
path. "waypoint" (the default) feeds the previous waypoint itself; "tracked" feeds where PX4's
position loop would have the vehicle after flying the path so far
(``flightstack.planning.tracking_model``, from the vehicle's PX4 parameters), for a world whose
vehicle tracks its path as PX4's does (``mission_configs/nominal_px4_floor.toml``).

The policy is any ``Callable[[obs], waypoint]`` (``flightstack.planning.policy.OnnxPolicy`` is one), so
tests and ``plan`` work without an ONNX file.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from flightstack.core.policy_contract import policy_observation, task_progress
from flightstack.core.policy_frame import PolicyFrame, approach_start, approach_yaw_deg, takeoff_leg_problem
from flightstack.core.config import MissionConfig
from flightstack.core.px4_params import vehicle_params
from flightstack.core.waypoint_step import StepLimits, next_waypoint, path_feedforward
from flightstack.planning.optimiser import Limits, OptimiserError, Trajectory, optimise, timed_path
from flightstack.planning.tracking_model import Tracker, TrackingModel

__all__ = ["Plan", "PlanError", "check_action", "check_waypoint", "make_closed_loop_plan", "make_plan", "rollout",
           "rollout_tracker", "scripted_policy", "vehicle_model"]

PolicyFn = Callable[[np.ndarray], np.ndarray]


class PlanError(ValueError):
    """The policy's rollout or its timing failed; the message says which waypoint and why."""


@dataclass(frozen=True)
class Plan:
    waypoints: np.ndarray  # (N, 3), the first is the start
    trajectory: Trajectory
    yaw_deg: float | None = None  # the heading to fly it at (None: the mission's [start] yaw_deg)
    rollout_lag_m: float | None = None  # the tracked rollout's vehicle at most this far from its waypoints (None: untracked)

    def summary(self) -> dict:
        return self.trajectory.summary()


def check_waypoint(wp, index: int, lo: Sequence[float], hi: Sequence[float]) -> np.ndarray:
    """A policy output as a (3,) float array, or ``PlanError`` naming waypoint ``index`` and why.

    The one check of a policy's waypoint, for the open-loop rollout and the closed loop alike:
    three numbers, all finite, inside the flight volume ``lo .. hi``.
    """
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    wp = np.asarray(wp, dtype=float).reshape(-1)
    if wp.shape != (3,):
        raise PlanError(f"policy waypoint {index}: {wp.shape[0]} numbers, expected 3")
    if not np.all(np.isfinite(wp)):
        raise PlanError(f"policy waypoint {index} is not finite: {wp.tolist()}")
    if np.any(wp < lo) or np.any(wp > hi):
        raise PlanError(f"policy waypoint {index} {np.round(wp, 3).tolist()} is outside the flight volume "
                        f"{lo.tolist()} .. {hi.tolist()}")
    return wp


def check_action(a, index: int) -> np.ndarray:
    """An offset policy's output as a (3,) float array, or ``PlanError`` naming action ``index``:
    three finite numbers (the step rule would carry a NaN into every later waypoint)."""
    raw = np.asarray(a, dtype=float).reshape(-1)
    if raw.shape != (3,) or not np.all(np.isfinite(raw)):
        raise PlanError(f"policy action {index} is not three finite numbers: {raw.tolist()}")
    return raw


def rollout(policy: PolicyFn, start: Sequence[float], n: int, max_steps: int,
            volume: tuple[Sequence[float], Sequence[float]], step_limits: StepLimits | None = None,
            box: tuple[Sequence[float], Sequence[float]] | None = None, observation_mode: str = "paper",
            tether_length_m: float | None = None, tracker: Tracker | None = None) -> np.ndarray:
    """Start point plus ``n - 1`` policy waypoints; refuses non-finite or out-of-volume outputs.

    With ``step_limits`` (an ``"offset"`` policy) ``policy`` returns the action and each waypoint
    is the previous one plus the step the env's rule makes of it (``flightstack.core.waypoint_step``),
    inside ``box``: the rollout is then the env's own path. Each observation is
    ``policy_observation(observation_mode, ...)`` with no wraps and, as the position, the previous
    waypoint, or with ``tracker`` (a path policy only) where that tracked vehicle is after flying
    each waypoint for its interval with the path's own feed-forward (``path_feedforward``, as the
    env and the mission command it); with ``"path"`` its path velocity is the rollout's own
    previous step (the one it flew to that waypoint, zero at the start) over
    ``step_limits.interval_s``; with ``"path_tether"`` also ``tether_length_m``; with
    ``"path_lag"`` the previous waypoint minus that position (zero without ``tracker``)."""
    if observation_mode != "paper" and step_limits is None:
        raise PlanError(f"rollout: observation mode {observation_mode!r} needs an offset policy's step limits")
    if tracker is not None and step_limits is None:
        raise PlanError("rollout: a tracked vehicle needs an offset policy's step limits (its path's interval)")
    interval = step_limits.interval_s if step_limits is not None else None
    p = np.asarray(start, dtype=float)
    path = [p.copy()]
    step = (0.0, 0.0, 0.0)
    for k in range(n - 1):
        here = p if tracker is None else tracker.position
        obs = np.array(policy_observation(observation_mode, here, 0.0, task_progress(k, max_steps), step, interval,
                                          tether_length_m, p))
        if step_limits is None:
            wp = check_waypoint(policy(obs), k + 1, volume[0], volume[1])
        else:
            lo, hi = box if box is not None else ((-np.inf,) * 3, (np.inf,) * 3)
            wp, flown = next_waypoint(check_action(policy(obs), k + 1), p, step, step_limits, lo, hi)
            wp = check_waypoint(wp, k + 1, volume[0], volume[1])
            if tracker is not None:
                vff, aff = path_feedforward(flown, step, step_limits.interval_s, step_limits.accel_feedforward)
                tracker.fly(wp, vff, aff, step_limits.interval_s)
            step = flown
        path.append(wp)
        p = wp
    return np.array(path)


def vehicle_model(cfg: MissionConfig, px4_params: dict[str, float] | None = None,
                  tilt_time_constant_s: float | None = None) -> TrackingModel:
    """The ``TrackingModel`` of a mission's vehicle: its PX4 parameters (``vehicle_params``: what
    was read from the vehicle winning), the vertical lag the motors' (``[vehicle]
    motor_time_constant_s``), the drag the rotors' (``[vehicle] rotor_drag_per_s``);
    ``tilt_time_constant_s`` replaces the attitude loop's (experiments that fit it)."""
    dt = 1.0 / float(cfg.sim.physics_hz)
    return TrackingModel.from_params(vehicle_params(cfg, px4_params), max(float(cfg.vehicle.motor_time_constant_s), dt),
                                     float(cfg.vehicle.rotor_drag_per_s), cfg.sim.gravity_mps2, dt, tilt_time_constant_s)


def rollout_tracker(cfg: MissionConfig, start: Sequence[float],
                    px4_params: dict[str, float] | None = None) -> Tracker | None:
    """The vehicle the rollout tracks from ``start`` (``[approach] rollout_vehicle``): the
    mission's ``vehicle_model``, None for "waypoint"."""
    if cfg.approach.rollout_vehicle == "waypoint":
        return None
    return vehicle_model(cfg, px4_params).tracker(start)


def _policy_rollout(policy: PolicyFn, cfg, start: Sequence[float] | None, max_steps: int | None,
                    px4_params: dict[str, float] | None = None) -> tuple[np.ndarray, bool, float | None]:
    """The policy on its own waypoints from ``start`` (default: a path policy's approach start,
    ``policy_frame.approach_start``, refused where the take-off cannot reach it safely; else the
    config's ``[start]``): (waypoints, whether they come timed, how far the tracked rollout's
    vehicle fell behind them: None untracked). A path (offset) policy: its whole horizon, one waypoint per interval, each
    step the env's rule inside its box; a box policy: ``[approach] waypoints`` targets. The one
    rollout both plans take (``make_plan``, ``make_closed_loop_plan``)."""
    volume = (cfg.flight_volume.min_m, cfg.flight_volume.max_m)
    contract = getattr(policy, "contract", None)  # an OnnxPolicy knows its own horizon
    horizon = max_steps or (contract.max_steps if contract is not None else cfg.training.max_steps)
    if contract is not None and contract.action_mode == "offset":
        # in the policy's frame (flightstack.core.policy_frame): fed positions relative to the branch
        # as trained, its path translated back; from its own approach start unless told otherwise
        frame = PolicyFrame.for_mission(contract, cfg)
        if start is None:
            start = approach_start(contract, cfg)
            why = takeoff_leg_problem(cfg, start)
            if why:
                raise PlanError(why)
        tracker = rollout_tracker(cfg, start, px4_params)
        wps = rollout(lambda obs: policy.action(frame.observation(obs)), start, horizon + 1, horizon, volume,
                      contract.step_limits, frame.box(contract.box_min_m, contract.box_max_m),
                      contract.observation_mode, float(cfg.tether.length_m), tracker)
        lag = (float(np.max(np.linalg.norm(wps[1:] - np.array(tracker.flown), axis=1)))
               if tracker is not None and tracker.flown else None)
        return wps, True, lag
    start = cfg.start.position_m if start is None else start
    return rollout(policy, start, cfg.approach.waypoints, horizon, volume), False, None


def _yaw(policy: PolicyFn, cfg) -> float | None:
    """The heading a plan of ``policy`` is flown at (``policy_frame.approach_yaw_deg``); None: the mission's."""
    contract = getattr(policy, "contract", None)
    yaw = approach_yaw_deg(contract, cfg)
    return None if yaw == float(cfg.start.yaw_deg) else yaw


def _interval(policy: PolicyFn, cfg) -> float:
    """The policy's waypoint interval (its contract's; the config's for a plain callable)."""
    contract = getattr(policy, "contract", None)
    return contract.waypoint_interval_s if contract is not None else cfg.training.waypoint_interval_s


def _timed_path(policy: PolicyFn, cfg, waypoints, volume) -> Trajectory:
    """``timed_path`` of the policy's rollout at its interval, with its path's feed-forward rule
    (its contract's step limits; the config's for a box policy or a plain callable)."""
    contract = getattr(policy, "contract", None)
    limits = contract.step_limits if contract is not None else None
    accel = limits.accel_feedforward if limits is not None else bool(cfg.training.path_accel_feedforward)
    return timed_path(waypoints, _interval(policy, cfg), volume, cfg.branch.position_m, cfg.branch.axis, accel)


def make_plan(policy: PolicyFn, cfg, start: Sequence[float] | None = None, max_steps: int | None = None,
              px4_params: dict[str, float] | None = None) -> Plan:
    volume = (cfg.flight_volume.min_m, cfg.flight_volume.max_m)
    wps, timed, lag = _policy_rollout(policy, cfg, start, max_steps, px4_params)
    if timed:
        # a path policy: its rollout comes timed (one waypoint per interval, the env's), so it is
        # flown as it is, not re-timed to the optimiser's window
        try:
            tr = _timed_path(policy, cfg, wps, volume)
        except OptimiserError as exc:
            raise PlanError(f"policy path: {exc}") from None
        return Plan(wps, tr, _yaw(policy, cfg), lag)
    try:
        tr = optimise(wps, Limits.from_config(cfg, px4_params).for_policy(policy), volume, cfg.branch.position_m,
                      cfg.branch.axis)
    except OptimiserError as exc:
        raise PlanError(f"velocity optimiser: {exc}") from None
    return Plan(wps, tr)


def make_closed_loop_plan(policy: PolicyFn, cfg, start: Sequence[float] | None = None,
                          px4_params: dict[str, float] | None = None) -> Plan:
    """What the closed loop will fly, checked before take-off (``flightstack run --closed-loop``).

    The closed loop does not fly the open-loop plan: it queries the policy on the live estimate,
    one waypoint per interval, each checked in flight (``check_waypoint``). What can be known
    before take-off is where those waypoints can be: inside the policy's action box (a box policy
    names a point of it, an offset policy's path stops at it), which must lie inside the flight
    volume, else a waypoint the policy may command would be refused in the air. The open-loop
    plan's own rollout (``_policy_rollout``: the same start, end and approach direction the
    descent falls back on directly below the branch) is kept as the reference path the mission
    reads those from, timed one waypoint per interval as the closed loop commands them
    (``timed_path``), not by the optimiser's speed window."""
    volume = (cfg.flight_volume.min_m, cfg.flight_volume.max_m)
    contract = getattr(policy, "contract", None)
    tc = cfg.training
    box = ((contract.box_min_m, contract.box_max_m) if contract is not None else (tc.action_min_m, tc.action_max_m))
    box = PolicyFrame.for_mission(contract, cfg).box(*box)  # where the mission's branch puts it
    lo, hi = np.asarray(volume[0], float), np.asarray(volume[1], float)
    blo, bhi = np.asarray(box[0], float), np.asarray(box[1], float)
    if np.any(blo < lo) or np.any(bhi > hi):
        raise PlanError(f"closed loop: the policy's action box {blo.tolist()} .. {bhi.tolist()} reaches outside the "
                        f"flight volume {lo.tolist()} .. {hi.tolist()}: a waypoint it may command there would be "
                        f"refused in flight")
    wps, _timed, lag = _policy_rollout(policy, cfg, start, None, px4_params)
    try:
        tr = _timed_path(policy, cfg, wps, volume)
    except OptimiserError as exc:
        raise PlanError(f"closed loop: reference rollout: {exc}") from None
    return Plan(wps, tr, _yaw(policy, cfg), lag)


#: the scripted swoop's own mean-speed window and target (m/s): flown at 1.0 to 2.0 m/s by ``python
#: experiments/speed_window.py`` it perches at 1.75, 1.8, 1.85, 1.95 and 2.0 (not at 1.9, nor at
#: any speed of the demonstrations' window, ``[approach] mean_speed_*``): it crosses the bar 0.22 m
#: above it, the demonstrations 0.57 to 0.63 m, which leaves it a longer free tail past the bar
SCRIPTED_SPEED_WINDOW_MPS = (1.75, 2.0, 1.985)


def scripted_policy(cfg) -> PolicyFn:
    """A stand-in for an ONNX policy: a swoop from the start over the branch (tests, ``plan --scripted``).

    The path dips towards the branch and ends 0.5 m past it, like the demonstrations.
    """
    start = np.asarray(cfg.start.position_m, float)
    b = np.asarray(cfg.branch.position_m, float)
    end = np.array([b[0] - 0.5, start[1], start[2] - 0.1])
    n = cfg.approach.waypoints

    def f(obs: np.ndarray) -> np.ndarray:
        # progress along the path from where this waypoint is
        k = int(round(obs[4] * cfg.training.max_steps)) + 1
        s = min(1.0, k / (n - 1))
        p = start + (end - start) * s
        p[2] -= 0.25 * np.sin(np.pi * s)
        return p

    f.action_mode = "box"  # type: ignore[attr-defined]  # it names places: the closed loop must not step them
    f.speed_window_mps = SCRIPTED_SPEED_WINDOW_MPS  # type: ignore[attr-defined]
    return f
