"""The perch check's sub-signals and their combination, and the descent decider's no-kill path,
on constructed inputs."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from flightstack.adapters.estimator import Estimate
from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.core.wraps import BranchAxis
from flightstack.mission.health import LatencyMonitor
from flightstack.mission.inputs import MocapHealth, StepInputs, guard_context
from flightstack.mission.phases.descent import Descent, approach_direction, confirm_window
from flightstack.mission.phases.perch_check import PerchCheck, PerchCheckSettings, capstan_turns, vertical_tether_pull
from flightstack.mission.state_machine import Event, Phase, StateMachine
from flightstack.planning.planner import make_plan, scripted_policy

CFG = load_config(CONFIG_DIR / "nominal.toml")
D = CFG.descent
BRANCH = BranchAxis.from_point_axis(CFG.branch.position_m, CFG.branch.axis)
BP = np.asarray(CFG.branch.position_m, float)
G = CFG.sim.gravity_mps2
M = CFG.vehicle.mass_kg + CFG.tether.mass_kg
HANG = BP + np.array([0.45, 0.0, -0.6])  # below the bar, within the tether's reach
T_HANG = 0.55 * CFG.total_mass_kg * G  # thrust at the hang-still end (N)
DT = 0.01


def est(pos, vel=(0.0, 0.0, 0.0)) -> Estimate:
    return Estimate("drone", 0.0, tuple(map(float, pos)), tuple(map(float, vel)), (1.0, 0.0, 0.0, 0.0), 100.0, 0.02)


def check() -> PerchCheck:
    return PerchCheck(PerchCheckSettings.from_config(CFG), BRANCH, M, G)


def fly(pc: PerchCheck, t0: float, t1: float, *, pos=HANG, vz=lambda t: 0.0, wraps=lambda t: 2.0,
        thrust=T_HANG, latency=0.015):
    """Steps from t0 to t1 (DT apart); the last step's signals."""
    sig = None
    for t in np.arange(t0, t1 + DT / 2, DT):
        p = np.asarray(pos(t) if callable(pos) else pos, float)
        sig = pc.update(float(t), est(p, (0.0, 0.0, vz(t))), wraps(t), 0.75, thrust, 0.0, latency)
    return sig


def test_vertical_pull_is_zero_in_a_fall_and_the_deficit_when_still():
    # falling under its own thrust: a_z = T/m - g, nothing pulls
    assert vertical_tether_pull(M, G, T_HANG / M - G, T_HANG, 0.0) == pytest.approx(0.0, abs=1e-12)
    assert vertical_tether_pull(M, G, 0.0, T_HANG, 0.0) == pytest.approx(M * G - T_HANG)
    tilt = math.radians(20.0)
    assert vertical_tether_pull(M, G, 0.0, T_HANG, tilt) == pytest.approx(M * G - T_HANG * math.cos(tilt))


def test_a_steady_hang_is_confirmed_after_the_agreement_time_only():
    pc = check()
    first = fly(pc, 0.0, 0.0)
    assert first.tension_n is None and not first.taut and not first.confirmed  # no acceleration yet
    s = fly(pc, DT, D.perch_wrap_window_s)  # every window covered now: all agree, from here
    assert s.agree and not s.confirmed and s.disagreement() == ""
    s = fly(pc, D.perch_wrap_window_s + DT, D.perch_wrap_window_s + D.perch_agree_s - 2 * DT)
    assert s.agree and not s.confirmed
    s = fly(pc, D.perch_wrap_window_s + D.perch_agree_s - DT, D.perch_wrap_window_s + D.perch_agree_s + DT)
    assert s.confirmed and s.tension_n == pytest.approx(M * G - T_HANG)
    assert s.height_m == pytest.approx(-0.6) and s.distance_m == pytest.approx(math.hypot(0.45, 0.6))


