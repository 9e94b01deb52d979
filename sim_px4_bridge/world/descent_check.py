"""Does an episode's end state descend to a hang? The perch definition's ``descends`` sub-check.

Why it is run in the world and not judged from the state: whether a wrap holds the vehicle
depends on how many turns lie on the bar, how taut the cord is and where the vehicle is; the
only honest test is the flight stack's own descent flown from that state in the same world. The
sequence is the mission's: the position hold moves to the descent entry
(``phases.wrapping.entry_distance_m`` from the axis, level with it) at
``entry_speed_mps`` for ``settle_s`` (at least ``MIN_SETTLE_S``), then the stack's descent phase
(``flightstack.mission.phases.descent.Descent``: the attitude-tension law, the perch check, the
load test down to ``load_test_fraction`` T_hover) at the setpoint rate on the world's truth (a
perfect, latency-free mocap), and only when it decides the kill (DESCENT_DONE) the kill and
``AFTER_KILL_S`` of free physics; the drone must then hang (``sim_px4_bridge.perch.hangs_from_the_branch``)
and the tether's integration must not have diverged. A descent the stack would end without a
kill (the tether not holding, a load test failed, no confirmation, a timeout) does not descend
to a hang: the mission would abort it to the tethered letdown, a safe end but not a perch. It
changes the world (the episode is over).
"""

from __future__ import annotations

import math

import numpy as np

from flightstack.adapters.estimator import Estimate
from flightstack.core.wraps import BranchAxis
from flightstack.mission.inputs import MocapHealth, StepInputs
from flightstack.mission.phases.descent import Descent
from flightstack.mission.phases.motion import move_toward
from flightstack.mission.phases.wrapping import descent_entry
from flightstack.mission.state_machine import Event
from sim_px4_bridge.perch import hangs_from_the_branch
from sim_px4_bridge.px4.control import AttitudeTarget, PositionTarget
from sim_px4_bridge.world.perching_world import PerchingWorld, WorldState

__all__ = ["MIN_SETTLE_S", "AFTER_KILL_S", "descends_to_hang", "descent_outcome"]

MIN_SETTLE_S = 1.0  # the review's settle to the descent entry
AFTER_KILL_S = 3.0  # free physics after the kill before the hang is judged
#: the truth as the descent phase reads mocap: fresh, on time, nothing rejected
_PERFECT_MOCAP = MocapHealth(age_s=0.0, non_finite=0, latency_s=0.0)


def _approach_dir(vel: tuple[float, float, float]) -> tuple[float, float, float]:
    """The way the drone was flying (horizontal), the descent's fallback pull direction."""
    n = math.hypot(vel[0], vel[1])
    return (vel[0] / n, vel[1] / n, 0.0) if n > 1e-3 else (-1.0, 0.0, 0.0)


def _inputs(s: WorldState, t_phase: float) -> StepInputs:
    """The descent phase's step inputs from the world's truth."""
    est = Estimate("drone", s.t, tuple(s.drone_pos), tuple(s.drone_vel), tuple(s.drone_quat), 0.0, 0.0)
    weight = Estimate("weight", s.t, tuple(s.weight_pos), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), 0.0, 0.0)
    return StepInputs(now=s.t, t_phase=t_phase, drone=est, wraps=float(s.wraps), hold=np.asarray(s.drone_pos),
                      mocap={"drone": _PERFECT_MOCAP, "weight": _PERFECT_MOCAP}, flight_mode="OFFBOARD",
                      drone_now=est, weight=weight)


def descent_outcome(world: PerchingWorld, yaw: float,
                    hold: tuple[np.ndarray, np.ndarray, float] | None = None) -> tuple[bool, str]:
    """Fly the mission's settle and descent from the world's current state, the kill if the
    descent phase decides it; (hangs, why): whether the drone then hangs below the branch, and
    the phase's own words for how it ended (see the module docstring).

    ``hold``: the wrapping hold already begun at the hand-over (``(start, end, t0)``: the braking
    point, the descent entry, when), as the mission's wrapping phase holds it: the settle goes on
    with it to ``t0 + max(settle_s, the move's time)``, as in flight. Without it (an end state with
    no hand-over) the hold starts where the drone is, for at least ``MIN_SETTLE_S``."""
    cfg = world.config
    s = world.state()
    if s.diverged:
        return False, "the tether's integration diverged"
    fallback = _approach_dir(s.drone_vel)
    if hold is None:
        start = np.asarray(s.drone_pos)
        end = descent_entry(cfg, world.branch_axis, start, fallback, tuple(s.weight_pos))
        t0, least_s = s.t, MIN_SETTLE_S
    else:
        start, end, t0 = np.asarray(hold[0]), np.asarray(hold[1]), float(hold[2])
        least_s = 0.0
    move_s = float(np.linalg.norm(end - start)) / cfg.wrapping.entry_speed_mps
    while s.t - t0 < max(least_s, cfg.wrapping.settle_s, move_s):
        p = move_toward(start, end, cfg.wrapping.entry_speed_mps, s.t - t0)
        world.set_target(PositionTarget(position=tuple(p), yaw=yaw))
        s = world.step()
        if s.diverged:
            return False, "the tether's integration diverged in the settle"
    branch = BranchAxis.from_point_axis(cfg.branch.position_m, cfg.branch.axis)
    ds = Descent(cfg, branch, fallback, cfg.hover_thrust_fraction, yaw)
    t_phase = s.t
    ds.start(t_phase)
    dc = cfg.descent
    period = 1.0 / cfg.approach.setpoint_hz
    confirm_s = max(dc.perch_confirm_timeout_s, dc.perch_confirm_hover_timeout_s)  # either window of confirm_window
    budget = dc.timeout_s + confirm_s + dc.load_test_ramp_s + dc.load_test_hold_s + dc.load_test_settle_s + 1.0
    next_t = s.t
    why = f"no kill within {budget:.1f} s"
    while s.t - t_phase < budget:
        if s.t >= next_t - 1e-9:  # a control step, at the stack's setpoint rate
            next_t += period
            out = ds.update(_inputs(s, t_phase))
            if out.event is Event.DESCENT_DONE:
                why = out.reason or "descent done"
                break
            if out.event is not None:
                return False, out.reason or str(out.event)
            o = ds.setpoint(s.t, s.drone_pos)
            if o is not None:
                world.set_target(AttitudeTarget(o.attitude, o.thrust))
        s = world.step()
        if s.diverged:
            return False, "the tether's integration diverged in the descent"
    else:
        return False, why
    world.disarm()
    for _ in range(int(AFTER_KILL_S / world.dt)):
        s = world.step()
        if s.diverged:
            return False, "the tether's integration diverged after the kill"
    if hangs_from_the_branch(s.drone_pos, cfg):
        return True, why
    return False, f"killed ({why}), then not hanging below the branch"


def descends_to_hang(world: PerchingWorld, yaw: float) -> bool:
    """Whether the end state descends to a hang (``descent_outcome``'s first half)."""
    return descent_outcome(world, yaw)[0]
