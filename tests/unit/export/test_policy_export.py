"""policy-export on a real (briefly trained) SAC model in the real PerchingEnv, and bad input.

The model is a 200-step SAC on ``PerchingEnv`` (seconds): it does not perch, but it is a real SB3
model of the right spaces, so export, parity and the flight-stack load are exercised for real.
"""

from __future__ import annotations

import dataclasses

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("stable_baselines3")
import onnx  # noqa: E402
from onnx import TensorProto, helper  # noqa: E402

from flightstack.core.config import CONFIG_DIR, load_config  # noqa: E402
from flightstack.core.errors import PolicyError  # noqa: E402
from flightstack.planning.policy import load_policy  # noqa: E402
from flightstack.core.policy_contract import META_CONTRACT_KEY, PARITY_TOLERANCE  # noqa: E402
from policy_export.cli import main as cli_main  # noqa: E402
from policy_export.errors import ExportError  # noqa: E402
from policy_export.export import export_policy, fly_episode  # noqa: E402

NOMINAL = CONFIG_DIR / "nominal.toml"


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A SAC model trained 200 steps on the real env, with a run record beside it."""
    from sim_px4_bridge.training.env import PerchingEnv

    env = PerchingEnv(load_config(NOMINAL))
    return _tiny_sac(tmp_path_factory.mktemp("run") / "sac_tiny.zip", env, 7, {
        "command": "pytest tests/test_policy_export.py (SAC, 200 steps)", "config": str(NOMINAL)})


def _tiny_sac(path, env, seed: int, record: dict):
    """SAC trained 200 steps on ``env`` (closed after), saved at ``path`` with a run record beside it."""
    from stable_baselines3 import SAC

    torch.set_num_threads(1)
    model = SAC("MlpPolicy", env, learning_starts=100, batch_size=64, buffer_size=5000, seed=seed, device="cpu",
                policy_kwargs={"net_arch": [64, 64]})
    model.learn(200)
    model.save(path)
    env.close()
    (path.parent / "run.json").write_text(json.dumps({"seed": seed, "agent": "SAC",
                                                      "versions": {"stable_baselines3": "2.9.2"}, **record}))
    return path


@pytest.fixture(scope="module")
def exported(trained, tmp_path_factory):
    out = tmp_path_factory.mktemp("pol") / "tiny.onnx"
    res = export_policy(trained, out, rollout_episodes=2)
    return res


def _torch_actor(model_path):
    from stable_baselines3 import SAC

    m = SAC.load(model_path, device="cpu", custom_objects={"buffer_size": 1})
    return m


# ------------------------------------------------------------------------------------------
# Export and parity
# ------------------------------------------------------------------------------------------


def test_export_records_its_parity_and_provenance(exported, trained):
    c = exported.contract
    assert exported.output.is_file()
    assert c.parity["n_observations"] >= 10_000 and c.parity["n_rollout"] > 0
    assert c.parity["max_abs_action_error"] <= PARITY_TOLERANCE
    assert c.parity["max_abs_waypoint_error_m"] <= PARITY_TOLERANCE
    assert c.parity["episodes_teacher_forced_max_waypoint_error_m"] <= PARITY_TOLERANCE
    for e in c.parity["episodes"]:  # closed loop: identical, or identical until the physics parted
        assert e["identical"] or e["closed_loop_identical_steps"] >= e["observations_diverge_step"]
    assert c.provenance["seed"] == 7 and "200 steps" in c.provenance["command"]
    assert c.provenance["model_file"] == trained.name
    assert c.trained["tether"]["length_m"] == 1.0 and c.trained["weight"]["mass_kg"] == 0.010
    assert c.max_steps == 60 and c.waypoint_interval_s == pytest.approx(0.05)
    assert c.action_mode == "offset" and c.step_limits.step_max_m == pytest.approx(0.2)
    assert c.export["opset"] >= 18


def test_onnx_matches_torch_on_10000_random_and_rollout_observations(exported, trained):
    """Independent of the export's own check: the shipped file vs the torch actor."""
    from sim_px4_bridge.training.env import PerchingEnv

    policy = load_policy(exported.output)
    model = _torch_actor(trained)
    env = PerchingEnv(load_config(NOMINAL))
    real = np.concatenate([fly_episode(env, lambda o: model.predict(o, deterministic=True)[0], s)["observations"]
                           for s in (11, 12)])
    rng = np.random.default_rng(0)
    lo, hi = env.observation_space.low, env.observation_space.high
    obs = np.concatenate([rng.uniform(lo, hi, (10_000, 5)).astype(np.float32), real])
    wp, act = policy.run(obs)
    with torch.no_grad():
        ref = model.policy(torch.as_tensor(obs), deterministic=True).numpy()
    ref_wp = np.array([env.action_output(a) for a in ref])  # the graph's waypoint_m: the env's output map
    env.close()
    assert np.max(np.abs(act - ref)) <= 1e-5
    assert np.max(np.abs(wp - ref_wp)) <= 1e-5
    # SB3-style predict gives the env action; the single call equals the batch call
    a, state = policy.predict(obs[:7])
    assert state is None and np.array_equal(a, act[:7])
    for o, w, x in zip(obs[:50], wp[:50], act[:50]):
        assert np.array_equal(policy.waypoint(o), w.astype(np.float64))
        assert np.array_equal(policy.action(o), x.astype(np.float64))


