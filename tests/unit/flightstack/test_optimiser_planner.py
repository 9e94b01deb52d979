"""The policy rollout that feeds the optimiser: observation layout, refusals, the scripted stand-in."""

from __future__ import annotations

import numpy as np
import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.planning.planner import PlanError, make_plan, rollout, scripted_policy

CFG = load_config(CONFIG_DIR / "nominal.toml")
VOL = (CFG.flight_volume.min_m, CFG.flight_volume.max_m)


def test_rollout_feeds_the_contract_observation():
    seen = []

    def pol(obs):
        seen.append(np.array(obs))
        return obs[:3] + np.array([-0.1, 0.0, 0.0])

    path = rollout(pol, (2.0, 0.0, 3.15), 5, 60, VOL)
    assert path.shape == (5, 3) and np.allclose(path[0], (2.0, 0.0, 3.15))
    assert np.allclose(path[-1], (1.6, 0.0, 3.15))
    assert [len(o) for o in seen] == [5] * 4  # x, y, z, wraps, progress
    assert [o[3] for o in seen] == [0.0] * 4
    assert np.allclose([o[4] for o in seen], [0, 1 / 60, 2 / 60, 3 / 60])
    assert np.allclose(seen[2][:3], path[2])  # the previous waypoint is the position


def test_rollout_refuses_non_finite_and_out_of_volume_waypoints():
    with pytest.raises(PlanError, match="policy waypoint 1 is not finite"):
        rollout(lambda o: np.array([np.nan, 0, 3]), (2, 0, 3.15), 5, 60, VOL)
    with pytest.raises(PlanError, match=r"policy waypoint 3 \[-9.0, 0.0, 3.0\] is outside the flight volume"):
        rollout(lambda o: np.array([1.9, 0.0, 3.0]) if round(o[4] * 60) < 2 else np.array([-9.0, 0.0, 3.0]),
                (2, 0, 3.15), 5, 60, VOL)
    with pytest.raises(PlanError, match="2 numbers, expected 3"):
        rollout(lambda o: np.zeros(2), (2, 0, 3.15), 5, 60, VOL)


def test_scripted_plan_is_feasible_and_infeasible_timing_is_a_plan_error():
    plan = make_plan(scripted_policy(CFG), CFG)
    assert 1.90 <= plan.trajectory.mean_speed <= 2.07
    slow = CFG.replace(approach={"max_speed_mps": 1.0})
    with pytest.raises(PlanError, match="velocity optimiser: mean speed window"):
        make_plan(scripted_policy(slow), slow)


def test_an_offset_rollout_steps_the_previous_waypoint_and_comes_timed():
    """An offset policy's rollout is its own path (the step rule from rest, the previous waypoint as
    the position) and ``timed_path`` flies it at one waypoint per interval, not re-timed."""
    from flightstack.core.waypoint_step import StepLimits, path_extremes
    from flightstack.planning.optimiser import timed_path

    lim = StepLimits(0.2, 38.0, 0.05)
    seen = []

    def pol(obs):
        seen.append(np.array(obs))
        return np.array([-1.0, 0.0, -0.1])

    box = (CFG.training.action_min_m, CFG.training.action_max_m)
    path = rollout(pol, (2.0, 0.0, 3.15), 21, 60, VOL, lim, box)
    assert path.shape == (21, 3)
    assert np.allclose(seen[3][:3], path[3])  # the previous waypoint is the position
    step_m, accel = path_extremes(path, 0.05)
    assert step_m == pytest.approx(0.2) and accel <= 38.0 + 1e-9
    tr = timed_path(path, 0.05, VOL, CFG.branch.position_m, CFG.branch.axis)
    assert tr.duration == pytest.approx(1.0) and np.allclose(tr.grid_pos, path)
    assert np.allclose(tr.velocities[0], 0.0)  # from rest
    assert np.linalg.norm(tr.velocities[10]) == pytest.approx(4.0, rel=1e-6)  # 0.2 m per 0.05 s
    assert tr.crossing_point is not None and tr.crossing_point[0] == pytest.approx(CFG.branch.position_m[0])
    with pytest.raises(PlanError, match="not three finite numbers"):
        rollout(lambda o: np.array([np.nan, 0.0, 0.0]), (2.0, 0.0, 3.15), 5, 60, VOL, lim, box)


