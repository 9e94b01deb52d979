"""SACfD's dual replay buffer: the paper's online/offline split, and sampling from both."""

import math

import numpy as np
import pytest

from sim_px4_bridge.training.sacfd import MAX_ONLINE, DualReplayBuffer, split_batch

gym = pytest.importorskip("gymnasium")


@pytest.mark.parametrize("n,lam", [(256, 1.0), (256, 2.0), (256, 3.0), (100, 4.0), (7, 2.0), (1, 2.0), (64, 0.5)])
def test_split_batch(n, lam):
    n_on, n_off = split_batch(n, lam)
    assert n_on == min(math.floor(n / lam), MAX_ONLINE, n)
    assert n_on + n_off == n
    assert n_off >= 0


def test_split_batch_values():
    assert split_batch(256, 2.0) == (128, 128)
    assert split_batch(256, 3.0) == (85, 171)
    assert split_batch(256, 1.0) == (256, 0)
    with pytest.raises(ValueError):
        split_batch(10, 0.0)


def _spaces():
    obs = gym.spaces.Box(-10, 10, (5,), np.float32)
    act = gym.spaces.Box(-1, 1, (3,), np.float32)
    return obs, act


def _offline(n):
    return {"obs": np.full((n, 5), 7.0, np.float32), "next_obs": np.full((n, 5), 7.0, np.float32),
            "actions": np.full((n, 3), 0.5, np.float32), "rewards": np.full(n, 9.0, np.float32),
            "dones": np.zeros(n, np.float32), "timeouts": np.zeros(n, np.float32)}


def test_dual_buffer_mixes_online_and_offline():
    obs_s, act_s = _spaces()
    buf = DualReplayBuffer(100, obs_s, act_s, device="cpu", offline=_offline(20), lam=4.0)
    # online empty: the whole batch is offline (pre-training)
    s = buf.sample(32)
    assert buf.last_split == (0, 32)
    assert np.all(s.rewards.numpy() == 9.0)
    for _ in range(10):
        o = np.zeros((1, 5), np.float32)
        buf.add(o, o, np.zeros((1, 3), np.float32), np.array([1.0]), np.array([False]), [{}])
    s = buf.sample(32)
    assert buf.last_split == (8, 24)
    r = s.rewards.numpy().ravel()
    assert (r == 1.0).sum() == 8 and (r == 9.0).sum() == 24
    assert s.observations.shape == (32, 5)


def test_dual_buffer_without_demos_is_plain():
    obs_s, act_s = _spaces()
    buf = DualReplayBuffer(100, obs_s, act_s, device="cpu", offline=None, lam=2.0)
    o = np.zeros((1, 5), np.float32)
    buf.add(o, o, np.zeros((1, 3), np.float32), np.array([1.0]), np.array([False]), [{}])
    buf.sample(16)
    assert buf.last_split == (16, 0)


def test_offline_truncation_is_not_termination():
    obs_s, act_s = _spaces()
    off = _offline(4)
    off["timeouts"][:] = 1.0  # truncated: must bootstrap (done mask 0)
    buf = DualReplayBuffer(10, obs_s, act_s, device="cpu", offline=off, lam=2.0)
    assert np.all(buf.sample(8).dones.numpy() == 0.0)
    off = _offline(4)
    off["dones"][:] = 1.0
    buf = DualReplayBuffer(10, obs_s, act_s, device="cpu", offline=off, lam=2.0)
    assert np.all(buf.sample(8).dones.numpy() == 1.0)


def test_init_from_copies_the_networks_and_the_entropy_coefficient(tmp_path):
    """``perch-train --init-from``: fine-tuning starts from the source's actor, critics and
    entropy coefficient (SB3 keeps the last outside the policy's state dict)."""
    pytest.importorskip("stable_baselines3")
    from pathlib import Path

    import torch as th
    from stable_baselines3 import SAC
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.train import Hyper, build_model, init_from

    src_path = Path(__file__).resolve().parents[3] / "models" / "sac_chain_nominal_s0.zip"
    env = DummyVecEnv([lambda: PerchingEnv()])
    model, _ = build_model("sac", env, Hyper(), 0, None, None, {})
    src = SAC.load(str(src_path), device="cpu")
    assert not th.equal(model.log_ent_coef, src.log_ent_coef)
    rec = init_from(model, src_path)
    assert rec["path"] == str(src_path) and len(rec["sha256"]) == 64
    for k, v in src.policy.state_dict().items():
        assert th.equal(model.policy.state_dict()[k], v), k
    assert th.equal(model.log_ent_coef, src.log_ent_coef)
    # not a model: a clear error naming the file
    bad = tmp_path / "not_a_model.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(SystemExit, match="not_a_model.zip: not an SB3 SAC model"):
        init_from(model, bad)
    with pytest.raises(SystemExit, match="no such model file"):
        init_from(model, tmp_path / "missing.zip")
    env.close()