def test_a_hang_whose_live_count_swings_is_confirmed_when_the_vehicle_is_still():
    # +-0.2 turn on the live count over a 1.25 s period, the vehicle itself at +-0.1 m/s
    w = 2 * math.pi / 1.25
    s = fly(check(), 0.0, 2.5, vz=lambda t: 0.1 * math.sin(w * t), wraps=lambda t: 6.2 + 0.2 * math.sin(w * t))
    assert s.confirmed and s.wrap_drift == pytest.approx(0.4, abs=0.01)


def test_a_vehicle_swinging_on_a_holding_cord_is_not_killed():
    """Undamped, every nominal mission reached the kill swinging +-0.4 m at up to 1.4 m/s; at 25 ms
    of latency one such kill (0.8 m/s, 1.9 turns, load test passed) lost the cord after the vehicle
    turned over. A swing at the missions' 0.5 m/s peak of vertical speed alone says no."""
    w = 2 * math.pi / 1.25
    rel = HANG - BP
    tangent = np.array([-rel[2], 0.0, rel[0]]) / np.linalg.norm(rel)  # along the swing's circle
    pc = check()
    sig = None
    for t in np.arange(0.0, 2.5 + DT / 2, DT):
        sig = pc.update(float(t), est(HANG, 0.8 * math.cos(w * t) * tangent), 2.0, 0.75, T_HANG, 0.0, 0.015)
        assert not sig.confirmed  # still only for 0.15 s at each end of the swing: never for agree_s
    assert not sig.still and sig.speed_mps == pytest.approx(0.8) and "swinging at 0.80 m/s" in sig.disagreement()
    assert sig.taut and sig.below_branch and sig.wraps_steady and sig.fresh


def test_a_bounce_on_the_cord_is_no_swing():
    """Closed loop, a cord of four turns bounces the vehicle +-3 cm along it at up to 0.4 m/s as
    the load test takes the thrust away: motion away from the axis, which the payout and fall
    signals judge, not a swing."""
    w = 2 * math.pi / 0.35
    radial = (HANG - BP) / np.linalg.norm(HANG - BP)
    pc = check()
    for t in np.arange(0.0, 2.5 + DT / 2, DT):
        s = pc.update(float(t), est(HANG, 0.4 * math.sin(w * t) * radial), 2.0, 0.75, T_HANG, 0.0, 0.015)
        assert s.still and s.speed_mps == pytest.approx(0.0, abs=1e-9)


def test_a_fall_at_the_kill_the_missions_showed_is_refused_on_three_signals():
    # the defect: 0.2 m above the bar, sinking at 1.4 m/s and speeding up (a_z = T/m - g)
    pc = check()
    az = T_HANG / M - G
    s = fly(pc, 0.0, 1.0, pos=lambda t: BP + np.array([0.3, 0.0, 0.2]), vz=lambda t: -1.4 + az * (t - 1.0))
    assert not s.taut and s.tension_n == pytest.approx(0.0, abs=1e-6)
    assert not s.not_falling and not s.below_branch and s.wraps_steady and s.fresh and not s.confirmed
    words = s.disagreement()
    assert "not taut" in words and "vertical speed -1.40" in words and "+0.20 m above the branch" in words


@pytest.mark.parametrize("kw, word", [
    ({"vz": lambda t: -(D.perch_fall_vz_mps + 0.05)}, "vertical speed"),  # a steady sink (taut, not hanging)
    ({"vz": lambda t: D.perch_rise_vz_mps + 0.05}, "vertical speed"),  # rising fast
    ({"pos": BP + np.array([0.45, 0.0, D.perch_level_margin_m + 0.02])}, "above the branch"),
    ({"pos": BP + np.array([0.0, 0.0, -(CFG.tether.length_m + 0.025 + D.perch_reach_margin_m + 0.05)])},
     "from it"),  # farther than the tether reaches: not on it
    ({"pos": lambda t: HANG + np.array([0.0, 0.0, -0.05 * t])}, "paying out"),  # the cord slides out 5 cm/s
    ({"wraps": lambda t: 2.0 - t}, "turns apart"),  # slipping a turn a second
    ({"wraps": lambda t: 2.0 + 0.5 * math.sin(2 * math.pi * t / 1.25)}, "turns apart"),  # a whole turn apart
    ({"wraps": lambda t: 0.7}, "wraps 0.70"),  # under the need
    ({"thrust": M * G}, "not taut"),  # the thrust carries it all: the tether is slack
    ({"latency": None}, "latency unmeasured"),
    ({"latency": D.perch_latency_max_s + 0.01}, "latency 60.0 ms"),
])
def test_each_signal_alone_blocks_the_kill(kw, word):
    s = fly(check(), 0.0, 2.5, **kw)
    assert not s.agree and not s.confirmed and word in s.disagreement()
    assert fly(check(), 0.0, 2.5).confirmed  # the same steps without that fault confirm


