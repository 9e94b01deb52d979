"""The mission check's comparison of the policy's recorded ``[sim]`` world with the mission's.

Pure (``policy_contract.sim_mismatches``, ``cli.check_policy_world``) on a contract built from a
config, the way the exporter builds it (``trained = to_dict(config)``), plus ``flightstack plan``
with the bundled ONNX policy on a mission in another world.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from flightstack.app.commands import check_policy_world
from flightstack.core.config import CONFIG_DIR, load_config, to_dict
from flightstack.core.policy_contract import (
    ACTION_LAYOUT,
    OBSERVATION_LAYOUT,
    SIM_KEYS_NOT_COMPARED,
    FieldSpec,
    PolicyContract,
    Probe,
    accepted_ranges_for,
    sim_mismatches,
)
from flightstack.mission.preflight import PreflightResult
from sim_px4_bridge.sitl.batch import BUNDLED_POLICY

REPO = Path(__file__).resolve().parents[3]


def contract_for(cfg, trained_sim=None) -> PolicyContract:
    trained = to_dict(cfg)
    if trained_sim is not None:
        trained["sim"] = trained_sim
    obs = tuple(FieldSpec(f.name, f.unit, lo, hi, f.doc) for f, lo, hi in
                zip(OBSERVATION_LAYOUT, (-6, -6, -3.3, -10, 0), (6, 6, 8.7, 10, 1)))
    return PolicyContract(
        algorithm="SAC", observation=obs, action=ACTION_LAYOUT, action_normalized_low=(-1.0,) * 3,
        action_normalized_high=(1.0,) * 3, box_min_m=tuple(cfg.training.action_min_m),
        box_max_m=tuple(cfg.training.action_max_m), waypoint_interval_s=cfg.training.waypoint_interval_s,
        max_steps=cfg.training.max_steps, trained=trained, accepted=accepted_ranges_for(trained),
        provenance={"command": "perch-train", "seed": 0}, probes=(Probe((2.0, 0.0, 3.15, 0.0, 0.0), (1.0, 0.0, 3.0)),))


@pytest.fixture(scope="module")
def cfg():
    return load_config(CONFIG_DIR / "nominal.toml")


def test_same_world_nothing_to_say(cfg):
    assert sim_mismatches(contract_for(cfg), cfg) == []


def test_every_recorded_setting_that_differs_is_named_with_both_values(cfg):
    c = contract_for(cfg)
    rec = c.trained["sim"]
    other = cfg.replace(sim={"physics_hz": rec["physics_hz"] * 2, "solver_iterations": rec["solver_iterations"] + 20,
                             "gravity_mps2": rec["gravity_mps2"], "seed": rec["seed"] + 7})
    found = sim_mismatches(c, other)
    assert found == [
        f"sim.physics_hz = {rec['physics_hz'] * 2!r} in the mission, the policy was trained with {rec['physics_hz']!r}",
        f"sim.solver_iterations = {rec['solver_iterations'] + 20!r} in the mission, "
        f"the policy was trained with {rec['solver_iterations']!r}",
    ]
    assert "seed" in SIM_KEYS_NOT_COMPARED  # another seed is an evaluation, not another world


def test_every_recorded_key_is_compared(cfg):
    """Each key of ``trained.sim`` (but the seed), changed alone, is reported alone."""
    c = contract_for(cfg)
    for key, v in c.trained["sim"].items():
        if key in SIM_KEYS_NOT_COMPARED:
            continue
        if isinstance(v, bool):
            new = not v
        elif isinstance(v, (int, float)):
            new = type(v)(v + 1)
        else:  # a choice: the trained value is one, the mission records another
            new = "something else"
        trained_sim = dict(c.trained["sim"], **{key: new})
        found = sim_mismatches(contract_for(cfg, trained_sim), cfg)
        assert len(found) == 1 and found[0].startswith(f"sim.{key} = ") and repr(new) in found[0], (key, found)


def test_settings_missing_on_either_side_are_named(cfg):
    c = contract_for(cfg)
    rec = dict(c.trained["sim"])
    dropped = sorted(k for k in rec if k not in SIM_KEYS_NOT_COMPARED)[0]
    del rec[dropped]
    rec["retired_setting"] = 3
    found = sim_mismatches(contract_for(cfg, rec), cfg)
    assert any(f.startswith(f"sim.{dropped} = ") and "not recorded by the policy" in f for f in found), found
    assert "sim.retired_setting: the mission config has no such setting (the policy was trained with 3)" in found
    assert sim_mismatches(contract_for(cfg, "gone"), cfg) == [
        "sim: the policy's metadata records no [sim] settings (trained.sim): its world is unknown"]


def test_a_setting_newer_than_the_policy_is_compared_with_the_world_before_it(cfg):
    """``px4_thrust_floor`` did not exist when the bundled policies were trained: recording nothing
    for it means the world before it ("vertical"), so only the other value is named."""
    rec = {k: v for k, v in contract_for(cfg).trained["sim"].items() if k != "px4_thrust_floor"}
    assert sim_mismatches(contract_for(cfg, rec), cfg) == []
    pxf = cfg.replace(sim={"px4_thrust_floor": "collective"})
    assert sim_mismatches(contract_for(cfg, rec), pxf) == [
        "sim.px4_thrust_floor = 'collective' in the mission, the policy was trained with 'vertical' "
        "(before the setting existed)"]


def test_the_check_warns_and_does_not_fail(cfg):
    c = contract_for(cfg)
    other = cfg.replace(sim={"physics_hz": c.trained["sim"]["physics_hz"] * 2})
    res = PreflightResult(policy=SimpleNamespace(contract=c))
    check_policy_world(other, res)
    (item,) = res.items
    assert res.ok and item.ok and item.warning and item.line().startswith("[WARN] policy world:")
    assert "sim.physics_hz" in item.detail
    same = PreflightResult(policy=SimpleNamespace(contract=c))
    check_policy_world(cfg, same)
    assert [i.line()[:6] for i in same.items] == ["[PASS]"]
    none = PreflightResult(policy=object())  # the scripted stand-in: no contract, no item
    check_policy_world(cfg, none)
    assert none.items == []


def test_plan_with_the_bundled_policy_in_another_world_warns(tmp_path):
    pytest.importorskip("onnxruntime")
    text = (REPO / "mission_configs/nominal.toml").read_text()
    assert "physics_hz = 240.0" in text
    cfg_path = tmp_path / "fast_physics.toml"
    cfg_path.write_text(text.replace("physics_hz = 240.0", "physics_hz = 480.0"))
    r = subprocess.run([sys.executable, "-m", "flightstack.app.cli", "plan", "--config", str(cfg_path), "--policy",
                        BUNDLED_POLICY], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "[WARN] policy world:" in r.stderr
    assert "sim.physics_hz = 480.0 in the mission, the policy was trained with 240.0" in r.stderr


def test_a_mission_the_policy_was_not_trained_for_is_refused_naming_the_option_that_flies_it(tmp_path):
    """``check`` / ``run`` (the preflight's policy item) and ``plan`` refuse the bundled policy on a
    1.3 m tether, each naming ``--allow-untrained-mission``; with it, a WARN line."""
    pytest.importorskip("onnxruntime")
    from flightstack.mission.preflight import check_policy

    policy = BUNDLED_POLICY
    long_tether = load_config(CONFIG_DIR / "nominal.toml").replace(tether={"length_m": 1.3})
    res = PreflightResult()
    check_policy(long_tether, str(REPO / policy), False, res)
    (item,) = res.items
    assert not item.ok and res.policy is None
    assert "not trained for the mission" in item.detail and "tether.length_m = 1.3" in item.detail
    assert item.detail.endswith("pass --allow-untrained-mission")
    allowed = PreflightResult()
    check_policy(long_tether, str(REPO / policy), False, allowed, allow_untrained_mission=True)
    (item,) = allowed.items
    assert item.ok and item.warning and "--allow-untrained-mission" in item.detail and allowed.policy is not None

    cfg_path = tmp_path / "long_tether.toml"
    cfg_path.write_text((REPO / "mission_configs/nominal.toml").read_text().replace("length_m = 1.0", "length_m = 1.3"))
    cli = [sys.executable, "-m", "flightstack.app.cli", "plan", "--config", str(cfg_path), "--policy", policy]
    r = subprocess.run(cli, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "tether.length_m = 1.3" in r.stderr and "--allow-untrained-mission" in r.stderr, r.stderr
    r = subprocess.run(cli + ["--allow-untrained-mission"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "[WARN] policy: planned OUTSIDE what it was trained for" in r.stderr, r.stderr


def test_another_px4_tune_is_named_with_both_values(cfg):
    """The vehicle's tune is part of the world the policy was trained in: a mission whose [px4]
    sets a parameter otherwise, sets one the training left at PX4's default, or leaves one at the
    default that the training set, is a [WARN] naming each; the same tune says nothing."""
    from flightstack.core.policy_contract import px4_mismatches

    stiff = cfg  # nominal: MPC_XY_P 1.8, MPC_XY_VEL_P_ACC 4.0
    assert stiff.px4["MPC_XY_P"] == 1.8 and stiff.px4["MPC_XY_VEL_P_ACC"] == 4.0
    assert px4_mismatches(contract_for(stiff), stiff) == []
    defaults = dataclasses.replace(cfg, px4={"MPC_XY_VEL_I_ACC": 0.2})  # PX4's position-loop gains
    found = px4_mismatches(contract_for(stiff), defaults)  # trained stiff, flown at PX4's defaults
    assert found == ["px4.MPC_XY_P = PX4 default in the mission, the policy was trained with 1.8",
                     "px4.MPC_XY_VEL_P_ACC = PX4 default in the mission, the policy was trained with 4.0"]
    other = cfg.replace(px4={"MPC_XY_VEL_I_ACC": 0.3, "MPC_TILTMAX_AIR": 60.0})
    assert px4_mismatches(contract_for(cfg), other) == [
        "px4.MPC_TILTMAX_AIR = 60.0 in the mission, the policy was trained with PX4 default",
        "px4.MPC_XY_VEL_I_ACC = 0.3 in the mission, the policy was trained with 0.2"]
    res = PreflightResult()
    res.policy = SimpleNamespace(contract=contract_for(stiff))
    check_policy_world(defaults, res)
    item = res.items[-1]
    assert item.name == "policy world" and item.warning and "px4.MPC_XY_P" in item.detail
