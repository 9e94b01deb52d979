"""Phase III, the attitude-tension descent of the paper, as pure functions and a small controller.

The law (every number from ``[descent]`` in the mission config):

* Thrust: ``T = thrust_hold_fraction * T_hover`` for ``hold_s`` (taut), then ramped linearly to
  ``thrust_end_fraction * T_hover`` over ``ramp_s``. **Durations taken: 3 s hold + 4 s ramp =
  7 s**, the profile the paper states number by number; its "5 s" total contradicts that sum and
  is not used. With ``extend_ramp`` (default) the thrust keeps falling at the ramp's slope after
  ``ramp_s``: with the paper's numbers the ramp ends at 0.30 T_hover, so its own low-thrust end
  criterion (0.18 T_hover for 0.5 s) could otherwise never fire; extended, it fires at
  3 + 4 + 1.2 + 0.5 = 8.7 s unless the clearance criterion comes first.
* Newtons: ``T_hover`` is the thrust that holds the whole system (PX4's ``MPC_THR_HOVER`` is
  measured with the tether and weight attached), so ``T_N = fraction * m_total g`` and the
  normalised PX4 thrust is ``fraction * MPC_THR_HOVER``.
* Tilt: ``phi_d = arccos((m g - F_ref) / T)``, limited to ``tilt_max_deg``. ``m`` is the mass the
  tether must carry once the weight sits on the branch: vehicle plus tether. When
  ``(m g - F_ref) / T > 1`` the vertical deficit ``m g - T`` already exceeds ``F_ref`` at zero tilt
  (the tether is taut with more than the reference tension), so ``phi_d = 0``; an argument below
  -1 cannot occur for positive ``m g - F_ref``.
* Direction: the thrust is tilted away from the branch, in the plane normal to the branch axis,
  along the horizontal from the branch axis to the drone, so its horizontal part pulls the tether
  taut away from the branch. Directly above or below the axis (no horizontal offset) it uses the
  approach direction (the way the drone was flying, which is where it swung to).
* Swing damping: the vehicle enters the descent level with the branch and swings down on its
  tether like a pendulum; nothing in the law above takes that energy out (measured: every
  nominal mission reached the kill still swinging +-0.4 m at up to 1.4 m/s, and the vehicle,
  once the motors stop, turns over on a swinging cord: at 25 ms of mocap latency one such cord
  came off the bar). So the thrust also leans against the swing: the desired thrust vector is
  the tension lean above plus ``-m k v_swing`` horizontally (``swing_damping_per_s`` = k;
  ``v_swing`` the velocity about the bar: less its radial and along-axis parts), its
  magnitude kept at ``T`` and its tilt within ``tilt_max_deg`` (``swing_damped_thrust``).
* Tension estimate: ``F = m g - T cos(phi)``, with ``phi`` the measured tilt when available.
* End: the **branch clearance** drops below ``clearance_min_m``, or the commanded thrust stays
  below ``low_thrust_fraction * T_hover`` for ``low_thrust_s``, or the vehicle **hangs still**:
  thrust at or below ``still_thrust_fraction`` and its speed under PX4's land-detector limits
  for ``still_s``. Why the third: a vehicle hanging still on the tether at low thrust is, to
  PX4's land detector, a landed one (thrust under MPC_THR_MIN + 10 % of the hover margin,
  0.51 T_hover here, slow, for 1 s), and PX4 then disarms it COM_DISARM_LAND = 2 s later by
  itself, before the paper's low-thrust end at 8.7 s (measured: the bundled policy's hang was
  disarmed by PX4 in 5/5 seeds). The stack decides from its own mocap estimate, not from PX4's
  landed telemetry, whose arrival on the lockstep clock depends on wall time.

**Where the descent starts** (the paper does not say; ``[wrapping]`` sets it): once the wraps
reach the target the vehicle keeps its position hold for ``settle_s`` while the weight winds on,
and moves the hold, at ``entry_speed_mps``, to the **descent entry**: level with the branch axis,
on the vehicle's side of it, ``entry_distance_fraction`` of the tether length from the axis (but
never inside the clearance end below: ``phases.wrapping.entry_distance_m``), and across the bar
from the wrap (at the weight's place along the axis, where the cord is wound).
Measured in the simulated world (docs/missions.md): a wrap of one turn does not hold the vehicle
(the capstan law gives e^(0.3 * 2 pi) = 6.6 times the 10 g weight's pull; the 230 g vehicle needs
23), while 1 s after the first turn the weight has wound on to 2.6 to 5.8 turns (the nominal
missions' wraps at the end of wrapping). The entry keeps the vehicle off the top of the bar and the
tether taut when the attitude law takes over; ``python experiments/descent_start.py`` flies this
descent from the hold above the bar and from the entry over 12 scripted passes: both hang 12 of
12 (peak tensions 9 to 40 N and 10 to 35 N), so with this law it is the settle, the gap
clearance and the hang-still end that make the hang, not the entry. (With the clearance taken
as the hull's height above the bar top, which kills the vehicle 0.3 m above it, 1 of 12 such
passes fell.)

**Clearance** (the paper does not define it) is the **gap between the hull and the branch**:
the distance from the branch axis less the branch radius and ``hull_radius_m``. What it bounds is
the vehicle being pulled into the branch by the tether (a wrap winding on from the vehicle's
side); a vehicle swinging on a taut tether below the branch keeps about the tether's free length
from it, so the descent runs until the vehicle hangs still (or the low-thrust end) and the disarm
drops it by centimetres. (The hull's height above the branch top would not do: it lets a
descent begun above the bar run, but started at the entry point that height is <= 0.)

**Is the tether holding?** ``tether_holds``: the wraps are at least the target (less the slip
margin in the descent) and the vehicle does not move away from the branch axis faster than
``sink_rate_max_mps``: a vehicle on a holding tether swings on a circle about the branch (its
speed away from the axis ~0), one on a slipping or unwrapped tether falls away from it. (The
vertical speed, used before, reads -0.9 m/s in the first quarter-swing of a holding tether.) The
speed away counts only where the cord can be taut (``cord_reach``: the tether less its turns and
the weight's tail, within ``slack_tolerance_m``): nearer the axis the vehicle falls on slack,
which the descent entry leaves on a long tether, until the cord takes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from flightstack.core.config import MissionConfig
from flightstack.core.frames import Quat, quat_mul
from flightstack.core.wraps import BranchAxis

Vec = Sequence[float]


def thrust_fraction_at(t: float, hold_fraction: float, end_fraction: float, hold_s: float, ramp_s: float,
                       extend: bool = True) -> float:
    """Thrust as a fraction of T_hover, ``t`` seconds into the descent (never below zero)."""
    if t <= hold_s:
        return hold_fraction
    if ramp_s <= 0.0:
        return end_fraction
    slope = (end_fraction - hold_fraction) / ramp_s
    s = t - hold_s
    if s >= ramp_s and not extend:
        return end_fraction
    return max(0.0, hold_fraction + slope * s)


def tilt_for_tension(mass_kg: float, g: float, tension_ref_n: float, thrust_n: float, tilt_max: float) -> float:
    """phi_d = arccos((m g - F_ref) / T), limited to [0, tilt_max] (rad)."""
    if thrust_n <= 0.0:
        return 0.0
    arg = (mass_kg * g - tension_ref_n) / thrust_n
    if arg >= 1.0:
        return 0.0
    return min(tilt_max, math.acos(max(-1.0, arg)))


def swing_velocity(branch: BranchAxis, drone_pos: Vec, drone_vel: Vec) -> tuple[float, float, float]:
    """The vehicle's velocity about the bar: less its part away from the axis and along it (what a
    pendulum hung from the bar moves with)."""
    r = branch.radial(drone_pos)
    n = math.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)
    along = sum(drone_vel[i] * branch.axis[i] for i in range(3))
    v = [drone_vel[i] - along * branch.axis[i] for i in range(3)]
    if n > 1e-9:
        out = sum(v[i] * r[i] for i in range(3)) / n
        v = [v[i] - out * r[i] / n for i in range(3)]
    return (v[0], v[1], v[2])


def swing_damped_thrust(direction: Vec, tilt: float, thrust_n: float, damping_n: Vec,
                        tilt_max: float) -> tuple[tuple[float, float, float], float]:
    """The thrust's horizontal direction and tilt once ``damping_n`` (a horizontal force, N) is
    added to the lean ``tilt`` along ``direction``, the magnitude kept at ``thrust_n`` and the tilt
    at most ``tilt_max``. Unchanged without thrust or damping."""
    if thrust_n <= 0.0 or (damping_n[0] == 0.0 and damping_n[1] == 0.0):
        return tuple(direction), tilt
    h = (thrust_n * math.sin(tilt) * direction[0] + damping_n[0],
         thrust_n * math.sin(tilt) * direction[1] + damping_n[1])
    n = math.hypot(*h)
    if n < 1e-9:
        return tuple(direction), 0.0
    new_tilt = min(tilt_max, math.asin(min(1.0, n / thrust_n)))
    return (h[0] / n, h[1] / n, 0.0), new_tilt


def swing_damped_lean(branch: BranchAxis, drone_pos: Vec, drone_vel: Vec, direction: Vec, tilt: float,
                      thrust_n: float, mass_kg: float, damping_per_s: float,
                      tilt_max: float) -> tuple[tuple[float, float, float], float]:
    """The lean (``direction``, ``tilt``) with the swing damping added: a horizontal force of
    ``-mass_kg * damping_per_s`` times the velocity about the bar (``swing_velocity``,
    ``swing_damped_thrust``). The one rule for the descent law and the letdown's load test."""
    vs = swing_velocity(branch, drone_pos, drone_vel)
    k = -mass_kg * damping_per_s
    return swing_damped_thrust(direction, tilt, thrust_n, (k * vs[0], k * vs[1]), tilt_max)