def test_an_episode_with_the_onnx_policy_flies_the_same_waypoints(exported, trained):
    """In PerchingEnv: ONNX gives SB3's waypoints on SB3's episode (strict), and flown closed-loop
    it commands the same waypoints for as long as the two simulations see the same observations.

    (The env is chaotic at tether contact: 1e-7 in an action can part two runs there, and does
    for the SB3 model against itself with one-ulp nudged actions; see export._episode_parity.)
    """
    from sim_px4_bridge.training.env import PerchingEnv

    policy = load_policy(exported.output, load_config(NOMINAL))
    model = _torch_actor(trained)
    env = PerchingEnv(load_config(NOMINAL))
    a = fly_episode(env, lambda o: model.predict(o, deterministic=True)[0], 21)
    b = fly_episode(env, lambda o: policy.predict(o)[0], 21)
    env.close()
    wp, _ = policy.run(a["observations"])
    assert np.max(np.abs(wp - a["outputs"])) <= 1e-5  # teacher-forced: every graph output of the episode
    n = min(a["steps"], b["steps"])
    d_obs = np.max(np.abs(a["observations"][:n] - b["observations"][:n]), axis=1)
    d_wp = np.max(np.abs(a["waypoints"][:n] - b["waypoints"][:n]), axis=1)
    same_obs = int(np.argmax(d_obs > 1e-6)) if np.any(d_obs > 1e-6) else n
    assert same_obs >= 10  # the runs share at least the first 10 waypoints
    assert np.all(d_wp[:same_obs] <= 1e-5)
    if same_obs == n:
        assert a["steps"] == b["steps"]


