"""The behaviour-cloning anchor (``sim_px4_bridge/training/anchor.py``) on real SB3 SAC runs.

Pendulum rather than the perching env: the claim is about SAC's actor updates, and Pendulum
trains 400 timesteps in a few seconds. perch-train's refusal of a bad ``--anchor-weight`` is in
test_training_sacfd.py's ``test_bad_hyper_option_fails_before_the_run_folder``."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th

pytest.importorskip("stable_baselines3")
from stable_baselines3 import SAC  # noqa: E402

from sim_px4_bridge.training.anchor import PolicyAnchor  # noqa: E402


def _model() -> SAC:
    th.manual_seed(0)
    return SAC("MlpPolicy", gym.make("Pendulum-v1"), learning_starts=50, learning_rate=3e-3, batch_size=64,
               seed=0, device="cpu", policy_kwargs={"net_arch": [32, 32]})


def _probe() -> th.Tensor:
    return th.as_tensor(np.random.default_rng(1).uniform(-1.0, 1.0, (256, 3)), dtype=th.float32)


def _moved(model: SAC, before: th.Tensor, obs: th.Tensor) -> float:
    with th.no_grad():
        return float(((model.actor(obs, deterministic=True) - before) ** 2).sum(dim=1).mean())


def _train(weight: float) -> tuple[float, PolicyAnchor | None, SAC]:
    model, obs = _model(), _probe()
    with th.no_grad():
        before = model.actor(obs, deterministic=True).clone()
    anchor = PolicyAnchor(model, weight) if weight else None
    model.learn(400)
    return _moved(model, before, obs), anchor, model


def test_anchor_holds_the_actor_near_its_reference():
    free, _, _ = _train(0.0)
    held, anchor, model = _train(1000.0)
    assert anchor is not None
    # one anchor term per actor step: 400 timesteps, 50 of them before learning starts
    assert anchor.steps == model._n_updates == 350
    assert free > 1e-3, "without the anchor SAC should move the actor measurably"
    assert held < free / 20.0, (held, free)
    assert 0.0 <= anchor.last_deviation < free


def test_reference_is_the_actor_at_construction_and_stays_frozen():
    model = _model()
    anchor = PolicyAnchor(model, 1.0)
    for k, v in model.actor.state_dict().items():
        assert th.equal(anchor.reference.state_dict()[k], v), k
    ref = {k: v.clone() for k, v in anchor.reference.state_dict().items()}
    model.learn(120)
    assert all(th.equal(anchor.reference.state_dict()[k], v) for k, v in ref.items())
    assert not all(th.equal(model.actor.state_dict()[k], v) for k, v in ref.items())


def test_removed_anchor_stops_acting():
    model = _model()
    anchor = PolicyAnchor(model, 1.0)
    model.learn(80)
    n = anchor.steps
    assert n == 30
    anchor.remove()
    model.learn(40, reset_num_timesteps=False)
    assert anchor.steps == n


@pytest.mark.parametrize("weight", [0.0, -1.0, float("nan"), float("inf")])
def test_weight_must_be_finite_and_positive(weight):
    with pytest.raises(ValueError, match="anchor weight must be a finite number > 0"):
        PolicyAnchor(_model(), weight)


def test_perch_train_anchors_a_fine_tune_to_its_init_model(tmp_path):
    """``perch-train --init-from M --anchor-weight W``: one anchor term per gradient step, the
    reference is M's actor, run.json records it (the weight with the other hyper-parameters), and
    the model saved with the hook registered loads and stays near M."""
    import json
    from pathlib import Path

    from sim_px4_bridge.training.train import main

    src = Path(__file__).resolve().parents[3] / "models" / "sac_chain_nominal_s0.zip"
    out = tmp_path / "run"
    main(["--agent", "sac", "--timesteps", "40", "--learning-starts", "10", "--eval-freq", "1000",
          "--eval-episodes", "1", "--checkpoint-freq", "1000", "--no-progress", "--init-from", str(src),
          "--anchor-weight", "50", "--out", str(out)])
    run = json.loads((out / "run.json").read_text())
    assert run["hyper"]["anchor_weight"] == 50.0 and run["anchor_reference"] == "init_from"
    assert run["anchor_steps"] == 30  # 40 timesteps, one gradient step each after the first 10
    # 30 small steps from the reference: the deviation is measured and small, not zero
    assert 0.0 < run["anchor_last_deviation"] < 0.05
    final, ref = SAC.load(str(out / "final_model.zip"), device="cpu"), SAC.load(str(src), device="cpu")
    obs = th.as_tensor(np.random.default_rng(2).uniform(-1.0, 1.0, (512, 5)), dtype=th.float32)
    with th.no_grad():
        gap = float(((final.actor(obs, deterministic=True) - ref.actor(obs, deterministic=True)) ** 2).sum(1).mean())
    assert 0.0 < gap < 0.05, gap  # trained (not M itself), and held near M, whose actor was the reference


def test_reference_after_init_from_and_pretraining_is_labelled_so(tmp_path):
    """SACfD pre-trains after ``--init-from``: the anchor's reference is then M pre-trained further."""
    import json
    from pathlib import Path

    from sim_px4_bridge.training.train import main

    src = Path(__file__).resolve().parents[3] / "models" / "sacfd_AA-_chain_nominal_s0.zip"
    out = tmp_path / "run"
    main(["--agent", "sacfd_A", "--timesteps", "12", "--learning-starts", "10", "--pretrain-steps", "5",
          "--eval-freq", "1000", "--eval-episodes", "1", "--checkpoint-freq", "1000", "--no-progress",
          "--init-from", str(src), "--anchor-weight", "1", "--out", str(out)])
    run = json.loads((out / "run.json").read_text())
    assert run["anchor_reference"] == "init_from+pretrained" and run["anchor_steps"] == 2
