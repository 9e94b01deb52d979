"""The attitude-tension descent: thrust profile, tilt law, direction, tension, end criteria."""

from __future__ import annotations

import math

import pytest

from flightstack.core.config import load_config, CONFIG_DIR
from flightstack.mission.descent import (
    DescentController,
    attitude_for,
    branch_clearance,
    descent_entry_point,
    speed_from_branch,
    pull_direction,
    swing_damped_attitude,
    swing_damped_thrust,
    swing_velocity,
    tension_estimate,
    tether_holds,
    thrust_fraction_at,
    tilt_for_tension,
)
from flightstack.core.frames import rotate
from flightstack.core.wraps import BranchAxis

CFG = load_config(CONFIG_DIR / "nominal.toml")
BRANCH = BranchAxis.from_point_axis((0.0, 0.0, 2.7), (0.0, 1.0, 0.0))


def test_thrust_profile_hold_then_ramp_paper_numbers():
    f = lambda t, ext=True: thrust_fraction_at(t, 0.70, 0.30, 3.0, 4.0, ext)
    assert f(0.0) == f(2.99) == 0.70
    assert f(5.0) == pytest.approx(0.50)
    assert f(7.0) == pytest.approx(0.30)
    assert f(8.2) == pytest.approx(0.18)  # the extended ramp reaches the low-thrust level
    assert f(9.0, ext=False) == 0.30
    assert f(100.0) == 0.0


def test_tilt_law_arccos_and_limit():
    m, g = 0.233, 9.81
    T = 0.7 * 0.243 * g
    # F_ref below the deficit: no tilt needed, tether already carries more than F_ref
    assert tilt_for_tension(m, g, 0.5, T, math.radians(25)) == 0.0
    # arg inside (0,1): exact arccos
    fref = m * g - T * math.cos(math.radians(10))
    assert tilt_for_tension(m, g, fref, T, math.radians(25)) == pytest.approx(math.radians(10))
    # large F_ref: limited to 25 deg
    assert tilt_for_tension(m, g, 2.0, T, math.radians(25)) == pytest.approx(math.radians(25))
    assert tilt_for_tension(m, g, 1.0, 0.0, 1.0) == 0.0


def test_tension_estimate_matches_balance():
    m, g, T, phi = 0.233, 9.81, 1.5, math.radians(20)
    F = tension_estimate(m, g, T, phi)
    assert F == pytest.approx(m * g - T * math.cos(phi))
    # consistency: the tilt for F as reference gives phi back
    assert tilt_for_tension(m, g, F, T, math.radians(25)) == pytest.approx(phi)


def test_pull_direction_points_away_from_branch_and_fallback():
    d = pull_direction(BRANCH, (-0.6, 0.3, 2.2), (-1.0, 0.0, 0.0))
    assert d == pytest.approx((-1.0, 0.0, 0.0))
    d = pull_direction(BRANCH, (0.4, 0.0, 3.0), (-1.0, 0.0, 0.0))
    assert d == pytest.approx((1.0, 0.0, 0.0))
    # straight below the bar: the approach direction
    assert pull_direction(BRANCH, (0.0, 0.0, 2.0), (-1.0, 0.0, 0.0)) == pytest.approx((-1.0, 0.0, 0.0))


def test_attitude_leans_thrust_axis_along_direction_with_heading_kept():
    tilt, yaw = math.radians(25), math.pi
    q = attitude_for((-1.0, 0.0, 0.0), tilt, yaw)
    z_b = rotate(q, (0.0, 0.0, 1.0))
    assert z_b == pytest.approx((-math.sin(tilt), 0.0, math.cos(tilt)), abs=1e-9)
    x_b = rotate(q, (1.0, 0.0, 0.0))
    assert math.atan2(x_b[1], x_b[0]) == pytest.approx(math.pi, abs=1e-9) or abs(math.atan2(x_b[1], x_b[0])) == pytest.approx(math.pi)
    z_b = rotate(attitude_for((0.0, 1.0, 0.0), tilt, 0.3), (0.0, 0.0, 1.0))
    assert z_b == pytest.approx((0.0, math.sin(tilt), math.cos(tilt)), abs=1e-9)