def test_a_wrap_that_unwound_a_turn_since_the_descent_began_is_refused_however_steady_now():
    """The kill that fell in the latency missions (10 ms, seed 11): the wrap slid from 5.16 turns
    to 3.21 over the descent, steady over the last seconds; the hangs lost at most 0.76."""
    pc = check()
    lost = D.perch_unwound_max_turns + 0.2
    # from 5 turns, sliding down over 3 s, then steady for 2 s: every short window agrees
    s = fly(pc, 0.0, 5.0, wraps=lambda t: 5.0 - lost * min(t, 3.0) / 3.0)
    assert s.wrap_drift == pytest.approx(0.0) and s.unwound == pytest.approx(lost)
    assert not s.wraps_steady and not s.confirmed and "below their peak" in s.disagreement()
    # the same slide by less than the limit confirms
    s = fly(check(), 0.0, 5.0, wraps=lambda t: 5.0 - 0.8 * min(t, 3.0) / 3.0)
    assert s.confirmed and s.unwound == pytest.approx(0.8)


def test_a_disagreement_restarts_the_agreement_time():
    pc = check()
    t = D.perch_wrap_window_s + D.perch_agree_s + DT
    assert fly(pc, 0.0, t).confirmed
    fly(pc, t + DT, t + DT, latency=None)
    assert not fly(pc, t + 2 * DT, t + D.perch_agree_s - DT).confirmed
    assert fly(pc, t + D.perch_agree_s, t + D.perch_agree_s + 2 * DT).confirmed


# ------------------------------------------------------------------------------ the descent decider
FRESH = MocapHealth(age_s=0.02, non_finite=0, latency_s=0.015)
TR = make_plan(scripted_policy(CFG), CFG).trajectory


def descent() -> Descent:
    ds = Descent(CFG, BRANCH, approach_direction(TR), CFG.hover_thrust_fraction, math.radians(CFG.start.yaw_deg))
    ds.start(0.0)
    return ds


def step(ds: Descent, t: float, pos, vel=(0.0, 0.0, 0.0), wraps: float = 2.0, latency: float | None = 0.015):
    h = MocapHealth(age_s=0.02, non_finite=0, latency_s=latency)
    e = est(pos, vel)
    return ds.update(StepInputs(now=t, t_phase=0.0, drone=e, wraps=wraps, hold=np.asarray(pos, float),
                                mocap={"drone": h, "weight": FRESH}, flight_mode="OFFBOARD", drone_now=e))


def test_the_kill_needs_the_law_s_end_the_check_and_the_load_test():
    ds = descent()
    events = [(t, step(ds, t, HANG)) for t in np.arange(0.0, 12.0, DT)]
    fired = [(t, o) for t, o in events if o.event is not None]
    t, out = fired[0]
    assert out.event is Event.DESCENT_DONE
    # the check agreed long before; the law's hang-still end (0.55 T_hover at 4.5 s + 0.5 s) starts
    # the load test, and the kill comes after its ramp and hold
    law_end = D.hold_s + (D.thrust_hold_fraction - D.still_thrust_fraction) / 0.1 + D.still_s
    started = [t for t, o in events if o.notice and "load test" in o.notice]
    assert started and started[0] == pytest.approx(law_end, abs=0.03)
    assert t == pytest.approx(law_end + D.load_test_ramp_s + D.load_test_hold_s, abs=0.03)
    assert out.reason.startswith("hanging still") and "load test: the tether carried it" in out.reason
    assert ds.last.thrust_fraction == pytest.approx(D.load_test_fraction)  # the kill comes from the test's thrust
    assert ds.confirmed


