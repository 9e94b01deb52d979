"""The analytical baseline agent (baseline.py): its data, its timing, and that it is flown at it."""

import numpy as np
import pytest

from repo_data import matches_provenance
from sim_px4_bridge.training.baseline import BASELINE_CSV, BASELINE_RATE_HZ, BaselineAgent, load_baseline

LO, HI = np.array([-2.5, -0.5, 1.5]), np.array([2.5, 0.5, 4.0])


def obs_at(step, max_steps=60):
    return np.array([0.0, 0.0, 0.0, 0.0, step / max_steps], dtype=np.float32)


def test_baseline_data_is_twenty_waypoints_at_two_mps():
    wp = load_baseline()
    assert wp.shape == (20, 3)
    steps = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    np.testing.assert_allclose(steps * BASELINE_RATE_HZ, 2.0, atol=1e-3)  # 0.1 m per 1/20 s
    assert np.all(np.diff(wp[:, 0]) < 0) and np.all(wp[:, 1] == 0.0)  # towards -x, in the x-z plane
    np.testing.assert_allclose(wp[-1], [0.0, 0.0, 3.19921875])  # ends 0.5 m above the branch at (0, 0, 2.7)


def test_baseline_copy_is_the_file_its_provenance_names():
    assert matches_provenance(BASELINE_CSV)


def test_timing_at_the_env_interval_is_one_waypoint_per_step():
    ag = BaselineAgent(0.05, 60, LO, HI)
    wp = load_baseline()
    np.testing.assert_allclose(ag.start(), wp[0])
    for j in range(19):  # step j tracks the waypoint due when it ends: waypoint j + 1 at (j + 1) / 20 s
        np.testing.assert_allclose(ag.waypoint_for_step(j), wp[j + 1], atol=1e-12)
        assert ag.step_index(obs_at(j)) == j
    for j in range(19, 60):  # then it holds the last one
        np.testing.assert_allclose(ag.waypoint_for_step(j), wp[-1])
    # the action maps back to the waypoint through the env's box
    a = ag(obs_at(4))
    np.testing.assert_allclose(LO + (a + 1.0) / 2.0 * (HI - LO), wp[5], atol=1e-6)


def test_timing_holds_for_another_interval():
    # at 40 Hz every other env step lands on a waypoint and the others halfway: still 2 m/s, 0.95 s long
    ag = BaselineAgent(0.025, 120, LO, HI)
    wp = load_baseline()
    np.testing.assert_allclose(ag.waypoint_for_step(1), wp[1], atol=1e-12)
    np.testing.assert_allclose(ag.waypoint_for_step(0), (wp[0] + wp[1]) / 2.0, atol=1e-12)
    np.testing.assert_allclose(ag.waypoint_for_step(37), wp[19], atol=1e-12)
    assert ag.step_index(np.array([0, 0, 0, 0, 37 / 120], dtype=np.float32)) == 37


def test_flown_in_the_env_at_about_two_mps():
    """20 env steps (1 s) in the real env: the drone covers the 1.9 m arc at the intended speed."""
    from sim_px4_bridge.training.env import PerchingEnv

    env = PerchingEnv(training_overrides={"action_mode": "box"})  # the speed of its own trajectory
    try:
        ag = BaselineAgent.for_env(env)
        assert env.interval == pytest.approx(1.0 / BASELINE_RATE_HZ)
        obs, _ = env.reset(seed=0, options={"start": ag.start()})
        p0 = np.array(obs[:3], dtype=np.float64)
        for _ in range(19):
            obs, *_ = env.step(ag(obs))
        travelled = p0[0] - float(obs[0])
        mean_speed = travelled / (19 * env.interval)
        assert 1.6 < mean_speed < 2.4, mean_speed  # measured 1.92 m/s with the env's "reach" feed-forward
    finally:
        env.close()