def test_cli_export_in_a_non_chaotic_env_flies_identical_full_episodes(tmp_path, capsys):
    """The stand-in env has smooth dynamics: there the whole closed-loop episode must agree.

    Also the CLI path with provenance given by flags (no run record) and ``inspect``.
    """
    from policy_export.standin import StandInPerchingEnv, train_standin_sac

    torch.set_num_threads(1)
    model = train_standin_sac(200, seed=3, net_arch=(64, 64))
    model.save(tmp_path / "standin.zip")
    out = tmp_path / "standin.onnx"
    rc = cli_main([str(tmp_path / "standin.zip"), "-o", str(out), "--env", "standin", "--config", str(NOMINAL),
                   "--train-command", "train_standin_sac(200, seed=3)", "--seed", "3", "--agent", "SAC stand-in"])
    log = capsys.readouterr().out
    assert rc == 0, log
    assert "parity on 10180 observations" in log and "fly the same 60 waypoints" in log
    policy = load_policy(out, load_config(NOMINAL))
    assert policy.contract.parity["episodes_identical"] == [True, True, True]
    assert policy.contract.algorithm == "SAC stand-in" and policy.contract.training_seed == 3
    env = StandInPerchingEnv()
    for seed in (5, 6):
        a = fly_episode(env, lambda o: model.predict(o, deterministic=True)[0], seed)
        b = fly_episode(env, lambda o: policy.predict(o)[0], seed)
        assert a["steps"] == b["steps"] == 60
        assert np.max(np.abs(a["waypoints"] - b["waypoints"])) <= 1e-5
    assert cli_main(["inspect", str(out), "--config", str(NOMINAL)]) == 0
    text = capsys.readouterr().out
    assert "tethered-perching-policy v1" in text and "the policy fits" in text and "seed: 3" in text
    assert cli_main(["inspect", str(out), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["provenance"]["seed"] == 3 and d["parity"]["n_observations"] >= 10_000
    assert cli_main(["inspect", str(out), "--config", str(CONFIG_DIR / "paper_sim_cf2x.toml")]) == 2
    assert "vehicle.name" in capsys.readouterr().err


def test_outputs_stay_in_their_bounds_and_observations_are_clipped(exported):
    """An offset policy's graph output (the requested step) stays within the step bound, whatever
    the observation; the observation is clipped to the trained bounds inside the graph."""
    policy = load_policy(exported.output)
    rng = np.random.default_rng(1)
    wild = rng.uniform(-100, 100, (2000, 5)).astype(np.float32)
    wp, _ = policy.run(wild)
    b = policy.contract.step_limits.step_max_m
    assert np.all(np.abs(wp) <= b + 1e-5)
    clipped = np.clip(wild, policy.obs_low, policy.obs_high).astype(np.float32)
    assert np.array_equal(policy.run(clipped)[0], wp)


# ------------------------------------------------------------------------------------------
# The flight stack's refusals
# ------------------------------------------------------------------------------------------


def test_mission_mismatch_is_refused_with_every_reason(exported):
    cfg = load_config(NOMINAL).replace(tether={"length_m": 0.7}, branch={"radius_m": 0.02})
    with pytest.raises(PolicyError) as ei:
        load_policy(exported.output, cfg)
    msg = str(ei.value)
    assert msg.startswith(str(exported.output)) and "tether.length_m = 0.7" in msg and "branch.radius_m" in msg


def test_onnx_without_metadata_is_refused(tmp_path, exported):
    bare = onnx.load(exported.output)
    del bare.metadata_props[:]
    p = tmp_path / "bare.onnx"
    onnx.save(bare, p)
    with pytest.raises(PolicyError, match=r"bare\.onnx: no policy metadata"):
        load_policy(p)
    assert cli_main(["inspect", str(p)]) == 2


def _graph_with(exported_path: Path, n_in: int, n_out: int, out_name: str = "waypoint_m") -> onnx.ModelProto:
    """A constant-ish graph of the given shapes carrying a real policy's metadata."""
    x = helper.make_tensor_value_info("observation", TensorProto.FLOAT, ["batch", n_in])
    y = helper.make_tensor_value_info(out_name, TensorProto.FLOAT, ["batch", n_out])
    z = helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", n_out])
    w = helper.make_tensor("w", TensorProto.FLOAT, [n_in, n_out], [0.0] * (n_in * n_out))
    g = helper.make_graph([helper.make_node("MatMul", ["observation", "w"], [out_name]),
                           helper.make_node("MatMul", ["observation", "w"], ["action"])], "g", [x], [y, z], [w])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 18)])
    m.ir_version = 8
    src = onnx.load(exported_path)
    for e in src.metadata_props:
        m.metadata_props.add(key=e.key, value=e.value)
    return m


