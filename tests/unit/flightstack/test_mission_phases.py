"""The mission's per-phase deciders (``flightstack.mission.phases``), each alone: plain calls with
hand-built ``StepInputs``, no asyncio, no MAVSDK, no Zenoh, no simulator."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from flightstack.adapters.estimator import Estimate
from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.core.wraps import BranchAxis
from flightstack.mission.closed_loop import ClosedLoopApproach, ClosedLoopSettings, braking_point
from flightstack.mission.descent import cord_reach
from flightstack.mission.health import StreamLossMonitor
from flightstack.mission.inputs import MocapHealth, StepInputs, guard_context
from flightstack.mission.phases.abort import (
    Ending,
    LetdownEnd,
    MissionEnd,
    TetheredLetdown,
    armed_on_the_stand,
    disarm_on_the_stand,
    interrupt,
    letdown_point,
)
from flightstack.mission.phases.approach import ClosedLoopPhase, OpenLoopApproach
from flightstack.mission.phases.descent import Descent, approach_direction, tilt_of, wraps_needed
from flightstack.mission.phases.health_checks import PathWindow, approach_tracking_limit, assess, path_tracking_error
from flightstack.mission.phases.motion import move_toward
from flightstack.mission.phases.takeoff import LaunchWatch, Takeoff, TakeoffStage
from flightstack.mission.phases.wrapping import WrapTracker, Wrapping, descent_entry, entry_distance_m
from flightstack.mission.state_machine import Event, Phase, Stream
from flightstack.planning.planner import make_plan, scripted_policy

CFG = load_config(CONFIG_DIR / "nominal.toml")
PLAN = make_plan(scripted_policy(CFG), CFG)
TR = PLAN.trajectory
A, W, D = CFG.approach, CFG.wrapping, CFG.descent
BRANCH = BranchAxis.from_point_axis(CFG.branch.position_m, CFG.branch.axis)
BP = np.asarray(CFG.branch.position_m, float)
START = np.asarray(TR.grid_pos[0], float)
END = np.asarray(TR.grid_pos[-1], float)
FRESH = MocapHealth(age_s=0.01, non_finite=0, latency_s=0.005)


def est(pos, vel=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0)) -> Estimate:
    return Estimate("drone", 0.0, tuple(map(float, pos)), tuple(map(float, vel)), quat, 100.0, 0.01)


def inputs(now: float = 0.0, drone=None, wraps: float = 0.0, hold=START, t_phase: float = 0.0,
           flight_mode: str = "OFFBOARD", link=None, weight=None, **mocap) -> StepInputs:
    """Healthy mocap on both bodies unless a body is given (``drone=MocapHealth(...)`` is the
    drone's *stream*; the drone's estimate is ``drone``)."""
    streams = {"drone": mocap.pop("drone_stream", FRESH), "weight": mocap.pop("weight_stream", FRESH)}
    assert not mocap
    return StepInputs(now=now, t_phase=t_phase, drone=drone, wraps=wraps, hold=np.asarray(hold, float),
                      mocap=streams, flight_mode=flight_mode, link=link, weight=weight)


# ------------------------------------------------------------------------------ health checks
def test_healthy_step_has_no_problem_and_records_the_worst_latency():
    v = assess(inputs(drone=est(START), weight_stream=MocapHealth(0.01, 0, 0.02)), A, ("drone", "weight"), True)
    assert v.problem is None and v.observed.latency_s == 0.02 and v.observed.tracking_error_m is None


@pytest.mark.parametrize("stream, words", [
    (MocapHealth(0.01, 2, None), "mocap drone: 2 non-finite (NaN) sample(s)"),
    (MocapHealth(A.mocap_timeout_s + 0.05, 0, None), "mocap drone stale"),
    (MocapHealth(0.01, 0, A.mocap_latency_max_s + 0.01), "mocap drone latency"),
])
def test_each_mocap_fault_is_named(stream, words):
    v = assess(inputs(drone_stream=stream), A, ("drone", "weight"), True)
    assert v.problem is not None and v.problem.startswith(words), v.problem


def test_checks_stop_at_the_first_problem_in_order():
    # the drone's NaN comes before the weight's staleness, and the weight's latency is not seen
    v = assess(inputs(drone_stream=MocapHealth(0.01, 1, 0.002),
                      weight_stream=MocapHealth(1.0, 0, 0.5)), A, ("drone", "weight"), True)
    assert "mocap drone" in v.problem and v.observed.latency_s is None
    # a late drone stream is recorded before it is refused
    v = assess(inputs(drone_stream=MocapHealth(0.01, 0, 0.05)), A, ("drone", "weight"), True)
    assert "latency 50 ms" in v.problem and v.observed.latency_s == 0.05
    # only the bodies asked for are checked (the take-off checks the drone alone)
    assert assess(inputs(weight_stream=MocapHealth(1.0, 0, None)), A, ("drone",), False).problem is None


def test_lossy_link_and_offboard_lost():
    mon = StreamLossMonitor(50.0, 1.0)
    for k in range(200):
        if k % 4:
            mon.on_message(k / 50.0)  # a quarter lost
    v = assess(inputs(link=mon), A, ("drone",), True)
    assert "MAVLink link lossy" in v.problem and v.observed.link_loss == pytest.approx(0.25, abs=0.03)
    v = assess(inputs(flight_mode="POSCTL"), A, ("drone",), True)
    assert v.problem == "vehicle not in offboard by telemetry (flight mode POSCTL)"
    assert assess(inputs(flight_mode="POSCTL"), A, ("drone",), False).problem is None


def test_tracking_error_allows_the_lag_along_the_path_only():
    t = 0.8
    sp, _ = TR.sample(t)
    behind, _ = TR.sample(t - 0.2)  # where PX4 is, within the lag behind the setpoint (one of the 16 points checked)
    plain = float(np.linalg.norm(behind - sp))
    assert plain > 0.1
    assert path_tracking_error(behind, sp, None) == pytest.approx(plain)
    assert A.tracking_lag_s >= 0.2
    assert path_tracking_error(behind, sp, PathWindow(TR, t, A.tracking_lag_s)) < 1e-9
    assert path_tracking_error(behind, sp, PathWindow(TR, t, 0.0)) == pytest.approx(plain)  # no lag allowed
    far = sp + np.array([0.0, A.tracking_error_max_m + 0.1, 0.0])
    v = assess(inputs(drone=est(far)), A, ("drone",), True, sp)
    assert v.problem.startswith("tracking error 0.700 m > 0.6 m") and v.observed.tracking_error_m == pytest.approx(0.7)


# ------------------------------------------------------------------------------ take-off
def test_launch_is_due_after_the_prestream_only():
    tk = Takeoff(A, START)
    assert not tk.launch_due(100.0)  # not begun
    tk.begin(10.0)
    assert tk.stage is TakeoffStage.PRESTREAM
    assert not tk.launch_due(10.0 + A.prestream_s - 0.01) and tk.launch_due(10.0 + A.prestream_s)
    tk.launching()
    assert not tk.launch_due(20.0)


def test_the_climb_moves_from_the_stand_at_the_takeoff_speed():
    stand = START - np.array([0.0, 0.0, 1.0])
    tk = Takeoff(A, START)
    tk.begin(0.0)
    assert np.array_equal(tk.setpoint(5.0, stand), stand)  # before the climb: the stand hold
    tk.climb_from(2.0, stand)
    assert tk.stage is TakeoffStage.CLIMB
    assert tk.setpoint(2.5, stand)[2] == pytest.approx(stand[2] + 0.5 * A.takeoff_speed_mps)
    assert np.allclose(tk.setpoint(100.0, stand), START)


def test_takeoff_on_the_stand_needs_no_offboard_but_the_climb_does():
    tk = Takeoff(A, START)
    tk.begin(0.0)
    assert tk.update(inputs(1.0, flight_mode="HOLD", drone=est(START))).event is None
    tk.climb_from(2.0, START)
    out = tk.update(inputs(2.1, flight_mode="HOLD", drone=est(START)))
    assert out.event is Event.HEALTH_FAILED and "not in offboard" in out.reason


def test_settled_at_the_start_point_fires_at_start_after_settle_time():
    tk = Takeoff(A, START)
    tk.begin(0.0)
    tk.climb_from(1.0, START)
    assert tk.update(inputs(2.0, drone=est(START))).event is None
    assert tk.update(inputs(2.0 + A.settle_time_s - 0.02, drone=est(START))).event is None
    out = tk.update(inputs(2.0 + A.settle_time_s, drone=est(START)))
    assert out.event is Event.AT_START and out.reason == f"within {A.settle_tolerance_m} m for {A.settle_time_s} s"
    # moving (or off the point) restarts the settle
    tk = Takeoff(A, START)
    tk.climb_from(1.0, START)
    tk.update(inputs(2.0, drone=est(START)))
    tk.update(inputs(2.5, drone=est(START, vel=(0.3, 0.0, 0.0))))
    assert tk.update(inputs(2.0 + A.settle_time_s, drone=est(START))).event is None


def test_takeoff_times_out_and_reports_its_climb_error():
    """The climb's tracking error is observed (the per-phase record the limits are set from); the
    mission's overall figure leaves it out (the runner)."""
    tk = Takeoff(A, START)
    tk.begin(0.0)
    tk.climb_from(1.0, START)
    off = START + np.array([0.0, 0.3, 0.0])
    out = tk.update(inputs(5.0, drone=est(off)))
    assert out.event is None and out.observed.tracking_error_m == pytest.approx(0.3)
    out = tk.update(inputs(A.takeoff_timeout_s + 0.1, drone=est(off)))
    assert out.event is Event.TAKEOFF_TIMEOUT and out.reason == f"{A.takeoff_timeout_s} s"


