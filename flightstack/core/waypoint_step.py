"""A policy action as the next waypoint of a path: ONE definition for training and for flight. Pure.

Why the action is a step and not a place: the paper's policy generates a position *path* that an
optimiser times and PX4 flies. An action that names any point of a 5 m box (``"box"``) lets a
policy jump metres between waypoints, which a vehicle flies only as "full speed toward there"
(the feed-forward clip binds) and no optimiser can time. With ``"offset"`` each action moves the
previous waypoint by a bounded step, so consecutive waypoints are a path:

* ``step = waypoint_step_max_m * a`` for the action ``a`` in ``[-1, 1]^3``, shortened to
  ``waypoint_step_max_m`` in norm (a ball, so the bound is the path's speed in any direction:
  0.2 m per 0.05 s = 4 m/s; the six recorded paths' largest step at that interval is 0.125 m, and
  0.19 m flown 1.5x as the demonstrations are: ``python -m sim_px4_bridge.training.demos``);
* the change from the previous step is limited to ``waypoint_accel_max_mps2 * interval^2`` in
  norm (the path's acceleration: 38 m/s^2 keeps it under the 40 m/s^2 the paper's real flights
  peaked at; the recorded paths ask up to 30 m/s^2 at their own speed), so a reversal is flown as
  a turn, not as a jump the vehicle cannot follow;
* the waypoint is the previous waypoint plus that step, and its velocity feed-forward is the
  step over the interval: the path's own velocity, what the optimiser would command.

What an action names (``[training] offset_action``): ``"step"`` (above) the step wanted, of
which the acceleration bound lets through only a change of ``change_max_m``; ``"change"`` the
change of the step itself, ``change_max_m * a`` (shortened to it in norm), the new step then
shortened to the step bound. Why ``"change"``: at the vehicle's 9.8 m/s^2 the change allowed per
0.05 s is 0.0245 m against a 0.2 m step range, so with ``"step"`` nearly every action saturates
the bound and only its direction matters: a policy's action acts through a ball 0.12 wide in
action units, and SAC's exploration noise is mostly full-acceleration jerks. With ``"change"``
the whole action box is the acceleration range, linearly.

The first step of an episode or an approach starts from a zero step (the vehicle at rest). The
env (``sim_px4_bridge.training.env``) imports this module; the flight stack's closed loop and the
open-loop rollout apply it to the ONNX actor's raw action with the values in the policy's
metadata, so the vehicle flies the path the policy learnt to make.

Plain Python (``math`` only): the policy contract, which is kept free of numpy, reads its limits
from here, and the 100 Hz closed loop calls ``next_step`` on three numbers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

__all__ = ["ACTION_MODES", "OFFSET_ACTIONS", "StepLimits", "action_for_step", "next_step", "next_waypoint", "path_feedforward", "path_limits_exceeded",
           "path_extremes"]

ACTION_MODES = ("box", "offset")
OFFSET_ACTIONS = ("step", "change")  # what an offset action names (module doc)

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class StepLimits:
    """The bounds of one path step: its length and its change per interval."""

    step_max_m: float
    accel_max_mps2: float
    interval_s: float
    action: str = "step"  # what an action names: the step wanted, or its change (OFFSET_ACTIONS)
    accel_feedforward: bool = True  # the path's acceleration feed-forward (path_feedforward) or zero

    def __post_init__(self) -> None:
        if not (self.step_max_m > 0.0 and self.accel_max_mps2 > 0.0 and self.interval_s > 0.0):
            raise ValueError(f"waypoint step limits: step {self.step_max_m} m, acceleration {self.accel_max_mps2} "
                             f"m/s^2, interval {self.interval_s} s: all must be positive")
        if self.action not in OFFSET_ACTIONS:
            raise ValueError(f"waypoint step limits: offset action {self.action!r}: one of {OFFSET_ACTIONS}")

    @property
    def action_scale_m(self) -> float:
        """What one action unit moves: the step's (``"step"``) or its change's (``"change"``) metres."""
        return self.change_max_m if self.action == "change" else self.step_max_m

    @property
    def change_max_m(self) -> float:
        """The largest change of the step between consecutive waypoints."""
        return self.accel_max_mps2 * self.interval_s * self.interval_s

    @staticmethod
    def from_training(tc: Any, interval_s: float | None = None) -> "StepLimits":
        """From a ``[training]`` section (a ``TrainingConfig`` or a recorded dict; one recorded
        before ``offset_action`` existed named the step)."""
        get = (lambda k: tc[k]) if isinstance(tc, dict) else (lambda k: getattr(tc, k))
        opt = (lambda k, d: tc.get(k, d)) if isinstance(tc, dict) else (lambda k, d: getattr(tc, k, d))
        return StepLimits(float(get("waypoint_step_max_m")), float(get("waypoint_accel_max_mps2")),
                          float(interval_s if interval_s is not None else get("waypoint_interval_s")),
                          str(opt("offset_action", "step")), bool(opt("path_accel_feedforward", True)))


def _norm(v: Sequence[float]) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


def _shorten(v: Vec3, max_norm: float) -> Vec3:
    n = _norm(v)
    if n <= max_norm:
        return v
    k = max_norm / n
    return (v[0] * k, v[1] * k, v[2] * k)


def _clip1(a: float) -> float:
    """``a`` clipped to [-1, 1]; NaN stays NaN (``min``/``max`` would turn it into a bound)."""
    return a if a != a else min(1.0, max(-1.0, a))


def next_step(action: Sequence[float], previous_step: Sequence[float], limits: StepLimits) -> Vec3:
    """The step (world ENU, m) from the previous waypoint to the next, for ``action`` in [-1, 1]^3.

    ``"step"``: the action is clipped to [-1, 1] per axis, scaled and shortened to the step bound,
    and the change from ``previous_step`` is shortened to ``limits.change_max_m``; ``"change"``:
    the clipped action times ``change_max_m``, shortened to it, is added to ``previous_step`` and
    the sum shortened to the step bound (module doc). A non-finite action gives a non-finite
    step, which the waypoint check refuses."""
    b = limits.step_max_m
    p0, p1, p2 = (float(x) for x in previous_step)
    if limits.action == "change":
        c = limits.change_max_m
        d = _shorten(tuple(_clip1(float(a)) * c for a in action), c)  # type: ignore[arg-type]
        return _shorten((p0 + d[0], p1 + d[1], p2 + d[2]), b)
    want = _shorten(tuple(_clip1(float(a)) * b for a in action), b)  # type: ignore[arg-type]
    d = _shorten((want[0] - p0, want[1] - p1, want[2] - p2), limits.change_max_m)
    return (p0 + d[0], p1 + d[1], p2 + d[2])


def action_for_step(step: Sequence[float], previous_step: Sequence[float], limits: StepLimits) -> Vec3:
    """The action (not clipped) whose ``next_step`` from ``previous_step`` is ``step``, exact
    for a step within both bounds: the step over the step bound (``"step"``) or its change over
    the change bound (``"change"``). How a demonstration's path becomes actions."""
    if limits.action == "change":
        c = limits.change_max_m
        return tuple((float(step[i]) - float(previous_step[i])) / c for i in range(3))  # type: ignore[return-value]
    return tuple(float(step[i]) / limits.step_max_m for i in range(3))  # type: ignore[return-value]


