"""The policy rollout that feeds the optimiser: observation layout, refusals, the scripted stand-in."""

from __future__ import annotations

import numpy as np
import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.planning.planner import PlanError, make_plan, rollout, scripted_policy

CFG = load_config(CONFIG_DIR / "nominal.toml")
VOL = (CFG.flight_volume.min_m, CFG.flight_volume.max_m)


def test_rollout_feeds_the_contract_observation():
    seen = []

    def pol(obs):
        seen.append(np.array(obs))
        return obs[:3] + np.array([-0.1, 0.0, 0.0])

    path = rollout(pol, (2.0, 0.0, 3.15), 5, 60, VOL)
    assert path.shape == (5, 3) and np.allclose(path[0], (2.0, 0.0, 3.15))
    assert np.allclose(path[-1], (1.6, 0.0, 3.15))
    assert [len(o) for o in seen] == [5] * 4  # x, y, z, wraps, progress
    assert [o[3] for o in seen] == [0.0] * 4
    assert np.allclose([o[4] for o in seen], [0, 1 / 60, 2 / 60, 3 / 60])
    assert np.allclose(seen[2][:3], path[2])  # the previous waypoint is the position


def test_rollout_refuses_non_finite_and_out_of_volume_waypoints():
    with pytest.raises(PlanError, match="policy waypoint 1 is not finite"):
        rollout(lambda o: np.array([np.nan, 0, 3]), (2, 0, 3.15), 5, 60, VOL)
    with pytest.raises(PlanError, match=r"policy waypoint 3 \[-9.0, 0.0, 3.0\] is outside the flight volume"):
        rollout(lambda o: np.array([1.9, 0.0, 3.0]) if round(o[4] * 60) < 2 else np.array([-9.0, 0.0, 3.0]),
                (2, 0, 3.15), 5, 60, VOL)
    with pytest.raises(PlanError, match="2 numbers, expected 3"):
        rollout(lambda o: np.zeros(2), (2, 0, 3.15), 5, 60, VOL)


def test_scripted_plan_is_feasible_and_infeasible_timing_is_a_plan_error():
    plan = make_plan(scripted_policy(CFG), CFG)
    assert 1.90 <= plan.trajectory.mean_speed <= 2.07
    slow = CFG.replace(approach={"max_speed_mps": 1.0})
    with pytest.raises(PlanError, match="velocity optimiser: mean speed window"):
        make_plan(scripted_policy(slow), slow)
