"""The policy's observation, one definition (``policy_contract.policy_observation``): the env, the
flight stack's closed loop and the open-loop rollout make the same one; and the env's
``abort_on_tracking_error``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from flightstack.core.policy_contract import observation_layout, policy_observation  # noqa: E402
from flightstack.mission.closed_loop import ClosedLoopApproach, ClosedLoopSettings  # noqa: E402
from flightstack.planning.planner import rollout, rollout_tracker  # noqa: E402
from sim_px4_bridge.px4.control import PositionTarget  # noqa: E402
from sim_px4_bridge.training.env import PerchingEnv  # noqa: E402

PATH = {"observation_mode": "path"}


@pytest.fixture(scope="module")
def path_env():
    e = PerchingEnv(training_overrides=PATH)
    yield e
    e.close()


def _actions(n: int = 14, seed: int = 5) -> np.ndarray:
    """Toward the branch and about it: a path that speeds up, turns and stays clear of the box."""
    rng = np.random.default_rng(seed)
    return (np.array([-0.7, 0.0, -0.1]) + rng.uniform(-0.3, 0.3, (n, 3))).astype(np.float32)


def _env_episode(env, actions):
    """(observations each action was chosen from, infos, reset info with the state the first
    observation was made of): mocap without noise or latency."""
    obs, reset_info = env.reset(seed=0)
    reset_info = {**reset_info, "drone_pos": tuple(env._state.drone_pos), "wraps": float(env._state.wraps)}
    seen, infos = [obs], []
    for a in actions:
        obs, _r, te, tr, info = env.step(a)
        assert not (te or tr)
        seen.append(obs)
        infos.append(info)
    return np.array(seen[:-1]), infos, reset_info


def test_the_path_mode_env_passes_gymnasiums_checker():
    from gymnasium.utils.env_checker import check_env

    env = PerchingEnv(training_overrides=PATH)
    try:
        check_env(env, skip_render_check=True)
        assert env.observation_space.shape == (len(observation_layout("path")),) == (8,)
        vmax = env.tcfg.waypoint_step_max_m / env.interval
        assert np.allclose(env.observation_space.low[5:], -vmax) and np.allclose(env.observation_space.high[5:], vmax)
    finally:
        env.close()


def test_the_path_observation_is_the_step_flown_over_the_interval(path_env):
    env = path_env
    obs, infos, reset_info = _env_episode(env, _actions())
    assert obs.shape == (14, 8)
    assert np.all(obs[0, 5:] == 0.0)  # every path starts at rest
    wps = np.array([reset_info["start"]] + [i["waypoint"] for i in infos])
    vel = np.diff(wps, axis=0) / env.interval  # the path's own velocity, from the waypoints the env flew
    assert np.allclose(obs[1:, 5:], vel[:-1], atol=1e-5)
    assert np.max(np.abs(vel[:-1, 0])) > 2.0  # a path that moves (the observation is not zeros by accident)
    # the paper's five are what they were: position, wraps, progress
    assert np.allclose(obs[1:, :3], [i["drone_pos"] for i in infos[:-1]], atol=1e-6)
    assert np.allclose(obs[:, 4], np.arange(14) / env.max_steps)


def test_env_closed_loop_and_rollout_make_the_same_observation(path_env):
    """One definition: for the same state (position, wraps, progress, previous step) the closed
    loop feeds the policy exactly the env's observation, and the open-loop rollout feeds the
    rollout's own path (previous waypoint as the position, no wraps) with the env's path velocity."""
    env = path_env
    actions = _actions()
    env_obs, infos, reset_info = _env_episode(env, actions)
    start = tuple(reset_info["start"])

    # the closed loop as an exported contract of this env sets it (the env's interval and step rule)
    base = ClosedLoopSettings.from_config(env.config)
    assert base.observation_mode == "path"  # a plain callable: the config's [training]
    s = dataclasses.replace(base, interval_s=env.interval, step_limits=env.step_limits)
    fed: list[np.ndarray] = []
    it = iter(actions)
    cl = ClosedLoopApproach(lambda o: (fed.append(np.array(o)), next(it))[1], s, start=start)
    states = [(reset_info["drone_pos"], reset_info["wraps"])] + [(tuple(i["drone_pos"]), i["wraps"]) for i in infos[:-1]]
    for k, (pos, wraps) in enumerate(states):
        sp, new = cl.update(k * env.interval, pos, wraps)
        assert new and len(sp.observation) == 8
    cl_obs = np.clip(np.array(fed, dtype=np.float32), env.obs_lo, env.obs_hi)
    assert np.array_equal(cl_obs, env_obs)  # bit for bit, in the env's float32
    assert np.array_equal([sp.position for sp in cl.history], [i["waypoint"] for i in infos])

    # the open-loop rollout of the same actions: the env's path, and its observation of it
    seen: list[np.ndarray] = []
    it = iter(actions)
    vol = (env.config.flight_volume.min_m, env.config.flight_volume.max_m)
    path = rollout(lambda o: (seen.append(np.array(o)), next(it))[1], start, len(actions) + 1, env.max_steps, vol,
                   env.step_limits, (env.act_lo, env.act_hi), "path")
    assert np.array_equal(path[1:], np.array([i["waypoint"] for i in infos]))
    ro = np.array(seen)
    assert ro.shape == (14, 8)
    assert np.array_equal(ro[:, :3], path[:-1]) and np.all(ro[:, 3] == 0.0)
    assert np.array_equal(ro[:, 4:].astype(np.float32), env_obs[:, 4:])  # progress and path velocity
    for k in range(len(ro)):  # and each is the builder's observation of the rollout's own state
        prev = path[k] - path[k - 1] if k else np.zeros(3)
        assert tuple(ro[k]) == policy_observation("path", path[k], 0.0, k / env.max_steps, prev, env.interval)


def test_the_paper_mode_feeds_five_numbers_everywhere():
    env = PerchingEnv()
    try:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (5,) and env.observation_mode == "paper"
        s = ClosedLoopSettings.from_config(env.config)
        fed = []
        cl = ClosedLoopApproach(lambda o: (fed.append(np.array(o)), np.zeros(3))[1], s)
        cl.update(0.0, tuple(obs[:3]), 0.0)
        assert fed[0].shape == (5,)
    finally:
        env.close()


# ---- abort_on_tracking_error ----
def _episode(env, action, n, monkeypatch=None, hold_at_start=False):
    obs, reset_info = env.reset(seed=0)
    if hold_at_start:  # the vehicle stays where it is, whatever the path does: the path runs away from it
        real = env.world.set_target
        start = tuple(reset_info["start"])
        monkeypatch.setattr(env.world, "set_target", lambda t: real(PositionTarget(position=start, yaw=env.yaw)))
    out = []
    for _ in range(n):
        obs, r, te, tr, info = env.step(np.asarray(action, dtype=np.float32))
        out.append((r, te, tr, info))
        if te or tr:
            break
    return out


def test_a_path_that_runs_away_from_the_drone_ends_the_episode_as_the_stack_would_abort(monkeypatch):
    env = PerchingEnv(training_overrides={"abort_on_tracking_error": True})
    try:
        # the perch definition would call it a perch: the tracking abort must still be a failure
        from sim_px4_bridge.perch import PerchTracker, PerchVerdict

        monkeypatch.setattr(PerchTracker, "verdict", lambda self, w, *a, **k: PerchVerdict(
            on_bar=True, clearance=True, no_fouling=True, descends=None, final_wraps=float(w), min_hull_axis_m=1.0))
        steps = _episode(env, [-1.0, 0.0, 0.0], 60, monkeypatch, hold_at_start=True)
        r, te, tr, info = steps[-1]
        assert te and not tr and info["tracking_abort"] is True
        assert info["success"] is False and info["two_wraps"] is False and info["on_bar"] is True
        assert not info["collision"] and not info["physics_fault"]
        assert all(not s[3]["tracking_abort"] for s in steps[:-1])
        k = len(steps)
        assert 3 <= k < 30  # 0.6 m behind a path that speeds up to 4 m/s: within a second and a half
        tc = env.config.training
        assert info["p_terminal"] == pytest.approx(tc.terminal_penalty_per_remaining_step * (env.max_steps - k))
    finally:
        env.close()
    # the option is what ends it: the same episode without it flies on past that step
    env = PerchingEnv()
    try:
        steps_off = _episode(env, [-1.0, 0.0, 0.0], k, monkeypatch, hold_at_start=True)
        assert len(steps_off) == k and not steps_off[-1][1] and not steps_off[-1][3]["tracking_abort"]
    finally:
        env.close()


def test_a_path_the_drone_tracks_does_not_abort():
    env = PerchingEnv(training_overrides={"abort_on_tracking_error": True})
    try:
        steps = _episode(env, [-0.3, 0.0, 0.0], 15)  # 1.2 m/s: within PX4's lag of its path
        assert len(steps) == 15
        assert not any(s[1] for s in steps) and not any(s[3]["tracking_abort"] for s in steps)
    finally:
        env.close()


def test_the_path_tether_mode_feeds_each_episodes_tether_everywhere():
    """``"path_tether"``: the path observation and the tether's length, drawn per episode by the
    env (``randomise_tether``) inside bounds that are the drawn range; the closed loop and the
    rollout feed the mission config's tether."""
    from gymnasium.utils.env_checker import check_env

    from sim_px4_bridge.training.env import tether_length_range

    env = PerchingEnv(training_overrides={"observation_mode": "path_tether", "randomise_tether": True,
                                          "tether_scale_range": [0.7, 1.5]})
    try:
        check_env(env, skip_render_check=True)
        assert env.observation_space.shape == (len(observation_layout("path_tether")),) == (9,)
        assert tether_length_range(env.config) == pytest.approx((0.7, 1.5))
        assert env.observation_space.low[8] == pytest.approx(0.7) and env.observation_space.high[8] == pytest.approx(1.5)
        seen = set()
        for seed in range(4):
            obs, _ = env.reset(seed=seed)
            assert obs[8] == pytest.approx(env.world.config.tether.length_m, abs=1e-6)  # the episode's own
            assert np.allclose(obs[:8], policy_observation("path", env._state.drone_pos, env._state.wraps, 0.0,
                                                           (0.0, 0.0, 0.0), env.interval), atol=1e-6)
            obs2, *_ = env.step(np.zeros(3, np.float32))
            assert obs2[8] == obs[8]  # the same tether all the episode
            seen.add(round(float(obs[8]), 4))
        assert len(seen) == 4 and all(0.7 <= v <= 1.5 for v in seen)
        cfg = env.config.replace(tether={"length_m": 1.25})
        s = ClosedLoopSettings.from_config(cfg)
        assert s.observation_mode == "path_tether" and s.tether_length_m == 1.25
        fed = []
        cl = ClosedLoopApproach(lambda o: (fed.append(np.array(o)), np.zeros(3))[1], s)
        cl.update(0.0, tuple(env.config.start.position_m), 0.0)
        assert fed[0].shape == (9,) and fed[0][8] == 1.25
        ro = []
        rollout(lambda o: (ro.append(np.array(o)), np.zeros(3))[1], env.config.start.position_m, 3, env.max_steps,
                (cfg.flight_volume.min_m, cfg.flight_volume.max_m), env.step_limits, (env.act_lo, env.act_hi),
                "path_tether", 1.25)
        assert [o[8] for o in ro] == [1.25, 1.25]
    finally:
        env.close()


