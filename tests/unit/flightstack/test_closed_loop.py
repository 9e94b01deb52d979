"""``flightstack.mission.closed_loop``: the policy queried on live estimates, one waypoint per interval (pure).

A recording fake policy stands in for the network where the logic is the point (what it is fed,
when); the bundled ONNX policy is used once to show the setpoint is exactly its output.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from flightstack.mission.closed_loop import ClosedLoopApproach, ClosedLoopSettings, distance_to_polyline
from flightstack.core.config import load_config
from flightstack.planning.planner import PlanError
from flightstack.core.waypoint_ff import FF_MODES, feedforward_settings, waypoint_feedforward

REPO = Path(__file__).resolve().parents[3]
CFG = load_config(REPO / "mission_configs" / "nominal.toml")
PATH_POLICY = REPO / "policies" / "sacfd_AA-_path_s1.onnx"  # the offset (path) SACfD [A, A-] policy


class Recorder:
    """A policy that returns ``fn(obs)`` and remembers every observation it was given."""

    def __init__(self, fn=None) -> None:
        self.fn = fn or (lambda o: np.array([o[0] - 0.1, o[1], o[2]]))
        self.seen: list[np.ndarray] = []

    def __call__(self, obs):
        self.seen.append(np.array(obs, dtype=float))
        return self.fn(obs)


def settings(**kw) -> ClosedLoopSettings:
    base = dict(interval_s=0.05, max_steps=60, n_waypoints=60, ff_mode="reach", ff_max_mps=4.0,
                volume_min=(-4.0, -3.0, 0.3), volume_max=(4.0, 3.0, 5.0), target_wraps=None, lag_s=0.3)
    base.update(kw)
    return ClosedLoopSettings(**base)


def fly(cl: ClosedLoopApproach, steps: int, dt: float = 0.02, pos_fn=None, wraps_fn=None):
    """Drive ``update`` as the mission's 50 Hz step does; returns [(t, setpoint, new)]."""
    out = []
    for i in range(steps):
        t = i * dt
        pos = pos_fn(t) if pos_fn else (2.0 - t, 0.0, 3.15)
        out.append((t, *cl.update(t, pos, wraps_fn(t) if wraps_fn else 0.0)))
        if cl.done:
            break
    return out


def test_one_query_per_interval_with_the_live_estimate_wraps_and_eta():
    pol = Recorder()
    cl = ClosedLoopApproach(pol, settings())
    steps = fly(cl, 11, pos_fn=lambda t: (2.0 - 2.0 * t, 0.01 * t, 3.15 - t), wraps_fn=lambda t: 0.5 * t)
    new_times = [round(t, 3) for t, _sp, new in steps if new]
    # 50 Hz steps, 0.05 s waypoints: a query on the first step of each interval
    assert new_times == [0.0, 0.06, 0.1, 0.16, 0.2]
    assert [sp.k for sp in cl.history] == [0, 1, 2, 3, 4]
    for sp, obs, t in zip(cl.history, pol.seen, new_times):
        assert obs.tolist() == pytest.approx([2.0 - 2.0 * t, 0.01 * t, 3.15 - t, 0.5 * t, sp.k / 60])
        assert list(sp.observation) == obs.tolist()
    # every step streams the latest query's setpoint: new on the query's own step, the same
    # object on each step after it until the next query
    by_k = {sp.k: sp for sp in cl.history}
    for t, sp, new in steps:
        k = int(math.floor(t / 0.05 + 1e-9))
        assert sp is by_k[k], (t, sp.k)
        assert new == (round(t, 3) in new_times)
    assert len(steps) == 11 and sum(new for _t, _sp, new in steps) == len(cl.history)


def test_setpoint_is_the_policy_waypoint_with_the_trained_feed_forward():
    wp = np.array([1.0, 0.2, 3.0])
    cl = ClosedLoopApproach(Recorder(lambda o: wp), settings(ff_max_mps=100.0))
    sp, new = cl.update(0.0, (1.1, 0.2, 3.0), 0.0)
    assert new and sp.position == tuple(wp)
    assert sp.velocity == pytest.approx(((wp - np.array([1.1, 0.2, 3.0])) / 0.05).tolist())  # reach: from where it is
    # clipped to the feed-forward limit, direction kept
    cl = ClosedLoopApproach(Recorder(lambda o: wp), settings(ff_max_mps=4.0))
    sp, _ = cl.update(0.0, (2.0, 0.2, 3.0), 0.0)
    assert np.linalg.norm(sp.velocity) == pytest.approx(4.0)
    assert np.asarray(sp.velocity) / 4.0 == pytest.approx([-1.0, 0.0, 0.0])


