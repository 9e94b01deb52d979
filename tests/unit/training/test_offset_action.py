"""The env's offset action: each action a bounded step of a path, the same rule as in flight."""

from __future__ import annotations

import numpy as np
import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.core.waypoint_step import path_extremes
from flightstack.mission.closed_loop import ClosedLoopApproach, ClosedLoopSettings
from flightstack.planning.planner import rollout as plan_rollout, rollout_tracker
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.evaluate import open_loop


@pytest.fixture(scope="module")
def env():
    e = PerchingEnv()
    yield e
    e.close()


def test_the_default_action_is_a_step_and_its_feed_forward_is_the_paths(env, monkeypatch):
    assert env.config.training.action_mode == "offset" and env.offset_action
    sent = []
    real = env.world.set_target
    monkeypatch.setattr(env.world, "set_target", lambda t: (sent.append(t), real(t))[1])
    obs, info = env.reset(seed=0)
    start = np.asarray(info["start"])
    wps = [start]
    for a in ([-0.3, 0.0, 0.1], [-0.6, 0.05, 0.0], [-0.6, 0.05, 0.0]):
        want = env.action_to_waypoint(np.array(a))  # pure: asking does not move the path
        assert np.allclose(env.action_to_waypoint(np.array(a)), want)
        obs, _r, _te, _tr, info = env.step(np.array(a, dtype=np.float32))
        wps.append(np.asarray(info["waypoint"]))
        assert np.allclose(wps[-1], want)
    steps = np.diff(np.array(wps), axis=0)
    assert np.allclose(steps[0], np.array([-0.3, 0.0, 0.1]) * 0.2, atol=1e-7)  # 0.063 m from rest: within the bound
    for k, t in enumerate(sent):
        assert np.allclose(t.velocity, steps[k] / env.interval)
        prev = steps[k - 1] if k else np.zeros(3)
        assert np.allclose(t.acceleration, (steps[k] - prev) / env.interval ** 2)


def test_the_demonstration_inverse_is_exact(env):
    env.reset(seed=0)
    target = np.asarray(env._prev_wp) + np.array([-0.05, 0.01, -0.02])
    a = env.waypoint_to_action(target)
    assert np.allclose(env.action_to_waypoint(a), target, atol=1e-7)


def test_random_actions_fly_paths_within_the_step_and_acceleration_bounds(env):
    """Inside the box every path is within both bounds (the box is the one place a path stops
    harder: it is a geofence, and this path stays clear of it)."""
    rng = np.random.default_rng(3)
    obs, info = env.reset(seed=3)
    path = [info["start"]]
    for _ in range(40):
        # toward the branch and round it: the box is 0.5 m behind the start and +-0.5 m in y
        a = rng.uniform([-1.0, -0.3, -0.6], [0.2, 0.3, 0.6])
        obs, _r, te, tr, info = env.step(a.astype(np.float32))
        path.append(info["waypoint"])
        if te or tr:
            break
    p = np.array(path)
    assert np.all(p > env.act_lo) and np.all(p < env.act_hi)  # never at the box
    step_m, accel = path_extremes(p, env.interval)
    assert step_m <= 0.2 + 1e-9 and accel <= 38.0 + 1e-6
    assert step_m > 0.1  # and it is not a path that hardly moved


def test_the_closed_loop_makes_the_envs_waypoints_from_the_same_actions(env):
    """One rule: the flight stack's closed loop, given the actions the env was given (and any
    estimate), commands the waypoints the env flew."""
    rng = np.random.default_rng(5)
    actions = rng.uniform(-1, 1, (12, 3))
    obs, info = env.reset(seed=0)
    flown = []
    for a in actions:
        obs, _r, _te, _tr, st = env.step(a.astype(np.float32))
        flown.append(st["waypoint"])
    it = iter(actions.astype(np.float32))
    cl = ClosedLoopApproach(lambda o: next(it), ClosedLoopSettings.from_config(env.config), start=tuple(info["start"]))
    got = []
    for k in range(len(actions)):
        sp, new = cl.update(k * env.interval, (1.0, 0.0, 3.0), 0.0)
        assert new
        got.append(sp.position)
    assert np.allclose(got, flown, atol=1e-6)


def _wrapped_from(env, monkeypatch, from_step: int):
    """Make the world report 1.5 turns from env step ``from_step`` on (the count is all the
    hand-over reads)."""
    import dataclasses

    real = env.world.step
    calls = {"n": 0}

    def step(n=1):
        calls["n"] += 1
        s = real(n)
        return dataclasses.replace(s, wraps=1.5) if calls["n"] > from_step * env.n_sub else s

    monkeypatch.setattr(env.world, "step", step)


