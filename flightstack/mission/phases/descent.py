"""The descent phase: the attitude-tension law (``flightstack.mission.descent``) under a tether watch.

Every step, after the health check (both mocap bodies, offboard): if the wrap slipped under the
target less the slip margin (``wraps_needed``), or the vehicle keeps moving away from the branch
axis faster than ``[descent] sink_rate_max_mps`` for ``sink_time_s`` (not a transient as the
tether takes the load), the tether is not holding: a health failure, back to a position hold at
once, not at the end of the descent. Otherwise the law gives the attitude and thrust (with the
measured tilt for its tension estimate); no end criterion within ``timeout_s`` is a health failure.

**The kill** (DESCENT_DONE, whose table row cuts the motors) needs three things: the law's end
criterion, the perch check (``phases.perch_check``: taut, not falling, below the branch, not
paying out, wraps steady and not unwound, mocap fresh) agreeing on the estimate predicted to now,
and then the **load test**: the law ends with the vehicle at 0.14 to 0.5 T_hover, so the tether
has carried only the rest of its weight, and measured, a wrap that held 86 % of it gave way at the
kill. So the thrust goes from the law's end down to ``load_test_fraction`` (0) T_hover over
``load_test_ramp_s`` and stays there ``load_test_hold_s``, the law's attitude kept, the check
agreeing every step (a wrap that slides shows as the cord paying out, a fall as not falling);
any signal saying no is a health failure (the position hold at hover thrust catches the
vehicle), not a kill. One exception: the cord paying out while every other signal agrees (taut,
not falling, wraps steady and not unwound) is its turns tightening round the bar under the whole
load, and the hold at the test's thrust starts again when it stops, for up to
``load_test_settle_s``; a cord still paying out then is sliding, a health failure. Through the
test the tether has carried the whole vehicle for a second, armed, and the kill changes nothing
but the motors' idle. The check's verdict is also what the
runner gives the table's guard (``Descent.confirmed``). When the law has ended and the check
disagrees there is no kill: the law's output is held where it ended (thrust and tilt; the pull
direction follows the vehicle) for ``perch_confirm_timeout_s``, in which a vehicle still taking the
load settles and the check agrees (``perch_confirm_hover_timeout_s`` where the held thrust is above
the land detector's, ``confirm_window``). Then a health failure, whose table row is a position hold in
offboard: the vehicle climbs back to a hover where it is, with the tether still round the branch.
Why a held thrust and then a hold rather than PX4's own answer: PX4 has no notion of a tether; a
descent that does not end would, with the thrust this low, be taken by its land detector for a
landing and disarmed (COM_DISARM_LAND) -- the very kill in the air this check exists to prevent --
so the hold window stays under the detector's 1 s plus COM_DISARM_LAND's 2 s, and the hold that
follows is at hover thrust, which the land detector never counts as landed.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Sequence

from flightstack.core.frames import rotate
from flightstack.core.wraps import BranchAxis
from flightstack.mission.descent import DescentController, DescentOutput, cord_reach, speed_from_branch
from flightstack.mission.inputs import StepInputs
from flightstack.mission.phases.health_checks import assess
from flightstack.mission.phases.output import PhaseOutput
from flightstack.mission.phases.perch_check import PerchCheck, PerchSignals, load_test_thrust, load_test_verdict
from flightstack.mission.state_machine import Event, Phase
from flightstack.planning.optimiser import Trajectory

__all__ = ["Descent", "wraps_needed", "tilt_of", "approach_direction", "confirm_window"]


def wraps_needed(wrapping, phase: Phase) -> float:
    """Wraps the tether needs: the full target to enter the descent; in it, the target less the
    slip margin (a wrap settles back once loaded: the recordings show 0.6 turns settling to 0.3).
    ``wrapping``: the config's ``[wrapping]``."""
    return wrapping.target_wraps - wrapping.slip_margin_turns if phase is Phase.DESCENT else wrapping.target_wraps


def approach_direction(trajectory: Trajectory) -> tuple[float, float, float]:
    """The path's start to its end: the way the approach flew past the branch."""
    d = trajectory.grid_pos[-1] - trajectory.grid_pos[0]
    return (float(d[0]), float(d[1]), float(d[2]))


def confirm_window(descent, held_fraction: float) -> float:
    """How long the law's held output waits for the perch check (s). At or below
    ``still_thrust_fraction`` of hover a slow vehicle is, to PX4's land detector, a landed one, and
    PX4 would disarm it by itself: the window stays under that (``perch_confirm_timeout_s``). Above
    it the detector cannot fire, and a law that ended early in its hold (the gap under the clearance
    end as a short tether's descent begins) leaves a swinging vehicle that its damping stills in
    seconds, not in 1.5 (``perch_confirm_hover_timeout_s``). ``descent``: the config's ``[descent]``."""
    if held_fraction > descent.still_thrust_fraction:
        return descent.perch_confirm_hover_timeout_s
    return descent.perch_confirm_timeout_s