def test_launch_watch_counts_leaving_the_stand_for_good():
    lw = LaunchWatch()
    lw.on_drone((0.0, 0.0, 1.0))  # no stand yet: nothing to leave
    assert not lw.left
    lw.stand_at((0.0, 0.0, 0.0))
    lw.on_drone((0.04, 0.0, 0.0))
    assert not lw.left
    lw.on_drone((0.0, 0.0, 0.06))
    assert lw.left
    lw.on_drone((0.0, 0.0, 0.0))
    lw.on_px4_in_air(False)
    assert lw.left  # landed by PX4's detector, hanging on the tether: still in the air
    lw2 = LaunchWatch()
    lw2.on_px4_in_air(None)
    assert not lw2.left
    lw2.on_px4_in_air(True)
    assert lw2.left


# ------------------------------------------------------------------------------ approach
def test_open_loop_flies_the_path_then_holds_at_its_end():
    ap = OpenLoopApproach(CFG, TR)
    ap.begin(10.0)
    t = 0.5
    p, v, acc = ap.setpoint(10.0 + t, START)
    sp, sv = TR.sample(t)
    assert np.array_equal(p, sp) and np.array_equal(v, sv) and np.array_equal(acc, TR.acceleration(t))
    out = ap.update(inputs(10.0 + t, drone=est(sp)))
    assert out.event is None and out.observed.tracking_error_m == pytest.approx(0.0, abs=1e-9)
    out = ap.update(inputs(10.0 + TR.duration + 1e-6, drone=est(END)))
    assert out.event is Event.PATH_DONE and out.reason == f"{TR.duration:.3f} s"
    assert np.array_equal(out.then_hold_at, END)


