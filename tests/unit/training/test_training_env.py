"""PerchingEnv: gymnasium's checker, registration, reproducibility, randomisation, vector envs."""

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from sim_px4_bridge.training import ENV_ID  # noqa: E402  (registers the id)
from sim_px4_bridge.training.env import PerchingEnv  # noqa: E402


def test_env_checker_passes():
    from gymnasium.utils.env_checker import check_env

    env = PerchingEnv()
    check_env(env, skip_render_check=True)
    env.close()


def test_registered_id():
    env = gym.make(ENV_ID)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (5,)
    env.close()


def _rollout(env, seed, n=15):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    for _ in range(n):
        obs, r, te, tr, _ = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        out.append(np.r_[obs, r])
        if te or tr:
            break
    return out


def test_same_seed_same_episode_and_two_envs_in_one_process():
    a = PerchingEnv(training_overrides={"randomise_start": True})
    b = PerchingEnv(training_overrides={"randomise_start": True})
    ra, rb = _rollout(a, 3), _rollout(b, 3)
    assert len(ra) == len(rb)
    for x, y in zip(ra, rb):
        assert np.array_equal(x, y)
    rc = _rollout(a, 4)
    assert not np.array_equal(ra[0], rc[0])  # another seed, another start on the arc
    a.close()
    b.close()


def test_observation_and_action_scaling():
    env = PerchingEnv(training_overrides={"action_mode": "box"})
    obs, info = env.reset(seed=0)
    assert np.allclose(obs[:3], env.config.start.position_m, atol=1e-5)
    assert obs[3] == 0.0 and obs[4] == 0.0
    lo, hi = env.config.training.action_min_m, env.config.training.action_max_m
    assert np.allclose(env.action_to_waypoint(np.array([-1, -1, -1])), lo)
    assert np.allclose(env.action_to_waypoint(np.array([1, 1, 1])), hi)
    wp = np.array([0.3, 0.1, 3.2])
    assert np.allclose(env.action_to_waypoint(env.waypoint_to_action(wp)), wp, atol=1e-5)
    obs, r, te, tr, info = env.step(env.waypoint_to_action(obs[:3]))
    assert obs[4] == pytest.approx(1 / env.max_steps)
    assert env.n_sub == 12  # 0.05 s at 240 Hz
    env.close()


def test_randomisation_switches():
    over = {"randomise_start": True, "randomise_tether": True, "randomise_mass": True,
            "randomise_branch_radius": True, "mocap_noise": True}
    env = PerchingEnv(training_overrides=over)
    starts, lengths = set(), set()
    for s in range(3):
        _, info = env.reset(seed=s)
        starts.add(tuple(np.round(info["start"], 6)))
        lengths.add(env.world.config.tether.length_m)
    assert len(starts) == 3 and len(lengths) == 3
    lo, hi = env.config.training.tether_scale_range
    assert all(lo * 1.0 <= L <= hi * 1.0 for L in lengths)
    env.close()


def test_randomised_long_tethers_and_thin_bars_get_the_segments_the_bar_needs():
    """The paper's randomised agent samples tethers up to +100 %, and the lab's bars are 5 to 25 mm:
    the nominal 52 segments would be too long for either (the cord could cut through the bar
    between two nodes; the config refuses them), so each episode's world has the segments its
    tether and bar need (``MissionConfig.tether_segments``)."""
    from flightstack.core.config import max_chain_segment_m

    env = PerchingEnv(training_overrides={"randomise_tether": True, "tether_scale_range": [1.5, 2.0],
                                          "randomise_branch_radius": True, "branch_radius_range_m": [0.005, 0.025]})
    for s in range(3):
        env.reset(seed=s)
        cfg = env.world.config
        n = cfg.tether_segments
        assert 1.5 <= cfg.tether.length_m <= 2.0 and 0.005 <= cfg.branch.radius_m <= 0.025
        assert cfg.tether.length_m / n <= max_chain_segment_m(cfg.branch.radius_m, cfg.tether.radius_m) + 1e-12
        assert env.world._x.shape[0] == n + 1  # the world built that many
        _, _, term, trunc, _ = env.step(env.action_space.sample())
    env.close()