def test_the_path_lag_mode_feeds_where_the_path_is_everywhere():
    """``"path_lag"``: the path observation and the waypoint being flown minus the position: in the
    env the waypoint the vehicle chases, in the closed loop the one it commanded last, in the
    rollout its previous waypoint minus the tracked vehicle (zero where the rollout's vehicle is at
    its waypoint)."""
    env = PerchingEnv(training_overrides={"observation_mode": "path_lag"})
    try:
        assert env.observation_space.shape == (len(observation_layout("path_lag")),) == (11,)
        actions = _actions()
        obs, infos, reset_info = _env_episode(env, actions)
        assert np.all(obs[0, 8:] == 0.0)  # at rest at its start
        lag = np.array([i["waypoint"] for i in infos]) - np.array([i["drone_pos"] for i in infos])
        assert np.allclose(obs[1:, 8:], lag[:-1], atol=1e-5) and np.abs(lag).max() > 0.2  # the vehicle behind
        start = tuple(reset_info["start"])
        s = dataclasses.replace(ClosedLoopSettings.from_config(env.config), interval_s=env.interval,
                                step_limits=env.step_limits)
        fed: list[np.ndarray] = []
        it = iter(actions)
        cl = ClosedLoopApproach(lambda o: (fed.append(np.array(o)), next(it))[1], s, start=start)
        states = [(reset_info["drone_pos"], reset_info["wraps"])] + [(tuple(i["drone_pos"]), i["wraps"])
                                                                     for i in infos[:-1]]
        for k, (pos, wraps) in enumerate(states):
            cl.update(k * env.interval, pos, wraps)
        assert np.allclose(np.array(fed)[1:, 8:], lag[:-1], atol=1e-6)  # the env's observation of the same state
        vol = (env.config.flight_volume.min_m, env.config.flight_volume.max_m)
        for tracked in (False, True):
            seen: list[np.ndarray] = []
            it = iter(actions)
            tracker = rollout_tracker(env.config.replace(approach={"rollout_vehicle": "tracked"}), start) if tracked else None
            path = rollout(lambda o: (seen.append(np.array(o)), next(it))[1], start, len(actions) + 1, env.max_steps,
                           vol, env.step_limits, (env.act_lo, env.act_hi), "path_lag", None, tracker)
            ro = np.array(seen)
            assert np.allclose(ro[:, 8:], path[:-1] - ro[:, :3], atol=1e-12)
            assert bool(np.abs(ro[1:, 8:]).max() > 0.1) is tracked
    finally:
        env.close()