def test_open_loop_commands_a_timed_path_one_waypoint_ahead_and_tracks_against_it():
    """A policy's timed path: the setpoint is ``Trajectory.setpoint`` (the next waypoint with its
    step's feed-forward), and the tracking check measures the drone against the path up to that
    waypoint: a drone at the commanded waypoint is on the path, one 0.25 s behind it within PX4's
    lag allowance, one 0.7 m off it fails."""
    from flightstack.planning.optimiser import timed_path

    wps = np.array([[2.0 - 0.1 * k, 0.0, 3.15] for k in range(21)])
    tr = timed_path(wps, 0.05)
    ap = OpenLoopApproach(CFG, tr)
    ap.begin(10.0)
    p, v, acc = ap.setpoint(10.0 + 0.51, START)
    assert np.array_equal(p, wps[11]) and np.allclose(v, (-2.0, 0.0, 0.0)) and np.allclose(acc, 0.0)
    assert ap.update(inputs(10.51, drone=est(wps[11]))).observed.tracking_error_m == pytest.approx(0.0, abs=1e-9)
    behind = ap.update(inputs(10.51, drone=est(wps[6])))  # 0.25 s behind what is commanded
    assert behind.event is None and behind.observed.tracking_error_m <= 0.03  # the window's 16 samples
    off = ap.update(inputs(10.51, drone=est(wps[11] + (0.0, 0.7, 0.0))))
    assert off.event is Event.HEALTH_FAILED and "tracking error 0.700 m" in off.reason


def test_open_loop_off_the_path_fails_health():
    ap = OpenLoopApproach(CFG, TR)
    ap.begin(0.0)
    sp, _ = TR.sample(0.5)
    out = ap.update(inputs(0.5, drone=est(sp + np.array([0.0, 1.0, 0.0]))))
    assert out.event is Event.HEALTH_FAILED and out.reason.startswith("tracking error")


def test_the_tracking_limit_allows_the_cords_pull_once_the_cord_is_over_the_bar():
    """0.65 m off the path aborts the approach with the weight short of the bar's far side, not
    with the cord over it (the wrapping hold's 0.75 m limit from ``tracking_caught_wraps``)."""
    caught = A.tracking_caught_wraps
    assert approach_tracking_limit(CFG, 0.0) == A.tracking_error_max_m
    assert approach_tracking_limit(CFG, caught - 1e-6) == A.tracking_error_max_m
    assert approach_tracking_limit(CFG, caught) == W.tracking_error_max_m > A.tracking_error_max_m
    off = np.array([0.0, 0.65, 0.0])
    sp, _ = TR.sample(0.5)
    ap = OpenLoopApproach(CFG, TR)
    ap.begin(0.0)
    assert ap.update(inputs(0.5, drone=est(sp + off), wraps=caught - 0.1)).event is Event.HEALTH_FAILED
    out = ap.update(inputs(0.5, drone=est(sp + off), wraps=caught + 0.1))
    assert out.event is None and out.observed.tracking_error_m == pytest.approx(0.65)
    assert ap.update(inputs(0.5, drone=est(sp + np.array([0.0, 0.8, 0.0])), wraps=0.9)).event is Event.HEALTH_FAILED
    for wraps, failed in ((caught - 0.1, True), (caught + 0.1, False)):
        cl = _closed_loop()
        cl.begin(0.0)
        cl.update(inputs(0.0, drone=est(START)))
        out = cl.update(inputs(0.01, drone=est(START + off), wraps=wraps))
        assert (out.event is Event.HEALTH_FAILED) is failed, (wraps, out.reason)


def _closed_loop(policy=None, **kw) -> ClosedLoopPhase:
    # the fake policy names places (a box policy): the phase's logic is the point, not the step rule
    settings = ClosedLoopSettings(**{**ClosedLoopSettings.from_config(CFG).__dict__, "action_mode": "box", "step_limits": None})
    if kw:
        settings = ClosedLoopSettings(**{**settings.__dict__, **kw})
    return ClosedLoopPhase(CFG, ClosedLoopApproach(policy or (lambda o: np.array([o[0] - 0.2, o[1], o[2]])), settings),
                           END)


def test_closed_loop_logs_each_query_and_ends_at_the_wrap_target_holding_where_it_brakes():
    cl = _closed_loop()
    cl.begin(1.0)
    p, v, acc = cl.setpoint(1.0, START)
    assert np.array_equal(p, START) and not v.any() and acc is None  # not queried yet: the hold
    out = cl.update(inputs(1.0, drone=est(START)))
    assert out.event is None and [t for t, _ in out.log] == ["/closed_loop"] and out.log[0][1]["k"] == 0
    assert np.allclose(cl.setpoint(1.01, START)[0], START - np.array([0.2, 0.0, 0.0]))
    assert cl.update(inputs(1.01, drone=est(START))).log == ()  # same interval: no new query
    here, vel = START - np.array([0.5, 0.0, 0.0]), (-1.9, 0.0, 0.0)
    out = cl.update(inputs(1.5, drone=est(here, vel), wraps=W.target_wraps))
    assert out.event is Event.PATH_DONE and "turns reached" in out.reason
    assert np.allclose(out.then_hold_at, braking_point(here, vel, W.hold_brake_mps2))


def test_closed_loop_without_an_estimate():
    cl = _closed_loop()
    cl.begin(0.0)
    out = cl.update(inputs(0.0, drone=None))
    assert out.event is Event.HEALTH_FAILED and out.reason.startswith("closed-loop policy: closed loop: no drone estimate")
    # done with neither an estimate nor a waypoint flown: hold at the path's end
    cl = _closed_loop(target_wraps=0.5)
    cl.begin(0.0)
    out = cl.update(inputs(0.0, drone=None, wraps=1.0))
    assert out.event is Event.PATH_DONE and np.array_equal(out.then_hold_at, END)


