"""The velocity optimiser: time-parameterise the policy's waypoint path, tau = {(x_i, v_i, t_i)}.

Why this shape (and not toppra): the path is 20 or so waypoints and the constraints are a
speed limit and a total-acceleration limit, which the classic phase-plane forward/backward pass
solves exactly on a grid in well under a millisecond with numpy; toppra's LP machinery costs
more than the 5 ms budget to import and set up for each plan and gives the same profile here.
The geometric path is a chord-length cubic spline through the waypoints (C2, so the curvature and
the centripetal acceleration are defined everywhere): scipy's ``CubicSpline``, computed by
``flightstack.planning.cubic_spline`` to the same bits without importing scipy.

Steps:

1. Validate: finite, at least two distinct points, the sampled spline inside the flight volume.
2. Time-optimal speed profile under ``|v| <= v_max`` and ``|a_t|^2 + (kappa v^2)^2 <= a_max^2``,
   at rest at both ends (the approach starts from the start-point hold and ends in the
   wrapping-phase hold).
3. The perching requirement (the paper's kinetic-energy one: too slow and the weight does not
   swing over the bar; too fast and it flies past it): a mean-speed window, ``[approach]
   mean_speed_*``, measured in this world for this vehicle (``python
   experiments/speed_window.py``: the six demonstrations' approaches timed under these limits
   and flown; at 1.15 to 1.25 m/s at least four of the six perch at every speed, and each of
   them can be timed that fast; the paper's lab quad's window, 1.90 to 2.07 m/s at about 40 m/s^2,
   is out of this vehicle's reach for four of them). The time-optimal profile is slowed by
   one uniform time scaling (v -> k v, so every acceleration scales by k^2 and stays feasible) to
   the target mean speed, clipped into the window. The speed where the path passes over the
   branch (where it crosses the vertical plane through the branch axis: where the tether meets
   the branch) must be at least ``crossing_speed_min_mps`` for the weight to wrap. A path whose
   wrap needs another speed carries its own window (``Limits.for_policy``: the scripted
   stand-in's swoop perches at 1.75 to 2.0 m/s, not in the demonstrations' window).
4. Any requirement that cannot be met raises ``OptimiserError`` naming it and the best value
   achievable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
from flightstack.core.px4_params import vehicle_params
from flightstack.core.waypoint_step import path_feedforward
from flightstack.planning.cubic_spline import CubicSpline


class OptimiserError(ValueError):
    """An infeasible or invalid timing request; the message names the violated requirement."""


#: the PX4 parameters ``Limits.from_config`` tightens the path's limits with, where PX4 has them
LIMIT_PARAMS: tuple[str, ...] = ("MPC_XY_VEL_MAX", "MPC_TILTMAX_AIR")


@dataclass(frozen=True)
class Limits:
    max_speed: float
    max_accel: float
    mean_speed_min: float
    mean_speed_max: float
    mean_speed_target: float
    crossing_speed_min: float = 0.0
    samples: int = 160

    @staticmethod
    def from_config(cfg, px4_params: dict[str, float] | None = None) -> "Limits":
        """Config limits, tightened by the vehicle's PX4 limits.

        Speed: ``MPC_XY_VEL_MAX``. Acceleration: PX4's position controller cannot tilt past
        ``MPC_TILTMAX_AIR``, so it can produce at most ``g tan(tilt)`` horizontally; the path uses
        ``approach.tilt_accel_margin`` of that and leaves the rest to correct tracking errors
        (measured in the PX4-like controller: a path at the full 20 m/s^2 of the config lagged
        0.6 m within 0.4 s). Parameters read from the vehicle win over the config's PX4 table.
        """
        params = vehicle_params(cfg, px4_params)
        a = cfg.approach
        vmax = min(a.max_speed_mps, float(params.get("MPC_XY_VEL_MAX", math.inf)))
        amax = a.max_accel_mps2
        if "MPC_TILTMAX_AIR" in params:
            tilt = math.radians(float(params["MPC_TILTMAX_AIR"]))
            amax = min(amax, a.tilt_accel_margin * cfg.sim.gravity_mps2 * math.tan(tilt))
        return Limits(vmax, amax, a.mean_speed_min_mps, a.mean_speed_max_mps,
                      a.mean_speed_target_mps, a.crossing_speed_min_mps, a.path_samples)

    def for_policy(self, policy: object) -> "Limits":
        """These limits with the window a policy's path carries (``speed_window_mps``: min, max,
        target), where it carries one: the speed a wrap needs is the path's, not only the world's."""
        own = getattr(policy, "speed_window_mps", None)
        if own is None:
            return self
        lo, hi, target = (float(x) for x in own)
        return replace(self, mean_speed_min=lo, mean_speed_max=hi, mean_speed_target=target)


@dataclass(frozen=True)
class Trajectory:
    """tau at the waypoints (``waypoints``, ``velocities``, ``times``) and on the dense grid."""

    waypoints: np.ndarray  # (N, 3)
    velocities: np.ndarray  # (N, 3)
    times: np.ndarray  # (N,)
    grid_pos: np.ndarray  # (M, 3)
    grid_vel: np.ndarray  # (M, 3)
    grid_acc: np.ndarray  # (M, 3)
    grid_t: np.ndarray  # (M,)
    length: float
    crossing_point: tuple[float, float, float] | None
    crossing_speed: float | None
    crossing_time: float | None
    #: a path that came timed (``timed_path``): its interval, and ``setpoint`` commands it as the
    #: env does, each waypoint through the interval before it; None: an optimised spline
    held_interval_s: float | None = None

    @property
    def duration(self) -> float:
        return float(self.grid_t[-1])

    @property
    def mean_speed(self) -> float:
        return self.length / self.duration

    @property
    def peak_speed(self) -> float:
        return float(np.max(np.linalg.norm(self.grid_vel, axis=1)))

    @property
    def peak_accel(self) -> float:
        return float(np.max(np.linalg.norm(self.grid_acc, axis=1)))

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity at time ``t`` (clamped to the ends), linear in time on the grid."""
        g = self.grid_t
        if t <= 0.0:
            return self.grid_pos[0].copy(), self.grid_vel[0].copy()
        if t >= g[-1]:
            return self.grid_pos[-1].copy(), np.zeros(3)
        i = int(np.searchsorted(g, t)) - 1
        w = (t - g[i]) / (g[i + 1] - g[i])
        p = self.grid_pos[i] * (1 - w) + self.grid_pos[i + 1] * w
        v = self.grid_vel[i] * (1 - w) + self.grid_vel[i + 1] * w
        return p, v

    def positions(self, ts: np.ndarray) -> np.ndarray:
        """Positions at the times ``ts`` (clamped to the ends), one row each: ``sample``'s
        interpolation for many times in one call (the health check's path window, every step)."""
        g = self.grid_t
        # np.minimum/np.maximum for np.clip: the same values, without np.clip's per-call overhead
        t = np.minimum(np.maximum(np.asarray(ts, float), 0.0), g[-1])
        i = np.minimum(np.maximum(np.searchsorted(g, t) - 1, 0), len(g) - 2)
        w = ((t - g[i]) / (g[i + 1] - g[i]))[:, None]
        return self.grid_pos[i] * (1 - w) + self.grid_pos[i + 1] * w

    def acceleration(self, t: float) -> np.ndarray:
        """Acceleration at time ``t`` (PX4's feed-forward), zero outside the path."""
        g = self.grid_t
        if t <= 0.0 or t >= g[-1]:
            return np.zeros(3)
        i = int(np.searchsorted(g, t)) - 1
        w = (t - g[i]) / (g[i + 1] - g[i])
        return self.grid_acc[i] * (1 - w) + self.grid_acc[i + 1] * w

    def setpoint(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position, velocity, acceleration) to command at time ``t``: what PX4 is sent.

        An optimised spline: the path's own point at ``t`` (``sample``, ``acceleration``). A timed
        path (``held_interval_s``): through interval k, ``[k dt, (k+1) dt)``, waypoint k+1 with
        the velocity and acceleration of the step to it (``waypoint_step.path_feedforward``),
        exactly what ``PerchingEnv`` and the closed loop command. Why not the interpolated path:
        the policy learnt its path for a vehicle chasing each next waypoint; sampled at ``t``
        instead, the setpoint is up to one interval behind and smoothed, and PX4 flies another
        vehicle than the one the policy's wraps were learnt on (docs/missions.md, "How the open
        loop flies the path"). After the path: its end, at rest."""
        if self.held_interval_s is None:
            p, v = self.sample(t)
            return p, v, self.acceleration(t)
        k = self._held_index(t)
        if k >= len(self.waypoints):  # past the end: hold it (row 0, the start, is at rest already)
            return self.grid_pos[-1].copy(), np.zeros(3), np.zeros(3)
        return self.grid_pos[k].copy(), self.grid_vel[k].copy(), self.grid_acc[k].copy()

    def _held_index(self, t: float) -> int:
        """The waypoint a timed path commands at ``t``: k + 1 through ``[k dt, (k+1) dt)``, 0
        before the start. A time within a microsecond of a boundary counts as past it, so a
        control step that falls on one (50 Hz steps meet 20 Hz waypoints every 0.1 s) commands
        the next waypoint, as the env does at that instant, whatever the float rounding of ``t``."""
        if t < 0.0:
            return 0
        return int(math.floor(t / self.held_interval_s + 1e-6)) + 1

    def commanded_time(self, t: float) -> float:
        """The path time of what ``setpoint`` commands at ``t``: ``t`` on a spline; on a timed
        path the time of the waypoint commanded (one interval ahead at most), at most the end.
        The tracking check measures the vehicle against the path up to there, as the env's and
        the closed loop's check measure it against the commanded path up to the waypoint flown to."""
        if self.held_interval_s is None:
            return t
        return min(self._held_index(t) * self.held_interval_s, self.duration)

    def summary(self) -> dict:
        return {
            "waypoints": [[round(float(c), 4) for c in p] for p in self.waypoints],
            "velocities": [[round(float(c), 4) for c in v] for v in self.velocities],
            "times": [round(float(t), 4) for t in self.times],
            "duration_s": round(self.duration, 4),
            "length_m": round(self.length, 4),
            "mean_speed": round(self.mean_speed, 4),
            "peak_speed": round(self.peak_speed, 4),
            "peak_accel": round(self.peak_accel, 4),
            "crossing_point": None if self.crossing_point is None else [round(c, 4) for c in self.crossing_point],
            "crossing_speed": None if self.crossing_speed is None else round(self.crossing_speed, 4),
            "crossing_time_s": None if self.crossing_time is None else round(self.crossing_time, 4),
        }


