"""The policy contract (pure): metadata round trip, refusals, and the mission check."""

from __future__ import annotations

import json

import pytest

from flightstack.core.config import MissionConfig, config_from_dict, load_config, CONFIG_DIR, to_dict
from flightstack.core.errors import PolicyError
from flightstack.core.policy_contract import (
    ACTION_LAYOUT,
    META_CONTRACT_KEY,
    META_SCHEMA_VERSION_KEY,
    OBSERVATION_LAYOUT,
    FieldSpec,
    PolicyContract,
    Probe,
    accepted_ranges_for,
    contract_from_metadata,
    contract_to_metadata,
    format_contract,
    mission_mismatches,
)


def _contract(cfg: MissionConfig | None = None, **over) -> PolicyContract:
    cfg = cfg or load_config(CONFIG_DIR / "nominal.toml")
    trained = to_dict(cfg)
    obs = tuple(FieldSpec(f.name, f.unit, lo, hi, f.doc) for f, lo, hi in
                zip(OBSERVATION_LAYOUT, (-6, -6, -3.3, -10, 0), (6, 6, 8.7, 10, 1)))
    kw = dict(
        algorithm="SACfD [A, A-]",
        observation=obs,
        action=ACTION_LAYOUT,
        action_normalized_low=(-1.0,) * 3,
        action_normalized_high=(1.0,) * 3,
        box_min_m=tuple(cfg.training.action_min_m),
        box_max_m=tuple(cfg.training.action_max_m),
        waypoint_interval_s=cfg.training.waypoint_interval_s,
        max_steps=cfg.training.max_steps,
        trained=trained,
        accepted=accepted_ranges_for(trained),
        provenance={"command": "perch-train --agent sacfd_A_Aminus --seed 3", "seed": 3},
        probes=(Probe((2.0, 0.0, 3.15, 0.0, 0.0), (1.0, 0.0, 3.0)),),
    )
    kw.update(over)
    return PolicyContract(**kw)


def test_round_trip_keeps_every_field():
    c = _contract()
    meta = contract_to_metadata(c)
    assert meta[META_SCHEMA_VERSION_KEY] == "1"
    back = contract_from_metadata(meta, "p.onnx")
    assert back == c
    assert back.horizon_s == pytest.approx(3.0)
    assert back.training_seed == 3 and back.training_command.startswith("perch-train")
    assert json.loads(meta[META_CONTRACT_KEY])["horizon_s"] == pytest.approx(3.0)


def test_no_metadata_is_refused_naming_the_file():
    with pytest.raises(PolicyError, match=r"^x\.onnx: no policy metadata"):
        contract_from_metadata({}, "x.onnx")


def test_other_schema_version_is_refused():
    meta = contract_to_metadata(_contract())
    meta[META_SCHEMA_VERSION_KEY] = "2"
    with pytest.raises(PolicyError, match="schema version '2'"):
        contract_from_metadata(meta, "x.onnx")


def test_bad_json_and_missing_key_are_named():
    meta = contract_to_metadata(_contract())
    with pytest.raises(PolicyError, match="not valid JSON"):
        contract_from_metadata({**meta, META_CONTRACT_KEY: "{nope"}, "x.onnx")
    d = json.loads(meta[META_CONTRACT_KEY])
    del d["box_min_m"]
    with pytest.raises(PolicyError, match="'box_min_m' is missing"):
        contract_from_metadata({**meta, META_CONTRACT_KEY: json.dumps(d)}, "x.onnx")


def test_observation_order_other_than_the_flight_stacks_is_refused():
    obs = list(_contract().observation)
    obs[3], obs[4] = obs[4], obs[3]  # progress before wraps
    with pytest.raises(PolicyError, match="observation layout"):
        contract_to_metadata(_contract(observation=tuple(obs)))


def test_unit_change_is_refused():
    obs = list(_contract().observation)
    obs[0] = FieldSpec("drone_x", "mm", -6000, 6000)
    with pytest.raises(PolicyError, match="units must be identical"):
        _contract(observation=tuple(obs)).validate("p.onnx")


def test_missing_provenance_is_refused():
    with pytest.raises(PolicyError, match="provenance.command is missing"):
        _contract(provenance={"seed": 1}).validate("p.onnx")


def test_nominal_mission_fits_and_changes_are_each_named():
    c = _contract()
    nominal = load_config(CONFIG_DIR / "nominal.toml")
    assert mission_mismatches(c, nominal) == []
    other = nominal.replace(tether={"length_m": 0.8}, weight={"mass_kg": 0.02})
    problems = mission_mismatches(c, other)
    assert any(p.startswith("tether.length_m = 0.8") and "trained for 1" in p for p in problems)
    assert any(p.startswith("weight.mass_kg = 0.02") for p in problems)
    assert len(problems) == 2