def test_closed_loop_tracking_error_to_the_commanded_legs():
    cl = _closed_loop()
    cl.begin(0.0)
    cl.update(inputs(0.0, drone=est(START)))
    off = START + np.array([0.0, A.tracking_error_max_m + 0.05, 0.0])
    out = cl.update(inputs(0.01, drone=est(off)))
    assert out.event is Event.HEALTH_FAILED and "(closed loop: to the commanded waypoints)" in out.reason
    assert out.observed.tracking_error_m == pytest.approx(A.tracking_error_max_m + 0.05)


# ------------------------------------------------------------------------------ wrapping
def test_wrapping_times_out_without_the_target():
    wr = Wrapping(CFG, BRANCH, TR)
    assert wr.update(inputs(1.0, drone=est(END), hold=END, t_phase=0.0, wraps=0.4)).event is None
    out = wr.update(inputs(W.timeout_s + 0.1, drone=est(END), hold=END, t_phase=0.0, wraps=0.4))
    assert out.event is Event.WRAP_TIMEOUT and out.reason == f"0.40 turns after {W.timeout_s} s"


def test_wrapping_settles_moving_to_the_descent_entry_then_fires_wraps_reached():
    wr = Wrapping(CFG, BRANCH, TR)
    out = wr.update(inputs(1.0, drone=est(END), hold=END, wraps=1.2))
    assert out.event is None and out.log[0][0] == "/event" and out.log[0][1]["event"] == "wrap_target_reached"
    assert out.notice.startswith("wrap target reached (1.20 turns)") and out.move_hold_to is None
    entry = wr.entry_to
    assert entry[2] == pytest.approx(CFG.branch.position_m[2])
    assert abs(entry[0] - CFG.branch.position_m[0]) == pytest.approx(W.entry_distance_fraction * CFG.tether.length_m)
    assert wr.entry_s == pytest.approx(float(np.linalg.norm(entry - END)) / W.entry_speed_mps)
    out = wr.update(inputs(1.5, drone=est(END), hold=END, wraps=2.0))
    assert out.event is None and np.allclose(out.move_hold_to, move_toward(END, entry, W.entry_speed_mps, 0.5))
    t_end = 1.0 + max(W.settle_s, wr.entry_s)
    behind = entry + np.array([0.3, 0.0, 0.4])  # the drone still following its hold
    out = wr.update(inputs(t_end, drone=est(behind), hold=entry, wraps=2.5))
    assert out.event is Event.WRAPS_REACHED and wr.wraps_at_end == 2.5
    assert out.reason == (f"2.50 turns after settling {t_end - 1.0:.2f} s; the hold is at the descent entry, "
                          "the drone 0.50 m from it") and np.allclose(out.move_hold_to, entry)


def test_the_descent_entry_is_across_the_bar_from_the_weight():
    # the hold 0.4 m along the bar from the weight winding on it: the entry moves to the weight's
    # place along the axis (the drone's own place without a weight estimate)
    along = np.asarray(CFG.branch.axis, float)
    hold = END + 0.4 * along
    weight = est(BP + np.array([0.0, 0.0, -0.03]) - 0.1 * along)
    wr = Wrapping(CFG, BRANCH, TR)
    wr.update(inputs(1.0, drone=est(hold), hold=hold, wraps=1.2, weight=weight))
    assert float(np.dot(wr.entry_to - BP, along)) == pytest.approx(-0.1)
    wr = Wrapping(CFG, BRANCH, TR)
    wr.update(inputs(1.0, drone=est(hold), hold=hold, wraps=1.2))
    assert float(np.dot(wr.entry_to - BP, along)) == pytest.approx(float(np.dot(hold - BP, along)))


def test_the_descent_entry_stays_outside_the_descent_laws_clearance_end():
    """The entry is the tether's fraction out, but never where the descent law would end at its
    first step (the hull within clearance_min_m of the bar): a 0.8 m tether's 0.36 m would be."""
    assert entry_distance_m(CFG) == W.entry_distance_fraction * CFG.tether.length_m == 0.45  # nominal: the fraction's
    for length, radius in ((0.8, 0.01), (0.7, 0.025), (1.0, 0.025)):
        cfg = CFG.replace(tether={"length_m": length}, branch={"radius_m": radius})
        least = radius + D.hull_radius_m + D.clearance_min_m + W.entry_clearance_margin_m
        assert entry_distance_m(cfg) == pytest.approx(least) and least > W.entry_distance_fraction * length
        branch = BranchAxis.from_point_axis(cfg.branch.position_m, cfg.branch.axis)
        entry = descent_entry(cfg, branch, END, approach_direction(TR))
        assert branch.distance_to(entry) == pytest.approx(entry_distance_m(cfg))
        ds = Descent(cfg, branch, approach_direction(TR), cfg.hover_thrust_fraction, 0.0)
        ds.start(0.0)
        out = ds.update(inputs(0.05, drone=est(entry), wraps=2.0))
        assert out.event is None and out.notice is None and not ds.last.done  # the law goes on
    short = CFG.replace(tether={"length_m": 0.8}, wrapping={"entry_clearance_margin_m": 0.0, "entry_distance_fraction": 0.45})
    assert entry_distance_m(short) == pytest.approx(CFG.branch.radius_m + D.hull_radius_m + D.clearance_min_m)


def test_a_wrap_that_slips_while_settling_is_a_wrap_timeout():
    wr = Wrapping(CFG, BRANCH, TR)
    wr.update(inputs(1.0, drone=est(END), hold=END, wraps=1.0))
    out = wr.update(inputs(1.0 + max(W.settle_s, wr.entry_s), drone=est(END), hold=END, wraps=0.8))
    assert out.event is Event.WRAP_TIMEOUT and out.reason == "the wrap slipped to 0.80 turns while settling"
    assert wr.wraps_at_end == 0.8


