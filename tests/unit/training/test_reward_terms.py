"""The paper's reward terms against hand-computed values (defaults of TrainingConfig)."""

import math

import pytest

from flightstack.core.config import TrainingConfig
from sim_px4_bridge.training.rewards import (RewardInputs, p_collision, p_zone, phase_of, r_approach, r_endwaypoint,
                                             r_hang, r_proximity, r_tether, r_wrap, total_reward)

CFG = TrainingConfig()


def test_r_proximity_threshold_one_metre():
    assert CFG.c_threshold_m == 1.0
    assert r_proximity(0.0, 1.0) == 1.0
    assert r_proximity(0.25, 1.0) == pytest.approx(0.75)
    assert r_proximity(1.0, 1.0) == 0.0
    assert r_proximity(1.5, 1.0) == pytest.approx(-0.5)
    assert r_proximity(7.0, 1.0) == -1.0


def test_r_endwaypoint_steps():
    assert r_endwaypoint(0.5, 0.5, CFG) == 0.0  # not yet over the branch
    assert r_endwaypoint(-0.1, 0.5, CFG) == 0.5  # past it, short of the stop band
    assert r_endwaypoint(-0.6, 0.5, CFG) == 1.0  # in the band (0.3..1.0 past, 0.2..1.0 above)
    assert r_endwaypoint(-0.6, 1.5, CFG) == 0.5  # too high
    assert r_endwaypoint(-1.5, 0.5, CFG) == 0.5  # too far


def test_r_tether_streak_and_last_third():
    assert r_tether(0, 0.9, CFG) == 0.0
    assert r_tether(2, None, CFG) == 0.0
    assert r_tether(1, 0.5, CFG) == pytest.approx(0.5 * 1 / 3)
    assert r_tether(3, 0.5, CFG) == pytest.approx(0.5)
    assert r_tether(10, 0.5, CFG) == pytest.approx(0.5)  # streak saturates at 3
    assert r_tether(3, 0.7, CFG) == pytest.approx(1.0)  # + last-third bonus
    assert r_tether(1, 2.0 / 3.0, CFG) == pytest.approx(0.5 / 3 + 0.5)


def test_p_zone_arcs():
    # lower arc: 0.5 m about the branch
    assert p_zone(0.3, 0.2, CFG) == -1.0
    # upper arc: centre 1.8 m above the branch, radius 1.1 -> directly above, z > 0.7 is inside
    assert CFG.zone_upper_center_height_m == 1.8
    assert p_zone(0.0, 0.8, CFG) == -1.0
    assert p_zone(0.0, 0.6, CFG) == 0.0  # the real flights' crossing height
    assert p_zone(2.0, 0.45, CFG) == 0.0  # the nominal start
    assert p_zone(0.5, 1.8, CFG) == -1.0


def test_r_approach_is_tanh_of_the_sum():
    # nominal start: d = hypot(2, 0.45) = 2.05 -> r_prox = -1 (clipped); no other term
    inp = RewardInputs(2.0, 0.0, 0.45, 0.0, 0, None, False)
    assert r_approach(inp, CFG) == pytest.approx(math.tanh(-1.0))
    # in the stop band, 0.6 past and 0.5 above: d = 0.781, r_prox = 0.219, r_end = 1, with a
    # 3-step contact in the last third: r_tether = 1; zone: outside both arcs
    d = math.hypot(0.6, 0.5)
    inp = RewardInputs(-0.6, 0.0, 0.5, 0.2, 3, 0.8, False)
    assert r_approach(inp, CFG) == pytest.approx(math.tanh((1 - d) + 1.0 + 1.0 + 0.0))


def test_r_wrap_paper_form():
    assert r_wrap(1.0) == pytest.approx(0.5)
    assert r_wrap(0.0) == pytest.approx((1 + math.tanh(-2)) / 2)
    assert r_wrap(2.0) == pytest.approx((1 + math.tanh(2)) / 2)


def test_r_hang_box():
    # box centre (-0.5, 0, 0) half (0.3, 0.5, 0.5)
    assert r_hang(-0.5, 0.0, 0.0, CFG) == 1.0
    assert r_hang(-0.75, 0.4, 0.45, CFG) == 1.0
    # 0.2 m beyond the box in x: 1 - 2 tanh(0.2 / 0.5)
    assert r_hang(0.0, 0.0, 0.0, CFG) == pytest.approx(1 - 2 * math.tanh(0.2 / 0.5))
    assert r_hang(-0.5, 0.0, 5.0, CFG) < -0.99


def test_p_collision():
    assert p_collision(True, CFG) == -5.0
    assert p_collision(False, CFG) == 0.0


def test_phases_and_total():
    assert phase_of(0.0, CFG) == 1 and phase_of(0.49, CFG) == 1
    assert phase_of(0.5, CFG) == 2 and phase_of(0.99, CFG) == 2
    assert phase_of(1.0, CFG) == 4
    # phase I: 2 R_approach + R_wrap
    inp = RewardInputs(2.0, 0.0, 0.45, 0.0, 0, None, False)
    r, terms = total_reward(inp, CFG)
    assert r == pytest.approx(2 * math.tanh(-1.0) + r_wrap(0.0))
    # phase II: 2 + 2 R_wrap
    inp = RewardInputs(-0.6, 0.0, 0.5, 0.7, 0, None, False)
    assert total_reward(inp, CFG)[0] == pytest.approx(2 + 2 * r_wrap(0.7))
    # phase IV inside the hanging box, with a collision
    inp = RewardInputs(-0.5, 0.0, 0.0, 1.5, 0, None, True)
    r, terms = total_reward(inp, CFG)
    assert r == pytest.approx(2 + 2 * r_wrap(1.5) + 1.0 - 5.0)
    assert terms["phase"] == 4.0