def test_clearance_is_the_gap_between_hull_and_branch():
    # 0.5 m past the bar and 0.45 m above its axis: |(0.5, 0.45)| - radius 0.01 - hull 0.09
    c = branch_clearance(BRANCH, (-0.5, 7.0, 3.15), 0.01, 0.09)  # position along the axis is ignored
    assert c == pytest.approx(math.hypot(0.5, 0.45) - 0.1)
    # any direction about the axis counts the same: below, level, above
    assert branch_clearance(BRANCH, (0.0, 0.0, 2.2), 0.01, 0.09) == pytest.approx(0.4)
    assert branch_clearance(BRANCH, (0.5, 0.0, 2.7), 0.01, 0.09) == pytest.approx(0.4)
    # overlapping the branch: negative
    assert branch_clearance(BRANCH, (0.05, 0.0, 2.7), 0.01, 0.09) < 0.0
    # a sloping branch: the distance from its axis, not from the point
    tilted = BranchAxis.from_point_axis((0.0, 0.0, 2.7), (0.0, 1.0, 1.0))
    assert branch_clearance(tilted, (0.0, 1.0, 4.2), 0.0, 0.0) == pytest.approx(0.5 / math.sqrt(2))


def test_speed_from_branch_is_zero_on_a_swing_and_positive_in_a_fall():
    # swinging on a circle about the axis: no speed away from it, whatever the direction
    assert speed_from_branch(BRANCH, (0.0, 0.0, 2.2), (1.5, 0.0, 0.0)) == pytest.approx(0.0)
    assert speed_from_branch(BRANCH, (-0.3, 0.0, 2.3), (0.8, 0.0, -0.6)) == pytest.approx(0.0)
    # falling straight down below the bar: all of it is away from the axis
    assert speed_from_branch(BRANCH, (0.0, 0.0, 2.2), (0.0, 0.0, -2.0)) == pytest.approx(2.0)
    # climbing towards it from below: negative; along the axis does not count
    assert speed_from_branch(BRANCH, (0.0, 0.0, 2.2), (0.0, 3.0, 1.0)) == pytest.approx(-1.0)


def test_descent_entry_is_level_with_the_branch_on_the_vehicle_side():
    # past the bar (-x side) and above it: the entry is at the axis height, 0.45 m out on -x
    assert descent_entry_point(BRANCH, (-0.4, 0.3, 3.2), 0.45, (-1.0, 0.0, 0.0)) == pytest.approx((-0.45, 0.3, 2.7))
    # short of the bar (+x side): on +x
    assert descent_entry_point(BRANCH, (0.2, 0.0, 3.0), 0.45, (-1.0, 0.0, 0.0)) == pytest.approx((0.45, 0.0, 2.7))
    # straight above the axis: the approach direction decides
    assert descent_entry_point(BRANCH, (0.0, 0.0, 3.2), 0.5, (-1.0, 0.0, 0.0)) == pytest.approx((-0.5, 0.0, 2.7))


def test_descent_entry_is_across_the_bar_from_the_wrap():
    # the vehicle 0.3 m along the bar (+y) from where the weight winds: the entry is at the wrap's
    # place along the axis, still on the vehicle's side, level with the axis
    wrap = (0.015, -0.1, 2.685)
    assert descent_entry_point(BRANCH, (-0.4, 0.2, 3.2), 0.45, (-1.0, 0.0, 0.0), wrap) == pytest.approx((-0.45, -0.1, 2.7))
    # the wrap's place decides only along the axis: its side of the bar does not move the entry
    assert descent_entry_point(BRANCH, (0.2, 0.0, 3.0), 0.45, (-1.0, 0.0, 0.0), (-0.02, 0.4, 2.7)) == pytest.approx((0.45, 0.4, 2.7))


def test_controller_ends_on_low_thrust_with_paper_profile():
    dc = DescentController(CFG, hover_thrust=0.26, yaw=math.pi)
    dc.start(10.0)
    out = None
    t = 10.0
    while t < 30.0:
        out = dc.update(t, (-0.8, 0.0, 3.2))  # 0.85 m clearance: stays above the criterion
        if out.done:
            break
        t += 0.02
    assert out.done and "thrust" in out.done_reason
    assert out.t == pytest.approx(8.7, abs=0.06)  # 3 s + 4 s + 1.2 s + 0.5 s
    assert out.thrust == pytest.approx(out.thrust_fraction * 0.26)
    assert not out.timed_out