def test_wrapping_tracks_the_hold_to_its_own_limit():
    off = W.tracking_error_max_m + 0.05
    wr = Wrapping(CFG, BRANCH, TR)
    out = wr.update(inputs(1.0, drone=est(END + np.array([0.0, 0.0, off])), hold=END))
    assert out.event is Event.HEALTH_FAILED and out.reason.startswith(f"tracking error {off:.3f} m > {W.tracking_error_max_m} m")
    assert out.observed.tracking_error_m == pytest.approx(off)
    # the wrapping's limit, not the approach's: raised, the same error passes; the approach's is untouched
    cfg = CFG.replace(wrapping={"tracking_error_max_m": off + 0.1})
    wr = Wrapping(cfg, BRANCH, TR)
    out = wr.update(inputs(1.0, drone=est(END + np.array([0.0, 0.0, off])), hold=END))
    assert out.event is None and out.observed.tracking_error_m == pytest.approx(off)
    cfg = CFG.replace(approach={"tracking_error_max_m": off + 0.1})
    out = Wrapping(cfg, BRANCH, TR).update(inputs(1.0, drone=est(END + np.array([0.0, 0.0, off])), hold=END))
    assert out.event is Event.HEALTH_FAILED


def test_wrap_tracker_counts_from_the_first_contact():
    b = BP
    wt = WrapTracker(BRANCH, CFG.branch.radius_m, W.contact_margin_m)
    drone = b + np.array([-0.3, 0.0, 0.4])
    assert not wt.counting
    wt.start()
    assert not wt.on_weight(0.0, drone, drone + np.array([0.0, 0.0, -1.0]), (0.0, 0.0, 0.0))  # line misses
    first = wt.on_weight(0.01, drone, b + np.array([0.3, 0.0, -0.4]), (-1.0, 0.0, 0.0))  # crosses the branch
    assert first and wt.counter.started
    assert not wt.on_weight(0.02, drone, b + np.array([0.3, 0.0, -0.45]), (-1.0, 0.0, 0.0))


# ------------------------------------------------------------------------------ descent
def _descent(now: float = 0.0, cfg=CFG) -> Descent:
    ds = Descent(cfg, BRANCH, approach_direction(TR), cfg.hover_thrust_fraction, math.radians(cfg.start.yaw_deg))
    ds.start(now)
    return ds


def test_wraps_needed_allows_the_slip_margin_in_the_descent_only():
    assert wraps_needed(W, Phase.WRAPPING) == W.target_wraps
    assert wraps_needed(W, Phase.DESCENT) == W.target_wraps - W.slip_margin_turns


def test_tilt_of_an_attitude():
    assert tilt_of(None) is None
    assert tilt_of((1.0, 0.0, 0.0, 0.0)) == pytest.approx(0.0)
    h = math.radians(20.0) / 2
    assert tilt_of((math.cos(h), math.sin(h), 0.0, 0.0)) == pytest.approx(math.radians(20.0))


def test_descent_setpoint_before_its_first_step_is_the_law_at_the_position():
    ds = _descent(5.0)
    pos = BP + np.array([0.45, 0.0, 0.0])
    out = ds.setpoint(5.0, pos)
    assert out is ds.last and out.thrust_fraction == D.thrust_hold_fraction
    assert ds.setpoint(6.0, pos) is out  # then the latest output, until the next step
    assert Descent(CFG, BRANCH, approach_direction(TR), 0.5, 0.0).setpoint(0.0, pos) is None  # not started


def test_descent_step_logs_the_law_and_ends_on_its_criterion():
    ds = _descent(0.0)
    hang = BP + np.array([0.45, 0.0, -0.5])
    out = ds.update(inputs(0.5, drone=est(hang), wraps=2.0))
    assert out.event is None and out.log[0][0] == "/descent" and out.log[0][1]["wraps"] == 2.0
    assert out.log[0][1]["tilt_meas"] == pytest.approx(0.0) and ds.last.t == pytest.approx(0.5)
    touching = BP + np.array([0.2, 0.0, 0.0])  # inside clearance_min_m of the branch, level with it
    out = ds.update(inputs(0.6, drone=est(touching), wraps=2.0))
    # the law ended; the perch check has not agreed (no acceleration yet, wraps unsteady): no kill
    assert out.event is None and "no kill" in out.notice and out.notice.startswith("descent law ended (branch clearance")
    assert out.log[0][1]["law_done"] is True and out.log[0][1]["perch"]["confirmed"] is False
    assert ds.update(inputs(0.7, drone=None, wraps=2.0)).log == ()  # no estimate: nothing new


def test_descent_refuses_a_slipped_wrap_and_a_sustained_sink():
    hang = BP + np.array([0.45, 0.0, -0.5])
    ds = _descent()
    out = ds.update(inputs(0.5, drone=est(hang), wraps=wraps_needed(W, Phase.DESCENT) - 0.01))
    assert out.event is Event.HEALTH_FAILED and out.reason.startswith("tether not holding: 0.74 turns (at least 0.75)")
    hang = BP + np.array([0.45, 0.0, -0.70])  # 0.83 m from the axis: beyond the cord's least taut reach, 0.80 m
    assert BRANCH.distance_to(hang) >= _reach(2.0) - D.slack_tolerance_m
    ds = _descent()
    away = tuple(-(D.sink_rate_max_mps + 0.4) * np.array([0.0, 0.0, 1.0]))  # straight down, away from the axis
    assert ds.update(inputs(1.0, drone=est(hang, away), wraps=2.0)).event is None
    assert ds.update(inputs(1.0 + D.sink_time_s - 0.01, drone=est(hang, away), wraps=2.0)).event is None
    out = ds.update(inputs(1.0 + D.sink_time_s, drone=est(hang, away), wraps=2.0))
    assert out.event is Event.HEALTH_FAILED and "moving away from the branch" in out.reason
    ds = _descent()  # a transient sink resets
    ds.update(inputs(1.0, drone=est(hang, away), wraps=2.0))
    ds.update(inputs(1.1, drone=est(hang), wraps=2.0))
    assert ds.update(inputs(1.0 + D.sink_time_s, drone=est(hang, away), wraps=2.0)).event is None


