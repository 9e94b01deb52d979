"""The success criteria (sim_px4_bridge.perch) on hand-made episodes, hand-placed geometry and
hand-placed hanging drones; the env's own success flag is the same test."""

import math

import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from sim_px4_bridge.perch import (EpisodeOutcome, hangs_from_the_branch, loose_success, perched, strict_success,
                                  weight_hits_drone, weight_hits_tether)


def ep(**kw):
    base = dict(final_wraps=0.0, peak_wraps=0.0, tether_contact=False, collision=False, physics_fault=False,
                diverged=False, weight_hit_tether=False, weight_hit_drone=False,
                on_bar=True, clearance=True, no_fouling=True, descends=True)  # the physical parts passed:
    base.update(kw)  # this table is about the wrap count and the clean episode (test_perch_definition: the rest)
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


@pytest.mark.parametrize("wraps, flags, target, want", [
    (1.0, {}, 1.0, True), (0.999, {}, 1.0, False), (2.5, {}, 2.0, True), (1.9, {}, 2.0, False),
    (3.0, {"collision": True}, 1.0, False), (3.0, {"physics_fault": True}, 1.0, False),
    (3.0, {"diverged": True}, 1.0, False), (float("nan"), {}, 1.0, False), (float("inf"), {}, 1.0, False),
    (-1.5, {}, 1.0, False),  # wound the wrong way round: the count is signed, a perch needs +1
])
def test_perched_is_the_episode_end_test(wraps, flags, target, want):
    kw = {"collision": False, "physics_fault": False, "diverged": False, **flags}
    assert perched(wraps, target=target, **kw) is want
    if target == 1.0:  # the sweeps' strict criterion is the same test on a recorded outcome
        assert strict_success(ep(final_wraps=wraps, **flags)) is want


def test_the_env_reports_success_by_the_same_definition():
    """PerchingEnv's ``info["success"]`` / ``info["two_wraps"]`` at the episode's end are the
    physical perch of its own final report: every sub-criterion, and ``perched`` (one random
    episode, whatever it gives; the descent not flown, as in training)."""
    import numpy as np

    from sim_px4_bridge.training.env import PerchingEnv

    env = PerchingEnv(training_overrides={"randomise_start": True, "max_steps": 12})
    try:
        rng = np.random.default_rng(0)
        for seed in range(2):
            env.reset(seed=seed)
            while True:
                _, _, te, tr, info = env.step(rng.uniform(-1, 1, 3).astype(np.float32))
                if te or tr:
                    break
            flags = dict(collision=info["collision"], physics_fault=info["physics_fault"], diverged=info["diverged"])
            subs = info["on_bar"] and info["clearance"] and info["no_fouling"]
            assert info["descends"] is None
            assert info["success"] is bool(subs)
            assert not info["on_bar"] or perched(info["wraps"], collision=False, physics_fault=False, diverged=False)
            assert not info["clearance"] or not (info["collision"] or info["physics_fault"] or info["diverged"])
            assert info["two_wraps"] is bool(subs and perched(info["wraps"], target=2.0, **flags))
    finally:
        env.close()


def test_hangs_from_the_branch_below_the_bar_within_reach_off_the_floor():
    cfg = load_config(CONFIG_DIR / "nominal.toml")  # branch at (0, 0, 2.7), tether 1 m
    bx, _, bz = cfg.branch.position_m
    reach = cfg.tether.length_m + abs(cfg.vehicle.tether_attach_m[2]) + 0.3
    assert hangs_from_the_branch((bx, 0.0, bz - 0.8), cfg)  # hanging under the bar
    assert hangs_from_the_branch([bx + 0.2, 0.3, bz - 0.5], cfg)  # y is along the bar: not checked
    assert not hangs_from_the_branch((bx, 0.0, bz + 0.1), cfg)  # above the bar: not hanging from it
    assert not hangs_from_the_branch((bx, 0.0, bz), cfg)  # level with it
    assert not hangs_from_the_branch((bx, 0.0, bz - reach - 0.01), cfg)  # fell beyond the tether's reach
    assert hangs_from_the_branch((bx, 0.0, bz - reach + 0.01), cfg)
    assert not hangs_from_the_branch((bx + reach, 0.0, bz - 0.05), cfg)  # off to the side, out of reach
    low = cfg.replace(branch={"position_m": [bx, 0.0, 1.2]})  # a low bar: the floor is within the tether's reach
    assert hangs_from_the_branch((bx, 0.0, 0.2), low)
    assert not hangs_from_the_branch((bx, 0.0, 0.1), low)  # lying on the floor, not hanging