def _forward_backward(ds: np.ndarray, vlim: np.ndarray, kappa: np.ndarray, amax: float) -> np.ndarray:
    """Max speed profile on the grid (rest at both ends) under the speed cap and friction circle."""
    m = len(vlim)
    v = vlim.tolist()  # plain floats: element access in the loops is ~10x faster than numpy's
    kappa = kappa.tolist()
    ds = ds.tolist()
    v[0] = 0.0
    v[-1] = 0.0
    a2 = amax * amax
    sqrt = math.sqrt
    # forward: v_{k+1}^2 <= v_k^2 + 2 a_t ds, with a_t from what the curvature leaves of a_max
    for k in range(m - 1):
        vk2 = v[k] * v[k]
        an = kappa[k] * vk2
        d = a2 - an * an
        reach = sqrt(vk2 + 2.0 * sqrt(d if d > 0.0 else 0.0) * ds[k])
        if reach < v[k + 1]:
            v[k + 1] = reach
    for k in range(m - 1, 0, -1):
        vk2 = v[k] * v[k]
        an = kappa[k] * vk2
        d = a2 - an * an
        reach = sqrt(vk2 + 2.0 * sqrt(d if d > 0.0 else 0.0) * ds[k - 1])
        if reach < v[k - 1]:
            v[k - 1] = reach
    return np.array(v)


