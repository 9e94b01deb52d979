"""The wrapping phase: hold at the path's end while the weight winds round the branch.

``Wrapping``: when the wrap count reaches ``[wrapping] target_wraps`` the hold is kept
``settle_s`` while the weight winds on, moving at ``entry_speed_mps`` to the descent entry (level
with the branch, across it from the weight: ``descent_entry``); only then does
WRAPS_REACHED fire: a timed settle, with the hold at the entry and the drone still following it
(the event's detail says how far from the entry the drone is). A wrap that slips under the target
meanwhile is a wrap timeout (hold), as is a target not reached within ``timeout_s``. The hold is
tracked under the full health check, to its own limit (``[wrapping] tracking_error_max_m``: the
approach's speed is still being braked off; docs/missions.md says how the limit was set).

``WrapTracker``: the wrap count itself, fed by the weight's mocap samples from the approach on
(``flightstack.core.wraps``: counted from the first contact of the drone-weight line with the
branch, the sense fixed by the weight's motion at that contact).
"""

from __future__ import annotations

import numpy as np

from flightstack.core.wraps import BranchAxis, WrapCounter, tether_line_contact
from flightstack.mission.descent import descent_entry_point
from flightstack.mission.inputs import StepInputs
from flightstack.mission.phases.health_checks import assess
from flightstack.mission.phases.motion import move_toward
from flightstack.mission.phases.output import PhaseOutput
from flightstack.mission.state_machine import Event
from flightstack.planning.optimiser import Trajectory

__all__ = ["Wrapping", "WrapTracker", "descent_entry", "entry_distance_m"]


def entry_distance_m(cfg) -> float:
    """The descent entry's distance from the branch axis: ``[wrapping] entry_distance_fraction`` of
    the tether, but never inside the descent law's own clearance end (the hull within
    ``[descent] clearance_min_m`` of the bar) plus ``entry_clearance_margin_m``.

    Why the floor: 0.45 of a tether under about 0.98 m puts the entry inside that end (0.36 m out
    on a 0.8 m tether: 0.26 m of clearance against 0.3), so the law ends at its first step, level
    with the bar, where the perch check cannot agree: every short tether's descent then aborted to
    the tethered letdown (docs/missions.md, "A mission family"). The nominal tether's entry (0.45 m,
    0.35 m of clearance) is the fraction's."""
    w, d = cfg.wrapping, cfg.descent
    least = cfg.branch.radius_m + d.hull_radius_m + d.clearance_min_m + w.entry_clearance_margin_m
    return max(w.entry_distance_fraction * cfg.tether.length_m, least)


def descent_entry(cfg, branch: BranchAxis, hold, approach_dir, wrap_pos=None) -> np.ndarray:
    """Where the wrapping hold moves to from ``hold``: the descent entry
    (``descent.descent_entry_point``, ``entry_distance_m`` from the axis, across the bar from
    ``wrap_pos`` where given), inside the flight volume. The one rule the wrapping phase, the
    env's hand-over and the world's descent check share."""
    fv = cfg.flight_volume
    return np.clip(descent_entry_point(branch, hold, entry_distance_m(cfg), approach_dir, wrap_pos),
                   fv.min_m, fv.max_m)


class Wrapping:
    def __init__(self, cfg, branch: BranchAxis, trajectory: Trajectory) -> None:
        self.cfg = cfg
        self.branch = branch
        self.approach_dir = tuple(trajectory.grid_pos[-1] - trajectory.grid_pos[0])
        self.wrapped_at: float | None = None  # when the wraps first reached the target
        self.entry_from: np.ndarray | None = None  # the move to the descent entry: from, to
        self.entry_to: np.ndarray | None = None
        self.entry_s = 0.0  # how long that move takes
        self.wraps_at_end: float | None = None  # the wrap count when the settle ended

    def update(self, inp: StepInputs) -> PhaseOutput:
        now, wraps = inp.now, inp.wraps
        w = self.cfg.wrapping
        v = assess(inp, self.cfg.approach, ("drone", "weight"), True, inp.hold,
                   tracking_limit_m=w.tracking_error_max_m)
        if v.problem:
            return PhaseOutput(Event.HEALTH_FAILED, v.problem, observed=v.observed)
        if self.wrapped_at is None and wraps >= w.target_wraps:
            self.wrapped_at = now
            self.entry_from = np.asarray(inp.hold, float).copy()  # the side of the branch it holds (stops) on
            self.entry_to = descent_entry(self.cfg, self.branch, self.entry_from, self.approach_dir,
                                          None if inp.weight is None else inp.weight.position)
            self.entry_s = float(np.linalg.norm(self.entry_to - self.entry_from)) / w.entry_speed_mps
            return PhaseOutput(
                log=(("/event", {"event": "wrap_target_reached", "wraps": wraps, "entry": self.entry_to.tolist()}),),
                notice=(f"wrap target reached ({wraps:.2f} turns): settling {w.settle_s:g} s, moving to the "
                        f"descent entry {np.round(self.entry_to, 3).tolist()}"),
                observed=v.observed)
        if self.wrapped_at is not None:
            hold = move_toward(self.entry_from, self.entry_to, w.entry_speed_mps, now - self.wrapped_at)
            if now - self.wrapped_at < max(w.settle_s, self.entry_s):
                return PhaseOutput(move_hold_to=hold, observed=v.observed)
            self.wraps_at_end = wraps
            if wraps >= w.target_wraps:
                # the settle is timed, not a position reached: the hold is at the entry by now,
                # the drone follows it (0.28 m behind in the nominal mission, seed 0), so the
                # detail says how far it is, measured at this step
                d = inp.drone
                where = ("the drone's distance to it unknown (no estimate)" if d is None else
                         f"the drone {float(np.linalg.norm(np.asarray(d.position, float) - self.entry_to)):.2f} m from it")
                return PhaseOutput(Event.WRAPS_REACHED, f"{wraps:.2f} turns after settling {now - self.wrapped_at:.2f} s; "
                                                        f"the hold is at the descent entry, {where}",
                                   move_hold_to=hold, observed=v.observed)
            return PhaseOutput(Event.WRAP_TIMEOUT, f"the wrap slipped to {wraps:.2f} turns while settling",
                               move_hold_to=hold, observed=v.observed)
        if now - inp.t_phase > w.timeout_s:
            return PhaseOutput(Event.WRAP_TIMEOUT, f"{wraps:.2f} turns after {w.timeout_s} s", observed=v.observed)
        return PhaseOutput(observed=v.observed)


class WrapTracker:
    """The live wrap count from the weight's samples, once ``start()`` was called (the approach)."""

    def __init__(self, branch: BranchAxis, branch_radius_m: float, contact_margin_m: float) -> None:
        self.branch = branch
        self.branch_radius_m = branch_radius_m
        self.contact_margin_m = contact_margin_m
        self.counter = WrapCounter(branch)
        self.counting = False

    @property
    def wraps(self) -> float:
        return self.counter.wraps

    def start(self) -> None:
        self.counting = True

    def on_weight(self, t: float, drone_pos, weight_pos, weight_vel) -> bool:
        """One weight sample (with the drone's estimate at the time); True at the first contact."""
        contact = tether_line_contact(self.branch, drone_pos, weight_pos, self.branch_radius_m, self.contact_margin_m)
        before = self.counter.started
        self.counter.update(weight_pos, contact, t=t, weight_vel=weight_vel)
        return self.counter.started and not before