def test_a_randomised_start_distance_is_drawn_from_its_range_at_the_start_height():
    env = PerchingEnv(training_overrides={"randomise_start": True, "start_arc_deg": 0.0,
                                          "randomise_start_distance": True, "start_distance_range_m": [1.5, 2.5]})
    rel0 = env._nominal_start - env.branch
    dists = []
    for s in range(8):
        _, info = env.reset(seed=s)
        rel = np.asarray(info["start"]) - env.branch
        assert 1.5 <= rel[0] <= 2.5 and rel[1] == pytest.approx(rel0[1]) and rel[2] == pytest.approx(rel0[2])
        dists.append(rel[0])
    assert max(dists) - min(dists) > 0.3  # drawn, not one value
    env.close()


def test_start_on_arc_is_the_arc_the_random_starts_come_from():
    import math

    env = PerchingEnv(training_overrides={"randomise_start": True, "start_arc_deg": 20.0})
    assert np.allclose(env.start_on_arc(0.0), env._nominal_start, atol=1e-12)
    rel0 = env._nominal_start - env.branch
    el0 = math.atan2(rel0[2], rel0[0])
    for s in range(5):
        _, info = env.reset(seed=s)
        rel = np.asarray(info["start"]) - env.branch
        assert math.hypot(rel[0], rel[2]) == pytest.approx(math.hypot(rel0[0], rel0[2]))
        assert abs(math.degrees(math.atan2(rel[2], rel[0]) - el0)) <= 10.0 + 1e-9
        assert np.allclose(env.start_on_arc(math.atan2(rel[2], rel[0]) - el0), info["start"])
    env.close()


def test_log_uniform_scales_weigh_light_and_heavy_alike():
    """Log-uniform over 0.1-4x mass: about log(10)/log(40) = 62 % of episodes below x1 (uniform: 23 %)."""
    over = {"randomise_mass": True, "mass_scale_range": [0.1, 4.0], "scale_sampling": "log_uniform"}
    env = PerchingEnv(training_overrides=over)
    m0 = env.config.weight.mass_kg
    env.reset(seed=0)
    scales = np.array([env._episode_config().weight.mass_kg / m0 for _ in range(400)])
    env.close()
    assert scales.min() >= 0.1 and scales.max() <= 4.0
    assert 0.55 < np.mean(scales < 1.0) < 0.69


def test_log_uniform_scales_refuse_a_zero_bound():
    from flightstack.core.errors import ConfigError

    with pytest.raises(ConfigError, match=r"\[training\] mass_scale_range = \[0.0, 2.0\].*log_uniform"):
        PerchingEnv(training_overrides={"mass_scale_range": [0.0, 2.0], "scale_sampling": "log_uniform"})
    with pytest.raises(ConfigError, match=r"tether_scale_range = \[2.0, 0.5\]: the lower bound"):
        PerchingEnv(training_overrides={"tether_scale_range": [2.0, 0.5]})


def test_subproc_vec_env():
    from stable_baselines3.common.vec_env import SubprocVecEnv

    def make(i):
        def _f():
            e = PerchingEnv()
            e.reset(seed=i)
            return e
        return _f

    venv = SubprocVecEnv([make(0), make(1)])
    obs = venv.reset()
    assert obs.shape == (2, 5)
    obs, r, d, infos = venv.step(np.zeros((2, 3), np.float32))
    assert obs.shape == (2, 5) and r.shape == (2,)
    venv.close()


def test_early_termination_is_charged_for_every_lost_step():
    env = PerchingEnv(training_overrides={"early_stop_distance_m": 0.5})  # the start is 2 m away
    obs, _ = env.reset(seed=0)
    obs, r, te, tr, info = env.step(env.waypoint_to_action(obs[:3]))
    assert te and not tr
    tc = env.config.training
    assert info["p_terminal"] == pytest.approx(tc.terminal_penalty_per_remaining_step * (env.max_steps - 1))
    assert r < tc.terminal_penalty_per_remaining_step * (env.max_steps - 1) + 1.0
    assert info["success"] is False
    env.close()


def _random_until_done(env, seed, n=60):
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(n):
        obs, r, te, tr, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
        if te or tr:
            return r, te, tr, info
    raise AssertionError("episode did not end")