def _check_volume(pos: np.ndarray, flight_volume: tuple[Sequence[float], Sequence[float]] | None) -> None:
    """``OptimiserError`` at the first point of ``pos`` outside the flight volume (None: no check)."""
    if flight_volume is None:
        return
    lo, hi = np.asarray(flight_volume[0], float), np.asarray(flight_volume[1], float)
    out = np.where(np.any((pos < lo) | (pos > hi), axis=1))[0]
    if len(out):
        raise OptimiserError(f"the path leaves the flight volume at {np.round(pos[out[0]], 3).tolist()} "
                             f"(volume {lo.tolist()} .. {hi.tolist()})")


def _crossing(pos: np.ndarray, v: np.ndarray, t: np.ndarray, branch_point: Sequence[float] | None,
              branch_axis: Sequence[float] | None) -> tuple[tuple[float, float, float] | None, float | None, float | None]:
    """Where, how fast and when the path first crosses the branch's vertical plane (or Nones)."""
    if branch_point is None or branch_axis is None:
        return None, None, None
    n = np.cross(np.asarray(branch_axis, float), [0.0, 0.0, 1.0])
    if np.linalg.norm(n) <= 1e-9:
        return None, None, None
    n = n / np.linalg.norm(n)
    side = (pos - np.asarray(branch_point, float)) @ n
    idx = np.where(np.sign(side[:-1]) * np.sign(side[1:]) < 0)[0]
    if not len(idx):
        return None, None, None
    i = int(idx[0])
    w = side[i] / (side[i] - side[i + 1])
    return (tuple(float(c) for c in pos[i] * (1 - w) + pos[i + 1] * w), float(v[i] * (1 - w) + v[i + 1] * w),
            float(t[i] * (1 - w) + t[i + 1] * w))


