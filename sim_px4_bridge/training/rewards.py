"""The paper's perching reward, one pure function per term (no simulator, no IO).

Why pure functions: each term is tested against hand-computed values, drawn as a heatmap, and
reused by the demonstration converter, so none may depend on the env's internals. Every
constant comes from ``TrainingConfig`` (``[training]`` in a mission file).

Geometry: positions are *relative to the branch*, in the approach plane: ``x`` along the
approach (the drone starts at x > 0 and flies towards -x over the branch, as in the real
recordings), ``z`` up. The branch runs along y, so y is ignored by the zone and proximity terms.

Phases by the wrap count w (paper Sec. III, and its released code's structure):

* phase I, approach (w < ``wrap_phase_w``):
  ``R = approach_weight * R_approach + R_wrap``
* phase II, wrapping (``wrap_phase_w`` <= w < ``hang_phase_w``):
  ``R = wrap_phase_offset + wrap_weight * R_wrap``
* phase IV, hanging (w >= ``hang_phase_w``): phase II's reward ``+ R_hang``
* and ``P_collision`` on top whenever the drone's body touches the branch or the ground.

Phase III (the attitude-controlled descent) is flown by the flight stack, not learnt.

Constants the paper leaves open (chosen here, named in the config, documented in each term):
the shape of r_proximity inside/outside C_threshold, the bands and steps of r_endwaypoint,
r_tether's streak length and weights, the two zone radii, the hanging box and its fall-off, and
the phase weights (taken from the paper's released code: 2 R_approach + R_wrap, 2 + 2 R_wrap).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from flightstack.core.config import TrainingConfig

__all__ = [
    "RewardInputs",
    "r_proximity",
    "r_endwaypoint",
    "r_tether",
    "p_zone",
    "r_approach",
    "r_wrap",
    "r_hang",
    "p_collision",
    "phase_of",
    "total_reward",
]


@dataclass(frozen=True)
class RewardInputs:
    """What one step's reward depends on (relative to the branch, SI)."""

    rel_x: float  # drone x - branch x, along the approach (start side > 0)
    rel_y: float
    rel_z: float  # drone z - branch z
    wraps: float  # w(t)
    contact_streak: int  # consecutive waypoints with the tether touching the branch
    contact_fraction: float | None  # contact point along the tether, 0 drone .. 1 weight; None: no contact
    collision: bool  # the drone's own body touches the branch or the ground


def r_proximity(distance_m: float, c_threshold_m: float) -> float:
    """Proximity to the branch: ``(C - d) / C`` clipped to [-1, 1].

    Paper: a reward for the drone coming within C_threshold (1 m) of the branch. Chosen shape:
    linear, +1 at the branch, 0 at C, -1 at 2C and beyond, so it still points the way home from
    far starts while p_zone stops the drone from hugging the branch.
    """
    return max(-1.0, min(1.0, (c_threshold_m - distance_m) / c_threshold_m))


def r_endwaypoint(rel_x: float, rel_z: float, cfg: TrainingConfig) -> float:
    """Stepwise reward for where the drone is heading to end its approach.

    0 before crossing the branch (rel_x > 0); ``endwaypoint_steps[0]`` once past it;
    ``endwaypoint_steps[1]`` when also inside the stop band: ``endwaypoint_x_range_m`` past the
    branch and ``endwaypoint_z_range_m`` above it (chosen from the real flights, which stopped
    0.3 to 0.75 m past the bar, 0.35 to 0.7 m above it).
    """
    if rel_x > 0.0:
        return 0.0
    x_lo, x_hi = cfg.endwaypoint_x_range_m
    z_lo, z_hi = cfg.endwaypoint_z_range_m
    if x_lo <= -rel_x <= x_hi and z_lo <= rel_z <= z_hi:
        return float(cfg.endwaypoint_steps[1])
    return float(cfg.endwaypoint_steps[0])


def r_tether(contact_streak: int, contact_fraction: float | None, cfg: TrainingConfig) -> float:
    """Tether contact: a streak term plus a bonus for touching with the tether's last third.

    ``tether_streak_reward * min(streak, tether_streak_steps) / tether_streak_steps`` rewards a
    contact that lasts (a glancing touch is worth little); ``tether_last_third_reward`` is added
    when the contact point lies in the last third of the tether (fraction >= 2/3 from the
    drone), where a short free end wraps with the least swing energy. No contact: 0.
    """
    if contact_streak <= 0 or contact_fraction is None:
        return 0.0
    n = cfg.tether_streak_steps
    r = cfg.tether_streak_reward * min(contact_streak, n) / n
    if contact_fraction >= 2.0 / 3.0:
        r += cfg.tether_last_third_reward
    return r


