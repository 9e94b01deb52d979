"""The Q-filtered cloning term on the demonstrations (``sim_px4_bridge.training.demo_bc``)."""

import numpy as np
import pytest

th = pytest.importorskip("torch")

from sim_px4_bridge.training.demo_bc import DemoCloning, q_filtered_bc  # noqa: E402


def test_the_filter_keeps_only_demonstrations_the_critics_rate_above_the_actor():
    mu = th.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.5, 0.0]], requires_grad=True)
    demo = th.tensor([[0.5, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    q_demo = th.tensor([[2.0], [1.0], [3.0]])
    q_mu = th.tensor([[1.0], [1.0], [4.0]])  # only the first demonstration is rated above the actor
    term, kept = q_filtered_bc(mu, demo, q_demo, q_mu)
    assert kept == pytest.approx(1 / 3) and float(term) == pytest.approx(0.25 / 3)
    term.backward()
    # the pull moves the kept row's action towards its demonstration and leaves the others alone
    assert mu.grad[0, 0] < 0 and float(mu.grad[1:].abs().sum()) == 0.0


def test_the_cloning_term_pulls_the_actor_towards_the_demonstrations(tmp_path):
    """On an SACfD model with demonstrations, actor steps with the term move its actions on the
    demonstrated states towards the demonstrated actions (critics untrained: the filter keeps about
    half)."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.train import Hyper, build_model

    venv = DummyVecEnv([lambda: PerchingEnv()])
    model, _ = build_model("sacfd_A", venv, Hyper(buffer_size=1000), 0, None, None, {})
    off = model.replay_buffer.offline
    obs = th.as_tensor(off.observations[: off.size(), 0])
    acts = th.as_tensor(off.actions[: off.size(), 0])

    def gap() -> float:
        with th.no_grad():
            return float(((model.actor(obs, deterministic=True) - acts) ** 2).sum(dim=1).mean())

    before = gap()
    cloning = DemoCloning(model, 50.0)
    opt = model.actor.optimizer
    for _ in range(30):  # the hook adds its gradient to each actor step (here the only one)
        opt.zero_grad()
        opt.step()
    assert cloning.steps == 30 and 0.0 < cloning.last_kept <= 1.0
    assert gap() < before
    cloning.remove()
    venv.close()