def _reach(wraps: float, weight=None) -> float:
    c = CFG
    return cord_reach(BRANCH, c.tether.length_m, c.vehicle.tether_attach_m[2], wraps, c.branch.radius_m,
                      c.tether.radius_m, weight, c.weight.radius_m)


def test_cord_reach_is_the_tether_less_its_turns_and_the_weights_tail():
    per_turn = 2.0 * math.pi * (CFG.branch.radius_m + CFG.tether.radius_m)
    full = CFG.tether.length_m - abs(CFG.vehicle.tether_attach_m[2])  # the centre hangs above its attach point
    assert _reach(0.0) == pytest.approx(full)
    assert _reach(2.0) == pytest.approx(full - 2.0 * per_turn) == _reach(-2.0)  # either sense winds it on
    tail = 0.2  # the weight hangs 0.2 m below the bar's surface
    weight = BP + np.array([0.0, 0.0, -(CFG.branch.radius_m + CFG.weight.radius_m + tail)])
    assert _reach(2.0, weight) == pytest.approx(full - 2.0 * per_turn - tail)
    assert _reach(2.0, BP + np.array([0.0, 0.0, CFG.branch.radius_m])) == pytest.approx(full - 2.0 * per_turn)


def test_descent_lets_a_vehicle_take_up_a_slack_cord():
    """Nearer the axis than the cord reaches, a vehicle moving away falls on slack: no abort; at
    the reach the same speed is a cord letting go (and the weight's tail shortens the reach)."""
    slack = BP + np.array([0.45, 0.0, -0.3])  # 0.54 m from the axis, a taut cord holds it at 0.80 m or more
    away = tuple((D.sink_rate_max_mps + 0.4) * (slack - BP) / np.linalg.norm(slack - BP))  # straight away from it
    ds = _descent()
    for t in (1.0, 1.0 + D.sink_time_s, 1.0 + 2.0 * D.sink_time_s):
        assert ds.update(inputs(t, drone=est(slack, away), wraps=2.0)).event is None
    tail = _reach(2.0) - BRANCH.distance_to(slack)  # a weight hanging this far below the bar: taut now
    weight = Estimate("weight", 0.0, tuple(BP + np.array([0.0, 0.0, -(CFG.branch.radius_m + CFG.weight.radius_m
                                                                        + tail)])), (0.0, 0.0, 0.0), None, 100.0, 0.01)
    ds = _descent()
    ds.update(inputs(1.0, drone=est(slack, away), wraps=2.0, weight=weight))
    out = ds.update(inputs(1.0 + D.sink_time_s, drone=est(slack, away), wraps=2.0, weight=weight))
    assert out.event is Event.HEALTH_FAILED and "moving away from the branch" in out.reason


def test_descent_without_an_end_criterion_times_out():
    cfg = CFG.replace(descent={"timeout_s": 1.0})
    ds = _descent(0.0, cfg)
    hang = BP + np.array([0.45, 0.0, -0.5])
    moving = (1.8, 0.0, 0.0)  # swinging: never "hanging still", still at the hold thrust
    assert ds.update(inputs(0.9, drone=est(hang, moving), wraps=2.0)).event is None
    out = ds.update(inputs(1.0, drone=est(hang, moving), wraps=2.0))
    assert out.event is Event.HEALTH_FAILED and out.reason == "descent: no end criterion after 1.0 s"
    assert out.log[0][0] == "/descent"  # the step's law is logged before the abort


# ------------------------------------------------------------------------------ abort and the end
def test_interrupts():
    assert interrupt(Phase.APPROACH, True, True) == (Event.STOP, "signal received")
    assert interrupt(Phase.PREFLIGHT, True, None) == (Event.STOP, "signal received")
    assert interrupt(Phase.ABORT, True, False) is None and interrupt(Phase.HANGING, True, True) is None
    assert interrupt(Phase.DESCENT, False, False) == (Event.LINK_LOST, "no heartbeat from the vehicle for 3 s")
    assert interrupt(Phase.DESCENT, False, None) is None  # no link to judge
    assert interrupt(Phase.PREFLIGHT, False, False) is None and interrupt(Phase.ABORT, False, False) is None


def test_mission_end():
    end = MissionEnd(abort_hold_s=2.0)
    assert end.update(Phase.APPROACH, Stream.PATH, 1.0) is None
    assert end.update(Phase.HANGING, Stream.NONE, 1.0) is Ending.CONFIRM_DISARM
    assert end.update(Phase.ABORT, Stream.NONE, 1.0) is Ending.DISARM_ON_THE_STAND
    assert end.update(Phase.ABORT, Stream.POSITION, 10.0) is None  # the hold's clock starts here
    assert end.update(Phase.ABORT, Stream.POSITION, 11.9) is None
    assert end.update(Phase.ABORT, Stream.POSITION, 12.0) is Ending.HAND_OVER_TO_PX4


