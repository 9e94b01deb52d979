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
    OBSERVATION_MODES,
    PATH_VELOCITY_LAYOUT,
    FieldSpec,
    PolicyContract,
    Probe,
    accepted_ranges_for,
    contract_from_metadata,
    contract_to_metadata,
    format_contract,
    mission_mismatches,
    observation_layout,
    policy_observation,
    task_progress,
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


# ---- the observation mode (policy_contract.observation_layout, policy_observation) ----
def _path_contract(**over) -> PolicyContract:
    base = _contract(action_mode="offset")
    vmax = base.trained["training"]["waypoint_step_max_m"] / base.waypoint_interval_s
    obs = base.observation + tuple(FieldSpec(f.name, f.unit, -vmax, vmax, f.doc) for f in PATH_VELOCITY_LAYOUT)
    kw = dict(observation=obs, observation_mode="path", action_mode="offset",
              probes=(Probe((2.0, 0.0, 3.15, 0.0, 0.0, -1.5, 0.0, 0.2), (-0.1, 0.0, 0.01)),))
    kw.update(over)
    return _contract(**kw)


def test_the_layouts_of_the_modes():
    assert OBSERVATION_MODES == ("paper", "path", "path_tether", "path_lag")
    paper, path = observation_layout("paper"), observation_layout("path")
    assert [(f.name, f.unit) for f in paper] == [("drone_x", "m"), ("drone_y", "m"), ("drone_z", "m"),
                                                 ("wraps", "turns"), ("progress", "1")]
    assert path[:5] == paper and [(f.name, f.unit) for f in path[5:]] == [("path_vx", "m/s"), ("path_vy", "m/s"),
                                                                         ("path_vz", "m/s")]
    tether = observation_layout("path_tether")
    assert tether[:8] == path and [(f.name, f.unit) for f in tether[8:]] == [("tether_length_m", "m")]
    lag = observation_layout("path_lag")
    assert lag[:8] == path and [(f.name, f.unit) for f in lag[8:]] == [("lag_x", "m"), ("lag_y", "m"), ("lag_z", "m")]
    with pytest.raises(ValueError, match="observation mode 'vision': one of paper, path, path_tether, path_lag"):
        observation_layout("vision")


def test_the_builder_makes_each_modes_observation():
    assert policy_observation("paper", (1.0, -0.5, 3.0), 0.75, 0.25) == (1.0, -0.5, 3.0, 0.75, 0.25)
    # the previous step and interval are the path mode's only: ignored by the paper's
    assert policy_observation("paper", (1.0, -0.5, 3.0), 0.75, 0.25, (9.0, 9.0, 9.0), 0.05) == (1.0, -0.5, 3.0, 0.75, 0.25)
    got = policy_observation("path", (1.0, -0.5, 3.0), 0.75, 0.25, (-0.1, 0.025, 0.005), 0.05)
    assert len(got) == len(observation_layout("path")) == 8
    assert got[:5] == (1.0, -0.5, 3.0, 0.75, 0.25)
    assert got[5:] == pytest.approx((-2.0, 0.5, 0.1), abs=1e-12)  # m/s: the step over the interval
    assert policy_observation("path", (0, 0, 0), 0, 0, (0.0, 0.0, 0.0), 0.05)[5:] == (0.0, 0.0, 0.0)  # at rest
    assert all(type(v) is float for v in got)
    with pytest.raises(ValueError, match="needs the previous step"):
        policy_observation("path", (1.0, -0.5, 3.0), 0.0, 0.0)
    with pytest.raises(ValueError, match="observation mode 'vision'"):
        policy_observation("vision", (1.0, -0.5, 3.0), 0.0, 0.0)
    # path_tether: the path's observation and the tether's length, which it must be given
    tethered = policy_observation("path_tether", (1.0, -0.5, 3.0), 0.75, 0.25, (-0.1, 0.025, 0.005), 0.05, 1.3)
    assert tethered[:8] == got and tethered[8] == 1.3 and len(tethered) == len(observation_layout("path_tether"))
    assert policy_observation("path", (1.0, -0.5, 3.0), 0.75, 0.25, (-0.1, 0.025, 0.005), 0.05, 1.3) == got
    for bad in (None, 0.0, -1.0):
        with pytest.raises(ValueError, match="needs the tether's length"):
            policy_observation("path_tether", (1.0, -0.5, 3.0), 0.0, 0.0, (0.0, 0.0, 0.0), 0.05, bad)
    # path_lag: the path's observation and where the path is: the waypoint flown minus the position
    lagged = policy_observation("path_lag", (1.0, -0.5, 3.0), 0.75, 0.25, (-0.1, 0.025, 0.005), 0.05, None,
                                (0.5, -0.25, 3.125))
    assert lagged[:8] == got and lagged[8:] == pytest.approx((-0.5, 0.25, 0.125), abs=1e-12)
    assert len(lagged) == len(observation_layout("path_lag"))
    with pytest.raises(ValueError, match="needs the waypoint being flown"):
        policy_observation("path_lag", (1.0, -0.5, 3.0), 0.0, 0.0, (0.0, 0.0, 0.0), 0.05)
    assert task_progress(30, 60) == 0.5 and task_progress(90, 60) == 1.0 and task_progress(0, 60) == 0.0