def test_shape_mismatch_is_refused(tmp_path, exported):
    p = tmp_path / "four_obs.onnx"
    onnx.save(_graph_with(exported.output, 4, 3), p)
    with pytest.raises(PolicyError, match=r"four_obs\.onnx: graph input 'observation' is tensor\(float\) "
                                          r"\['batch', 4\]: the flight stack feeds float32 \[batch, 5\]"):
        load_policy(p)
    p2 = tmp_path / "two_act.onnx"
    onnx.save(_graph_with(exported.output, 5, 2), p2)
    with pytest.raises(PolicyError, match=r"two_act\.onnx: graph output 'waypoint_m'"):
        load_policy(p2)


def test_graph_that_disagrees_with_its_probes_is_refused(tmp_path, exported):
    p = tmp_path / "zeros.onnx"
    onnx.save(_graph_with(exported.output, 5, 3), p)  # right shapes, wrong numbers
    with pytest.raises(PolicyError, match=r"zeros\.onnx: probe 0: .*graph and metadata disagree"):
        load_policy(p)


def test_tampered_metadata_is_refused(tmp_path, exported):
    m = onnx.load(exported.output)
    for e in m.metadata_props:
        if e.key == META_CONTRACT_KEY:
            d = json.loads(e.value)
            d["box_max_m"][2] += 1.0  # claims a taller box than the graph flies
            d["probes"][0]["waypoint_m"][2] += 0.5
            e.value = json.dumps(d)
    p = tmp_path / "tampered.onnx"
    onnx.save(m, p)
    with pytest.raises(PolicyError, match=r"tampered\.onnx: probe 0"):
        load_policy(p)


def test_not_onnx_and_missing_file_are_refused(tmp_path):
    p = tmp_path / "junk.onnx"
    p.write_bytes(b"definitely not protobuf" * 10)
    with pytest.raises(PolicyError, match=r"junk\.onnx: not a loadable ONNX model"):
        load_policy(p)
    with pytest.raises(PolicyError, match=r"nope\.onnx: policy file not found"):
        load_policy(tmp_path / "nope.onnx")


def test_wrong_observation_length_in_the_fast_call(exported):
    policy = load_policy(exported.output)
    with pytest.raises(PolicyError, match=r"observation of shape \(4,\): expected 5 numbers"):
        policy.waypoint([1.0, 2.0, 3.0, 4.0])
    with pytest.raises(PolicyError, match="deterministic actor only"):
        policy.predict(np.zeros(5), deterministic=False)


# ------------------------------------------------------------------------------------------
# The exporter's refusals and the CLI
# ------------------------------------------------------------------------------------------


def test_export_refuses_a_file_that_is_not_a_model(tmp_path, capsys):
    txt = tmp_path / "notes.zip"
    txt.write_text("hello")
    assert cli_main([str(txt), "-o", str(tmp_path / "x.onnx")]) == 2
    err = capsys.readouterr().err
    assert f"{txt}: not a stable-baselines3 model" in err and "Traceback" not in err
    z = tmp_path / "other.zip"
    with zipfile.ZipFile(z, "w") as f:
        f.writestr("readme.txt", "x")
    with pytest.raises(ExportError, match=r"other\.zip: not a stable-baselines3 model \(the archive lacks data"):
        export_policy(z, tmp_path / "x.onnx")
    with pytest.raises(ExportError, match=r"missing\.zip: model file not found"):
        export_policy(tmp_path / "missing.zip", tmp_path / "x.onnx")
    assert not (tmp_path / "x.onnx").exists()