def p_zone(rel_x: float, rel_z: float, cfg: TrainingConfig) -> float:
    """Zone penalty: ``zone_penalty`` inside the lower or the upper arc, else 0.

    The lower arc is a circle of ``zone_lower_radius_m`` about the branch (too close: the body
    or the propellers meet it); the upper arc a circle of ``zone_upper_radius_m`` centred
    ``zone_upper_center_height_m`` (1.8 m, paper) above the branch (too high over it: the tether
    passes without catching). Between them lies the corridor the real flights used.
    """
    if math.hypot(rel_x, rel_z) < cfg.zone_lower_radius_m:
        return float(cfg.zone_penalty)
    if math.hypot(rel_x, rel_z - cfg.zone_upper_center_height_m) < cfg.zone_upper_radius_m:
        return float(cfg.zone_penalty)
    return 0.0


def r_approach(inp: RewardInputs, cfg: TrainingConfig) -> float:
    """Paper: R_approach = tanh(r_proximity + r_endwaypoint + r_tether + p_zone), in (-1, 1)."""
    d = math.hypot(inp.rel_x, inp.rel_z)
    s = (r_proximity(d, cfg.c_threshold_m) + r_endwaypoint(inp.rel_x, inp.rel_z, cfg)
         + r_tether(inp.contact_streak, inp.contact_fraction, cfg) + p_zone(inp.rel_x, inp.rel_z, cfg))
    return math.tanh(s)


def r_wrap(wraps: float, k: float = 2.0) -> float:
    """Paper: R_wrap = (1 + tanh(k (w - 1))) / 2 with k = 2: 0.5 at one wrap, in (0, 1)."""
    return 0.5 * (1.0 + math.tanh(k * (wraps - 1.0)))


def r_hang(rel_x: float, rel_y: float, rel_z: float, cfg: TrainingConfig) -> float:
    """Hanging: +1 inside the hanging box, ``1 - 2 tanh(d / hang_distance_scale_m)`` outside.

    The box (centre ``hang_box_center_m`` relative to the branch, half extents
    ``hang_box_half_m``) sits on the far side of the branch at its height, where the drone
    waits after the wrap before the descent. ``d`` is the distance to the box; the term is in
    (-1, 1] (chosen: the paper names the box, not its size or fall-off).
    """
    c, h = cfg.hang_box_center_m, cfg.hang_box_half_m
    dx = max(abs(rel_x - c[0]) - h[0], 0.0)
    dy = max(abs(rel_y - c[1]) - h[1], 0.0)
    dz = max(abs(rel_z - c[2]) - h[2], 0.0)
    d = math.sqrt(dx * dx + dy * dy + dz * dz)
    if d == 0.0:
        return 1.0
    return 1.0 - 2.0 * math.tanh(d / cfg.hang_distance_scale_m)


def p_collision(collision: bool, cfg: TrainingConfig) -> float:
    """``collision_penalty`` when the drone's body touches the branch or the ground, else 0."""
    return float(cfg.collision_penalty) if collision else 0.0


def phase_of(wraps: float, cfg: TrainingConfig) -> int:
    """The paper's phase number from w: 1 approach, 2 wrapping, 4 hanging."""
    if wraps >= cfg.hang_phase_w:
        return 4
    if wraps >= cfg.wrap_phase_w:
        return 2
    return 1


def total_reward(inp: RewardInputs, cfg: TrainingConfig) -> tuple[float, dict[str, float]]:
    """One step's reward and its terms (for logging and the tests)."""
    phase = phase_of(inp.wraps, cfg)
    rw = r_wrap(inp.wraps, cfg.wrap_k)
    terms: dict[str, float] = {"phase": float(phase), "r_wrap": rw}
    if phase == 1:
        ra = r_approach(inp, cfg)
        terms["r_approach"] = ra
        r = cfg.approach_weight * ra + rw
    else:
        r = cfg.wrap_phase_offset + cfg.wrap_weight * rw
        if phase == 4:
            rh = r_hang(inp.rel_x, inp.rel_y, inp.rel_z, cfg)
            terms["r_hang"] = rh
            r += rh
    pc = p_collision(inp.collision, cfg)
    terms["p_collision"] = pc
    return r + pc, terms