def test_a_wrap_that_slides_in_the_load_test_is_a_health_failure_not_a_kill():
    ds = descent()
    events = []
    for t in np.arange(0.0, 12.0, DT):
        # held until the test is half way down its ramp, then the cord slides out at 5 cm/s
        slide = 0.0 if ds.test_t0 is None else max(0.0, t - ds.test_t0 - D.load_test_ramp_s / 2)
        o = step(ds, t, HANG + np.array([0.0, 0.0, -0.05 * slide]))
        events.append((t, o))
        if o.event is not None:
            break
    t, out = events[-1]
    assert out.event is Event.HEALTH_FAILED and out.reason.startswith("load test failed")
    assert "paying out" in out.reason and "no kill" in out.reason
    # a slide that does not stop is given the settle time, no more
    assert t - ds.test_t0 == pytest.approx(D.load_test_ramp_s + D.load_test_hold_s + D.load_test_settle_s, abs=DT)
    assert f"still {D.load_test_settle_s:g} s after the test's hold" in out.reason


def _load_test_with_a_slide(speed_mps: float, for_s: float, wraps_lost: float = 0.0):
    """A descent whose cord pays out at ``speed_mps`` for ``for_s`` from half way down the load
    test's ramp (and gives back ``wraps_lost`` turns meanwhile), then holds: its events."""
    ds = descent()
    events = []
    for t in np.arange(0.0, 16.0, DT):
        u = 0.0 if ds.test_t0 is None else min(for_s, max(0.0, t - ds.test_t0 - D.load_test_ramp_s / 2))
        o = step(ds, t, HANG + np.array([0.0, 0.0, -speed_mps * u]), wraps=2.5 - wraps_lost * u / for_s)
        events.append((t, o))
        if o.event is not None:
            break
    return ds, events


def test_a_cord_that_beds_in_under_the_load_and_then_holds_is_killed_after_a_full_hold():
    # 4 cm paid out in 0.8 s (the turns tightening round the bar, 0.4 turns), then it holds
    ds, events = _load_test_with_a_slide(0.05, 0.8, wraps_lost=0.4)
    t, out = events[-1]
    assert out.event is Event.DESCENT_DONE and "load test: the tether carried it" in out.reason
    paid_cm = float(re.search(r"\(([+-][0-9.]+) cm from the branch since the test began\)", out.reason).group(1))
    assert 2.0 < paid_cm <= 4.0  # 4 cm down, the hang point beside the axis: 3.2 cm farther from it
    # the hold at the test's thrust counts from when the payout stopped showing, not from the ramp's end
    paying = [tt for tt, o in events if o.log and o.log[0][1]["perch"]["holding_length"] is False
              and ds.test_t0 is not None and tt > ds.test_t0]
    assert paying and t >= paying[-1] + D.load_test_hold_s - DT
    assert t > ds.test_t0 + D.load_test_ramp_s + D.load_test_hold_s


def test_a_cord_that_gives_back_turns_in_the_load_test_is_no_bedding_in():
    # the same payout, but the wrap count falls 1.5 turns: unwound, a health failure at once
    ds, events = _load_test_with_a_slide(0.05, 0.8, wraps_lost=1.5)
    t, out = events[-1]
    assert out.event is Event.HEALTH_FAILED and "below their peak" in out.reason and "still" not in out.reason


def _load_test_with_a_count(jump_at: float, wraps) -> list:
    """A descent held still below the bar whose wrap count is ``wraps(u)``, ``u`` the time since
    ``jump_at`` s into the load test (0 before): its events."""
    ds = descent()
    events = []
    for t in np.arange(0.0, 16.0, DT):
        u = None if ds.test_t0 is None else t - ds.test_t0 - jump_at
        o = step(ds, t, HANG, wraps=2.0 if u is None or u < 0.0 else wraps(u))
        events.append((t, o, ds.test_t0))
        if o.event is not None:
            break
    return events


