"""``flightstack log``'s reading of the mocap after the disarm: a hang, a fall, or nothing recorded."""

from __future__ import annotations

from flightstack.app.logplot import DEFAULT_REACH_M, after_disarm

BRANCH = (0.0, 0.0, 2.7)


def log(zs, speed=0.0, t_kill=8.0):
    """A log's records: the disarm at ``t_kill``, then drone estimates at heights ``zs`` (10 ms apart)."""
    est = [{"t": 7.9, "position": [0.3, 0.0, 2.9], "velocity": [0.0, 0.0, -1.4]}]
    est += [{"t": t_kill + 0.01 * k, "position": [0.3, 0.0, z], "velocity": [0.0, 0.0, -speed]} for k, z in enumerate(zs)]
    return {"/phase": [{"t": t_kill, "from": "descent", "to": "hanging", "ignored": False}], "/estimate/drone": est}


def test_a_fall_to_the_floor_is_named():
    end = after_disarm(log([2.9, 2.0, 1.0, 0.02, 0.02], speed=0.0), BRANCH)
    assert end["state"] == "fall" and end["detail"].startswith("FELL after the disarm: the drone dropped to z = 0.02 m")
    # without the branch: the floor alone says it
    assert after_disarm(log([1.0, 0.5, 0.05]), None)["state"] == "fall"


def test_a_drop_farther_than_the_tether_reaches_is_a_fall_before_the_floor():
    end = after_disarm(log([2.0, 1.5, 2.7 - DEFAULT_REACH_M - 0.05], speed=3.0), BRANCH)
    assert end["state"] == "fall"


def test_a_hang_and_a_swing_still_under_way():
    assert after_disarm(log([2.0] * 100, speed=0.02), BRANCH)["state"] == "hang"
    assert "0.70 m below the branch" in after_disarm(log([2.0] * 100, speed=0.02), BRANCH)["detail"]
    assert after_disarm(log([2.0] * 10, speed=1.2), BRANCH)["state"] == "moving"


def test_a_log_that_ends_at_the_disarm_and_one_without_a_disarm():
    assert after_disarm(log([]), BRANCH)["state"] == "not recorded"
    assert after_disarm({"/phase": [{"t": 1.0, "from": "takeoff", "to": "abort"}], "/estimate/drone": []}, BRANCH) is None