def swing_damped_attitude(branch: BranchAxis, drone_pos: Vec, drone_vel: Vec, thrust_n: float, mass_kg: float,
                          damping_per_s: float, tilt_max: float, yaw: float) -> Quat:
    """A level attitude leaning against the swing about the bar (``swing_damped_lean`` with no
    lean of its own): the tethered letdown's load test, which takes the thrust away from a vehicle
    held off straight below the bar and so starts it swinging."""
    direction, tilt = swing_damped_lean(branch, drone_pos, drone_vel, (1.0, 0.0, 0.0), 0.0, thrust_n, mass_kg,
                                        damping_per_s, tilt_max)
    return attitude_for(direction, tilt, yaw)


def tension_estimate(mass_kg: float, g: float, thrust_n: float, tilt: float) -> float:
    """F = m g - T cos(phi): what the tether carries if the vehicle is not accelerating."""
    return mass_kg * g - thrust_n * math.cos(tilt)


def branch_clearance(branch: BranchAxis, drone_pos: Vec, branch_radius: float, hull_radius: float) -> float:
    """Gap between the hull and the branch surface (see the module docstring); negative if they overlap."""
    return branch.distance_to(drone_pos) - branch_radius - hull_radius


def cord_reach(branch: BranchAxis, tether_length_m: float, attach_offset_m: float, wraps: float,
               branch_radius_m: float, cord_radius_m: float, weight_pos: Vec | None = None,
               weight_radius_m: float = 0.0) -> float:
    """The least distance from the branch axis at which the vehicle's centre can hang on a taut
    cord: the cord's free length (its length less the turns on the bar, each ``2 pi (r_bar +
    r_cord)``, and the weight's tail, the weight's distance from the bar's surface where the weight
    is seen) less the attach point's offset from the centre (the centre of an upright vehicle
    hangs that much above its attach point, nearer the bar).

    Why: a vehicle nearer the axis than this hangs on a slack cord and falls until the cord is
    taut, which is the tether taking up its slack, not one letting go; the descent entry leaves
    the cord slack by about its free length less the entry's distance (0.55 m on a 1.4 m tether
    with three turns on the bar), and a fall through that much slack moves away from the axis at
    1.6 m/s. The least distance, so that a taut cord is not read as slack; the wrap count's error
    (0.1 turn is 9 mm of cord on the nominal bar) is within ``[descent] slack_tolerance_m``.
    Without a weight estimate no tail is taken off (the whole cord's reach): a taut cord with a
    long tail then reads as slack, and only the wrap need watches it."""
    wound = abs(float(wraps)) * 2.0 * math.pi * (branch_radius_m + cord_radius_m)
    tail = 0.0 if weight_pos is None else max(0.0, branch.distance_to(weight_pos) - branch_radius_m - weight_radius_m)
    return float(tether_length_m) - wound - tail - abs(float(attach_offset_m))


