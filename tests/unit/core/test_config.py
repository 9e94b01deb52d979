"""The mission config schema: bundled files load, bad values are named with file, key and range."""

from pathlib import Path

import pytest

from flightstack.core.config import CONFIG_DIR, ConfigError, load_config


def test_bundled_configs_load_and_derive_hover():
    nominal = load_config(CONFIG_DIR / "nominal.toml")
    assert nominal.tether.length_m == 1.0 and nominal.weight.mass_kg == 0.010
    assert nominal.branch.position_m == [0.0, 0.0, 2.7] and nominal.branch.axis == [0.0, 1.0, 0.0]
    assert nominal.vehicle.mass_kg == pytest.approx(0.230)
    # hover thrust of the whole system (vehicle + tether + weight) over the vehicle's maximum
    expected = (0.230 + nominal.tether.mass_kg + 0.010) * 9.81 / nominal.vehicle.max_thrust_n
    assert nominal.hover_thrust_fraction == pytest.approx(expected)
    cf2x = load_config(CONFIG_DIR / "paper_sim_cf2x.toml")
    assert cf2x.vehicle.mass_kg == pytest.approx(0.027)


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text, fragments",
    [
        ("[tether]\nlength_m = -1.0\n", ["bad.toml", "[tether] length_m", "allowed range", "[0.05, 5.0]"]),
        ("[tether]\nsegments = 2.5\n", ["[tether] segments", "integer"]),
        ("[weight]\nmass = 0.01\n", ["[weight] mass", "unknown key"]),
        ("[branch]\naxis = [0.0, 2.0, 0.0]\n", ["[branch] axis", "allowed range"]),
        ("[branch]\naxis = [0.0, 0.5, 0.0]\n", ["[branch] axis", "unit vector"]),
        ("[px4]\nMPC_XY_P = 9.0\n", ["[px4] MPC_XY_P", "[0.0, 2.0]"]),
        ("[px4]\nNOT_A_PARAM = 1\n", ["[px4] NOT_A_PARAM", "not a PX4 parameter"]),
        ("[vehicle]\nmax_thrust_n = 0.5\n", ["[vehicle] max_thrust_n", "hover thrust fraction"]),
        ("[flight_volume]\nmin_m = [0.0, 0.0, 9.0]\n", ["min_m[2]", "must be below"]),
        ("[start\n", ["bad.toml", "not valid TOML"]),
        ("[sim]\nphysics_hz = \"fast\"\n", ["[sim] physics_hz", "expected a number"]),
    ],
)
def test_bad_values_name_file_key_and_range(tmp_path, text, fragments):
    with pytest.raises(ConfigError) as err:
        load_config(_write(tmp_path, text))
    for fragment in fragments:
        assert fragment in str(err.value)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(ConfigError, match="nope.toml"):
        load_config(tmp_path / "nope.toml")


def test_replace_revalidates():
    nominal = load_config(CONFIG_DIR / "nominal.toml")
    shorter = nominal.replace(tether={"length_m": 0.8})
    assert shorter.tether.length_m == 0.8 and nominal.tether.length_m == 1.0
    with pytest.raises(ConfigError, match="length_m"):
        nominal.replace(tether={"length_m": 100.0})



def test_setting_one_px4_parameter_keeps_the_files_tune():
    """``--set px4.NAME=VALUE`` (``mission_config``) changes that parameter and keeps the others
    the file sets: the vehicle's tune is not dropped for PX4's defaults."""
    from flightstack.core.overrides import mission_config, parse_sets

    nominal = load_config(CONFIG_DIR / "nominal.toml")
    assert nominal.px4, "nominal.toml sets part of the vehicle's tune"
    cfg = mission_config(None, parse_sets(["px4.MPC_TILTMAX_AIR=60"]))
    assert cfg.px4 == {**nominal.px4, "MPC_TILTMAX_AIR": 60}
    with pytest.raises(ConfigError, match="MPC_TILTMAX_AIR"):
        nominal.replace(px4={"MPC_TILTMAX_AIR": 200.0})