def next_waypoint(action: Sequence[float], previous_waypoint: Sequence[float], previous_step: Sequence[float],
                  limits: StepLimits, box_min: Sequence[float], box_max: Sequence[float]) -> tuple[Vec3, Vec3]:
    """(the next waypoint, the step flown to it): the previous waypoint plus ``next_step``, held
    inside the box (a geofence: a path that meets it stops there, the one place where it can step
    harder than the acceleration bound). The step returned is the one flown, after the box."""
    s = next_step(action, previous_step, limits)
    p = [float(x) for x in previous_waypoint]
    wp = tuple(min(max(p[i] + s[i], float(box_min[i])), float(box_max[i])) for i in range(3))
    return wp, (wp[0] - p[0], wp[1] - p[1], wp[2] - p[2])  # type: ignore[return-value]


def path_feedforward(step: Sequence[float], previous_step: Sequence[float], interval_s: float,
                     accel: bool = True) -> tuple[Vec3, Vec3]:
    """(velocity, acceleration) feed-forward of a waypoint reached by ``step``: the path's own,
    step / interval and (step - previous step) / interval^2, what an optimiser timing the path
    would command; with ``accel`` False the acceleration is zero (``StepLimits.accel_feedforward``:
    the velocity feed-forward already steps to the interval's velocity at its start, and on a
    learnt path the change swings sign from one interval to the next)."""
    vel = tuple(step[i] / interval_s for i in range(3))
    if not accel:
        return vel, (0.0, 0.0, 0.0)  # type: ignore[return-value]
    dt2 = interval_s * interval_s
    return vel, tuple((step[i] - previous_step[i]) / dt2 for i in range(3))  # type: ignore[return-value]


def _steps(waypoints: Sequence[Sequence[float]]) -> list[Vec3]:
    pts = [tuple(float(x) for x in p) for p in waypoints]
    return [(b[0] - a[0], b[1] - a[1], b[2] - a[2]) for a, b in zip(pts[:-1], pts[1:])]


def _changes(steps: list[Vec3]) -> list[float]:
    prev: Vec3 = (0.0, 0.0, 0.0)
    out = []
    for s in steps:
        out.append(_norm((s[0] - prev[0], s[1] - prev[1], s[2] - prev[2])))
        prev = s
    return out


def path_limits_exceeded(waypoints: Sequence[Sequence[float]], limits: StepLimits, tol: float = 1e-9) -> list[str]:
    """What of a waypoint path (rows, the first the start, flown from rest) breaks ``limits``:
    empty when none. For a path made by ``next_step`` this is always empty; it is how a
    demonstration is checked to be a sequence of valid actions."""
    steps = _steps(waypoints)
    out = []
    lengths = [_norm(s) for s in steps]
    if lengths and max(lengths) > limits.step_max_m + tol:
        k = lengths.index(max(lengths))
        out.append(f"step {k + 1} is {lengths[k]:.4f} m > {limits.step_max_m} m")
    change = _changes(steps)
    if change and max(change) > limits.change_max_m + tol:
        k = change.index(max(change))
        out.append(f"step {k + 1} changes by {change[k]:.4f} m > {limits.change_max_m:.4f} m "
                   f"({limits.accel_max_mps2} m/s^2 at {limits.interval_s} s)")
    return out


def path_extremes(waypoints: Sequence[Sequence[float]], interval_s: float) -> tuple[float, float]:
    """(largest step between consecutive waypoints in m, largest implied acceleration in m/s^2)
    of a path whose first row is its start, flown from rest: the acceleration of waypoint k is
    ``(step_k - step_(k-1)) / interval^2`` with a zero step before the first. What a vehicle must
    do to fly the path at ``interval_s`` per waypoint, whatever made it."""
    steps = _steps(waypoints)
    if not steps:
        return 0.0, 0.0
    return max(_norm(s) for s in steps), max(_changes(steps)) / (interval_s * interval_s)