def speed_from_branch(branch: BranchAxis, drone_pos: Vec, drone_vel: Vec) -> float:
    """The vehicle's speed away from the branch axis (m/s; negative: towards it)."""
    r = branch.radial(drone_pos)
    n = math.sqrt(r[0] ** 2 + r[1] ** 2 + r[2] ** 2)
    if n < 1e-9:
        return 0.0
    return sum(r[i] * drone_vel[i] for i in range(3)) / n


def descent_entry_point(branch: BranchAxis, drone_pos: Vec, distance_m: float,
                        fallback: Vec, wrap_pos: Vec | None = None) -> tuple[float, float, float]:
    """Level with the branch axis, on the vehicle's side of it, ``distance_m`` from it horizontally,
    and across the bar from the wrap: at ``wrap_pos``'s place along the axis where it is given.

    Why the wrap's place: the cord leaves the bar where it is wound, so a vehicle that holds at
    its own place along the axis, off the wrap's, hangs on a cord slanted along the bar and
    swings along it, undamped by the descent law, which leans only across the bar (the
    closed-loop approach ends 0.15 to 0.2 m along the bar from its wrap; with the entry at the
    vehicle's own place, 3 of the 20 nominal closed-loop missions' wraps slid under that swing
    in the load test: docs/missions.md, "Nominal")."""
    at = drone_pos if wrap_pos is None else wrap_pos  # whose place along the axis
    r = branch.radial(at)
    foot = [at[i] - r[i] for i in range(3)]
    d = pull_direction(branch, drone_pos, fallback)
    return (foot[0] + distance_m * d[0], foot[1] + distance_m * d[1], foot[2])


