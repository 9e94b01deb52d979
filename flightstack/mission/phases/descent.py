"""The descent phase: the attitude-tension law (``flightstack.mission.descent``) under a tether watch.

Every step, after the health check (both mocap bodies, offboard): if the wrap slipped under the
target less the slip margin (``wraps_needed``), or the vehicle keeps moving away from the branch
axis faster than ``[descent] sink_rate_max_mps`` for ``sink_time_s`` (not a transient as the
tether takes the load), the tether is not holding: a health failure, back to a position hold at
once, not at the end of the descent. Otherwise the law gives the attitude and thrust (with the
measured tilt for its tension estimate) and DESCENT_DONE fires at its end criterion; no end
criterion within ``timeout_s`` is a health failure.
"""

from __future__ import annotations

import math

from flightstack.core.frames import rotate
from flightstack.core.wraps import BranchAxis
from flightstack.mission.descent import DescentController, DescentOutput, speed_from_branch
from flightstack.mission.inputs import StepInputs
from flightstack.mission.phases.health_checks import assess
from flightstack.mission.phases.output import PhaseOutput
from flightstack.mission.state_machine import Event, Phase
from flightstack.planning.optimiser import Trajectory

__all__ = ["Descent", "wraps_needed", "tilt_of"]


def wraps_needed(wrapping, phase: Phase) -> float:
    """Wraps the tether needs: the full target to enter the descent; in it, the target less the
    slip margin (a wrap settles back once loaded: the recordings show 0.6 turns settling to 0.3).
    ``wrapping``: the config's ``[wrapping]``."""
    return wrapping.target_wraps - wrapping.slip_margin_turns if phase is Phase.DESCENT else wrapping.target_wraps


def tilt_of(quat) -> float | None:
    """The thrust axis's angle from the vertical (rad) of a FLU-in-ENU attitude; None without one."""
    if quat is None:
        return None
    zb = rotate(quat, (0.0, 0.0, 1.0))
    return math.acos(max(-1.0, min(1.0, zb[2])))


class Descent:
    def __init__(self, cfg, branch: BranchAxis, trajectory: Trajectory, hover_thrust: float, yaw: float) -> None:
        self.cfg = cfg
        self.branch = branch
        self.approach_dir = tuple(trajectory.grid_pos[-1] - trajectory.grid_pos[0])
        self.hover_thrust = float(hover_thrust)
        self.yaw = yaw
        self.controller: DescentController | None = None
        self.last: DescentOutput | None = None  # the law's latest output (what the ATTITUDE stream sends)
        self._sink_since: float | None = None

    def start(self, now: float) -> None:
        """START_DESCENT: the law's clock starts."""
        self.controller = DescentController(self.cfg, self.hover_thrust, self.yaw, self.approach_dir)
        self.controller.start(now)

    def setpoint(self, now: float, position) -> DescentOutput | None:
        """The attitude setpoint: the latest output, or (before the first descent step) the law at
        ``position``."""
        if self.last is None and self.controller is not None:
            self.last = self.controller.update(now, position)
        return self.last

    def update(self, inp: StepInputs) -> PhaseOutput:
        now, wraps, d = inp.now, inp.wraps, inp.drone
        dc = self.cfg.descent
        v = assess(inp, self.cfg.approach, ("drone", "weight"), True)
        why = v.problem
        if not why and d is not None:
            away = speed_from_branch(self.branch, d.position, d.velocity)
            falling = away > dc.sink_rate_max_mps
            self._sink_since = (self._sink_since if self._sink_since is not None else now) if falling else None
            need = wraps_needed(self.cfg.wrapping, Phase.DESCENT)
            if wraps < need or (falling and now - self._sink_since >= dc.sink_time_s):
                why = (f"tether not holding: {wraps:.2f} turns (at least {need:.2f}), moving away from the "
                       f"branch at {away:.2f} m/s (limit {dc.sink_rate_max_mps} for {dc.sink_time_s} s)")
        if why:
            return PhaseOutput(Event.HEALTH_FAILED, why, observed=v.observed)
        if d is None:
            return PhaseOutput(observed=v.observed)
        tilt = tilt_of(d.quat)
        out = self.controller.update(now, d.position, tilt, d.velocity)
        self.last = out
        log = (("/descent", {"thrust": out.thrust, "thrust_fraction": out.thrust_fraction, "tilt_cmd": out.tilt,
                             "tilt_meas": tilt, "tension_n": out.tension_n, "clearance_m": out.clearance_m,
                             "direction": out.direction, "wraps": wraps}),)
        if out.done:
            return PhaseOutput(Event.DESCENT_DONE, out.done_reason, log=log, observed=v.observed)
        if out.timed_out:
            return PhaseOutput(Event.HEALTH_FAILED, f"descent: no end criterion after {dc.timeout_s} s", log=log,
                               observed=v.observed)
        return PhaseOutput(log=log, observed=v.observed)