def test_difference_feed_forward_is_from_the_previous_waypoint():
    wps = iter([np.array([1.9, 0.0, 3.1]), np.array([1.8, 0.0, 3.05])])
    cl = ClosedLoopApproach(Recorder(lambda o: next(wps)), settings(ff_mode="difference"), start=(2.0, 0.0, 3.15))
    a, _ = cl.update(0.0, (5.0, 5.0, 5.0), 0.0)  # the position does not enter "difference"
    b, _ = cl.update(0.05, (1.95, 0.0, 3.1), 0.0)
    assert a.velocity == pytest.approx([-2.0, 0.0, -1.0])
    assert b.velocity == pytest.approx([-2.0, 0.0, -1.0])


def test_ends_after_the_horizon_and_holds_at_the_last_waypoint():
    pol = Recorder()
    cl = ClosedLoopApproach(pol, settings(n_waypoints=5))
    steps = fly(cl, 100)
    assert cl.done and "5 waypoints flown" in cl.done_reason
    assert len(cl.history) == 5 and len(pol.seen) == 5  # nothing queried after the end
    assert steps[-1][0] == pytest.approx(0.26)  # the first step of interval 5 (t >= 0.25)
    assert cl.hold_point == cl.history[-1].position
    sp, new = cl.update(10.0, (0.0, 0.0, 3.0), 0.0)
    assert not new and sp is cl.history[-1] and len(pol.seen) == 5


def test_ends_early_when_the_wraps_reach_the_target():
    cl = ClosedLoopApproach(Recorder(), settings(target_wraps=1.0))
    fly(cl, 100, wraps_fn=lambda t: 0.0 if t < 0.3 else 1.2)
    assert cl.done and "1.20 turns reached" in cl.done_reason
    assert cl.history[-1].observation[3] == 0.0


def test_eta_is_capped_at_one_past_the_trained_horizon():
    pol = Recorder()
    cl = ClosedLoopApproach(pol, settings(max_steps=10, n_waypoints=20))
    fly(cl, 100)
    assert max(o[4] for o in pol.seen) == 1.0
    assert [round(o[4], 3) for o in pol.seen[:3]] == [0.0, 0.1, 0.2]


@pytest.mark.parametrize("bad,match", [((9.0, 0.0, 3.0), "outside the flight volume"),
                                       ((math.nan, 0.0, 3.0), "not finite"),
                                       ((1.0, 2.0), "2 numbers, expected 3")])
def test_a_bad_waypoint_ends_the_approach_with_the_plan_error(bad, match):
    cl = ClosedLoopApproach(Recorder(lambda o: np.array(bad)), settings())
    with pytest.raises(PlanError, match=match) as e:
        cl.update(0.12, (2.0, 0.0, 3.15), 0.0)
    assert "waypoint 3" in str(e.value)  # k = 2, the third waypoint
    assert cl.current is None


def test_no_estimate_or_a_non_finite_one_is_refused():
    cl = ClosedLoopApproach(Recorder(), settings())
    with pytest.raises(PlanError, match="no drone estimate"):
        cl.update(0.0, None, 0.0)
    with pytest.raises(PlanError, match="not finite"):
        cl.update(0.0, (math.inf, 0.0, 3.0), 0.0)


def test_a_stall_skips_indices_instead_of_querying_late_ones():
    pol = Recorder()
    cl = ClosedLoopApproach(pol, settings())
    cl.update(0.0, (2.0, 0.0, 3.15), 0.0)
    sp, new = cl.update(0.31, (1.5, 0.0, 3.1), 0.0)  # 0.31 s later: intervals 1 to 5 passed unflown
    assert new and sp.k == 6 and sp.skipped == 5
    assert pol.seen[-1][4] == pytest.approx(6 / 60)


