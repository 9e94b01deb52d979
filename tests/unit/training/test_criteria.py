"""The success criteria (criteria.py) on hand-made episodes and hand-placed geometry."""

import math

import pytest

from sim_px4_bridge.training.criteria import (EpisodeOutcome, loose_success, strict_success, weight_hits_drone,
                                              weight_hits_tether)


def ep(**kw):
    base = dict(final_wraps=0.0, peak_wraps=0.0, tether_contact=False, collision=False, physics_fault=False,
                diverged=False, weight_hit_tether=False, weight_hit_drone=False)
    base.update(kw)
    return EpisodeOutcome(**base)


@pytest.mark.parametrize("kw, strict, loose", [
    (dict(final_wraps=1.2, peak_wraps=1.3, tether_contact=True), True, True),           # a perch
    (dict(final_wraps=1.0, peak_wraps=1.0, tether_contact=True), True, True),           # exactly one wrap
    (dict(final_wraps=0.99, peak_wraps=1.5, tether_contact=True), False, False),        # went round, slipped back
    (dict(final_wraps=2.1, tether_contact=True, diverged=True), False, False),          # not physical
    (dict(final_wraps=1.5, tether_contact=True, collision=True), False, False),         # drone hit the branch
    (dict(final_wraps=1.5, tether_contact=True, physics_fault=True), False, False),
    (dict(final_wraps=0.4, tether_contact=True, weight_hit_tether=True), False, True),  # paper: counts
    (dict(final_wraps=0.4, tether_contact=True, weight_hit_drone=True), False, True),
    (dict(final_wraps=0.4, tether_contact=False, weight_hit_tether=True), False, False),  # no wrap attempt
    (dict(final_wraps=0.4, tether_contact=True, weight_hit_tether=True, diverged=True), False, False),
    (dict(final_wraps=0.4, tether_contact=True, weight_hit_drone=True, collision=True), False, False),
    (dict(final_wraps=float("nan"), tether_contact=True), False, False),
    (dict(), False, False),                                                             # a miss
])
def test_criteria_on_hand_made_episodes(kw, strict, loose):
    o = ep(**kw)
    assert strict_success(o) is strict
    assert loose_success(o) is loose
    assert not (strict and not loose)  # strict implies loose


def test_weight_hits_tether_geometry():
    # a straight vertical tether of 10 segments from z=1 down to z=0, weight at the end
    joints = [(0.0, 0.0, 1.0 - 0.1 * i) for i in range(11)]
    r_w, r_t = 0.01, 0.004
    # the weight swung up against segment 2 (z 0.8..0.7), 1 cm off its axis: a hit
    assert weight_hits_tether((0.01, 0.0, 0.75), joints, r_w, r_t)
    # 2 cm off: clear (limit 1.4 cm)
    assert not weight_hits_tether((0.02, 0.0, 0.75), joints, r_w, r_t)
    # next to the last two segments (the ones it hangs from): never a hit
    assert not weight_hits_tether((0.0, 0.0, 0.15), joints, r_w, r_t)
    assert weight_hits_tether((0.0, 0.0, 0.15), joints, r_w, r_t, skip_segments=0)
    # beyond a segment's end the distance is to the end point
    assert not weight_hits_tether((0.0, 0.0, 1.02), joints, r_w, r_t)
    assert weight_hits_tether((0.0, 0.0, 1.012), joints, r_w, r_t)


def test_weight_hits_drone_box_in_body_frame():
    half = (0.065, 0.065, 0.02)
    level = (1.0, 0.0, 0.0, 0.0)
    assert weight_hits_drone((0.07, 0.0, 0.0), (0.0, 0.0, 0.0), level, half, 0.01)       # 5 mm from the face
    assert not weight_hits_drone((0.0, 0.0, 0.035), (0.0, 0.0, 0.0), level, half, 0.01)  # 15 mm above
    # rolled 90 degrees about x: the thin axis is now along y, so 35 mm above is inside the box's reach
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    rolled = (c, s, 0.0, 0.0)
    assert weight_hits_drone((0.0, 0.0, 0.07), (0.0, 0.0, 0.0), rolled, half, 0.01)
    assert not weight_hits_drone((0.0, 0.035, 0.0), (0.0, 0.0, 0.0), rolled, half, 0.01)
    # translation
    assert weight_hits_drone((1.0, 2.0, 3.07), (1.0, 2.0, 3.0), rolled, half, 0.01)