def test_controller_ends_on_clearance_first():
    dc = DescentController(CFG, hover_thrust=0.26, yaw=math.pi)
    out = dc.update(0.0, (-0.45, 0.0, 2.7))  # the descent entry: 0.45 - 0.01 - 0.09 = 0.35 m
    assert not out.done and out.thrust_fraction == 0.70 and out.clearance_m == pytest.approx(0.35)
    out = dc.update(1.0, (-0.3, 0.0, 2.6))  # pulled towards the branch: 0.22 m
    assert out.done and "clearance" in out.done_reason


def test_controller_ends_when_the_vehicle_hangs_still_at_low_thrust():
    """Before PX4's land detector takes the hanging vehicle for landed (and disarms it itself)."""
    d = CFG.descent
    dc = DescentController(CFG, hover_thrust=0.26, yaw=math.pi)
    dc.start(0.0)
    below = (0.0, 0.0, 2.1)  # 0.6 m under the bar: clearance 0.5 m, no clearance end
    # still, but at the hold thrust (0.70 > still_thrust_fraction): the descent goes on
    for k in range(100):
        out = dc.update(k * 0.02, below, drone_vel=(0.3, 0.0, 0.1))
    assert not out.done
    # still from the time the ramp passes still_thrust_fraction: done still_s later
    t_low = d.hold_s + (d.thrust_hold_fraction - d.still_thrust_fraction) / (
        (d.thrust_hold_fraction - d.thrust_end_fraction) / d.ramp_s)
    t, out = 2.0, None
    while t < 12.0:
        out = dc.update(t, below, drone_vel=(0.3, 0.0, 0.1))
        if out.done:
            break
        t += 0.02
    assert out.done and "hanging still" in out.done_reason
    assert out.t == pytest.approx(t_low + d.still_s, abs=0.05)
    # swinging fast or sinking is not still: no end from it
    dc.start(0.0)
    for k in range(600):
        out = dc.update(k * 0.02, below, drone_vel=(0.0, 0.0, -0.8 if k % 2 else 0.0))
        assert not (out.done and "still" in out.done_reason)
    # without a velocity (no estimate) the criterion cannot fire
    dc.start(0.0)
    out = dc.update(7.0, below)
    assert not out.done


def test_controller_timeout_without_extension():
    cfg = CFG.replace(descent={"extend_ramp": False, "timeout_s": 9.0})
    dc = DescentController(cfg, hover_thrust=0.26, yaw=math.pi)
    dc.start(0.0)
    out = dc.update(9.5, (-0.8, 0.0, 3.2))
    assert out.timed_out and not out.done


def test_tether_holds_rule():
    assert tether_holds(1.2, 1.0, 0.1, 0.6)
    assert tether_holds(1.2, 1.0, -1.0, 0.6)  # swinging back towards the branch
    assert not tether_holds(0.8, 1.0, 0.0, 0.6)
    assert not tether_holds(1.5, 1.0, 2.0, 0.6)  # falling away from the branch: the wrap slipped


def test_default_tension_reference_gives_a_real_tilt_on_the_nominal_vehicle():
    """0.75 N (the default): the hold phase tilts about 23 deg; the old 0.5 N clipped it to zero."""
    dc = DescentController(CFG, hover_thrust=0.265, yaw=math.pi)
    out = dc.update(0.0, (-0.5, 0.0, 3.2))
    assert CFG.descent.tension_ref_n == 0.75
    assert math.radians(15) < out.tilt < math.radians(25)
    assert out.tension_n == pytest.approx(0.75, abs=1e-6)  # the estimate at the commanded tilt is F_ref
    low = DescentController(CFG.replace(descent={"tension_ref_n": 0.5}), hover_thrust=0.265, yaw=math.pi)
    assert low.update(0.0, (-0.5, 0.0, 3.2)).tilt == 0.0