def test_tracking_error_is_to_the_recently_commanded_legs():
    """Each leg runs from where the drone was when it was queried to the waypoint it got."""
    wps = iter([np.array([-1.5, 0.0, 3.15]), np.array([-1.5, 0.0, 3.15]), np.array([-1.4, 0.0, 3.55])])
    cl = ClosedLoopApproach(Recorder(lambda o: next(wps)), settings(lag_s=0.05))
    assert cl.tracking_error((5.0, 5.0, 5.0)) == 0.0  # nothing commanded yet
    cl.update(0.0, (2.0, 0.0, 3.15), 0.0)
    # a far waypoint: on the way there the drone is on course, beside it it is not
    assert cl.tracking_error((1.0, 0.0, 3.15)) == pytest.approx(0.0)
    assert cl.tracking_error((1.0, 0.3, 3.15)) == pytest.approx(0.3)
    cl.update(0.05, (1.8, 0.0, 3.15), 0.0)
    cl.update(0.10, (1.6, 0.0, 3.15), 0.0)
    # lag 0.05 s: the last two legs, (1.8 -> -1.5 at z 3.15) and (1.6, 3.15 -> -1.4, 3.55)
    assert cl.tracking_error((1.7, 0.0, 3.45)) == pytest.approx(0.3)
    assert cl.tracking_error((1.9, 0.0, 3.15)) == pytest.approx(0.1)  # behind the older leg's start


def test_distance_to_polyline():
    pts = [np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]), np.array([1.0, 1.0, 0.0])]
    assert distance_to_polyline(np.array([0.5, -0.2, 0.0]), pts) == pytest.approx(0.2)
    assert distance_to_polyline(np.array([1.3, 0.5, 0.0]), pts) == pytest.approx(0.3)
    assert distance_to_polyline(np.array([-1.0, 0.0, 0.0]), pts) == pytest.approx(1.0)
    assert distance_to_polyline(np.array([0.0, 3.0, 4.0]), pts[:1]) == pytest.approx(5.0)


def test_settings_from_config_and_from_a_policy_contract():
    s = ClosedLoopSettings.from_config(CFG)
    assert (s.interval_s, s.max_steps, s.n_waypoints) == (CFG.training.waypoint_interval_s, CFG.training.max_steps,
                                                         CFG.training.max_steps)
    assert s.ff_mode == CFG.training.waypoint_ff_mode and s.target_wraps == CFG.wrapping.target_wraps
    assert s.volume_min == tuple(CFG.flight_volume.min_m) and s.lag_s == CFG.approach.tracking_lag_s

    class WithContract:
        class contract:
            waypoint_interval_s = 0.1
            max_steps = 30

    s = ClosedLoopSettings.from_config(CFG, WithContract())
    assert (s.interval_s, s.max_steps, s.n_waypoints) == (0.1, 30, 30)
    with pytest.raises(ValueError):
        settings(interval_s=0.0)
    with pytest.raises(ValueError):
        settings(ff_mode="teleport")


def test_feed_forward_mode_and_clip_come_from_the_policys_training_record():
    """The closed loop sends the feed-forward the policy was trained with, not the mission's."""
    cfg = CFG.replace(training={"waypoint_ff_mode": "reach", "waypoint_velocity_ff_max_mps": 4.0})

    class Trained:
        class contract:
            waypoint_interval_s = 0.05
            max_steps = 60
            trained = {"training": {"waypoint_ff_mode": "difference", "waypoint_velocity_ff_max_mps": 2.5}}

    s = ClosedLoopSettings.from_config(cfg, Trained())
    assert (s.ff_mode, s.ff_max_mps) == ("difference", 2.5)
    assert feedforward_settings(cfg, Trained.contract) == ("difference", 2.5, "policy metadata (mode, clip)")
    # a policy without a training record (or no policy): the mission config's
    s = ClosedLoopSettings.from_config(cfg)
    assert (s.ff_mode, s.ff_max_mps) == ("reach", 4.0)
    assert feedforward_settings(cfg, None)[2] == "mission config [training]"
    # and the setpoints carry it: a far waypoint is clipped at the trained 2.5 m/s
    wp = np.array([-1.0, 0.0, 3.15])
    cl = ClosedLoopApproach(Recorder(lambda o: wp), ClosedLoopSettings.from_config(cfg, Trained()), start=(2.0, 0.0, 3.15))
    sp, _ = cl.update(0.0, (2.0, 0.0, 3.15), 0.0)
    assert np.linalg.norm(sp.velocity) == pytest.approx(2.5)