#: the multibody tether at its own settings: the world that diverges (the chain tether does not)
MULTIBODY = {"sim": {"tether_model": "multibody", "substeps": 8}, "tether": {"segments": 10, "drag_coefficient": 0.0},
             "weight": {"drag_coefficient": 0.0}}


def test_a_diverged_world_ends_the_episode_as_a_failure_without_shaped_reward():
    """The world's own divergence flag (unclamped multibody tether, random flight: it diverges) ends it."""
    from flightstack.core.overrides import mission_config

    env = PerchingEnv(mission_config(None, MULTIBODY), training_overrides={"randomise_start": True, "action_mode": "box"})
    assert env.config.sim.tether_max_joint_rate_radps >= 1e4  # the world's default: no clamp
    seen = 0
    tc = env.config.training
    for seed in range(4):
        r, te, tr, info = _random_until_done(env, seed)
        if not info["diverged"]:
            continue
        seen += 1
        assert env.world.diverged and te and not tr
        assert info["success"] is False and info["two_wraps"] is False
        assert "r_approach" not in info and "r_wrap" not in info  # no shaped term from that state
        lost = env.max_steps - round(float(env._steps))
        assert r == pytest.approx(tc.collision_penalty + tc.terminal_penalty_per_remaining_step * lost)
    assert seen >= 2  # measured: 10 of 10 random episodes diverge without the clamp
    env.close()


def test_divergence_is_read_from_the_world_state(monkeypatch):
    """A world that reports diverged mid-step ends the step there, whatever the drone does."""
    import dataclasses

    env = PerchingEnv()
    obs, _ = env.reset(seed=0)
    real_step = env.world.step
    calls = {"n": 0}

    def step(n=1):
        calls["n"] += 1
        s = real_step(n)
        return dataclasses.replace(s, diverged=calls["n"] >= 5)

    monkeypatch.setattr(env.world, "step", step)
    obs, r, te, tr, info = env.step(env.waypoint_to_action(obs[:3]))  # hover: physically nothing happens
    assert calls["n"] == 5  # the rest of the waypoint interval is not simulated
    assert te and info["diverged"] and info["success"] is False
    assert r == pytest.approx(env.tcfg.collision_penalty + env.tcfg.terminal_penalty_per_remaining_step * (env.max_steps - 1))
    env.close()


def test_the_tether_joint_rate_clamp_is_the_worlds_only(monkeypatch):
    """The env sets no clamp of its own: every maxJointVelocity is the world's [sim] value (the
    multibody tether's joints; the chain tether has none)."""
    import pybullet as pb

    from flightstack.core.config import TrainingConfig
    from flightstack.core.overrides import mission_config

    assert not hasattr(TrainingConfig(), "tether_max_joint_velocity_radps")
    seen = []
    real = pb.changeDynamics

    def spy(*a, **kw):
        if "maxJointVelocity" in kw:
            seen.append(kw["maxJointVelocity"])
        return real(*a, **kw)

    monkeypatch.setattr(pb, "changeDynamics", spy)
    for rate in (60.0, 1.0e4):
        seen.clear()
        sets = {**MULTIBODY, "sim": {**MULTIBODY["sim"], "tether_max_joint_rate_radps": rate}}
        env = PerchingEnv(mission_config(None, sets))
        env.reset(seed=0)
        env.step(np.zeros(3, np.float32))
        assert seen and all(v == rate for v in seen)
        env.close()