def test_a_count_that_winds_on_a_turn_in_the_load_test_settles_and_is_killed_after_a_full_hold():
    """The weight resting on the bar flips over it as the thrust comes down: the count rises a
    turn at once and stays there. Settling, not a failure: the kill comes once the count's window
    is steady again and the hold has run in full."""
    jump = D.load_test_ramp_s - 0.2
    events = _load_test_with_a_count(jump, lambda u: 3.0)
    t, out, t0 = events[-1]
    assert out.event is Event.DESCENT_DONE and "load test: the tether carried it" in out.reason
    assert t >= t0 + jump + D.perch_wrap_window_s + D.load_test_hold_s - 2 * DT
    winding = [o.log[0][1]["perch"]["winding_on"] for tt, o, _ in events if o.log and tt > t0 + jump]
    assert winding[0] is True and winding[-1] is False


def test_a_count_that_rises_and_falls_back_in_the_load_test_is_a_failure():
    """A turn up and back down within the window (a weight swinging round the bar and back): the
    count fell from the window's highest, no rise: the load test fails at once."""
    jump = D.load_test_ramp_s - 0.2
    events = _load_test_with_a_count(jump, lambda u: 3.0 if u < 0.3 else 2.0)
    t, out, t0 = events[-1]
    assert out.event is Event.HEALTH_FAILED and out.reason.startswith("load test failed")
    assert "turns apart" in out.reason and t < t0 + jump + 0.3 + 2 * DT + 0.05


def test_no_kill_when_the_law_ends_on_a_fall_then_a_hold():
    ds = descent()
    fall = BP + np.array([0.2, 0.0, 0.15])  # inside the clearance, above the bar
    thrusts, notices, out = [], [], None
    for t in np.arange(0.0, 0.4, DT):
        out = step(ds, t, fall, (0.0, 0.0, -1.0 - 3.0 * t))
        thrusts.append(ds.last.thrust_fraction)
        notices += [out.notice] if out.notice else []
        assert out.event is None
    assert ds.law_done_at == pytest.approx(0.0) and "no kill" in notices[0] and "above the branch" in notices[0]
    assert set(thrusts) == {D.thrust_hold_fraction}  # the law's output held where it ended
    ds2 = descent()
    # the same, run on to the confirm timeout: a health failure (the table's position hold); held
    # at the law's 0.70 T_hover, above the land detector's thrust, the window is the longer one
    last = None
    window = D.perch_confirm_hover_timeout_s
    for t in np.arange(0.0, window + 2 * DT, DT):
        last = step(ds2, t, fall, (0.0, 0.0, -0.1))  # slow, but above the bar: never a perch
        if last.event is not None:
            break
    assert last.event is Event.HEALTH_FAILED and last.reason.startswith(f"perch not confirmed {window:g} s after")
    assert t == pytest.approx(window, abs=DT) and window > D.perch_confirm_timeout_s
    sm = StateMachine(phase=Phase.DESCENT)
    ctx = guard_context(armed=True, in_air=True, flight_mode="OFFBOARD", wraps=2.0, target_wraps=0.75,
                        drone=est(fall), branch=BRANCH, sink_rate_max_mps=D.sink_rate_max_mps, perch_confirmed=False)
    st = sm.handle(Event.HEALTH_FAILED, ctx, last.reason)
    assert st.next is Phase.ABORT and st.commands[0].value == "hold_position"