def test_the_swing_velocity_is_what_moves_the_vehicle_round_the_bar():
    below = (0.0, 0.3, 2.1)  # straight under the axis, 0.6 m
    # at the bottom of the swing all horizontal motion across the bar is swing; along the bar is not
    assert swing_velocity(BRANCH, below, (1.2, 0.7, 0.0)) == pytest.approx((1.2, 0.0, 0.0))
    # moving straight away from the axis (paying out) is not swing
    assert swing_velocity(BRANCH, below, (0.0, 0.0, -0.5)) == pytest.approx((0.0, 0.0, 0.0))
    # at 45 degrees out, the tangent of the circle
    side = (0.6 / math.sqrt(2), 0.0, 2.7 - 0.6 / math.sqrt(2))
    v = swing_velocity(BRANCH, side, (1.0, 0.0, 0.0))
    assert v == pytest.approx((0.5, 0.0, 0.5))


def test_the_damping_leans_the_thrust_against_the_swing_within_the_tilt_limit():
    tilt_max = math.radians(25.0)
    # no lean of its own (thrust vertical), damping along -x: the thrust leans to -x
    d, tilt = swing_damped_thrust((1.0, 0.0, 0.0), 0.0, 1.0, (-0.2, 0.0), tilt_max)
    assert d == pytest.approx((-1.0, 0.0, 0.0)) and tilt == pytest.approx(math.asin(0.2))
    # more damping than the limit allows: the tilt stops at it
    d, tilt = swing_damped_thrust((1.0, 0.0, 0.0), 0.0, 1.0, (-0.9, 0.0), tilt_max)
    assert tilt == pytest.approx(tilt_max)
    # no thrust, or no swing: the law's own lean, unchanged
    assert swing_damped_thrust((1.0, 0.0, 0.0), 0.3, 0.0, (-0.2, 0.0), tilt_max) == ((1.0, 0.0, 0.0), 0.3)
    assert swing_damped_thrust((1.0, 0.0, 0.0), 0.3, 1.0, (0.0, 0.0), tilt_max) == ((1.0, 0.0, 0.0), 0.3)


def test_the_law_damps_a_swing_and_leaves_a_still_vehicle_as_it_was():
    below = (0.0, 0.0, 2.1)
    still = DescentController(CFG, hover_thrust=0.26, yaw=math.pi)
    swinging = DescentController(CFG, hover_thrust=0.26, yaw=math.pi)
    off = DescentController(CFG.replace(descent={"swing_damping_per_s": 0.0}), hover_thrust=0.26, yaw=math.pi)
    for dc in (still, swinging, off):
        dc.start(0.0)
    t = CFG.descent.hold_s + 1.0  # in the ramp: the law's own lean is zero
    a = still.update(t, below, drone_vel=(0.0, 0.0, 0.0))
    b = swinging.update(t, below, drone_vel=(1.0, 0.0, 0.0))
    c = off.update(t, below, drone_vel=(1.0, 0.0, 0.0))
    assert a.tilt == 0.0 and c.tilt == 0.0
    thrust_axis = rotate(b.attitude, (0.0, 0.0, 1.0))
    assert thrust_axis[0] < -0.1 and b.direction[0] == pytest.approx(-1.0)  # against the +x swing
    assert b.thrust == a.thrust  # the thrust profile is the law's


def test_the_letdowns_load_test_attitude_is_level_unless_the_vehicle_swings():
    below = (0.0, 0.0, 2.1)
    tilt_max = math.radians(25.0)
    level = swing_damped_attitude(BRANCH, below, (0.0, 0.0, 0.0), 1.0, 0.233, 4.0, tilt_max, math.pi)
    assert rotate(level, (0.0, 0.0, 1.0)) == pytest.approx((0.0, 0.0, 1.0))
    leaning = swing_damped_attitude(BRANCH, below, (0.3, 0.0, 0.0), 1.0, 0.233, 4.0, tilt_max, math.pi)
    z = rotate(leaning, (0.0, 0.0, 1.0))
    assert z[0] < 0.0 and math.asin(-z[0]) == pytest.approx(math.asin(0.233 * 4.0 * 0.3 / 1.0), abs=1e-9)