def test_ground_disarms_only_on_the_stand():
    assert disarm_on_the_stand(True, False, False, True) and disarm_on_the_stand(True, False, None, None)
    assert not disarm_on_the_stand(False, False, False, True)  # never armed by the mission
    assert not disarm_on_the_stand(True, True, False, True)  # it left the stand
    assert not disarm_on_the_stand(True, False, True, True)  # PX4 says in the air
    assert not disarm_on_the_stand(True, False, False, False)  # already disarmed
    assert armed_on_the_stand(False, False, True) and not armed_on_the_stand(True, False, True)
    assert not armed_on_the_stand(False, True, True) and not armed_on_the_stand(False, False, None)


# ------------------------------------------------------------------------------ guards' context
def test_guard_context_holds_only_with_an_estimate_not_falling_away():
    hang = BP + np.array([0.45, 0.0, -0.5])
    kw = dict(armed=True, in_air=True, flight_mode="OFFBOARD", wraps=2.0, target_wraps=0.75, branch=BRANCH,
              sink_rate_max_mps=D.sink_rate_max_mps)
    ctx = guard_context(drone=est(hang), **kw)
    assert ctx.tether_holds and ctx.offboard and ctx.armed and ctx.in_air and ctx.target_wraps == 0.75
    assert not guard_context(drone=None, **kw).tether_holds
    assert not guard_context(drone=est(hang, (0.0, 0.0, -1.0)), **kw).tether_holds
    assert not guard_context(drone=est(hang), **{**kw, "wraps": 0.5}).tether_holds
    assert not guard_context(drone=est(hang), **{**kw, "flight_mode": "HOLD"}).offboard


