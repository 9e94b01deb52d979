"""Does an episode's end state descend to a hang? The perch definition's ``descends`` sub-check.

Why it is run in the world and not judged from the state: whether a wrap holds the vehicle
depends on how many turns lie on the bar, how taut the cord is and where the vehicle is; the
only honest test is the flight stack's own descent law (``flightstack.mission.descent``) flown
from that state in the same world. The sequence is the mission's (and the review's): the
position hold moves to the descent entry (``[wrapping] entry_distance_fraction`` of the tether
length from the axis, level with it) at ``entry_speed_mps`` for ``settle_s`` (at least
``MIN_SETTLE_S``), then ``DescentController`` until it ends or times out, then the kill, then
``AFTER_KILL_S`` of free physics; the drone must then hang (``sim_px4_bridge.perch.hangs_from_the_branch``)
and the tether's integration must not have diverged. It changes the world (the episode is over).
"""

from __future__ import annotations

import math

import numpy as np

from flightstack.mission.descent import DescentController, descent_entry_point
from flightstack.mission.phases.motion import move_toward
from sim_px4_bridge.perch import hangs_from_the_branch
from sim_px4_bridge.px4.control import AttitudeTarget, PositionTarget
from sim_px4_bridge.world.perching_world import PerchingWorld

__all__ = ["MIN_SETTLE_S", "AFTER_KILL_S", "descends_to_hang"]

MIN_SETTLE_S = 1.0  # the review's settle to the descent entry
AFTER_KILL_S = 3.0  # free physics after the kill before the hang is judged


def _approach_dir(vel: tuple[float, float, float]) -> tuple[float, float, float]:
    """The way the drone was flying (horizontal), the descent's fallback pull direction."""
    n = math.hypot(vel[0], vel[1])
    return (vel[0] / n, vel[1] / n, 0.0) if n > 1e-3 else (-1.0, 0.0, 0.0)


def descends_to_hang(world: PerchingWorld, yaw: float) -> bool:
    """Fly the mission's settle, descent and kill from the world's current state; True if the
    drone then hangs below the branch (see the module docstring)."""
    cfg = world.config
    s = world.state()
    if s.diverged:
        return False
    fallback = _approach_dir(s.drone_vel)
    start = np.asarray(s.drone_pos)
    end = np.asarray(descent_entry_point(world.branch_axis, start,
                                         cfg.wrapping.entry_distance_fraction * cfg.tether.length_m, fallback))
    move_s = float(np.linalg.norm(end - start)) / cfg.wrapping.entry_speed_mps
    t0 = s.t
    while s.t - t0 < max(MIN_SETTLE_S, cfg.wrapping.settle_s, move_s):
        p = move_toward(start, end, cfg.wrapping.entry_speed_mps, s.t - t0)
        world.set_target(PositionTarget(position=tuple(p), yaw=yaw))
        s = world.step()
        if s.diverged:
            return False
    dc = DescentController(cfg, cfg.hover_thrust_fraction, yaw, fallback)
    dc.start(s.t)
    for _ in range(int(cfg.descent.timeout_s / world.dt) + 1):
        o = dc.update(s.t, s.drone_pos, None, s.drone_vel)
        if o.done or o.timed_out:
            break
        world.set_target(AttitudeTarget(o.attitude, o.thrust))
        s = world.step()
        if s.diverged:
            return False
    world.disarm()
    for _ in range(int(AFTER_KILL_S / world.dt)):
        s = world.step()
        if s.diverged:
            return False
    return bool(hangs_from_the_branch(s.drone_pos, cfg))
