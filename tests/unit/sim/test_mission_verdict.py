"""``sim-mission``'s check of the stack's verdict against the ground truth (pure parts)."""

from __future__ import annotations

import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.mission.phases.abort import UNKNOWN_NO_MOCAP
from sim_px4_bridge.sitl.mission import truth_state, verdict_against_truth

CFG = load_config(CONFIG_DIR / "nominal.toml")
HANG = [0.3, 0.0, 1.9]  # below the bar at 2.7 m, within the tether's reach
FLOOR = [-1.66, -0.22, 0.02]  # where the false perches of the 15 ms missions came to rest
ABOVE = [0.3, 0.0, 3.2]


@pytest.mark.parametrize("pos, armed, state", [
    (HANG, False, "hanging"), (HANG, True, "hanging armed"), (FLOOR, False, "on the floor"),
    (FLOOR, True, "armed on the floor"), (ABOVE, True, "armed in the air"), (ABOVE, False, "disarmed elsewhere"),
    (None, False, None), (HANG, None, None),
])
def test_truth_state(pos, armed, state):
    assert truth_state(pos, armed, CFG) == state


def test_without_the_tether_round_the_branch_a_vehicle_below_it_is_not_hanging():
    """Where a hanging vehicle would be, but the world's wraps under [approach] tethered_wraps:
    PX4 holding or landing it after an abort that never wrapped, not a hang."""
    assert truth_state(HANG, True, CFG, wraps=0.18) == "armed in the air"
    assert truth_state(HANG, False, CFG, wraps=-0.1) == "disarmed elsewhere"
    assert truth_state(HANG, True, CFG, wraps=1.2) == "hanging armed"
    assert truth_state(HANG, False, CFG, wraps=-2.0) == "hanging"  # a wrap the other way holds too
    v = verdict_against_truth(False, HANG, True, CFG, wraps=0.1)
    assert v["truth"] == {"state": "armed in the air", "perched": False} and v["verdict_agrees"] is True


def test_a_vehicle_that_never_left_the_stand_is_on_it():
    stand = CFG.start.position_m  # the stand holds it up there
    assert truth_state(stand, False, CFG, on_stand=True) == "on the launch stand"
    v = verdict_against_truth(False, stand, False, CFG, on_stand=True)
    assert v["verdict_agrees"] is True and not v["false_perch"]


def test_a_perch_that_fell_is_a_false_perch_and_a_disagreement():
    v = verdict_against_truth(True, FLOOR, False, CFG)
    assert v == {"stack_verdict": "perched", "stack_end": None, "truth": {"state": "on the floor", "perched": False},
                 "verdict_agrees": False, "false_perch": True, "missed_perch": False, "stack_blind": False}


def test_agreements_and_the_other_disagreement():
    assert verdict_against_truth(True, HANG, False, CFG)["verdict_agrees"] is True
    ok = verdict_against_truth(False, HANG, True, CFG)  # an abort hanging under power: not a perch, agreed
    assert ok["verdict_agrees"] is True and not ok["false_perch"] and not ok["missed_perch"]
    missed = verdict_against_truth(False, HANG, False, CFG)  # PX4 disarmed it hanging: the stack did not say so
    assert missed["verdict_agrees"] is False and missed["missed_perch"] and not missed["false_perch"]
    none = verdict_against_truth(True, None, None, CFG)  # a killed bridge: nothing to compare
    assert none["verdict_agrees"] is None and not none["false_perch"]


def test_a_tethered_land_that_hangs_is_the_stack_s_word_against_the_truth():
    said = "hanging, disarmed by PX4"
    ok = verdict_against_truth(False, HANG, False, CFG, stack_end=said)
    assert ok["verdict_agrees"] is True and not ok["missed_perch"] and not ok["false_perch"]
    assert ok["stack_verdict"] == said
    wrong = verdict_against_truth(False, FLOOR, False, CFG, stack_end=said)  # it said hanging; it is on the floor
    assert wrong["verdict_agrees"] is False and not wrong["false_perch"]  # not the stack's kill


def test_a_stack_whose_mocap_stopped_says_it_does_not_know_and_claims_nothing():
    """After a mocap stop or freeze PX4's failsafe lets the vehicle down and disarms it; the stack
    cannot see where it ended and says so: no verdict to compare (neither a hang nor a fall
    claimed), never a false or a missed perch."""
    said = f"{UNKNOWN_NO_MOCAP}, disarmed by PX4"
    for where in (HANG, FLOOR):
        v = verdict_against_truth(False, where, False, CFG, stack_end=said)
        assert v["verdict_agrees"] is None and v["stack_blind"] is True
        assert not v["false_perch"] and not v["missed_perch"] and v["stack_verdict"] == "not perched"
    # a kill is the stack's claim whatever it says afterwards: compared as ever
    v = verdict_against_truth(True, FLOOR, False, CFG, stack_end=said)
    assert v["verdict_agrees"] is False and v["false_perch"] and not v["stack_blind"]