def test_export_refuses_a_model_of_another_algorithm(tmp_path, capsys):
    from stable_baselines3 import PPO

    from policy_export.standin import StandInPerchingEnv

    p = tmp_path / "ppo.zip"
    PPO("MlpPolicy", StandInPerchingEnv(), n_steps=32, batch_size=32, n_epochs=1, device="cpu").save(p)
    assert cli_main([str(p), "-o", str(tmp_path / "x.onnx"), "--config", str(NOMINAL)]) == 2
    err = capsys.readouterr().err
    assert f"{p}: a PPO model" in err and "SAC and SACfD models only" in err


def test_export_refuses_without_provenance(tmp_path, trained):
    lonely = tmp_path / "lonely.zip"
    lonely.write_bytes(trained.read_bytes())
    with pytest.raises(ExportError, match=r"lonely\.zip: no mission config"):
        export_policy(lonely, tmp_path / "x.onnx")
    with pytest.raises(ExportError, match="training command is unknown"):
        export_policy(lonely, tmp_path / "x.onnx", config=load_config(NOMINAL))


def test_export_refuses_a_model_trained_for_other_bounds(tmp_path, trained):
    cfg = load_config(NOMINAL).replace(flight_volume={"max_m": [8.0, 2.5, 5.0]})  # obs bounds change
    with pytest.raises(ExportError, match="observation bounds .* wrong config"):
        export_policy(trained, tmp_path / "x.onnx", config=cfg, command="c", seed=1)