@pytest.mark.parametrize("text,expected", [("auto", "auto"), ("auto_0.1", "auto_0.1"), ("0.05", 0.05)])
def test_ent_coef_option_passes_sb3_forms(text, expected):
    from sim_px4_bridge.training.train import _ent_coef

    assert _ent_coef(text) == expected


@pytest.mark.parametrize("text", ["autox", "auto_", "auto_-1", "0", "-0.1", "high"])
def test_ent_coef_option_refuses_the_rest(text):
    from sim_px4_bridge.training.train import _ent_coef

    with pytest.raises(SystemExit, match="--ent-coef"):
        _ent_coef(text)


def test_n_critics_reaches_the_policy():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.train import Hyper, build_model

    env = DummyVecEnv([lambda: PerchingEnv()])
    model, _ = build_model("sac", env, Hyper(n_critics=3, ent_coef="auto_0.1"), 0, None, None, {})
    assert len(model.critic.q_networks) == 3
    assert abs(float(model.log_ent_coef.exp()) - 0.1) < 1e-6
    env.close()


def test_demonstrations_replay_in_the_nominal_world_under_randomisation():
    """A randomised run's demonstration transitions are the nominal run's: the flights were
    recorded with the nominal tether and weight."""
    pytest.importorskip("stable_baselines3")
    import numpy as np
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.train import Hyper, build_model

    over = {"randomise_start": True, "randomise_tether": True, "tether_scale_range": [0.5, 2.0],
            "randomise_mass": True, "mass_scale_range": [0.1, 4.0]}
    bufs = []
    for o in (over, {"randomise_start": True}):
        env = DummyVecEnv([lambda o=o: PerchingEnv(training_overrides=o)])
        model, info = build_model("sacfd_A", env, Hyper(buffer_size=1000), 0, None, None, o)
        off = model.replay_buffer.offline
        bufs.append((info["demo_transitions"], off.observations[:off.size()].copy(), off.rewards[:off.size()].copy()))
        env.close()
    assert bufs[0][0] == bufs[1][0] > 0
    assert np.array_equal(bufs[0][1], bufs[1][1]) and np.array_equal(bufs[0][2], bufs[1][2])


@pytest.mark.parametrize("args,message", [
    (["--agent", "sac", "--ent-coef", "warm"], "--ent-coef 'warm'"),
    (["--agent", "sacfd_A", "--n-steps", "0"], "--n-steps 0"),
    (["--agent", "sac", "--anchor-weight", "-1"], "--anchor-weight -1.0: must be a finite number >= 0"),
    (["--agent", "sac", "--anchor-weight", "nan"], "--anchor-weight nan: must be a finite number >= 0"),
    (["--agent", "sac", "--anchor-weight", "inf"], "--anchor-weight inf: must be a finite number >= 0"),
])
def test_bad_hyper_option_fails_before_the_run_folder(tmp_path, capsys, args, message):
    from sim_px4_bridge.training.train import main

    out = tmp_path / "run"
    assert main([*args, "--timesteps", "10", "--out", str(out)]) == 2  # one line, exit 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def _episode(rewards, terminated):
    """One offline episode with observations 0, 1, 2, ... (so a sample says where it ended)."""
    n = len(rewards)
    obs = np.arange(n, dtype=np.float32)[:, None].repeat(5, 1)
    dones, timeouts = np.zeros(n, np.float32), np.zeros(n, np.float32)
    (dones if terminated else timeouts)[-1] = 1.0
    return {"obs": obs, "next_obs": obs + 1.0, "actions": np.zeros((n, 3), np.float32),
            "rewards": np.asarray(rewards, np.float32), "dones": dones, "timeouts": timeouts}