def test_at_the_wrap_target_the_env_hands_over_to_the_stacks_hold(monkeypatch):
    env = PerchingEnv()
    try:
        env.reset(seed=0)
        _wrapped_from(env, monkeypatch, 3)
        infos = [env.step(np.array([-0.5, 0.0, 0.0], dtype=np.float32))[4] for _ in range(8)]
        assert [i["policy_flying"] for i in infos] == [True] * 4 + [False] * 4  # from the step after the count
        held = [np.asarray(i["waypoint"]) for i in infos[4:]]
        # the hold moves at the wrapping phase's entry speed, whatever the action asks
        speeds = [np.linalg.norm(b - a) / env.interval for a, b in zip(held[:-1], held[1:])]
        assert max(speeds) <= env.config.wrapping.entry_speed_mps + 1e-9
    finally:
        env.close()


def test_with_hand_over_ends_episode_the_episode_ends_there_and_the_rest_is_paid_at_that_rate(monkeypatch):
    env = PerchingEnv(training_overrides={"hand_over_ends_episode": True})
    try:
        env.reset(seed=0)
        _wrapped_from(env, monkeypatch, 3)
        for k in range(4):
            _o, r, te, tr, info = env.step(np.array([-0.5, 0.0, 0.0], dtype=np.float32))
        assert te and not tr and "p_terminal" not in info
        assert info["r_hand_over"] == pytest.approx((r - info["r_hand_over"]) * (env.max_steps - 4))
        assert "success" in info  # the verdict was taken at the hand-over
    finally:
        env.close()


def test_an_episode_ended_at_the_hand_over_descends_from_the_stacks_hold_as_the_mission_does(monkeypatch):
    """The verdict's descent goes on with the wrapping hold begun at the hand-over (the braking
    point, the entry, the hand-over's time), so its settle is timed from there as in flight; an
    episode that ran on to its end starts a fresh hold where the drone is."""
    import dataclasses

    import sim_px4_bridge.training.env as env_mod
    from flightstack.mission.closed_loop import braking_point

    ran = 0
    for ends, want_hold in ((True, True), (False, False)):
        env = PerchingEnv(training_overrides={"hand_over_ends_episode": ends, "check_descent": True})
        seen = []
        monkeypatch.setattr(env_mod, "descent_outcome", lambda w, yaw, hold=None: (seen.append(hold), (True, "x"))[1])
        try:
            env.reset(seed=0)
            real_verdict = env._perch.verdict  # the cord on the bar, whatever this short flight did
            monkeypatch.setattr(env._perch, "verdict",
                                lambda *a, **k: dataclasses.replace(real_verdict(*a, **k), on_bar=True))
            _wrapped_from(env, monkeypatch, 3)
            done = False
            while not done:
                _o, _r, te, tr, info = env.step(np.array([-0.5, 0.0, 0.0], dtype=np.float32))
                done = te or tr
            assert info["on_bar"] or not seen  # (no descent is flown for a cord off the bar)
            ran += bool(seen)
            if not seen:
                continue
            assert len(seen) == 1
            if want_hold:
                # handed over at this very step: the hold starts now, where the vehicle stops braking
                start, end, t0 = seen[0]
                s, cfg = env._state, env.config
                brake = np.clip(braking_point(s.drone_pos, s.drone_vel, cfg.wrapping.hold_brake_mps2),
                                cfg.flight_volume.min_m, cfg.flight_volume.max_m)
                assert t0 == pytest.approx(s.t) and np.allclose(start, brake)
                assert abs(np.hypot(end[0] - env.branch[0], end[2] - env.branch[2])) == pytest.approx(
                    cfg.wrapping.entry_distance_fraction * cfg.tether.length_m) and end[2] == pytest.approx(env.branch[2])
            else:
                assert seen[0] is None
        finally:
            env.close()
    assert ran == 2


def test_the_evaluations_tracking_error_sees_a_vehicle_that_cannot_keep_up(env):
    """``perch-eval``'s ``max_tracking_error_m`` is the stack's own closed-loop check on the env's
    episode: a gentle path is flown within PX4's lag; a path that asks for full speed from the
    first steps (the largest step at once) leaves the vehicle behind it."""
    from sim_px4_bridge.training.rollout import rollout, tracking

    slow = rollout(env, lambda o: np.array([-0.3, 0.0, 0.0], dtype=np.float32), seed=0)
    fast = rollout(env, lambda o: np.array([-1.0, 0.0, 0.0], dtype=np.float32), seed=0)
    for ep in (slow, fast):  # the first 0.75 s, before the tether can reach the branch
        del ep.steps[15:]
    (e_slow, lag_slow), (e_fast, lag_fast) = tracking(slow), tracking(fast)
    assert e_slow < 0.15  # 1.2 m/s: within PX4's lag of its path (0.29 m behind its newest waypoint)
    # 4 m/s at once: behind its path (nominal's stiff position loop: 0.12 m off it, 1.38 m behind
    # its newest waypoint; 0.05 m and 0.29 m for the gentle path)
    assert e_fast > 2 * e_slow and lag_fast > 4 * lag_slow
    # measured against the drone the env reports at each step's end
    info = fast.steps[3].info
    assert len(info["drone_pos"]) == 3 and np.linalg.norm(np.subtract(info["drone_pos"], info["waypoint"])) > 0