def pull_direction(branch: BranchAxis, drone_pos: Vec, fallback: Vec) -> tuple[float, float, float]:
    """Unit horizontal direction from the branch axis to the drone (away from the branch)."""
    r = branch.radial(drone_pos)
    n = math.hypot(r[0], r[1])
    if n < 1e-3:
        r = (fallback[0], fallback[1], 0.0)
        n = math.hypot(r[0], r[1])
        if n < 1e-9:
            return (0.0, 0.0, 0.0)
    return (r[0] / n, r[1] / n, 0.0)


def attitude_for(direction: Vec, tilt: float, yaw: float) -> Quat:
    """(w, x, y, z) FLU-in-ENU attitude with heading ``yaw`` whose thrust axis leans ``tilt`` along ``direction``.

    The attitude is the heading rotation followed (in the world frame) by a rotation of ``tilt``
    about the horizontal axis ``z x direction``, which carries body z onto
    ``(sin(tilt) d, cos(tilt))``.
    """
    q_yaw: Quat = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    ax, ay = -direction[1], direction[0]  # z x d
    n = math.hypot(ax, ay)
    if n < 1e-9 or tilt == 0.0:
        return q_yaw
    s = math.sin(tilt / 2) / n
    q_tilt: Quat = (math.cos(tilt / 2), ax * s, ay * s, 0.0)
    return quat_mul(q_tilt, q_yaw)


@dataclass(frozen=True)
class DescentOutput:
    t: float  # s since the descent began
    thrust_fraction: float  # x T_hover
    thrust: float  # normalised 0..1, what PX4 gets
    thrust_n: float
    tilt: float  # commanded, rad
    direction: tuple[float, float, float]
    attitude: Quat  # FLU in ENU, w-x-y-z
    tension_n: float  # estimate
    clearance_m: float
    done: bool
    done_reason: str | None
    timed_out: bool