def test_the_action_box_is_absolute_world_coordinates(monkeypatch):
    """action_min_m/action_max_m are world ENU positions: moving the branch does not move the box.
    Checked where it matters: the waypoint each action makes, and the position target the env
    hands the world's PX4 controller, are the same world points with the branch moved."""
    from flightstack.core.overrides import mission_config

    nominal = mission_config(None, {})
    moved = mission_config(None, {"branch": {"position_m": [0.5, 0.0, 2.9]}})
    assert moved.branch.position_m != nominal.branch.position_m
    assert moved.training.action_min_m == nominal.training.action_min_m
    actions = [-np.ones(3), np.ones(3), np.zeros(3), np.array([0.5, -0.25, 0.8])]
    lo, hi = np.asarray(nominal.training.action_min_m), np.asarray(nominal.training.action_max_m)
    targets = {}
    for name, cfg in (("nominal", nominal), ("moved", moved)):
        env = PerchingEnv(cfg, training_overrides={"action_mode": "box"})
        sent = []
        real = env.world.set_target
        monkeypatch.setattr(env.world, "set_target", lambda t, sent=sent, real=real: (sent.append(t), real(t))[1])
        wps = []
        for a in actions:
            env.reset(seed=0)
            _obs, _r, _te, _tr, info = env.step(a.astype(np.float32))
            wps.append(info["waypoint"])
        targets[name] = ([list(t.position) for t in sent], wps)
        env.close()
    for name in targets:
        sent_pos, wps = targets[name]
        assert sent_pos == wps  # the waypoint is what the world's controller is told to fly to
        np.testing.assert_allclose(wps[0], lo)
        np.testing.assert_allclose(wps[1], hi)
        np.testing.assert_allclose(wps[2], (lo + hi) / 2)
        np.testing.assert_allclose(wps[3], lo + (actions[3] + 1.0) / 2.0 * (hi - lo))
    assert targets["nominal"] == targets["moved"]  # bit for bit: the branch does not enter the box


@pytest.mark.parametrize("mode", ["reach", "difference"])
def test_each_waypoint_flies_with_the_flight_stacks_feed_forward(monkeypatch, mode):
    """step() sends its waypoint with ``flightstack.core.waypoint_ff.waypoint_feedforward`` (the rule
    the closed loop flies with): from the true position (reach) or the previous waypoint
    (difference), clipped to the config's limit."""
    from flightstack.core.waypoint_ff import waypoint_feedforward

    env = PerchingEnv(training_overrides={"waypoint_ff_mode": mode, "waypoint_velocity_ff_max_mps": 2.5, "action_mode": "box"})
    env.reset(seed=0)
    sent = []
    real = env.world.set_target
    monkeypatch.setattr(env.world, "set_target", lambda t: (sent.append(t), real(t))[1])
    prev = np.asarray(env.config.start.position_m, dtype=float)  # the episode's start
    for a in ([-1.0, 0.0, 0.0], [0.2, 0.0, 0.3], [0.0, 0.1, 0.0]):
        pos = np.asarray(env._state.drone_pos)
        env.step(np.array(a, np.float32))
        wp = env.action_to_waypoint(np.array(a, np.float32))
        assert sent[-1].position == tuple(wp)
        np.testing.assert_array_equal(np.asarray(sent[-1].velocity),
                                      waypoint_feedforward(wp, pos, prev, env.interval, mode, 2.5))
        prev = wp
    assert len(sent) == 3
    assert np.linalg.norm(sent[0].velocity) == pytest.approx(2.5)  # the far first waypoint: clipped
    env.close()


def test_the_random_policy_is_seeded_uniform_actions_and_reproducible():
    """perch-eval --policy random: the reference the trained agents are measured against
    (docs/training.md) is uniform actions from default_rng(0), the same episodes every time."""
    from sim_px4_bridge.training.evaluate import evaluate, load_policy

    env = PerchingEnv(training_overrides={"randomise_start": True})
    a = evaluate(load_policy("random"), episodes=2, seed=5, env=env)
    b = evaluate(load_policy("random"), episodes=2, seed=5, env=env)
    rng = np.random.default_rng(0)
    c = evaluate(lambda o: rng.uniform(-1.0, 1.0, 3).astype(np.float32), episodes=2, seed=5, env=env)
    env.close()
    assert a["per_episode"] == b["per_episode"] == c["per_episode"]
    assert len({r["return"] for r in a["per_episode"]}) == 2  # two different episodes, not one replayed


@pytest.mark.parametrize("ends", [False, True])
def test_fouling_ends_the_episode_as_a_collision_only_when_asked(ends):
    """With ``fouling_ends_episode`` a fouled step (the tracker's own flag: weight or cord on the
    drone) terminates with the collision penalty; without it the episode flies on."""
    env = PerchingEnv(training_overrides={"fouling_ends_episode": ends})
    env.reset(seed=0)
    env._perch.fouled = True  # the tracker keeps a fouling for the rest of the episode
    _obs, reward, terminated, _trunc, info = env.step(np.zeros(env.action_space.shape, np.float32))
    assert terminated is ends and info["collision"] is ends
    assert (info["p_collision"] == env.tcfg.collision_penalty) is ends
    env.close()
