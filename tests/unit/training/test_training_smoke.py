"""A short SACfD [A, A-] run (demonstration pre-training + a few thousand interaction steps): it
writes what a run must write, and it beats uniform random actions and SAC's untrained actor on the
perch definition (``sim_px4_bridge.perch``: on the bar, clear of the branch, nothing fouled, the
stack's descent hangs), on the same held-out episodes.

The run is the bundled path policy's recipe (``docs/training.md``, "The path action with the
stiffer position loop": the path observation, the 9.8 m/s^2 bound, the demonstrations at their
recorded speed, ``mission_configs/nominal.toml``) cut to its first 5k timesteps, seed
1: that campaign run's validation reached 0.4 there. The run is made once for both tests.
"""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

SET = "sim.tether_substeps=10"  # a --set the run must record (the default value: the world is unchanged)
CONFIG = "mission_configs/nominal.toml"
TASK = ("training.observation_mode=path", "training.waypoint_accel_max_mps2=9.8")
EPISODES, SEED = 10, 100


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    from sim_px4_bridge.training.train import main

    out = tmp_path_factory.mktemp("smoke") / "run"
    rc = main(["--agent", "sacfd_AA-", "--seed", "1", "--timesteps", "5000", "--train-freq", "1",
               "--pretrain-steps", "2000", "--learning-starts", "1000", "--eval-freq", "2500", "--eval-episodes", "10",
               "--no-progress", "--config", CONFIG, "--set", SET, *(a for t in TASK for a in ("--set", t)),
               "--demo-time-scale", "1.0", "--out", str(out)])
    return rc, out


@pytest.mark.slow
def test_short_sacfd_run_writes_its_record(short_run):
    rc, out = short_run
    assert rc == 0
    run = json.loads((out / "run.json").read_text())
    assert run["command"].startswith("perch-train --agent sacfd_AA-")
    assert run["demo_transitions"] > 100 and "versions" in run
    assert (out / "final_model.zip").exists() and (out / "monitor.monitor.csv").exists()
    assert run["config"]["sim"]["tether_substeps"] == 10 and run["config"]["sim"]["tether_model"] == "chain"
    assert run["config"]["training"]["action_mode"] == "offset" and run["config"]["training"]["observation_mode"] == "path"
    assert run["config"]["px4"]["MPC_XY_P"] == 1.8  # the config file's tune, recorded


@pytest.mark.slow
def test_short_sacfd_run_beats_random_and_the_untrained_actor(short_run):
    from flightstack.core.overrides import mission_config, parse_sets
    from sim_px4_bridge.training.evaluate import evaluate, load_policy
    from sim_px4_bridge.training.train import untrained_sac

    rc, out = short_run
    assert rc == 0
    cfg = mission_config(CONFIG, parse_sets([SET, *TASK]))
    rng = np.random.default_rng(0)
    rand = evaluate(lambda o: rng.uniform(-1, 1, 3).astype(np.float32), episodes=EPISODES, seed=SEED, config=cfg)
    untrained = evaluate(untrained_sac(cfg, 0), episodes=EPISODES, seed=SEED, config=cfg)
    # the run's validation-best model (its own validation episodes are other seeds than these)
    trained = evaluate(load_policy(out / "best_success_model.zip"), episodes=EPISODES, seed=SEED, config=cfg)
    print({k: (v["success_rate"], v["on_bar_rate"], v["descends_rate"]) for k, v in
           (("trained", trained), ("random", rand), ("untrained", untrained))})
    assert trained["success_rate"] > max(rand["success_rate"], untrained["success_rate"])
    assert trained["max_waypoint_step_m"] <= 0.2 + 1e-9  # its path steps within the bound (the box's edge may stop it harder)