def test_retired_keys_are_refused_with_their_reason_and_dropped_from_recorded_configs(tmp_path):
    from flightstack.core.config import config_from_dict, to_dict

    text = (CONFIG_DIR / "nominal.toml").read_text() + "\n[descent]\nhull_half_height_m = 0.03\n"
    p = tmp_path / "old.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=r"old.toml: \[descent\] hull_half_height_m: retired: the branch clearance is the gap"):
        load_config(p)
    # a config recorded with a trained model: the retired key is dropped and named, the rest kept
    rec = to_dict(load_config(CONFIG_DIR / "nominal.toml"))
    rec["descent"]["hull_half_height_m"] = 0.03
    dropped: list[str] = []
    cfg = config_from_dict(rec, source="card.json", dropped=dropped)
    assert dropped == ["[descent] hull_half_height_m"] and cfg.descent.hull_radius_m == 0.09
    # an unknown key that was never retired is still an error there
    rec["descent"]["no_such_key"] = 1.0
    with pytest.raises(ConfigError, match="no_such_key: unknown key"):
        config_from_dict(rec, source="card.json", dropped=[])


def test_air_drag_is_refused_on_the_multibody_tether():
    """The multibody tether has no drag: a config asking for it fails instead of being ignored."""
    cfg = load_config(CONFIG_DIR / "nominal.toml")
    assert cfg.replace(tether={"drag_coefficient": 1.2}, weight={"drag_coefficient": 0.47}).tether.drag_coefficient == 1.2
    for section in ("tether", "weight"):
        with pytest.raises(ConfigError, match=rf"\[{section}\] drag_coefficient = 0.5: air drag is modelled on the chain"):
            changes = {"sim": {"tether_model": "multibody"}, "tether": {"segments": 10, "drag_coefficient": 0.0},
                       "weight": {"drag_coefficient": 0.0}}
            changes[section]["drag_coefficient"] = 0.5
            cfg.replace(**changes)
    # drag is on by default (the chain's): the multibody tether must turn it off
    with pytest.raises(ConfigError, match=r"\[tether\] drag_coefficient = 1.2: air drag is modelled on the chain"):
        cfg.replace(sim={"tether_model": "multibody"}, tether={"segments": 10})
    mb = cfg.replace(sim={"tether_model": "multibody"}, tether={"segments": 10, "drag_coefficient": 0.0},
                     weight={"drag_coefficient": 0.0})
    assert mb.tether.drag_coefficient == 0.0


# ---- --set overrides (flightstack.core.overrides) --------------------------------------------------
def test_set_option_parses_toml_values():
    from flightstack.core.overrides import parse_sets

    assert parse_sets(["sim.tether_max_joint_rate_radps=60", "training.max_steps=40",
                       "training.action_min_m=[-2.0, -0.5, 1.5]"]) == {
        "sim": {"tether_max_joint_rate_radps": 60}, "training": {"max_steps": 40, "action_min_m": [-2.0, -0.5, 1.5]}}
    with pytest.raises(SystemExit):
        parse_sets(["nodot=1"])


def test_set_keeps_a_non_toml_value_as_its_string_and_refuses_a_missing_part():
    from flightstack.core.overrides import parse_sets

    assert parse_sets(["sim.tether_model=chain", "sim.tether_model = \"multibody\" "]) == {
        "sim": {"tether_model": "multibody"}}  # the later item wins, quotes or not
    assert parse_sets(["a.b=c"]) == {"a": {"b": "c"}} and parse_sets(None) == {} and parse_sets([]) == {}
    for bad in ("sim.substeps", "sim.=1", ".substeps=1", "substeps=1"):
        with pytest.raises(SystemExit, match="expected SECTION.KEY=VALUE"):
            parse_sets([bad])


def test_mission_config_applies_the_file_then_sets_then_training():
    from flightstack.core.overrides import NOMINAL_CONFIG, mission_config

    assert mission_config(None) == load_config(NOMINAL_CONFIG) == mission_config(CONFIG_DIR / "nominal.toml", {})
    cfg = mission_config(None, {"sim": {"substeps": 8}, "training": {"max_steps": 30}}, {"max_steps": 40})
    assert cfg.sim.substeps == 8 and cfg.training.max_steps == 40  # the training overrides come last
    cf2x = mission_config(str(CONFIG_DIR / "paper_sim_cf2x.toml"), {"tether": {"length_m": 0.8}})
    assert cf2x.vehicle.mass_kg == pytest.approx(0.027) and cf2x.tether.length_m == 0.8
    with pytest.raises(ConfigError, match=r"\[sim\] nope: unknown key"):
        mission_config(None, {"sim": {"nope": 1}})
    with pytest.raises(ConfigError, match=r"substeps = 99: allowed range"):
        mission_config(None, {"sim": {"substeps": 99}})
