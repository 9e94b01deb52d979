"""The one episode loop (rollout.py): what it records, when it stops, and its observer hooks."""

import numpy as np
import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from policy_export.standin import StandInPerchingEnv
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.rollout import EpisodeObserver, rollout

NOMINAL = load_config(CONFIG_DIR / "nominal.toml")


def _by_hand(env, act, seed, options=None):
    """The loop every tool used to write: reset, act, step until terminated or truncated."""
    obs, info0 = env.reset(seed=seed, options=options)
    rows, total = [], 0.0
    while True:
        a = act(obs)
        nobs, r, te, tr, info = env.step(a)
        rows.append((obs, a, r, nobs, te, tr))
        total += r
        obs = nobs
        if te or tr:
            return info0, rows, total, info


def test_an_episode_is_the_hand_written_loop_bit_for_bit():
    env = StandInPerchingEnv(NOMINAL)
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    ep = rollout(env, lambda o: rng_a.uniform(-1, 1, 3).astype(np.float32), seed=4)
    info0, rows, total, info = _by_hand(env, lambda o: rng_b.uniform(-1, 1, 3).astype(np.float32), 4)
    assert len(ep) == len(rows) == env.max_steps and ep.seed == 4 and ep.reset_info == info0
    assert ep.total_return == total and ep.info == info and ep.ended
    assert np.array_equal(ep.first_obs, rows[0][0])
    for st, (obs, a, r, nobs, te, tr) in zip(ep.steps, rows):
        assert np.array_equal(st.obs, obs) and np.array_equal(st.action, a) and st.reward == r
        assert np.array_equal(st.next_obs, nobs) and (st.terminated, st.truncated) == (te, tr)
    for prev, nxt in zip(ep.steps, ep.steps[1:]):
        assert nxt.obs is prev.next_obs  # each action is chosen from the observation the last step returned


def test_max_steps_stops_early_and_the_action_reaches_the_env_as_returned():
    env = StandInPerchingEnv(NOMINAL)
    ep = rollout(env, lambda o: np.array([0.5, 0.0, -0.5]), seed=0, max_steps=3)
    assert len(ep) == 3 and not ep.ended
    assert ep.steps[0].action.dtype == np.float64  # not cast: a caller casts where the env must see float32
    assert rollout(env, lambda o: np.zeros(3), seed=0, max_steps=0).steps == []


class _Log(EpisodeObserver):
    def __init__(self):
        self.events = []

    def on_reset(self, env, obs, info):
        self.events.append(("reset", env.world.steps))

    def on_world_step(self, env, state):
        self.events.append(("world", env.world.steps, state.t))

    def on_step(self, env, step):
        self.events.append(("step", env.world.steps))


def test_the_observer_sees_every_world_step_and_the_hook_is_put_back():
    env = PerchingEnv(NOMINAL)
    try:
        mine = lambda s: None  # noqa: E731 - an earlier hook on the env: restored afterwards
        env.world_step_hook = mine
        log = _Log()
        ep = rollout(env, lambda o: np.zeros(3, np.float32), seed=0, observer=log, max_steps=2)
        assert env.world_step_hook is mine
        n = env.n_sub
        want = [("reset", 0)]
        for k in range(2):
            want += [("world", k * n + i, (k * n + i) * env.world.dt) for i in range(1, n + 1)] + [("step", (k + 1) * n)]
        assert [e[:2] for e in log.events] == [w[:2] for w in want]
        assert all(e[2] == pytest.approx(w[2]) for e, w in zip(log.events, want) if e[0] == "world")
        assert len(ep) == 2
    finally:
        env.close()


def test_a_hook_fails_loudly_on_an_env_without_world_steps():
    with pytest.raises(TypeError, match="no world_step_hook"):
        rollout(StandInPerchingEnv(NOMINAL), lambda o: np.zeros(3), seed=0, observer=_Log())
    # an observer that does not watch world steps flies any env
    assert len(rollout(StandInPerchingEnv(NOMINAL), lambda o: np.zeros(3), seed=0, observer=EpisodeObserver())) > 0
