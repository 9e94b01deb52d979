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
* Tension estimate: ``F = m g - T cos(phi)``, with ``phi`` the measured tilt when available.
* End: the **branch clearance** drops below ``clearance_min_m``, or the commanded thrust stays
  below ``low_thrust_fraction * T_hover`` for ``low_thrust_s``.

**Clearance** (the paper does not define it) is the **height of the hull's bottom above the
branch top**: ``z(drone) - z(branch axis point nearest the drone) - branch radius -
hull_half_height_m``. Why this one: the paper's descent lowers the vehicle with the tether taut
until it is close to the branch, then disarms so that it drops onto the tether and hangs; what
"close" must bound is how far it falls before the tether catches it, which is its height above
the bar. After the pass the vehicle holds 0.3 to 0.6 m past and above the bar, and the height
shrinks as it descends, so the criterion ends a real descent. The earlier definition (distance
to the branch axis less branch radius and hull radius) was already under 0.3 m when the
approach ended (measured in the lockstep mission: 0.288 m, the tether pulling the vehicle back
towards the bar as the weight wraps), so the descent ended on its first step. A vehicle
level with or below the bar has a clearance <= 0 and ends the descent at once (it has nothing
left to descend to); the disarm then still needs ``tether_holds``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from flightstack.config import MissionConfig
from flightstack.frames import Quat, quat_mul
from flightstack.wraps import BranchAxis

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


def tension_estimate(mass_kg: float, g: float, thrust_n: float, tilt: float) -> float:
    """F = m g - T cos(phi): what the tether carries if the vehicle is not accelerating."""
    return mass_kg * g - thrust_n * math.cos(tilt)


def branch_clearance(branch: BranchAxis, drone_pos: Vec, branch_radius: float, hull_half_height: float) -> float:
    """Height of the hull's bottom above the branch top (see the module docstring); negative below it."""
    r = [drone_pos[i] - branch.point[i] for i in range(3)]
    along = sum(r[i] * branch.axis[i] for i in range(3))
    z_axis = branch.point[2] + along * branch.axis[2]
    return drone_pos[2] - z_axis - branch_radius - hull_half_height


def pull_direction(branch: BranchAxis, drone_pos: Vec, fallback: Vec) -> tuple[float, float, float]:
    """Unit horizontal direction from the branch axis to the drone (away from the branch)."""
    r = [drone_pos[i] - branch.point[i] for i in range(3)]
    along = sum(r[i] * branch.axis[i] for i in range(3))
    r = [r[i] - along * branch.axis[i] for i in range(3)]
    r[2] = 0.0
    n = math.hypot(r[0], r[1])
    if n < 1e-3:
        r = [fallback[0], fallback[1], 0.0]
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

    def start(self, t: float) -> None:
        self.t0 = t
        self._low_since = None

    def update(self, t: float, drone_pos: Vec, measured_tilt: float | None = None) -> DescentOutput:
        if self.t0 is None:
            self.start(t)
        d = self.cfg.descent
        ts = t - self.t0
        frac = thrust_fraction_at(ts, d.thrust_hold_fraction, d.thrust_end_fraction, d.hold_s, d.ramp_s, d.extend_ramp)
        thrust_n = frac * self.hover_n
        tilt = tilt_for_tension(self.mass_hung, self.g, d.tension_ref_n, thrust_n, self.tilt_max)
        direction = pull_direction(self.branch, drone_pos, self.approach_dir)
        att = attitude_for(direction, tilt, self.yaw)
        tension = tension_estimate(self.mass_hung, self.g, thrust_n, tilt if measured_tilt is None else measured_tilt)
        clearance = branch_clearance(self.branch, drone_pos, self.cfg.branch.radius_m, d.hull_half_height_m)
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
        timed_out = reason is None and ts >= d.timeout_s
        thrust = min(1.0, max(0.0, frac * self.hover_thrust))
        return DescentOutput(ts, frac, thrust, thrust_n, tilt, direction, att, tension, clearance,
                             reason is not None, reason, timed_out)


def tether_holds(wraps: float, target_wraps: float, vz: float, sink_rate_max: float) -> bool:
    """The vehicle may be disarmed in the air only when this is true: wrapped and not falling."""
    return wraps >= target_wraps and vz > -sink_rate_max