def test_a_path_contract_round_trips_and_is_shown():
    c = _path_contract()
    back = contract_from_metadata(contract_to_metadata(c), "p.onnx")
    assert back == c and back.observation_mode == "path" and len(back.observation) == 8
    assert [f.name for f in back.observation[5:]] == ["path_vx", "path_vy", "path_vz"]
    assert back.observation[5].high == pytest.approx(4.0)  # 0.2 m per 0.05 s
    text = format_contract(back, "p.onnx")
    assert "observation (path;" in text and "path_vz" in text and "[batch, 8]" in text
    assert "observation (paper;" in format_contract(_contract(), "p.onnx")


def test_a_file_without_an_observation_mode_is_the_papers():
    legacy = contract_to_metadata(_contract())
    d = json.loads(legacy[META_CONTRACT_KEY])
    assert d["observation_mode"] == "paper"
    del d["observation_mode"]
    legacy[META_CONTRACT_KEY] = json.dumps(d)
    old = contract_from_metadata(legacy, "old.onnx")
    assert old.observation_mode == "paper" and len(old.observation) == 5


def test_an_unknown_observation_mode_is_refused_naming_the_file_the_key_and_the_modes():
    meta = contract_to_metadata(_path_contract())
    d = json.loads(meta[META_CONTRACT_KEY])
    d["observation_mode"] = "vision"
    with pytest.raises(PolicyError) as ei:
        contract_from_metadata({**meta, META_CONTRACT_KEY: json.dumps(d)}, "policies/x.onnx")
    msg = str(ei.value)
    assert msg == ("policies/x.onnx: metadata observation_mode = 'vision': this flight stack knows paper, path, "
                   "path_tether, path_lag")


def test_a_layout_or_probe_of_the_other_mode_is_refused():
    with pytest.raises(PolicyError, match=r"observation layout .* feeds/reads for observation_mode 'path'"):
        _path_contract(observation=_contract().observation).validate("p.onnx")  # the paper's five fields
    with pytest.raises(PolicyError, match=r"observation layout .* for observation_mode 'paper'"):
        _path_contract(observation_mode="paper").validate("p.onnx")  # eight fields claimed as the paper's
    with pytest.raises(PolicyError, match=r"probes\[0\] has 5 observation and 3 waypoint numbers: expected 8"):
        _path_contract(probes=(Probe((2.0, 0.0, 3.15, 0.0, 0.0), (1.0, 0.0, 3.0)),)).validate("p.onnx")
    with pytest.raises(PolicyError, match=r"observation_mode = 'path' with action_mode = 'box'"):
        _path_contract(action_mode="box").validate("p.onnx")


def test_the_config_refuses_a_path_observation_with_a_box_action():
    from flightstack.core.errors import ConfigError

    cfg = MissionConfig().replace(training={"observation_mode": "path"})
    assert cfg.training.observation_mode == "path" and cfg.training.action_mode == "offset"
    with pytest.raises(ConfigError, match=r'observation_mode = "path" needs action_mode = "offset"'):
        cfg.replace(training={"action_mode": "box"})


def test_the_graph_output_range_is_the_box_or_the_step_bound():
    box = _contract()
    assert box.output_range == (tuple(box.box_min_m), tuple(box.box_max_m), "waypoint")
    path = _path_contract()
    b = path.step_limits.step_max_m
    assert b == pytest.approx(0.2) and path.output_range == ((-b, -b, -b), (b, b, b), "step")
