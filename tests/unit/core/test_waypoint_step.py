"""The step rule of the offset action (``flightstack.core.waypoint_step``), pure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.core.config import TrainingConfig
from flightstack.core.waypoint_step import StepLimits, next_step, path_extremes, path_limits_exceeded

LIM = StepLimits(step_max_m=0.2, accel_max_mps2=38.0, interval_s=0.05)


def _path(actions, start=(2.0, 0.0, 3.15)) -> np.ndarray:
    p, step, out = np.asarray(start, float), (0.0, 0.0, 0.0), [np.asarray(start, float)]
    for a in actions:
        step = next_step(a, step, LIM)
        p = p + step
        out.append(p)
    return np.array(out)


def test_any_actions_make_a_path_within_both_bounds():
    """Random, saturated and non-clipped actions alike: every step is at most 0.2 m and changes by
    at most 38 m/s^2 x 0.05^2 from the one before (from rest)."""
    rng = np.random.default_rng(0)
    for actions in (rng.uniform(-1, 1, (200, 3)), np.sign(rng.normal(size=(200, 3))), rng.normal(0, 5, (200, 3))):
        path = _path(actions)
        assert path_limits_exceeded(path, LIM) == []
        step_m, accel = path_extremes(path, LIM.interval_s)
        assert step_m <= 0.2 + 1e-12 and accel <= 38.0 + 1e-9


def test_a_step_within_the_bounds_is_the_action_times_the_bound_exactly():
    prev = (0.05, 0.0, 0.01)
    want = np.array([0.1, 0.02, -0.01])  # 0.0707 m change from prev: < 0.095
    got = next_step(want / LIM.step_max_m, prev, LIM)
    assert np.allclose(got, want, atol=1e-15)


def test_from_rest_a_full_action_ramps_at_the_acceleration_bound_to_the_step_bound():
    path = _path([(-1.0, 0.0, 0.0)] * 5)
    steps = -np.diff(path[:, 0])
    assert steps == pytest.approx([0.095, 0.19, 0.2, 0.2, 0.2])
    # the ball, not the cube: a diagonal action is the bound in norm
    s = _path([(1.0, 1.0, 1.0)] * 6)[-1] - _path([(1.0, 1.0, 1.0)] * 5)[-1]
    assert np.linalg.norm(s) == pytest.approx(0.2)


def test_limits_name_what_a_path_breaks():
    jump = np.array([[0, 0, 0], [0.05, 0, 0], [0.35, 0, 0]], float)
    msgs = path_limits_exceeded(jump, LIM)
    assert any("step 2 is 0.3000 m > 0.2 m" in m for m in msgs)
    assert any("step 2 changes by 0.2500 m" in m for m in msgs)
    assert path_extremes(jump, 0.05) == pytest.approx((0.3, 0.25 / 0.0025))
    with pytest.raises(ValueError, match="all must be positive"):
        StepLimits(0.0, 38.0, 0.05)


def test_from_a_recorded_training_section():
    lim = StepLimits.from_training({"waypoint_step_max_m": 0.2, "waypoint_accel_max_mps2": 38.0,
                                    "waypoint_interval_s": 0.05})
    assert lim == LIM and lim.change_max_m == pytest.approx(0.095)
    # a NaN action stays not finite (the callers refuse it), never a silent finite step
    assert not all(math.isfinite(v) for v in next_step((math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), LIM))


def test_the_next_waypoint_stops_at_the_box_and_its_feed_forward_is_the_paths():
    from flightstack.core.waypoint_step import next_waypoint, path_feedforward

    wp, step = next_waypoint((0.0, 1.0, 0.0), (2.0, 0.45, 3.0), (0.0, 0.09, 0.0), LIM, (-2.5, -0.5, 1.5), (2.5, 0.5, 4.0))
    assert wp == pytest.approx((2.0, 0.5, 3.0)) and step == pytest.approx((0.0, 0.05, 0.0))  # the step flown, after the box
    vel, acc = path_feedforward(step, (0.0, 0.09, 0.0), 0.05)
    assert vel == pytest.approx((0.0, 1.0, 0.0)) and acc == pytest.approx((0.0, -16.0, 0.0))
    # without the acceleration feed-forward ([training] path_accel_feedforward): the velocity alone
    vel, acc = path_feedforward(step, (0.0, 0.09, 0.0), 0.05, accel=False)
    assert vel == pytest.approx((0.0, 1.0, 0.0)) and acc == (0.0, 0.0, 0.0)


def test_the_step_limits_carry_the_policy_s_feed_forward_rule_and_an_old_record_means_with():
    """A policy's recorded [training] says whether its path was flown with the acceleration
    feed-forward; one recorded before the key existed was."""
    rec = {"waypoint_step_max_m": 0.2, "waypoint_accel_max_mps2": 9.8, "waypoint_interval_s": 0.05}
    assert StepLimits.from_training(rec).accel_feedforward is True
    assert StepLimits.from_training({**rec, "path_accel_feedforward": False}).accel_feedforward is False
    assert StepLimits.from_training(TrainingConfig(path_accel_feedforward=False)).accel_feedforward is False


CHANGE = StepLimits(step_max_m=0.2, accel_max_mps2=9.8, interval_s=0.05, action="change")


def test_a_change_action_is_the_acceleration_linearly_and_the_step_stays_bounded():
    """``"change"``: the action times the largest change is added to the step (no saturation
    inside the box), the sum shortened to the step bound; every action is within both bounds."""
    c = CHANGE.change_max_m
    assert c == pytest.approx(9.8 * 0.05 ** 2) and CHANGE.action_scale_m == c and LIM.action_scale_m == 0.2
    prev = (0.1, -0.05, 0.02)
    s = next_step((0.5, -0.2, 0.1), prev, CHANGE)
    assert s == pytest.approx((0.1 + 0.5 * c, -0.05 - 0.2 * c, 0.02 + 0.1 * c))
    # a full action along an axis and along a diagonal: the change is c in norm at most
    assert next_step((1.0, 1.0, 1.0), (0.0, 0.0, 0.0), CHANGE) == pytest.approx((c / math.sqrt(3),) * 3)
    # at the step bound it cannot grow further
    s = next_step((1.0, 0.0, 0.0), (0.2, 0.0, 0.0), CHANGE)
    assert s == pytest.approx((0.2, 0.0, 0.0))
    rng = np.random.default_rng(0)
    pts, step = [np.zeros(3)], (0.0, 0.0, 0.0)
    for _ in range(200):
        step = next_step(rng.uniform(-1, 1, 3), step, CHANGE)
        pts.append(pts[-1] + np.asarray(step))
    assert path_limits_exceeded(np.array(pts), CHANGE) == []
    with pytest.raises(ValueError, match="offset action 'jerk'"):
        StepLimits(0.2, 9.8, 0.05, action="jerk")


def test_a_recorded_training_section_without_offset_action_names_the_step():
    rec = {"waypoint_step_max_m": 0.2, "waypoint_accel_max_mps2": 9.8, "waypoint_interval_s": 0.05}
    assert StepLimits.from_training(rec).action == "step"
    assert StepLimits.from_training({**rec, "offset_action": "change"}).action == "change"


@pytest.mark.parametrize("limits", [StepLimits(0.2, 9.8, 0.05), CHANGE], ids=["step", "change"])
def test_action_for_step_inverts_next_step_within_the_bounds(limits):
    from flightstack.core.waypoint_step import action_for_step

    prev = (0.1, -0.05, 0.02)
    want = (0.1 + 0.01, -0.05 - 0.008, 0.02 + 0.005)  # a change within 0.0245 m, a step within 0.2 m
    a = action_for_step(want, prev, limits)
    assert all(-1.0 <= x <= 1.0 for x in a)
    assert next_step(a, prev, limits) == pytest.approx(want, abs=1e-12)