def test_the_cf2x_mission_is_refused_for_a_racing_quad_policy():
    c = _contract()
    cf2x = load_config(CONFIG_DIR / "paper_sim_cf2x.toml")
    problems = mission_mismatches(c, cf2x)
    assert any(p.startswith("vehicle.name") for p in problems)
    assert any(p.startswith("vehicle.mass_kg") for p in problems)


def test_randomised_training_accepts_its_range():
    cfg = MissionConfig().replace(training={"randomise_tether": True, "tether_scale_range": [0.8, 1.2],
                                            "randomise_branch_radius": True})
    c = _contract(cfg)
    assert c.accepted["tether.length_m"] == pytest.approx([0.8, 1.2])
    assert mission_mismatches(c, cfg.replace(tether={"length_m": 1.15})) == []
    assert mission_mismatches(c, cfg.replace(branch={"radius_m": 0.015})) == []
    (p,) = mission_mismatches(c, cfg.replace(tether={"length_m": 1.3}))
    assert "accepts [0.8, 1.2]" in p


def test_a_policy_trained_on_late_noisy_mocap_accepts_that_span_and_names_the_rest():
    cfg = MissionConfig().replace(training={"mocap_noise": True, "mocap_latency_range_s": [0.0, 0.025]},
                                  mocap={"latency_s": 0.0, "noise_std_m": 0.003})
    c = _contract(cfg)
    assert c.accepted["mocap.latency_s"] == pytest.approx([0.0, 0.025])
    assert c.accepted["mocap.noise_std_m"] == pytest.approx([0.0, 0.003])
    assert mission_mismatches(c, cfg.replace(mocap={"latency_s": 0.02, "noise_std_m": 0.001})) == []
    (p,) = mission_mismatches(c, cfg.replace(mocap={"latency_s": 0.04}))
    assert p.startswith("mocap.latency_s = 0.04") and "accepts [0, 0.025]" in p
    # trained without them: no mocap entry, as before
    assert not any(k.startswith("mocap.") for k in _contract().accepted)


def test_start_outside_observation_bounds_is_named():
    cfg = MissionConfig()
    c = _contract(cfg)
    far = cfg.replace(start={"position_m": [7.0, 0.0, 3.15]}, flight_volume={"max_m": [8.0, 2.5, 5.0]})
    (p,) = mission_mismatches(c, far)
    assert p.startswith("start.position_m[0] = 7")


def test_format_names_the_essentials():
    text = format_contract(_contract(), "p.onnx")
    for s in ("tethered-perching-policy v1", "drone_x", "progress", "waypoint_z", "in_graph", "0.05 s",
              "tether 1.0 m", "perch-train --agent", "seed: 3", "tether.length_m"):
        assert s in text, s


def test_config_dict_round_trip_is_what_the_exporter_stores():
    # The exporter stores to_dict(config) as `trained`; it must still be a valid config.
    cfg = load_config(CONFIG_DIR / "nominal.toml")
    d = to_dict(cfg)
    assert config_from_dict(d).tether.length_m == cfg.tether.length_m


# ---- the action mode (flightstack.core.waypoint_step) ----
def test_action_mode_round_trips_and_a_file_without_one_holds_a_box_policy():
    c = _contract(action_mode="offset")
    back = contract_from_metadata(contract_to_metadata(c), "p.onnx")
    assert back.action_mode == "offset"
    assert back.step_limits.step_max_m == c.trained["training"]["waypoint_step_max_m"]
    assert back.step_limits.interval_s == c.waypoint_interval_s
    legacy = contract_to_metadata(_contract())
    d = json.loads(legacy[META_CONTRACT_KEY])
    del d["action_mode"]
    legacy[META_CONTRACT_KEY] = json.dumps(d)
    old = contract_from_metadata(legacy, "old.onnx")
    assert old.action_mode == "box" and old.step_limits is None


def test_an_unknown_mode_or_an_offset_policy_without_its_limits_is_refused():
    with pytest.raises(PolicyError, match="action_mode = 'teleport'"):
        _contract(action_mode="teleport").validate("p.onnx")
    c = _contract(action_mode="offset")
    del c.trained["training"]["waypoint_step_max_m"]
    with pytest.raises(PolicyError, match="no valid waypoint_step_max_m"):
        c.validate("p.onnx")


def test_the_mission_check_leaves_the_action_mode_to_the_policy():
    """What the output means is the policy's (its contract), not the mission's: a mission config
    whose [training] says box flies an offset policy as an offset policy."""
    c = _contract(action_mode="offset")
    cfg = load_config(CONFIG_DIR / "nominal.toml")
    box = cfg.replace(training={"action_mode": "box"})
    assert mission_mismatches(c, cfg) == [] and mission_mismatches(c, box) == []
