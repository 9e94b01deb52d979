"""``sim-mission-family``'s draws (pure): the ranges file, the values, the configs they make."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from flightstack.core.overrides import mission_config, parse_sets
from sim_px4_bridge.sitl.family import FamilyError, FamilyRanges, draw, main, mission_sets, user_sets

REPO = Path(__file__).resolve().parents[3]
LAB = REPO / "mission_configs" / "families" / "lab.toml"


def _ranges(tmp_path: Path, body: str) -> Path:
    p = tmp_path / "r.toml"
    p.write_text(body)
    return p


def test_the_lab_family_draws_inside_its_ranges_and_the_same_seed_draws_the_same():
    fam = FamilyRanges.load(LAB)
    a, b, c = draw(fam, 20, 3), draw(fam, 20, 3), draw(fam, 20, 4)
    assert a == b and a != c
    for values in a:
        for key, lo, hi in fam.ranges:
            assert lo <= values[key] <= hi
    # every drawn mission is a config the stack accepts (segments raised where the tether needs it)
    for values in a:
        cfg = fam.base.replace(**mission_sets(fam.base, values))
        assert cfg.tether.length_m == pytest.approx(values["tether.length_m"])


def test_the_start_moves_with_the_branch_and_turns_about_it_facing_it():
    base = mission_config(None)  # branch (0, 0, 2.7), start (2.0, 0, 3.15), facing -x
    sets = mission_sets(base, {"branch_height_m": 3.2, "start_distance_m": 1.6, "start_bearing_deg": 30.0})
    assert sets["branch"]["position_m"] == [0.0, 0.0, 3.2]
    x, y, z = sets["start"]["position_m"]
    assert math.hypot(x, y) == pytest.approx(1.6) and math.degrees(math.atan2(y, x)) == pytest.approx(30.0)
    assert z == pytest.approx(3.2 + 0.45)  # its height above the branch kept
    assert sets["start"]["yaw_deg"] == pytest.approx(-150.0)  # facing the branch
    assert mission_sets(base, {"start_bearing_deg": 0.0})["start"]["yaw_deg"] == pytest.approx(180.0)


def test_a_long_tether_on_a_thin_bar_gets_the_segments_it_needs():
    base = mission_config(None)  # segments derived: the drawn config builds what its tether and bar need
    sets = mission_sets(base, {"tether.length_m": 1.5, "branch.radius_m": 0.005})
    assert "segments" not in sets.get("tether", {})
    r = base.tether.radius_m  # the chord between two nodes on the bar stays outside it
    assert base.replace(**sets).tether_segments == math.ceil(1.5 / (2 * math.sqrt(r * (2 * 0.005 + r))))
    counted = base.replace(tether={"segments": 52})  # a base with a count: raised where the draw needs more
    assert mission_sets(counted, {"tether.length_m": 1.5, "branch.radius_m": 0.005})["tether"]["segments"] == 101
    assert "segments" not in mission_sets(counted, {"tether.length_m": 0.8}).get("tether", {})


@pytest.mark.parametrize("body, says", [
    ("[ranges]\n\"tether.lenght_m\" = [0.7, 1.5]\n", "tether.lenght_m: not a numeric key"),
    ("[ranges]\n\"tether.length_m\" = [1.5, 0.7]\n", "expected low <= high"),
    ("[ranges]\n\"tether.length_m\" = 1.0\n", "expected [low, high]"),
    ("[ranges]\n\"sim.tether_model\" = [0, 1]\n", "not a numeric key"),
    ("config = \"nope.toml\"\n[ranges]\n\"tether.length_m\" = [0.7, 1.5]\n", "no such file"),
    ("\"tether.length_m\" = [0.7, 1.5]\n", "no [ranges] table"),
])
def test_a_bad_ranges_file_names_what_is_wrong(tmp_path, body, says):
    with pytest.raises(FamilyError) as exc:
        FamilyRanges.load(_ranges(tmp_path, body))
    assert says in str(exc.value) and str(tmp_path) in str(exc.value)


def test_a_family_the_config_refuses_fails_before_any_mission_flies(tmp_path, capsys):
    # a weight too heavy for the vehicle's thrust: the config's own check, on the drawn value
    p = _ranges(tmp_path, "[ranges]\n\"weight.mass_kg\" = [5.0, 5.0]\n")
    out = tmp_path / "out"
    assert main(["--ranges", str(p), "--missions", "2", "--scripted", "--out", str(out),
                 "--log-dir", str(tmp_path / "logs")]) == 2
    err = capsys.readouterr().err
    assert "mission 0" in err and "weight" in err
    assert not out.exists() and not (tmp_path / "logs").exists()


def test_an_empty_ranges_table_flies_the_base_mission_on_successive_seeds():
    fam = FamilyRanges.load(REPO / "mission_configs" / "families" / "nominal.toml")
    assert fam.ranges == () and fam.config.name == "nominal.toml"
    assert draw(fam, 3, 0) == [{}, {}, {}]
    assert mission_sets(fam.base, {}) == {}


def test_a_set_changes_every_missions_base_and_may_not_touch_what_is_drawn(tmp_path, capsys):
    """``--set``: the user's change on every drawn mission, the draws on top; a key the ranges file
    draws or moves, a bad line and a value the config refuses are refused before anything flies."""
    fam = FamilyRanges.load(LAB)
    user = user_sets(fam, parse_sets(["approach.rollout_vehicle=tracked", "wrapping.settle_s=1.5"]))
    assert user == {"approach": {"rollout_vehicle": "tracked"}, "wrapping": {"settle_s": 1.5}}
    with pytest.raises(SystemExit, match="expected SECTION.KEY=VALUE"):
        main(["--ranges", str(LAB), "--missions", "2", "--scripted", "--set", "wrapping.settle_s"])
    for line, says in (("tether.length_m=1.0", "draws it"), ("start.yaw_deg=0", "draws it"),
                       ("branch.position_m=[0,0,3]", "draws it"), ("approach.rollout_vehicle=sideways", "rollout_vehicle")):
        with pytest.raises(FamilyError, match=says):
            user_sets(fam, parse_sets([line]))
        out = tmp_path / "out"
        assert main(["--ranges", str(LAB), "--missions", "2", "--scripted", "--set", line, "--out", str(out),
                     "--log-dir", str(tmp_path / "logs")]) == 2
        assert says in capsys.readouterr().err and not out.exists() and not (tmp_path / "logs").exists()
    nominal = FamilyRanges.load(REPO / "mission_configs" / "families" / "nominal.toml")
    assert user_sets(nominal, parse_sets(["start.yaw_deg=170"])) == {"start": {"yaw_deg": 170.0}}  # nothing drawn