def test_the_feed_forward_rule_is_the_envs():
    """``waypoint_feedforward`` computes what PerchingEnv.step used to compute inline, bit for bit
    (the env now imports it: tests/test_training_env.py checks the env sends it)."""
    rng = np.random.default_rng(1)
    for _ in range(200):
        wp, pos, prev = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3)
        interval, clip = 0.05, float(rng.choice([0.5, 2.5, 4.0, 1000.0]))
        for mode in FF_MODES:
            v = (wp - pos) / interval if mode == "reach" else (wp - prev) / interval
            n = float(np.linalg.norm(v))
            if n > clip:
                v *= clip / n
            np.testing.assert_array_equal(waypoint_feedforward(wp, tuple(pos), prev, interval, mode, clip), v)
    with pytest.raises(ValueError, match="teleport"):
        waypoint_feedforward(wp, pos, prev, 0.05, "teleport", 4.0)


def test_with_the_path_onnx_policy_the_setpoint_is_its_output():
    """The committed offset policy: each setpoint is the step rule applied to the graph's action
    at the live estimate, with the limits its own metadata records."""
    from flightstack.core.waypoint_step import next_step
    from flightstack.planning.policy import load_policy

    pol = load_policy(PATH_POLICY, CFG)
    assert pol.contract.action_mode == "offset"
    cl = ClosedLoopApproach(pol, ClosedLoopSettings.from_config(CFG, pol), start=(2.0, 0.0, 3.15))
    assert cl.settings.step_limits == pol.contract.step_limits
    wp, step = np.array([2.0, 0.0, 3.15]), (0.0, 0.0, 0.0)
    for i in range(6):
        pos = (2.0 - 0.1 * i, 0.01 * i, 3.15 - 0.02 * i)
        sp, new = cl.update(i * 0.05, pos, 0.0)
        assert new
        step = next_step(pol.action(sp.observation), step, pol.contract.step_limits)
        wp = wp + step
        np.testing.assert_allclose(np.asarray(sp.position), wp, atol=1e-12)
        assert sp.observation[:3] == pos and sp.observation[4] == pytest.approx(i / pol.contract.max_steps)


def test_braking_point_is_the_stop_at_the_given_deceleration():
    from flightstack.mission.closed_loop import braking_point

    # 2 m/s along +x braking at 4 m/s^2: v^2 / 2a = 0.5 m ahead
    assert braking_point((1.0, 0.0, 3.0), (2.0, 0.0, 0.0), 4.0) == pytest.approx((1.5, 0.0, 3.0))
    # any direction, same distance along the velocity; at rest it is where the vehicle is
    p = braking_point((0.0, 0.0, 3.0), (0.0, 1.2, -1.6), 4.0)
    assert p == pytest.approx((0.0, 0.3, 3.0 - 0.4))
    assert braking_point((0.2, 0.1, 2.0), (0.0, 0.0, 0.0), 4.0) == pytest.approx((0.2, 0.1, 2.0))


# ---- the offset action: the policy's output is a step of a path (flightstack.core.waypoint_step) ----
def test_an_offset_policy_flies_the_step_rule_with_the_paths_velocity_and_acceleration():
    from flightstack.core.waypoint_step import StepLimits, next_step

    lim = StepLimits(0.2, 38.0, 0.05)
    start = (2.0, 0.0, 3.15)
    pol = Recorder(lambda o: np.array([-1.0, 0.0, -0.2]))
    cl = ClosedLoopApproach(pol, settings(action_mode="offset", step_limits=lim, box_min=(-2.5, -0.5, 1.5),
                                          box_max=(2.5, 0.5, 4.0)), start=start)
    sps = [sp for _t, sp, new in fly(cl, 30) if new]
    assert len(sps) >= 10
    # the same waypoints the env's rule makes of the same actions, from the approach's start, at rest
    p, step = np.asarray(start), (0.0, 0.0, 0.0)
    for sp in sps:
        prev_step = np.asarray(step)
        step = next_step((-1.0, 0.0, -0.2), step, lim)
        p = p + step
        assert np.allclose(sp.position, p, atol=1e-12)
        assert np.allclose(sp.velocity, np.asarray(step) / 0.05, atol=1e-9)  # the path's own velocity, not "reach"
        assert np.allclose(sp.acceleration, (np.asarray(step) - prev_step) / 0.0025, atol=1e-6)
        assert "acceleration" in sp.as_dict()
    # the policy saw the live estimate, not its own waypoint
    assert pol.seen[1][0] == pytest.approx(2.0 - 0.06)