def test_a_timed_path_is_commanded_as_the_env_flies_it():
    """Through interval k the setpoint is waypoint k+1 with the feed-forward of the step to it
    (``path_feedforward``: the env's ``_fly_action``), also on a control step that falls on a
    boundary with the float rounding of summed 20 ms steps; at rest before the start and after
    the end. The tracking check's path time is the commanded waypoint's."""
    from flightstack.core.waypoint_step import StepLimits, next_waypoint, path_feedforward
    from flightstack.planning.optimiser import timed_path

    lim = StepLimits(0.2, 9.8, 0.05)
    box = (CFG.training.action_min_m, CFG.training.action_max_m)
    wps, steps, ffs = [np.array([2.0, 0.0, 3.15])], [np.zeros(3)], [None]
    for k in range(20):  # the env's own rule, step by step
        wp, step = next_waypoint((-1.0, 0.3 * np.sin(k), -0.2), wps[-1], steps[-1], lim, *box)
        ffs.append(path_feedforward(step, steps[-1], lim.interval_s))
        wps.append(np.array(wp))
        steps.append(np.array(step))
    tr = timed_path(np.array(wps), lim.interval_s, VOL)
    t = 0.0
    for tick in range(50):  # 1 s of 50 Hz control steps, t summed as the mission's clock sums it
        k = int(round(tick * 0.02 * 1e6)) // 50_000  # the interval the tick is in, in exact integers
        p, v, a = tr.setpoint(t)
        if k + 1 < len(wps):
            assert np.array_equal(p, wps[k + 1]), (tick, t, k)
            assert np.allclose(v, ffs[k + 1][0]) and np.allclose(a, ffs[k + 1][1]), (tick, k)
            assert tr.commanded_time(t) == pytest.approx((k + 1) * lim.interval_s)
        else:
            assert np.array_equal(p, wps[-1]) and not v.any() and not a.any()
        t += 0.02
    p, v, a = tr.setpoint(-0.01)
    assert np.array_equal(p, wps[0]) and not v.any() and not a.any()
    assert tr.commanded_time(5.0) == tr.duration
    # a policy trained without the acceleration feed-forward: the same path and velocities, no acceleration
    flat = timed_path(np.array(wps), lim.interval_s, VOL, accel_feedforward=False)
    assert np.array_equal(flat.grid_pos, tr.grid_pos) and np.allclose(flat.setpoint(0.33)[1], tr.setpoint(0.33)[1])
    assert not any(flat.setpoint(0.02 * i)[2].any() for i in range(50))


def test_the_closed_loop_plan_checks_the_action_box_not_the_optimisers_window():
    """A start 1.2 m from the branch: the open-loop plan's speed window cannot be met, but a
    closed loop flies the policy's waypoints one per interval, so its preflight accepts it; a
    policy box reaching outside the flight volume is refused, naming both."""
    from flightstack.planning.planner import make_closed_loop_plan

    near = CFG.replace(start={"position_m": [1.2, 0.0, 3.15]})
    with pytest.raises(PlanError, match="mean speed window"):
        make_plan(scripted_policy(near), near)
    plan = make_closed_loop_plan(scripted_policy(near), near)
    n = near.approach.waypoints  # the open-loop plan's rollout, timed one waypoint per interval
    assert np.allclose(plan.waypoints[0], [1.2, 0.0, 3.15]) and len(plan.waypoints) == n
    assert plan.trajectory.duration == pytest.approx((n - 1) * near.training.waypoint_interval_s)
    small = near.replace(flight_volume={"min_m": [-2.0, -2.5, 0.2], "max_m": [3.5, 2.5, 5.0]})
    with pytest.raises(PlanError, match=r"action box \[-2.5, -0.5, 1.5\].*outside the flight volume \[-2.0"):
        make_closed_loop_plan(scripted_policy(small), small)