def test_n_step_returns_on_both_halves_stop_at_the_episode_end():
    """n = 3, gamma 0.5, demonstration rewards 1, 2, 4, 8 (terminated): from step 0 the return is
    1 + 0.5*2 + 0.25*4 = 3, bootstrapped from obs 3 with 0.5**3; from step 2 it is 4 + 0.5*8 = 8,
    with no bootstrap (terminated). Online transitions get the same treatment."""
    obs_s, act_s = _spaces()
    buf = DualReplayBuffer(50, obs_s, act_s, device="cpu", offline=_episode([1, 2, 4, 8], True), lam=2.0,
                           n_steps=3, gamma=0.5)
    s = buf.sample(400)  # online empty: all offline
    start = s.observations.numpy()[:, 0].astype(int)
    want_r = {0: 3.0, 1: 2 + 0.5 * 4 + 0.25 * 8, 2: 8.0, 3: 8.0}
    want_next = {0: 3.0, 1: 4.0, 2: 4.0, 3: 4.0}
    want_disc = {0: 0.125, 1: 0.125, 2: 0.25, 3: 0.5}
    assert set(start) == {0, 1, 2, 3}
    for i, k in enumerate(start):
        assert s.rewards.numpy()[i, 0] == pytest.approx(want_r[k]), k
        assert s.next_observations.numpy()[i, 0] == want_next[k], k
        assert s.discounts.numpy()[i, 0] == pytest.approx(want_disc[k]), k
        assert s.dones.numpy()[i, 0] == (1.0 if k >= 1 else 0.0), k
    # online: a truncated (timeout) episode of rewards 1, 1: the return stops but bootstraps
    for t in range(2):
        o = np.full((1, 5), 10.0 + t, np.float32)
        buf.add(o, o + 1.0, np.zeros((1, 3), np.float32), np.array([1.0]), np.array([t == 1]),
                [{"TimeLimit.truncated": t == 1}])
    s = buf.sample(400)
    on = s.observations.numpy()[:, 0] >= 10.0
    assert on.sum() == 200
    first = s.observations.numpy()[:, 0] == 10.0
    assert np.allclose(s.rewards.numpy()[first, 0], 1.5) and np.all(s.dones.numpy()[on, 0] == 0.0)


def test_one_step_dual_buffer_samples_as_sb3s_plain_buffer():
    """n_steps = 1 must not change a single bit of what SACfD trained on before n-step existed."""
    from stable_baselines3.common.buffers import ReplayBuffer

    obs_s, act_s = _spaces()
    dual = DualReplayBuffer(50, obs_s, act_s, device="cpu", offline=None)
    plain = ReplayBuffer(50, obs_s, act_s, device="cpu")
    rng = np.random.default_rng(0)
    for t in range(30):
        o, a = rng.normal(size=(1, 5)).astype(np.float32), rng.uniform(-1, 1, (1, 3)).astype(np.float32)
        args = (o, o + 1, a, rng.normal(size=1), np.array([t % 7 == 6]), [{}])
        dual.add(*args)
        plain.add(*args)
    np.random.seed(3)
    a = dual.sample(64)
    np.random.seed(3)
    b = plain.sample(64)
    assert a.discounts is None
    for f in ("observations", "actions", "next_observations", "dones", "rewards"):
        assert np.array_equal(getattr(a, f).numpy(), getattr(b, f).numpy()), f


def test_n_steps_below_one_is_refused():
    obs_s, act_s = _spaces()
    with pytest.raises(ValueError, match="n_steps must be >= 1"):
        DualReplayBuffer(10, obs_s, act_s, device="cpu", n_steps=0)


def test_n_steps_reaches_sac_and_sacfd():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.buffers import NStepReplayBuffer
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.train import Hyper, build_model

    env = DummyVecEnv([lambda: PerchingEnv()])
    sac, _ = build_model("sac", env, Hyper(n_steps=4, buffer_size=1000), 0, None, None, {})
    assert isinstance(sac.replay_buffer, NStepReplayBuffer) and sac.replay_buffer.n_steps == 4
    sacfd, _ = build_model("sacfd_A", env, Hyper(n_steps=4, buffer_size=1000, gamma=0.9), 0, None, None, {})
    rb = sacfd.replay_buffer
    assert rb.n_steps == 4 and rb.gamma == 0.9 and isinstance(rb.offline, NStepReplayBuffer) and rb.offline.n_steps == 4
    env.close()


def test_finite_horizon_ends_the_return_at_the_time_limit_in_both_buffers():
    """``Hyper.finite_horizon``: a truncated transition (the 3 s limit) is a done one, online and
    in the demonstrations; by default both bootstrap past it as SB3 does."""
    obs_s, act_s = _spaces()
    off = _offline(4)
    off["timeouts"][:] = 1.0
    buf = DualReplayBuffer(10, obs_s, act_s, device="cpu", offline=off, lam=2.0, handle_timeout_termination=False)
    assert np.all(buf.sample(8).dones.numpy() == 1.0)  # the demonstrations' time limit ends their return
    o = np.zeros((1, 5), np.float32)
    buf.add(o, o, np.zeros((1, 3), np.float32), np.array([1.0]), np.array([True]), [{"TimeLimit.truncated": True}])
    on = buf.sample(8)
    assert buf.last_split == (4, 4) and np.all(on.dones.numpy() == 1.0)
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.train import Hyper, build_model

    env = DummyVecEnv([lambda: PerchingEnv()])
    for agent in ("sac", "sacfd_A"):
        m, _ = build_model(agent, env, Hyper(buffer_size=1000, finite_horizon=True), 0, None, None, {})
        assert m.replay_buffer.handle_timeout_termination is False
        d, _ = build_model(agent, env, Hyper(buffer_size=1000), 0, None, None, {})
        assert d.replay_buffer.handle_timeout_termination is True
    assert m.replay_buffer.offline.handle_timeout_termination is False
    env.close()