def test_an_offset_policys_tracking_error_is_to_its_path_so_a_vehicle_falling_behind_shows():
    """An offset path is a path: a vehicle on it, or within the last lag_s of it, is on course;
    one further behind is not (the leg from where it was would always hold it)."""
    from flightstack.core.waypoint_step import StepLimits

    lim = StepLimits(0.2, 38.0, 0.05)
    start = (2.0, 0.0, 3.15)
    cl = ClosedLoopApproach(Recorder(lambda o: np.array([-1.0, 0.0, 0.0])),
                            settings(action_mode="offset", step_limits=lim, lag_s=0.1), start=start)
    sps = [sp for _t, sp, new in fly(cl, 20) if new]
    xs = [sp.position[0] for sp in sps]
    assert cl.tracking_error((xs[-1], 0.0, 3.15)) == pytest.approx(0.0)  # at its waypoint
    assert cl.tracking_error((xs[-1], 0.2, 3.15)) == pytest.approx(0.2)  # beside it
    # lag 0.1 s: the last three waypoints and the one before them; further behind counts
    assert cl.tracking_error((xs[-4], 0.0, 3.15)) == pytest.approx(0.0)
    assert cl.tracking_error((xs[-5], 0.0, 3.15)) == pytest.approx(xs[-5] - xs[-4])
    # the drone stuck at the start: with the box policy's legs it would be on course
    assert cl.tracking_error(start) == pytest.approx(start[0] - xs[-4])


def test_commanded_path_error_takes_the_last_legs():
    from flightstack.mission.closed_loop import commanded_path_error, lag_steps

    path = [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (2.0, 0.0, 0.0), (3.0, 0.0, 0.0)]
    assert lag_steps(0.3, 0.05) == 7 and lag_steps(0.05, 0.05) == 2
    assert commanded_path_error((0.5, 0.0, 0.0), path, 3) == pytest.approx(0.0)
    assert commanded_path_error((0.5, 0.0, 0.0), path, 1) == pytest.approx(1.5)
    assert commanded_path_error((2.5, 0.4, 0.0), path, 1) == pytest.approx(0.4)
    assert commanded_path_error((5.0, 0.0, 0.0), path[:1], 3) == pytest.approx(5.0)


def test_an_offset_path_stops_at_the_box_and_a_nan_action_is_refused():
    from flightstack.core.waypoint_step import StepLimits

    lim = StepLimits(0.2, 38.0, 0.05)
    cl = ClosedLoopApproach(Recorder(lambda o: np.array([0.0, 1.0, 0.0])),
                            settings(action_mode="offset", step_limits=lim, box_min=(-2.5, -0.5, 1.5), box_max=(2.5, 0.5, 4.0)),
                            start=(2.0, 0.0, 3.15))
    ys = [sp.position[1] for _t, sp, new in fly(cl, 60) if new]
    assert max(ys) == pytest.approx(0.5) and ys[-1] == pytest.approx(0.5)  # held at the box's side
    cl = ClosedLoopApproach(Recorder(lambda o: np.array([math.nan, 0.0, 0.0])),
                            settings(action_mode="offset", step_limits=lim), start=(2.0, 0.0, 3.15))
    with pytest.raises(PlanError, match="not three finite numbers"):
        fly(cl, 2)
    with pytest.raises(ValueError, match="step limits"):
        settings(action_mode="offset")


def test_an_offset_contract_sets_the_mode_limits_and_box():
    class Offset:
        class contract:
            waypoint_interval_s = 0.05
            max_steps = 60
            action_mode = "offset"
            box_min_m = (-2.5, -0.5, 1.5)
            box_max_m = (2.5, 0.5, 4.0)
            trained = {"training": {}}

            from flightstack.core.waypoint_step import StepLimits as _L
            step_limits = _L(0.2, 38.0, 0.05)

    s = ClosedLoopSettings.from_config(CFG, Offset())
    assert s.action_mode == "offset" and s.step_limits.step_max_m == 0.2 and s.box_max == (2.5, 0.5, 4.0)
    # the scripted stand-in names places: a box policy whatever the config's default mode
    from flightstack.planning.planner import scripted_policy

    assert CFG.training.action_mode == "offset"
    assert ClosedLoopSettings.from_config(CFG, scripted_policy(CFG)).action_mode == "box"
