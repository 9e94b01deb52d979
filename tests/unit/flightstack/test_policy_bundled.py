"""The bundled policies in ``policies/``: a fresh clone must be able to fly them without training."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.planning.policy import load_policy

ROOT = Path(__file__).resolve().parents[3]
BUNDLED = sorted((ROOT / "policies").glob("*.onnx"))

pytestmark = pytest.mark.skipif(not BUNDLED, reason="no bundled policy in policies/")


@pytest.mark.parametrize("path", BUNDLED, ids=[p.name for p in BUNDLED])
def test_bundled_policy_loads_fits_nominal_and_says_where_it_came_from(path):
    policy = load_policy(path, load_config(CONFIG_DIR / "nominal.toml"))  # probes + mission check
    c = policy.contract
    assert c.training_command and c.training_seed is not None
    assert c.parity["n_observations"] >= 10_000 and c.parity["max_abs_waypoint_error_m"] <= 1e-5
    obs = [2.0, 0.0, 3.15, 0.0, 0.0] + [0.0] * (policy.n_obs - 5)  # the path's velocity at rest, if it takes it
    wp = policy.waypoint(obs)
    assert wp.shape == (3,)
    if c.action_mode == "offset":  # the graph gives the requested step, within the step bound
        assert np.all(np.abs(wp) <= c.step_limits.step_max_m)
    else:  # the graph gives the waypoint, inside the box
        assert np.all(wp >= policy.box_min_m) and np.all(wp <= policy.box_max_m)


@pytest.mark.parametrize("path", BUNDLED, ids=[p.name for p in BUNDLED])
def test_bundled_policy_matches_its_committed_model(path):
    """The source model is committed in models/ (found by the sha256 the export recorded, so a
    renamed file still counts) and the ONNX file is that model's actor."""
    policy = load_policy(path)
    digest = policy.contract.provenance["model_sha256"]
    found = [z for z in sorted((ROOT / "models").rglob("*.zip")) if hashlib.sha256(z.read_bytes()).hexdigest() == digest]
    assert found, f"the source model {policy.contract.provenance.get('model_file')} (sha256 {digest[:12]}) is not in models/"
    src = found[0]
    torch = pytest.importorskip("torch")
    from stable_baselines3 import SAC

    model = SAC.load(src, device="cpu", custom_objects={"buffer_size": 1, "replay_buffer_class": None,
                                                        "replay_buffer_kwargs": {}})
    obs = np.random.default_rng(3).uniform(policy.obs_low, policy.obs_high, (10_000, policy.n_obs)).astype(np.float32)
    _, act = policy.run(obs)
    with torch.no_grad():
        ref = model.policy(torch.as_tensor(obs), deterministic=True).numpy()
    assert np.max(np.abs(act - ref)) <= 1e-5


@pytest.mark.parametrize("path", BUNDLED, ids=[p.name for p in BUNDLED])
def test_bundled_policy_flies_perch_eval(path):
    """perch-eval's own loader flies the ONNX file in PerchingEnv (the rates it reaches are perch-eval's to report)."""
    ev = pytest.importorskip("sim_px4_bridge.training.evaluate")
    from sim_px4_bridge.training.provenance import trained_task

    cfg = load_config(CONFIG_DIR / "nominal.toml")
    cfg = cfg.replace(training=trained_task(path))  # flown with its own actions and observation
    res = ev.evaluate(ev.load_policy(path, cfg), episodes=2, seed=0, config=cfg)
    assert res["episodes"] == 2
    assert all(r["steps"] > 0 for r in res["per_episode"])
