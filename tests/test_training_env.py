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
    env = PerchingEnv()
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
