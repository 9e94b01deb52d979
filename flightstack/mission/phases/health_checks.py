"""The health check every flying phase runs on every control step, as pure functions.

In order, the first problem found is the verdict (its text becomes the abort's reason):

* per mocap body: a sample flagged valid but not finite (a broken sensor, not noise: the
  estimator drops it, and the mission stops rather than fly on a source that emits NaN), the
  newest sample older than ``approach.mocap_timeout_s`` (stale), the stream's latency over
  ``approach.mocap_latency_max_s`` (``flightstack.mission.health.LatencyMonitor``);
* the MAVLink link's loss over ``approach.link_loss_max`` (``health.link_problem``);
* not in offboard by telemetry (where the phase is flying offboard);
* the tracking error: distance to the setpoint over ``approach.tracking_error_max_m``; on the
  open-loop path, to the nearest point of its last ``tracking_lag_s`` (``path_tracking_error``).

Alongside the verdict come the numbers measured on the way (``Observed``) for the mission's
worst-case record: only those measured before the check stopped at a problem.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightstack.mission.health import link_problem
from flightstack.mission.inputs import MocapHealth, StepInputs
from flightstack.mission.phases.output import Observed
from flightstack.planning.optimiser import Trajectory

__all__ = ["HealthVerdict", "PathWindow", "approach_tracking_limit", "assess", "latency_problem", "path_tracking_error", "stream_problem"]


@dataclass(frozen=True)
class HealthVerdict:
    problem: str | None
    observed: Observed


@dataclass(frozen=True)
class PathWindow:
    """The open-loop path and the time along it: the tracking check allows PX4's lag on it."""

    trajectory: Trajectory
    t: float  # seconds since the path began
    lag_s: float


def stream_problem(body: str, m: MocapHealth, approach) -> str | None:
    """A body's stream broken (a non-finite sample) or stale, or None."""
    if m.non_finite > 0:
        return f"mocap {body}: {m.non_finite} non-finite (NaN) sample(s) rejected since the mission began: sensor fault"
    lim = approach.mocap_timeout_s
    if m.age_s > lim:
        frozen = f"; {m.frozen} samples repeating one pose rejected: frozen tracker" if m.frozen else ""
        return f"mocap {body} stale: last sample {m.age_s:.3f} s old (limit {lim} s){frozen}"
    return None


def latency_problem(body: str, latency_s: float, approach) -> str | None:
    """A body's stream late all the time (its freshest sample over the window too old), or None."""
    if latency_s > approach.mocap_latency_max_s:
        return (f"mocap {body} latency {latency_s * 1e3:.0f} ms > {approach.mocap_latency_max_s * 1e3:.0f} ms "
                f"(freshest sample over the last {approach.mocap_latency_window_s:g} s)")
    return None


#: samples of the path over the lag window the tracking check measures against
WINDOW_SAMPLES = 16
_WINDOW_STEPS = np.arange(float(WINDOW_SAMPLES))


def path_tracking_error(pos: np.ndarray, sp: np.ndarray, path: PathWindow | None) -> float:
    """Distance to the setpoint, or on the path to its last ``lag_s`` (lag allowed).

    PX4 tracks a 2 m/s path a few tenths of a second behind; what the check must catch is a
    vehicle off the path or further behind than that, not the controller's normal lag.
    """
    err = float(np.linalg.norm(pos - sp))
    if path is not None and path.lag_s > 0:
        lo = max(0.0, path.t - path.lag_s)
        hi = max(lo, path.t)
        ts = _WINDOW_STEPS * ((hi - lo) / (WINDOW_SAMPLES - 1)) + lo  # np.linspace(lo, hi, 16), bit for bit
        ts[-1] = hi
        d = path.trajectory.positions(ts) - pos
        # each row's squared length summed in order, as ``np.linalg.norm`` takes it (the same bits)
        err = min(err, float(np.sqrt((d * d).sum(axis=1).min())))
    return err


def approach_tracking_limit(cfg, wraps: float) -> float:
    """The approach's tracking limit at ``wraps`` turns: ``[approach] tracking_error_max_m`` until
    the cord lies over the bar (``tracking_caught_wraps``), then the wrapping hold's
    ``[wrapping] tracking_error_max_m``. Why: once the weight has passed the bar's far side, the
    cord on the bar pulls the vehicle back from a path that runs on past the catch, by design;
    the wrapping hold that follows allows that pull, and the approach's last tenths of a second
    are the same flight (the lab family's approaches it let perch: docs/missions.md, "Tracking
    limits")."""
    return cfg.wrapping.tracking_error_max_m if wraps >= cfg.approach.tracking_caught_wraps else cfg.approach.tracking_error_max_m


def assess(inp: StepInputs, approach, bodies: tuple[str, ...], offboard: bool,
           setpoint: np.ndarray | None = None, path: PathWindow | None = None,
           tracking_limit_m: float | None = None) -> HealthVerdict:
    """The step's health verdict (module doc). ``approach``: the config's ``[approach]``;
    ``offboard``: the phase flies offboard (telemetry must say so); ``setpoint``: the position
    the vehicle should be at (None: no tracking check); ``tracking_limit_m``: the phase's own
    limit on the tracking error (None: ``approach.tracking_error_max_m``)."""
    latency: float | None = None
    link_loss: float | None = None

    def verdict(problem: str | None, tracking: float | None = None) -> HealthVerdict:
        return HealthVerdict(problem, Observed(latency, link_loss, tracking))

    for b in bodies:
        m = inp.mocap[b]
        problem = stream_problem(b, m, approach)
        if problem:
            return verdict(problem)
        if m.latency_s is not None:
            latency = m.latency_s if latency is None else max(latency, m.latency_s)
            problem = latency_problem(b, m.latency_s, approach)
            if problem:
                return verdict(problem)
    if inp.link is not None:
        link_loss, problem = link_problem(inp.link, approach.link_loss_max)
        if problem:
            return verdict(problem)
    if offboard and inp.flight_mode != "OFFBOARD":
        return verdict(f"vehicle not in offboard by telemetry (flight mode {inp.flight_mode})")
    if setpoint is not None and inp.drone is not None:
        err = path_tracking_error(np.asarray(inp.drone.position), setpoint, path)
        lim = approach.tracking_error_max_m if tracking_limit_m is None else tracking_limit_m
        return verdict(f"tracking error {err:.3f} m > {lim} m" if err > lim else None, err)
    return verdict(None)