def test_a_change_action_env_inverts_its_demonstrations_exactly():
    """With ``offset_action = "change"`` the demonstration inverse is the change of the step over
    its bound, and the env flies what the closed loop's rule makes of it."""
    e = PerchingEnv(training_overrides={"offset_action": "change", "waypoint_accel_max_mps2": 9.8})
    e.reset(seed=0)
    assert e.step_limits.action == "change"
    for d in ([-0.01, 0.0, 0.004], [-0.02, 0.003, 0.0]):  # each within the 0.0245 m change bound
        target = np.asarray(e._prev_wp) + np.asarray(e._prev_step) + np.asarray(d)
        a = e.waypoint_to_action(target)
        assert np.allclose(e.action_to_waypoint(a), target, atol=1e-7)
        _o, _r, _te, _tr, info = e.step(a)
        assert np.allclose(info["waypoint"], target, atol=1e-6)
    assert np.allclose(e.action_output(np.ones(3)), np.full(3, e.step_limits.change_max_m))
    e.close()


@pytest.mark.parametrize("vehicle", ["waypoint", "tracked"])
def test_perch_eval_s_open_loop_flies_the_stacks_rollout_whatever_the_env_observes(vehicle):
    """``evaluate.open_loop``: the actions are the flight stack's rollout's (no wraps; as the
    position the previous waypoint, or the tracked vehicle of the episode's world), so a policy
    that steers by the observed position flies the rollout's path, not the path it would fly on
    the env's observations; a box policy is refused."""
    env = PerchingEnv(load_config(CONFIG_DIR / "nominal.toml").replace(approach={"rollout_vehicle": vehicle}))
    assert (rollout_tracker(env.world.config, env.config.start.position_m) is None) is (vehicle == "waypoint")

    def steer(obs):  # toward x = 0 at the height it observes, slower as it nears: the position matters
        return np.array([-np.clip(obs[0], 0.2, 1.0), 0.0, 0.4 * (2.9 - obs[2])])

    obs, _ = env.reset(seed=0)
    start = env.episode_start
    fv = env.config.flight_volume
    want = plan_rollout(steer, start, 21, env.max_steps, (fv.min_m, fv.max_m), env.step_limits,
                        (env.act_lo, env.act_hi), env.observation_mode, float(env.config.tether.length_m),
                        rollout_tracker(env.world.config, start))
    act = open_loop(steer, env)
    flown, closed = [start], [start]
    for _ in range(20):
        obs, _, term, trunc, info = env.step(act(obs))
        flown.append(np.array(info["waypoint"]))
        assert not (term or trunc)
    assert np.allclose(np.array(flown), want)
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, _, _, _, info = env.step(steer(obs))
        closed.append(np.array(info["waypoint"]))
    assert np.abs(np.array(closed) - want).max() > 0.01  # closed loop the same policy flies another path
    env.close()
    box_env = PerchingEnv(training_overrides={"action_mode": "box"})
    with pytest.raises(ValueError, match="not a path step"):
        open_loop(steer, box_env)
    box_env.close()


def test_the_rollouts_tracking_model_flies_where_the_vehicle_of_the_world_a_px4_vehicle_tracks_does():
    """``flightstack.planning.tracking_model`` against the simulated vehicle (PX4's thrust floor, no
    acceleration feed-forward: ``mission_configs/nominal_px4_floor.toml``) on a path that speeds
    up from the start: the vehicle falls tenths of a metre behind its waypoints, the model follows
    it to centimetres (``experiments/tracking_model_fit.py`` fits its time constant)."""
    cfg = load_config(CONFIG_DIR / "nominal_px4_floor.toml").replace(training={"path_accel_feedforward": False})
    e = PerchingEnv(cfg, training_overrides={"randomise_start": False})
    e.reset(seed=0)
    tracker = rollout_tracker(e.world.config, e.episode_start)
    assert tracker is not None  # that world's rollout is tracked
    prev, lag, err = np.asarray(e.episode_start), [], []
    for _ in range(14):
        _o, _r, _te, _tr, info = e.step(np.array([-0.5, 0.0, -0.1]))
        wp, here = np.asarray(info["waypoint"]), np.asarray(info["drone_pos"])
        model = tracker.fly(wp, (wp - prev) / e.interval, (0, 0, 0), e.interval)
        prev = wp
        lag.append(float(np.linalg.norm(here - wp)))
        err.append(float(np.linalg.norm(here - model)))
        assert info["wraps"] == 0.0  # the cord still free of the bar (its pull is not modelled)
    e.close()
    assert max(lag) > 0.4 and max(err) < 0.1
