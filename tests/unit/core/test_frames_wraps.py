"""Frames (ENU/NED, FLU/FRD, quaternion orders) and the wrap counter, on hand-computed values."""

import math

import pytest

from flightstack.core import frames
from flightstack.core.wraps import BranchAxis, WrapCounter, tether_line_contact


def test_enu_ned_round_trip_and_values():
    assert frames.enu_to_ned((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)
    assert frames.ned_to_enu(frames.enu_to_ned((0.3, -0.2, 2.7))) == pytest.approx((0.3, -0.2, 2.7))
    assert frames.yaw_enu_to_ned(0.0) == pytest.approx(math.pi / 2)  # facing east
    assert frames.yaw_enu_to_ned(math.pi / 2) == pytest.approx(0.0)  # facing north


def test_attitude_conversion_to_px4():
    # level, facing east in ENU == level, yaw +90 deg in NED/FRD
    q_ned = frames.quat_enu_flu_to_ned_frd((1.0, 0.0, 0.0, 0.0))
    roll, pitch, yaw = frames.quat_to_euler(q_ned)
    assert (roll, pitch, yaw) == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-9)
    # 10 deg nose-down pitch facing north in ENU (FLU yaw 90): PX4 sees pitch -10 deg, yaw 0
    q_enu = frames.euler_to_quat(0.0, math.radians(10.0), math.pi / 2)
    r, p, y = frames.quat_to_euler(frames.quat_enu_flu_to_ned_frd(q_enu))
    assert (r, p, y) == pytest.approx((0.0, math.radians(-10.0), 0.0), abs=1e-9)
    back = frames.quat_ned_frd_to_enu_flu(frames.quat_enu_flu_to_ned_frd(q_enu))
    assert all(abs(a - b) < 1e-12 for a, b in zip(back, q_enu)) or all(abs(a + b) < 1e-12 for a, b in zip(back, q_enu))


def test_pybullet_quaternion_order():
    assert frames.quat_from_xyzw((0.1, 0.2, 0.3, 0.9)) == (0.9, 0.1, 0.2, 0.3)
    assert frames.quat_to_xyzw((0.9, 0.1, 0.2, 0.3)) == (0.1, 0.2, 0.3, 0.9)


def _circle(counter: WrapCounter, turns: float, radius: float = 0.3, n_per_turn: int = 72, sign: float = 1.0):
    """Drive the weight round the branch (along +y at the origin) by ``turns`` turns."""
    w = 0.0
    for k in range(int(turns * n_per_turn) + 1):
        a = sign * 2 * math.pi * k / n_per_turn
        w = counter.update((radius * math.sin(a), 0.0, radius * math.cos(a)), contact=True, t=k * 0.01)
    return w


def test_wraps_count_from_first_contact_in_weight_sense():
    branch = BranchAxis.from_point_axis((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    c = WrapCounter(branch)
    assert c.update((0.0, 0.0, -0.5), contact=False) == 0.0  # no contact yet: nothing counted
    assert not c.started
    # first contact with the weight moving under the branch towards -x: it turns +y-positive
    c.update((0.0, 0.0, -0.3), contact=True, weight_vel=(-2.0, 0.0, 0.0))
    assert c.sense == 1.0
    for k in range(1, 73 * 2):  # two turns, positive about +y: angle from u=z towards v=x
        a = math.pi + 2 * math.pi * k / 72
        c.update((0.3 * math.sin(a), 0.0, 0.3 * math.cos(a)), contact=False)
    assert c.wraps == pytest.approx(2.0 + 1 / 72, abs=1e-9)


def test_swing_away_and_back_keeps_turns_and_distance_does_not_matter():
    branch = BranchAxis.from_point_axis((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    c = WrapCounter(branch)
    _circle(c, 1.25, radius=0.2)
    # swing far away (2 m, where the paper's 0.5 m window stopped counting) and back, no net turn
    for r in (0.6, 1.2, 2.0, 1.2, 0.6, 0.2):
        c.update((r, 0.0, 0.0), contact=False)
    assert c.wraps == pytest.approx(1.25, abs=1e-9)


def test_opposite_sense_counts_positive_for_its_own_direction():
    branch = BranchAxis.from_point_axis((0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    c = WrapCounter(branch)
    c.update((0.0, 0.0, -0.3), contact=True, weight_vel=(2.0, 0.0, 0.0))
    assert c.sense == -1.0
    for k in range(1, 37):
        a = math.pi - 2 * math.pi * k / 72
        c.update((0.3 * math.sin(a), 0.0, 0.3 * math.cos(a)), contact=False)
    assert c.wraps == pytest.approx(0.5, abs=1e-9)


def test_tether_line_contact_geometry():
    branch = BranchAxis.from_point_axis((0.0, 0.0, 2.7), (0.0, 1.0, 0.0))
    # a vertical tether line right through the branch
    assert tether_line_contact(branch, (0.0, 0.0, 3.2), (0.0, 0.0, 2.2), 0.01, 0.01)
    # the same line 5 cm to the side
    assert not tether_line_contact(branch, (0.05, 0.0, 3.2), (0.05, 0.0, 2.2), 0.01, 0.01)
    # a line that ends above the branch does not touch it
    assert not tether_line_contact(branch, (0.0, 0.0, 3.7), (0.0, 0.0, 2.8), 0.01, 0.01)
    assert branch.distance_to((0.3, 5.0, 2.7 + 0.4)) == pytest.approx(0.5)