def tilt_of(quat) -> float | None:
    """The thrust axis's angle from the vertical (rad) of a FLU-in-ENU attitude; None without one."""
    if quat is None:
        return None
    zb = rotate(quat, (0.0, 0.0, 1.0))
    return math.acos(max(-1.0, min(1.0, zb[2])))


class Descent:
    def __init__(self, cfg, branch: BranchAxis, approach_dir: Sequence[float], hover_thrust: float, yaw: float) -> None:
        """``approach_dir``: the way the approach flew (the law's pull direction when the vehicle's
        own offset from the branch does not give one; ``approach_direction`` of the path)."""
        self.cfg = cfg
        self.branch = branch
        self.approach_dir = tuple(float(v) for v in approach_dir)
        self.hover_thrust = float(hover_thrust)
        self.yaw = yaw
        self.controller: DescentController | None = None
        self.last: DescentOutput | None = None  # the law's latest output (what the ATTITUDE stream sends)
        self._sink_since: float | None = None
        self.check = PerchCheck.for_mission(cfg, branch)
        self.signals: PerchSignals | None = None  # the perch check's latest verdict
        self.law_done_at: float | None = None  # when the law's end criterion fired (its output held from then)
        self.law_reason: str | None = None
        self.test_t0: float | None = None  # the load test under way since
        self._test_from = 0.0  # its ramp's start thrust (normalised)
        self._test_agree_since: float | None = None  # the check has agreed throughout the test since
        self._test_distance0 = 0.0  # the distance from the axis when the test began

    @property
    def confirmed(self) -> bool:
        """The perch check agrees now (what the table's guard gets in the descent)."""
        return self.signals is not None and self.signals.confirmed

    def start(self, now: float) -> None:
        """START_DESCENT: the law's clock starts."""
        self.controller = DescentController(self.cfg, self.hover_thrust, self.yaw, self.approach_dir)
        self.controller.start(now)

    def load_test_thrust(self, now: float) -> float:
        """The load test's thrust now (normalised): from the law's end thrust down to
        ``load_test_fraction`` of hover over ``load_test_ramp_s``."""
        dc = self.cfg.descent
        return load_test_thrust(self._test_from, dc.load_test_fraction * self.hover_thrust, dc.load_test_ramp_s,
                                now - self.test_t0)

    def setpoint(self, now: float, position) -> DescentOutput | None:
        """The attitude setpoint: the latest output, or (before the first descent step) the law at
        ``position``."""
        if self.last is None and self.controller is not None:
            self.last = self.controller.update(now, position)
        return self.last

    def _load_test_step(self, now: float, out: DescentOutput, sig: PerchSignals, log, observed) -> PhaseOutput:
        """One step of the load test: the kill once the check has agreed for ``load_test_hold_s``
        at the test's thrust. A disagreement is a health failure (a fall is falling, a wrap that
        gives back turns unwinds), except settling within ``load_test_settle_s``: the rule is
        ``perch_check.load_test_verdict``, the tethered letdown's too; a cord still paying out then
        is sliding, a vehicle still swinging is no kill."""
        dc = self.cfg.descent
        verdict, self._test_agree_since = load_test_verdict(now, self.test_t0, self._test_agree_since, sig.agree,
                                                            sig.only_settling, dc.load_test_ramp_s, dc.load_test_hold_s,
                                                            dc.load_test_settle_s)
        if verdict in ("failed", "settled_out"):
            why = (sig.disagreement() if verdict == "failed" else
                   f"{sig.disagreement()}, still {dc.load_test_settle_s:g} s after the test's hold")
            return PhaseOutput(Event.HEALTH_FAILED,
                               f"load test failed at {out.thrust_fraction:.2f} T_hover ({why}): "
                               "the tether does not carry the vehicle, no kill", log=log, observed=observed)
        if verdict == "held":
            paid = sig.distance_m - self._test_distance0
            return PhaseOutput(Event.DESCENT_DONE,
                               f"{self.law_reason}; load test: the tether carried it at "
                               f"{dc.load_test_fraction:g} T_hover for {dc.load_test_hold_s:g} s "
                               f"({paid * 100:+.1f} cm from the branch since the test began); perch check: "
                               f"all signals agree for {sig.agree_for_s:.2f} s (tether pull {sig.tension_n:.2f} N, "
                               f"vertical speed {sig.vz_mps:+.2f} m/s, {-sig.height_m:.2f} m below the branch, "
                               f"{sig.wraps:.2f} turns)", log=log, observed=observed)
        return PhaseOutput(log=log, observed=observed)

    def update(self, inp: StepInputs) -> PhaseOutput:
        now, wraps, d = inp.now, inp.wraps, inp.drone
        dc = self.cfg.descent
        v = assess(inp, self.cfg.approach, ("drone", "weight"), True)
        why = v.problem
        if not why and d is not None:
            away = speed_from_branch(self.branch, d.position, d.velocity)
            c = self.cfg
            reach = cord_reach(self.branch, c.tether.length_m, c.vehicle.tether_attach_m[2], wraps, c.branch.radius_m,
                               c.tether.radius_m, None if inp.weight is None else inp.weight.position,
                               c.weight.radius_m)
            taut = self.branch.distance_to(d.position) >= reach - dc.slack_tolerance_m
            # on a slack cord: taking up the slack. Only the abort is spared: the kill's guard
            # (inputs.guard_context, descent.tether_holds) still refuses any vehicle moving away
            falling = taut and away > dc.sink_rate_max_mps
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
        t_law = now if self.law_done_at is None else self.law_done_at  # held where it ended
        out = self.controller.update(t_law, d.position, tilt, d.velocity)
        if self.law_done_at is not None:
            out = replace(out, done=True, done_reason=self.law_reason, timed_out=False)
        if self.test_t0 is not None:  # the load test: the law's attitude, the test's thrust
            thrust = self.load_test_thrust(now)
            out = replace(out, thrust=thrust, thrust_fraction=thrust / self.hover_thrust,
                          thrust_n=out.thrust_n * thrust / out.thrust if out.thrust > 0 else 0.0)
        self.last = out
        dn = inp.drone_now if inp.drone_now is not None else d
        health = inp.mocap.get("drone")
        sig = self.check.update(now, dn, wraps, wraps_needed(self.cfg.wrapping, Phase.DESCENT), out.thrust_n,
                                tilt if tilt is not None else out.tilt, health.latency_s if health is not None else None)
        self.signals = sig
        log = (("/descent", {"thrust": out.thrust, "thrust_fraction": out.thrust_fraction, "tilt_cmd": out.tilt,
                             "tilt_meas": tilt, "tension_n": out.tension_n, "clearance_m": out.clearance_m,
                             "direction": out.direction, "wraps": wraps, "law_done": out.done,
                             "perch": sig.as_dict()}),)
        if out.done:
            if self.law_done_at is None:
                self.law_done_at, self.law_reason = now, out.done_reason
            if self.test_t0 is not None:
                return self._load_test_step(now, out, sig, log, v.observed)
            if sig.confirmed and dc.load_test_ramp_s + dc.load_test_hold_s <= 0.0:  # configured without one
                return PhaseOutput(Event.DESCENT_DONE,
                                   f"{self.law_reason}; no load test (configured off); perch check: all signals "
                                   f"agree for {sig.agree_for_s:.2f} s", log=log, observed=v.observed)
            if sig.confirmed:
                self.test_t0, self._test_from = now, out.thrust
                self._test_agree_since, self._test_distance0 = now, sig.distance_m
                return PhaseOutput(log=log, observed=v.observed,
                                   notice=(f"descent law ended ({self.law_reason}) and the perch check agrees: load test, "
                                           f"thrust from {out.thrust_fraction:.2f} down to {dc.load_test_fraction:g} "
                                           f"T_hover over {dc.load_test_ramp_s:g} s, then {dc.load_test_hold_s:g} s"))
            waited = now - self.law_done_at
            window = confirm_window(dc, out.thrust_fraction)
            if waited >= window:
                return PhaseOutput(Event.HEALTH_FAILED,
                                   f"perch not confirmed {window:g} s after the descent law's end "
                                   f"({self.law_reason}): {sig.disagreement() or 'signals agree too briefly'}",
                                   log=log, observed=v.observed)
            notice = None
            if waited == 0.0:
                notice = (f"descent law ended ({self.law_reason}) but the perch check does not agree "
                          f"({sig.disagreement() or 'not yet for ' + str(dc.perch_agree_s) + ' s'}): no kill, "
                          f"holding the thrust up to {window:g} s")
            return PhaseOutput(log=log, notice=notice, observed=v.observed)
        if out.timed_out:
            return PhaseOutput(Event.HEALTH_FAILED, f"descent: no end criterion after {dc.timeout_s} s", log=log,
                               observed=v.observed)
        return PhaseOutput(log=log, observed=v.observed)