def timed_path(waypoints: Sequence[Sequence[float]], interval_s: float,
               flight_volume: tuple[Sequence[float], Sequence[float]] | None = None,
               branch_point: Sequence[float] | None = None, branch_axis: Sequence[float] | None = None,
               accel_feedforward: bool = True) -> Trajectory:
    """A path that comes with its timing, one waypoint per ``interval_s`` (an ``"offset"`` policy's:
    its steps are bounded in length and change, ``flightstack.core.waypoint_step``), as a
    ``Trajectory``: the waypoints are the grid, and each waypoint's velocity and acceleration are
    the feed-forward the env sends with it (``waypoint_step.path_feedforward``: the step to it over
    the interval, the step's change over the interval squared or zero, as the policy's
    ``StepLimits.accel_feedforward``; the start at rest), which
    ``Trajectory.setpoint`` commands through the interval before it. Nothing is re-timed; the
    flight volume is checked."""
    P = np.asarray(waypoints, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2 or not np.all(np.isfinite(P)):
        raise OptimiserError(f"a timed path needs two or more finite (x, y, z) waypoints, got shape {P.shape}")
    _check_volume(P, flight_volume)
    dt = float(interval_s)
    t = dt * np.arange(len(P))
    steps = np.diff(P, axis=0)
    # row k: the feed-forward commanded with waypoint k, the step to it and its change (the start at rest)
    vel, acc = np.zeros_like(P), np.zeros_like(P)
    prev = np.zeros(3)
    for k, step in enumerate(steps, start=1):
        v, a = path_feedforward(step, prev, dt, accel_feedforward)
        vel[k], acc[k] = v, a
        prev = step
    length = float(np.sum(np.linalg.norm(steps, axis=1)))
    cross_pt, cross_v, cross_t = _crossing(P, np.linalg.norm(vel, axis=1), t, branch_point, branch_axis)
    return Trajectory(P, vel, t, P, vel, acc, t, length, cross_pt, cross_v, cross_t, held_interval_s=dt)


def optimise(waypoints: Sequence[Sequence[float]], limits: Limits, flight_volume: tuple[Sequence[float], Sequence[float]] | None = None,
             branch_point: Sequence[float] | None = None, branch_axis: Sequence[float] | None = None) -> Trajectory:
    """Time the path through ``waypoints`` (world ENU) under ``limits``; see the module docstring."""
    P = np.asarray(waypoints, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise OptimiserError(f"waypoints must be an (N, 3) array, got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        bad = int(np.argwhere(~np.isfinite(P))[0][0])
        raise OptimiserError(f"waypoint {bad} is not finite: {P[bad].tolist()}")
    keep = np.concatenate([[True], np.linalg.norm(np.diff(P, axis=0), axis=1) > 1e-6])
    P = P[keep]
    if len(P) < 2:
        raise OptimiserError("the path has fewer than two distinct waypoints")
    if limits.mean_speed_min > limits.mean_speed_max:
        raise OptimiserError(f"mean speed window [{limits.mean_speed_min}, {limits.mean_speed_max}] m/s is empty")
    if limits.max_speed <= 0 or limits.max_accel <= 0:
        raise OptimiserError("max speed and max acceleration must be positive")

    chord = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    if len(P) == 2:
        spline = CubicSpline(chord, P, bc_type="natural")
    else:
        spline = CubicSpline(chord, P, bc_type="not-a-knot" if len(P) > 3 else "natural")
    m = max(int(limits.samples), 4 * len(P))
    u = np.linspace(0.0, chord[-1], m)
    # make the waypoints grid points, so tau at them is exact
    u = np.unique(np.concatenate([u, chord]))
    pos = spline(u)
    d1 = spline(u, 1)
    d2 = spline(u, 2)
    speed_u = np.linalg.norm(d1, axis=1)
    speed_u = np.maximum(speed_u, 1e-9)
    cx = d1[:, 1] * d2[:, 2] - d1[:, 2] * d2[:, 1]  # |d1 x d2| without np.cross's overhead
    cy = d1[:, 2] * d2[:, 0] - d1[:, 0] * d2[:, 2]
    cz = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    kappa = np.sqrt(cx * cx + cy * cy + cz * cz) / speed_u ** 3
    seg = np.linalg.norm(np.diff(pos, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(s[-1])
    tangent = d1 / speed_u[:, None]

    _check_volume(pos, flight_volume)

    a = limits.max_accel
    vlim = np.minimum(limits.max_speed, np.sqrt(a / np.maximum(kappa, 1e-12)))
    v_opt = _forward_backward(seg, vlim, kappa, a)
    avg = 0.5 * (v_opt[1:] + v_opt[:-1])
    if np.any(avg <= 0):
        raise OptimiserError("the path cannot be timed (a zero-speed interval inside it)")
    t_opt = float(np.sum(seg / avg))
    mean_opt = length / t_opt
    target = min(max(limits.mean_speed_target, limits.mean_speed_min), limits.mean_speed_max)
    if mean_opt < limits.mean_speed_min:
        raise OptimiserError(
            f"mean speed window [{limits.mean_speed_min}, {limits.mean_speed_max}] m/s not reachable: the fastest "
            f"timing of this {length:.2f} m path under v_max {limits.max_speed} m/s and a_max {a} m/s^2 "
            f"has a mean speed of {mean_opt:.3f} m/s")
    k = min(1.0, target / mean_opt)
    v = v_opt * k
    avg = 0.5 * (v[1:] + v[:-1])
    t = np.concatenate([[0.0], np.cumsum(seg / avg)])

    vel = tangent * v[:, None]
    acc = np.zeros_like(vel)
    dt = np.diff(t)
    acc[1:-1] = (vel[2:] - vel[:-2]) / (dt[1:] + dt[:-1])[:, None]
    acc[0] = (vel[1] - vel[0]) / dt[0]
    acc[-1] = (vel[-1] - vel[-2]) / dt[-1]

    cross_pt, cross_v, cross_t = _crossing(pos, v, t, branch_point, branch_axis)
    if limits.crossing_speed_min > 0:
        if cross_v is None:
            raise OptimiserError("the path never passes over the branch (no crossing of its vertical plane)")
        if cross_v < limits.crossing_speed_min:
            raise OptimiserError(
                f"speed over the branch {cross_v:.3f} m/s below the required {limits.crossing_speed_min} m/s "
                f"at mean speed {target:.3f} m/s (the time-optimal timing reaches {cross_v / k:.3f} m/s there)")

    wp_idx = np.searchsorted(u, chord)
    return Trajectory(P, vel[wp_idx], t[wp_idx], pos, vel, acc, t, length, cross_pt, cross_v, cross_t)