def test_flightstack_policy_imports_no_torch_sb3_or_pybullet():
    code = ("import sys, flightstack.planning.policy, flightstack.core.policy_contract; "
            "bad = [m for m in ('torch', 'stable_baselines3', 'pybullet', 'gymnasium') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.slow
def test_a_perch_train_sacfd_run_exports_from_its_run_record(tmp_path, capsys):
    """The real pipeline: a (tiny) `perch-train` SACfD [A, A-] run, exported from its run.json."""
    train = pytest.importorskip("sim_px4_bridge.training.train")
    out = tmp_path / "run"
    assert train.main(["--agent", "sacfd_AA-", "--timesteps", "200", "--eval-freq", "200", "--eval-episodes", "1",
                       "--pretrain-steps", "20", "--learning-starts", "100", "--net-arch", "32", "32",
                       "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    onnx_path = tmp_path / "sacfd.onnx"
    assert cli_main([str(out / "best_model.zip"), "-o", str(onnx_path), "--rollout-episodes", "1", "-q"]) == 0
    c = load_policy(onnx_path, load_config(NOMINAL)).contract
    assert c.algorithm == "SACfD [A, A-]"
    assert c.provenance["command"].startswith("perch-train --agent sacfd_AA-")
    assert c.trained["training"]["randomise_start"] is True


def test_nan_observation_gives_nan_not_a_made_up_waypoint(exported):
    policy = load_policy(exported.output)
    assert np.all(np.isnan(policy.waypoint([np.nan, 0.0, 3.0, 0.0, 0.0])))


def test_the_exporter_finds_the_run_record_where_every_tool_does(tmp_path):
    """policy-export reads the same record perch-eval and perch-sweep read (provenance.py): the
    model's card first, then its run folder, then, for a checkpoint, the run's folder."""
    from policy_export.model_io import read_run_info

    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    rec = {"command": "perch-train --agent sacfd_A", "seed": 3, "agent": "sacfd_A", "config": str(NOMINAL)}
    (run / "run.json").write_text(json.dumps(rec))
    info = read_run_info(run / "checkpoints" / "model_500_steps.zip")
    assert info.source_files == [str(run / "run.json")] and info.seed == 3 and info.agent == "sacfd_A"
    assert info.config is not None and info.config.tether.length_m == 1.0
    (run / "best_model.json").write_text(json.dumps({**rec, "seed": 4}))  # a card beside the model wins
    assert read_run_info(run / "best_model.zip").seed == 4
    (run / "checkpoints" / "model_500_steps.json").write_text("{not json")
    with pytest.raises(ExportError, match=r"model_500_steps.json: run record is not valid JSON"):
        read_run_info(run / "checkpoints" / "model_500_steps.zip")
    with pytest.raises(ExportError, match="nope.json: run record not found"):
        read_run_info(run / "best_model.zip", tmp_path / "nope.json")


# ------------------------------------------------------------------------------------------
# The path observation (observation_mode = "path": the path's own velocity appended)
# ------------------------------------------------------------------------------------------

PATH_SETS = {"training": {"observation_mode": "path"}}


@pytest.fixture(scope="module")
def trained_path(tmp_path_factory):
    """A SAC model trained 200 steps on the real env in the path observation mode, its run record
    holding the config it was trained with."""
    from flightstack.core.config import to_dict
    from sim_px4_bridge.training.env import PerchingEnv

    cfg = load_config(NOMINAL).replace(**PATH_SETS)
    env = PerchingEnv(cfg)
    assert env.observation_space.shape == (8,)
    return _tiny_sac(tmp_path_factory.mktemp("run_path") / "sac_path.zip", env, 8, {
        "command": "pytest tests/unit/export (SAC, 200 steps, path observation)", "config": to_dict(cfg),
        "sets": PATH_SETS})


@pytest.fixture(scope="module")
def exported_path(trained_path, tmp_path_factory):
    return export_policy(trained_path, tmp_path_factory.mktemp("pol_path") / "path.onnx", rollout_episodes=2)


def test_a_path_observation_model_exports_with_its_mode_and_size(exported_path, capsys):
    c = exported_path.contract
    assert c.observation_mode == "path" and c.action_mode == "offset"
    assert [f.name for f in c.observation] == ["drone_x", "drone_y", "drone_z", "wraps", "progress",
                                               "path_vx", "path_vy", "path_vz"]
    assert c.observation[5].unit == "m/s" and c.observation[5].high == pytest.approx(0.2 / c.waypoint_interval_s)
    assert all(len(p.observation) == 8 for p in c.probes) and len(c.probes) == 10
    assert c.parity["n_random"] == 10_000 and c.parity["n_rollout"] > 0
    assert c.parity["max_abs_action_error"] <= PARITY_TOLERANCE
    assert c.parity["max_abs_waypoint_error_m"] <= PARITY_TOLERANCE
    assert c.parity["episodes_teacher_forced_max_waypoint_error_m"] <= PARITY_TOLERANCE
    assert any("observation path (8 numbers)" in line for line in exported_path.log)
    policy = load_policy(exported_path.output, load_config(NOMINAL))  # graph [batch, 8], probes, mission
    assert policy.n_obs == 8 and policy.contract == c
    assert cli_main(["inspect", str(exported_path.output)]) == 0
    text = capsys.readouterr().out
    assert "[batch, 8]" in text and "observation (path;" in text and "path_vz" in text
    from sim_px4_bridge.training.provenance import trained_task

    assert trained_task(exported_path.output) == {  # flown in perch-eval and the sweep with its own step bounds
        "action_mode": "offset", "observation_mode": "path", "waypoint_step_max_m": c.step_limits.step_max_m,
        "waypoint_accel_max_mps2": c.step_limits.accel_max_mps2, "offset_action": c.step_limits.action,
        "path_accel_feedforward": c.step_limits.accel_feedforward}


def test_the_path_onnx_matches_torch_on_path_observations(exported_path, trained_path):
    """Independent of the export's own check: the shipped file vs the torch actor, 8 numbers each,
    random in the bounds and from an episode flown in the path-mode env."""
    from sim_px4_bridge.training.env import PerchingEnv

    policy = load_policy(exported_path.output)
    model = _torch_actor(trained_path)
    env = PerchingEnv(load_config(NOMINAL).replace(**PATH_SETS))
    ep = fly_episode(env, lambda o: model.predict(o, deterministic=True)[0], 13)
    lo, hi = env.observation_space.low, env.observation_space.high
    env.close()
    assert ep["observations"].shape[1] == 8 and np.any(ep["observations"][1:, 5:] != 0.0)
    obs = np.concatenate([np.random.default_rng(2).uniform(lo, hi, (3000, 8)).astype(np.float32), ep["observations"]])
    _wp, act = policy.run(obs)
    with torch.no_grad():
        ref = model.policy(torch.as_tensor(obs), deterministic=True).numpy()
    assert np.max(np.abs(act - ref)) <= 1e-5
    # the path velocity matters to the network: the same state at another path velocity acts otherwise
    moved = obs[:200].copy()
    moved[:, 5:] = -moved[:, 5:]
    assert np.max(np.abs(policy.run(moved)[1] - act[:200])) > 1e-4


TETHER_SETS = {"training": {"observation_mode": "path_tether", "randomise_tether": True,
                             "tether_scale_range": [0.7, 1.5]}}


def test_a_path_tether_model_exports_its_tether_input_and_range_and_the_stack_feeds_the_missions(tmp_path):
    """``"path_tether"``: the ninth input is the tether's length, bounded by the trained range;
    the preflight accepts a mission's tether inside that range and refuses one outside, and the
    closed loop feeds the mission's tether."""
    from flightstack.core.config import to_dict
    from flightstack.core.policy_contract import mission_mismatches
    from flightstack.mission.closed_loop import ClosedLoopApproach, ClosedLoopSettings
    from sim_px4_bridge.training.env import PerchingEnv

    cfg = load_config(NOMINAL).replace(**TETHER_SETS)
    (tmp_path / "run").mkdir()
    model = _tiny_sac(tmp_path / "run" / "sac_tether.zip", PerchingEnv(cfg), 9, {
        "command": "pytest tests/unit/export (SAC, 200 steps, path_tether observation)", "config": to_dict(cfg),
        "sets": TETHER_SETS})
    res = export_policy(model, tmp_path / "tether.onnx", rollout_episodes=1)
    c = res.contract
    assert c.observation_mode == "path_tether" and [f.name for f in c.observation][8:] == ["tether_length_m"]
    assert (c.observation[8].low, c.observation[8].high) == pytest.approx((0.7, 1.5))
    assert c.accepted["tether.length_m"] == pytest.approx([0.7, 1.5])
    assert c.parity["max_abs_action_error"] <= PARITY_TOLERANCE
    inside = load_config(NOMINAL).replace(tether={"length_m": 1.3})
    policy = load_policy(res.output, inside)  # graph [batch, 9], probes, the mission inside the range
    assert policy.n_obs == 9
    assert not [m for m in mission_mismatches(c, inside) if m.startswith("tether.length_m")]
    outside = load_config(NOMINAL).replace(tether={"length_m": 1.6})
    assert [m for m in mission_mismatches(c, outside) if m.startswith("tether.length_m = 1.6: the policy accepts [0.7, 1.5]")]
    fed = []
    s = ClosedLoopSettings.from_config(inside, policy)
    cl = ClosedLoopApproach(lambda o: (fed.append(np.array(o)), policy.action(o))[1], s)
    cl.update(0.0, tuple(inside.start.position_m), 0.0)
    assert fed[0].shape == (9,) and fed[0][8] == 1.3
    with pytest.raises(ValueError, match="path_tether observation needs the mission's tether length"):
        dataclasses.replace(s, tether_length_m=None)
    # the open-loop and closed-loop plans' rollout feeds it the mission's tether too
    from flightstack.planning.planner import make_closed_loop_plan

    class Recording:
        contract = policy.contract

        def action(self, o):
            fed.append(np.array(o))
            return policy.action(o)

    fed.clear()
    make_closed_loop_plan(Recording(), inside)
    assert len(fed) == c.max_steps and all(o.shape == (9,) and o[8] == 1.3 for o in fed)
    # the tether matters to the network: the same observation with another tether acts otherwise
    obs = np.repeat(np.asarray(fed[0], np.float32)[None], 2, axis=0)
    obs[1, 8] = 0.8
    act = policy.run(obs)[1]
    assert np.max(np.abs(act[0] - act[1])) > 1e-6


def test_a_path_policy_is_fed_eight_numbers_and_refuses_five(exported_path, tmp_path):
    policy = load_policy(exported_path.output)
    with pytest.raises(PolicyError, match=r"observation of shape \(5,\): expected 8 numbers \(drone_x, drone_y, "
                                          r"drone_z, wraps, progress, path_vx, path_vy, path_vz; "
                                          r"observation_mode 'path'\)"):
        policy.action([2.0, 0.0, 3.15, 0.0, 0.0])
    with pytest.raises(PolicyError, match=r"expected \(8,\) or \(n, 8\)"):
        policy.run(np.zeros((3, 5), np.float32))
    p = tmp_path / "five_in.onnx"
    onnx.save(_graph_with(exported_path.output, 5, 3), p)  # a paper-sized graph with a path contract
    with pytest.raises(PolicyError, match=r"five_in\.onnx: graph input 'observation' is tensor\(float\) "
                                          r"\['batch', 5\]: the flight stack feeds float32 \[batch, 8\] \(drone_x, .*"
                                          r"path_vz; observation_mode 'path'\)"):
        load_policy(p)


def test_the_flight_stack_flies_a_path_policy_on_its_own_observation(exported_path):
    """The closed loop and both plans take the mode from the contract and feed the policy the
    eight numbers (a five-number observation would be refused by the policy itself)."""
    from flightstack.mission.closed_loop import ClosedLoopApproach, ClosedLoopSettings
    from flightstack.planning.planner import make_closed_loop_plan, make_plan

    cfg = load_config(NOMINAL)  # a mission config of the paper's mode: the policy's contract decides
    assert cfg.training.observation_mode == "paper"
    policy = load_policy(exported_path.output, cfg)
    s = ClosedLoopSettings.from_config(cfg, policy)
    assert s.observation_mode == "path" and s.action_mode == "offset"
    cl = ClosedLoopApproach(policy, s)
    for k in range(6):
        sp, new = cl.update(k * s.interval_s, (2.0 - 0.05 * k, 0.0, 3.15), 0.0)
        assert new and len(sp.observation) == 8
    steps = np.diff(np.array([cl.start] + [sp.position for sp in cl.history]), axis=0)
    for k, sp in enumerate(cl.history):  # the path velocity fed is the step flown to the current waypoint
        want = steps[k - 1] / s.interval_s if k else np.zeros(3)
        assert np.allclose(sp.observation[5:], want, atol=1e-12)
    plan = make_plan(policy, cfg)
    assert plan.waypoints.shape == (policy.contract.max_steps + 1, 3)
    assert make_closed_loop_plan(policy, cfg).waypoints.shape == plan.waypoints.shape


def test_a_path_model_exported_with_the_papers_config_is_refused(trained_path, tmp_path):
    with pytest.raises(ExportError, match=r"observation shape is \(8,\): with observation_mode 'paper' .* feeds "
                                          r"\(5,\) = \(drone_x, drone_y, drone_z, wraps, progress\)"):
        export_policy(trained_path, tmp_path / "x.onnx", config=load_config(NOMINAL), command="c", seed=1)
    assert not (tmp_path / "x.onnx").exists()


def test_perch_eval_flies_a_path_policy_with_its_own_observation(exported_path, capsys):
    """perch-eval's env takes the policy's observation mode from its contract (as its action
    mode), so an ONNX path policy is evaluated on eight numbers without a --set."""
    from sim_px4_bridge.training.evaluate import main as eval_main

    assert eval_main(["--policy", str(exported_path.output), "--episodes", "1", "--nominal-start"]) == 0
    out = capsys.readouterr()
    assert "was trained with observation_mode 'path': evaluated with it" in out.err
    assert json.loads(out.out.strip().splitlines()[-1])["episodes"] == 1