def test_the_deciders_import_no_framework():
    code = ("import sys\n"
            "import flightstack.mission.phases.takeoff, flightstack.mission.phases.approach, "
            "flightstack.mission.phases.wrapping, flightstack.mission.phases.descent, flightstack.mission.phases.abort\n"
            "print(sorted(m for m in ('asyncio', 'mavsdk', 'zenoh', 'pybullet', 'torch') if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


# ------------------------------------------------------------------------------ the tethered abort
def test_a_tethered_abort_ends_in_its_letdown_after_its_hold():
    end = MissionEnd(2.0)
    assert end.update(Phase.ABORT, Stream.POSITION, 10.0, tethered=True) is None
    assert end.update(Phase.ABORT, Stream.POSITION, 12.0, tethered=True) is Ending.LAND_TETHERED
    assert MissionEnd(2.0).update(Phase.ABORT, Stream.POSITION, 12.0) is None  # the hold starts at the first step
    untethered = MissionEnd(2.0)
    untethered.update(Phase.ABORT, Stream.POSITION, 10.0)
    assert untethered.update(Phase.ABORT, Stream.POSITION, 12.0) is Ending.HAND_OVER_TO_PX4


def test_the_letdown_point_clears_the_branch():
    dist = W.entry_distance_fraction * CFG.tether.length_m
    above = BP + np.array([0.1, 0.0, 0.4])  # over the bar: a vertical letdown would land on it
    p = letdown_point(BRANCH, above, dist, (-1.0, 0.0, 0.0))
    assert p == pytest.approx(BP + np.array([dist, 0.0, 0.4]))  # same height, on its side, clear
    right_above = BP + np.array([0.0, 0.0, 0.5])
    assert letdown_point(BRANCH, right_above, dist, (-1.0, 0.0, 0.0)) == pytest.approx(BP + np.array([-dist, 0.0, 0.5]))
    clear = BP + np.array([-0.8, 0.0, -0.3])  # already clear: stays
    assert letdown_point(BRANCH, clear, dist, (1.0, 0.0, 0.0)) == pytest.approx(clear)


THR_MIN, HOVER = 0.12, 0.265


def _letdown() -> TetheredLetdown:
    return TetheredLetdown(np.array([0.5, 0.0, 2.4]), 0.3, 0.3, 2.0, 0.15, THR_MIN, HOVER, test_thrust_fraction=0.05)


def test_the_letdown_goes_down_at_its_speed_and_never_more_than_its_lead_below():
    ld = _letdown()
    s = ld.update(0.0, (0.5, 0.0, 2.4), (0.0, 0.0, 0.0), True, False)
    assert s.thrust is None and s.end is None and s.velocity == (0.0, 0.0, -0.3)
    s = ld.update(0.5, (0.5, 0.0, 2.3), (0.0, 0.0, -0.2), True, False)  # following: 0.15 m lower
    assert s.setpoint[2] == pytest.approx(2.25)
    for k in range(1, 11):  # the vehicle stopped at 2.3 (the tether): the setpoint stops 0.3 m under it
        s = ld.update(0.5 + 0.5 * k, (0.5, 0.0, 2.3), (0.0, 0.0, 0.0), True, False)
    assert s.setpoint[2] == pytest.approx(2.0) and s.velocity == (0.0, 0.0, 0.0) and s.end is None
    # on the floor, landed by PX4: the disarm
    s = ld.update(9.0, (0.5, 0.0, 0.05), (0.0, 0.0, 0.0), False, False)
    assert s.end is LetdownEnd.ON_THE_GROUND and "PX4 says landed" in s.why
    assert _letdown().update(0.0, (0.5, 0.0, 0.05), (0.0, 0.0, 0.0), True, False).end is None  # not landed yet


def _held(ld: TetheredLetdown, t0: float, t1: float, agrees: bool = True, vz=lambda t: 0.0):
    s = None
    for t in np.arange(t0, t1 + 1e-9, 0.02):
        s = ld.update(float(t), (0.5, 0.0, 2.3), (0.0, 0.0, vz(t)), True, agrees)
    return s


def test_a_held_vehicle_is_load_tested_before_the_kill():
    ld = _letdown()
    _held(ld, 0.0, 1.0)  # the setpoint on its way to its lead
    start = None
    for t in np.arange(1.02, 3.5, 0.02):  # held 2 s with the check agreeing: the load test starts
        s = ld.update(float(t), (0.5, 0.0, 2.3), (0.0, 0.0, 0.0), True, True)
        start = start or (s if s.notice else None)
    assert start is not None and "load test" in start.notice and start.thrust == pytest.approx(THR_MIN)
    t = ld.test_t0
    # held from when the setpoint reached its lead, to a centimetre (2.4 m down to 2.3 - 0.3 at
    # 0.3 m/s), then 2 s
    assert t == pytest.approx(0.39 / 0.3 + 2.0, abs=0.03)
    s = _held(ld, t + 0.02, t + 0.75)  # the thrust ramps from PX4's least towards 5 % of hover (this letdown's)
    assert 0.05 * HOVER < s.thrust < THR_MIN and s.end is None
    s = _held(ld, t + 0.77, t + 2.6)
    assert s.end is LetdownEnd.HANGS and s.thrust == pytest.approx(0.05 * HOVER) and ld.caught == 0
    # no test while the perch check disagrees
    ld = _letdown()
    s = _held(ld, 0.0, 6.0, agrees=False)
    assert ld.test_t0 is None and s.thrust is None and s.end is None


def test_a_wrap_that_gives_way_in_the_load_test_is_caught_and_lowered_on():
    ld = _letdown()
    _held(ld, 0.0, 3.5)
    t = ld.test_t0
    assert t is not None
    # sinking on the sliding wrap: the runner's perch check says so (paying out, or falling)
    s = ld.update(t + 0.5, (0.5, 0.0, 2.25), (0.0, 0.0, -0.4), True, False)
    assert s.thrust is None and s.end is None and "caught" in s.notice and ld.caught == 1
    assert s.setpoint == pytest.approx(np.array([0.5, 0.0, 2.25]))  # position control where it is
    s = ld.update(t + 0.52, (0.5, 0.0, 2.25), (0.0, 0.0, -0.1), True, True)
    assert s.thrust is None and s.velocity == (0.0, 0.0, -0.3)  # lowering on
    # held again after the catch: another test
    _held(ld, t + 0.54, t + 4.5)
    assert ld.test_t0 is not None and ld.test_t0 > t + 0.54 and ld.caught == 1


def test_a_swing_in_the_letdown_s_load_test_is_settling_and_the_hold_starts_again():
    """The test's falling thrust starts a swing: the perch check's only disagreement then is the
    still signal (``only_settling``). Settling within ``test_settle_s`` the hold starts again and
    the kill waits for a full hold; settling past it, or any other disagreement, is a catch."""
    ld = TetheredLetdown(np.array([0.5, 0.0, 2.4]), 0.3, 0.3, 2.0, 0.15, THR_MIN, HOVER, test_thrust_fraction=0.05,
                         test_settle_s=1.5)
    _held(ld, 0.0, 3.5)
    t = ld.test_t0
    assert t is not None
    pos, vel = (0.5, 0.0, 2.3), (0.0, 0.0, 0.0)
    for dt in np.arange(0.02, 2.0, 0.02):  # swinging from 1.0 to 2.0 s into the test: settling
        swinging = 1.0 <= dt < 2.0
        s = ld.update(t + float(dt), pos, vel, True, not swinging, settling=swinging)
        assert s.end is None and s.thrust is not None and not s.notice, (dt, s)
    assert ld.caught == 0 and ld.test_t0 == t  # the same test, its thrust still the test's
    s = _held(ld, t + 2.0, t + 2.9)  # agreeing again since 2.0 s: not yet a full hold (1 s)
    assert s.end is None
    s = _held(ld, t + 2.92, t + 3.1)
    assert s.end is LetdownEnd.HANGS  # ramp and hold are over and it has agreed a full hold
    # still swinging past the settle (ramp 1.5 + hold 1.0 + settle 1.5 = 4 s): a catch
    ld = TetheredLetdown(np.array([0.5, 0.0, 2.4]), 0.3, 0.3, 2.0, 0.15, THR_MIN, HOVER, test_thrust_fraction=0.05,
                         test_settle_s=1.5)
    _held(ld, 0.0, 3.5)
    t = ld.test_t0
    for dt in np.arange(0.02, 4.1, 0.02):
        s = ld.update(t + float(dt), pos, vel, True, False, settling=True)
        if s.notice:
            break
    assert "caught" in s.notice and ld.caught == 1 and float(dt) == pytest.approx(4.0, abs=0.03)
    # settling not allowed (the default 0 s): the swing is a catch at once
    ld = _letdown()
    _held(ld, 0.0, 3.5)
    s = ld.update(ld.test_t0 + 0.5, pos, vel, True, False, settling=True)
    assert "caught" in s.notice and ld.caught == 1


def test_still_on_the_floor_without_px4_s_landed_is_the_end_too():
    """The tether's pull can keep PX4's thrust above its land detector's: a vehicle still on the
    floor for a second is landed all the same (the runner then kills it there, which drops
    nothing)."""
    ld = _letdown()
    assert ld.update(0.0, (0.5, 0.0, 0.05), (0.2, 0.0, 0.0), True, False).end is None
    s = ld.update(0.5, (0.5, 0.0, 0.05), (0.1, 0.0, 0.05), True, False)
    assert s.end is None
    s = ld.update(1.0, (0.5, 0.0, 0.05), (0.1, 0.0, 0.05), True, False)
    assert s.end is LetdownEnd.ON_THE_GROUND and "still on the floor" in s.why
    moving = _letdown()
    for t in np.arange(0.0, 2.0, 0.1):  # dragged along the floor by the tether: not an end
        s = moving.update(float(t), (0.5 + 0.05 * t, 0.0, 0.05), (0.5, 0.0, 0.0), True, False)
    assert s.end is None