class DescentController:
    """Holds the descent's clock and low-thrust timer; ``update`` gives the next attitude setpoint."""

    def __init__(self, cfg: MissionConfig, hover_thrust: float, yaw: float, approach_dir: Vec = (-1.0, 0.0, 0.0)):
        d = cfg.descent
        self.cfg = cfg
        self.hover_thrust = float(hover_thrust)  # MPC_THR_HOVER, normalised
        self.yaw = float(yaw)
        self.approach_dir = tuple(approach_dir)
        self.g = cfg.sim.gravity_mps2
        self.hover_n = cfg.total_mass_kg * self.g
        self.mass_hung = cfg.vehicle.mass_kg + cfg.tether.mass_kg
        self.tilt_max = math.radians(d.tilt_max_deg)
        self.branch = BranchAxis.from_point_axis(cfg.branch.position_m, cfg.branch.axis)
        self.t0: float | None = None
        self._low_since: float | None = None
        self._still_since: float | None = None

    def start(self, t: float) -> None:
        self.t0 = t
        self._low_since = None
        self._still_since = None

    def update(self, t: float, drone_pos: Vec, measured_tilt: float | None = None,
               drone_vel: Vec | None = None) -> DescentOutput:
        if self.t0 is None:
            self.start(t)
        d = self.cfg.descent
        ts = t - self.t0
        frac = thrust_fraction_at(ts, d.thrust_hold_fraction, d.thrust_end_fraction, d.hold_s, d.ramp_s, d.extend_ramp)
        thrust_n = frac * self.hover_n
        tilt = tilt_for_tension(self.mass_hung, self.g, d.tension_ref_n, thrust_n, self.tilt_max)
        direction = pull_direction(self.branch, drone_pos, self.approach_dir)
        if drone_vel is not None and d.swing_damping_per_s > 0.0:
            direction, tilt = swing_damped_lean(self.branch, drone_pos, drone_vel, direction, tilt, thrust_n,
                                                self.mass_hung, d.swing_damping_per_s, self.tilt_max)
        att = attitude_for(direction, tilt, self.yaw)
        tension = tension_estimate(self.mass_hung, self.g, thrust_n, tilt if measured_tilt is None else measured_tilt)
        clearance = branch_clearance(self.branch, drone_pos, self.cfg.branch.radius_m, d.hull_radius_m)
        reason = None
        if clearance < d.clearance_min_m:
            reason = f"branch clearance {clearance:.3f} m < {d.clearance_min_m} m"
        if frac < d.low_thrust_fraction:
            if self._low_since is None:
                self._low_since = t
            if t - self._low_since >= d.low_thrust_s and reason is None:
                reason = f"thrust {frac:.3f} T_hover < {d.low_thrust_fraction} for {d.low_thrust_s} s"
        else:
            self._low_since = None
        still = (drone_vel is not None and frac <= d.still_thrust_fraction and abs(drone_vel[2]) < d.still_vz_mps
                 and math.hypot(drone_vel[0], drone_vel[1]) < d.still_vxy_mps)
        if still:
            if self._still_since is None:
                self._still_since = t
            if t - self._still_since >= d.still_s and reason is None:
                reason = (f"hanging still at {frac:.3f} T_hover for {d.still_s} s (PX4's land detector would "
                          f"take it for landed and disarm it itself)")
        else:
            self._still_since = None
        timed_out = reason is None and ts >= d.timeout_s
        thrust = min(1.0, max(0.0, frac * self.hover_thrust))
        return DescentOutput(ts, frac, thrust, thrust_n, tilt, direction, att, tension, clearance,
                             reason is not None, reason, timed_out)


def tether_holds(wraps: float, target_wraps: float, speed_from_branch_mps: float, sink_rate_max: float) -> bool:
    """The vehicle may be disarmed in the air only when this is true: wrapped, and not falling away
    from the branch (``speed_from_branch``)."""
    return wraps >= target_wraps and speed_from_branch_mps < sink_rate_max