def test_the_confirm_window_is_short_only_where_px4_s_land_detector_could_disarm():
    assert D.thrust_hold_fraction > D.still_thrust_fraction  # the law's hold is above the detector's thrust
    assert confirm_window(D, D.thrust_hold_fraction) == D.perch_confirm_hover_timeout_s
    assert confirm_window(D, D.still_thrust_fraction) == D.perch_confirm_timeout_s
    assert confirm_window(D, 0.3) == D.perch_confirm_timeout_s
    # a law held at low thrust (its hold configured at 0.5 T_hover) gives up after the short window
    cfg = CFG.replace(descent={"thrust_hold_fraction": 0.5})
    ds = Descent(cfg, BRANCH, approach_direction(TR), cfg.hover_thrust_fraction, math.radians(cfg.start.yaw_deg))
    ds.start(0.0)
    fall = BP + np.array([0.2, 0.0, 0.15])
    fired = [(t, o) for t, o in ((t, step(ds, t, fall, (0.0, 0.0, -0.1))) for t in np.arange(0.0, 3.0, DT))
             if o.event is not None]
    t, out = fired[0]
    assert out.event is Event.HEALTH_FAILED and out.reason.startswith("perch not confirmed 1.5 s after")
    assert t == pytest.approx(D.perch_confirm_timeout_s, abs=DT)


def test_the_guard_refuses_the_kill_without_the_check():
    kw = dict(armed=True, in_air=True, flight_mode="OFFBOARD", wraps=2.0, target_wraps=0.75, drone=est(HANG),
              branch=BRANCH, sink_rate_max_mps=D.sink_rate_max_mps)
    assert guard_context(**kw).tether_holds and guard_context(**kw, perch_confirmed=True).tether_holds
    ctx = guard_context(**kw, perch_confirmed=False)
    assert not ctx.tether_holds
    st = StateMachine(phase=Phase.DESCENT).handle(Event.DESCENT_DONE, ctx)
    assert st.next is Phase.ABORT and "kill" not in [c.value for c in st.commands]


def test_latency_monitor_feeds_the_check_its_bound():
    m = LatencyMonitor(0.2)
    for k in range(30):
        m.on_step(k * DT, 0.06)
    assert m.latency(0.29) == pytest.approx(0.06) and m.latency(0.29) > D.perch_latency_max_s
    assert "latency 60.0 ms" in fly(check(), 0.0, 1.0, latency=m.latency(0.29)).disagreement()


def test_a_load_test_configured_off_kills_at_the_law_s_end():
    cfg = CFG.replace(descent={"load_test_ramp_s": 0.0, "load_test_hold_s": 0.0})
    ds = Descent(cfg, BRANCH, approach_direction(TR), cfg.hover_thrust_fraction, math.radians(cfg.start.yaw_deg))
    ds.start(0.0)
    fired = [(t, o) for t, o in ((t, step(ds, t, HANG)) for t in np.arange(0.0, 8.0, DT)) if o.event is not None]
    t, out = fired[0]
    law_end = D.hold_s + (D.thrust_hold_fraction - D.still_thrust_fraction) / 0.1 + D.still_s
    assert out.event is Event.DESCENT_DONE and "no load test" in out.reason
    assert t == pytest.approx(law_end, abs=0.03)


def test_fewer_turns_than_friction_can_hold_are_no_perch():
    """The capstan count: the nominal vehicle and tether (0.233 kg) against the 10 g weight on a
    bar of friction 0.3 hold by friction from ln(23.3) / (2 pi 0.3) = 1.67 turns, and the check asks
    that for 1.25 times their weight (1.79 turns); a hang that agrees on every other signal with 1.5
    turns is not confirmed, and says why."""
    # the count for 1.25 times the vehicle and tether's weight: 1.67 turns static, 1.79 asked
    static = capstan_turns(0.233, 0.01, 0.3)
    assert static == pytest.approx(1.6703, abs=1e-4)
    assert PerchCheckSettings.from_config(CFG).wraps_min == pytest.approx(capstan_turns(1.25 * 0.233, 0.01, 0.3))
    assert PerchCheckSettings.from_config(CFG).wraps_min == pytest.approx(static + math.log(1.25) / (2 * math.pi * 0.3))
    # a lab-family kill at 1.69 turns of a 10.6 g weight (1.03 x its static count) unwound after the
    # kill: the margin refuses it
    lab = CFG.replace(weight={"mass_kg": 0.0106})
    assert capstan_turns(0.233, 0.0106, 0.3) < 1.69 < PerchCheckSettings.from_config(lab).wraps_min
    assert capstan_turns(0.233, 0.01, 0.3) == pytest.approx(math.log(23.3) / (2 * math.pi * 0.3))
    assert capstan_turns(0.01, 0.02, 0.3) == 0.0 and capstan_turns(0.233, 0.01, 0.0) == math.inf
    t = D.perch_wrap_window_s + D.perch_agree_s + DT
    few = fly(check(), 0.0, t, wraps=lambda _t: 1.5)
    assert not few.confirmed and not few.wraps_steady and "wraps 1.50 (at least 1.79)" in few.disagreement()
    assert not fly(check(), 0.0, t, wraps=lambda _t: 1.75).confirmed  # above the static count, in the margin
    assert fly(check(), 0.0, t, wraps=lambda _t: 1.8).confirmed


def _load_test_with_a_swing(peak_mps: float, for_s: float):
    """A descent whose vehicle swings (velocity along the swing's circle, at ``peak_mps``) for
    ``for_s`` from half way down the load test's ramp, then hangs still: its events."""
    ds = descent()
    rel = HANG - BP
    tangent = np.array([-rel[2], 0.0, rel[0]]) / np.linalg.norm(rel)
    events = []
    for t in np.arange(0.0, 18.0, DT):
        u = None if ds.test_t0 is None else t - ds.test_t0 - D.load_test_ramp_s / 2
        v = peak_mps * tangent if u is not None and 0.0 <= u < for_s else np.zeros(3)
        o = step(ds, t, HANG, tuple(v))
        events.append((t, o))
        if o.event is not None:
            break
    return ds, events


def test_a_swing_the_load_test_starts_delays_the_kill_until_the_vehicle_is_still():
    # 0.4 m/s for 0.8 s, the swing the test's falling thrust starts: the hold starts again after it
    ds, events = _load_test_with_a_swing(0.4, 0.8)
    t, out = events[-1]
    assert out.event is Event.DESCENT_DONE
    swinging = [tt for tt, o in events if o.log and o.log[0][1]["perch"]["still"] is False and tt > ds.test_t0]
    assert swinging and t >= swinging[-1] + D.load_test_hold_s - DT  # the hold counted from the swing's end


def test_a_swing_that_outlasts_the_settle_time_is_no_kill():
    ds, events = _load_test_with_a_swing(0.4, 20.0)
    t, out = events[-1]
    assert out.event is Event.HEALTH_FAILED and "swinging at 0.40 m/s" in out.reason and "still" in out.reason
    assert t == pytest.approx(ds.test_t0 + D.load_test_ramp_s + D.load_test_hold_s + D.load_test_settle_s, abs=2 * DT)


def test_one_load_test_verdict_for_the_descent_and_the_letdown():
    from flightstack.mission.phases.perch_check import load_test_verdict

    v = lambda now, since, agrees, settling=False, settle=1.5: load_test_verdict(now, 10.0, since, agrees, settling, 1.5, 1.0, settle)
    assert v(10.5, None, True) == ("on", 10.5)  # agreeing, in the ramp
    assert v(12.49, 10.5, True)[0] == "on" and v(12.5, 10.5, True) == ("held", 10.5)  # ramp 1.5 + hold 1.0
    assert v(12.0, 10.5, False) == ("failed", None)  # a disagreement that is not settling
    assert v(12.0, 10.5, False, settling=True) == ("on", None)  # settling: the hold starts again
    assert v(13.0, 12.1, True)[0] == "on" and v(13.1, 12.1, True)[0] == "held"  # a full hold after it
    assert v(14.0, None, False, settling=True) == ("settled_out", None)  # past ramp, hold and settle (4 s)
    assert v(10.5, None, False, settling=True, settle=0.0) == ("failed", None)  # 0: no settling
