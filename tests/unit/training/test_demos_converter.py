"""The demonstration converter on the real recordings copied into the package."""

import numpy as np
import pytest

from flightstack.core.waypoint_step import path_limits_exceeded

from sim_px4_bridge.training import demos


@pytest.fixture(scope="module")
def recs():
    return demos.load_all()


def test_recordings_load_and_bars(recs):
    assert len(recs) == 6
    # recordings 1 and 2 have no bar columns: they get the others' mean bar (about (-0.705, 0.052, 1.576) m)
    for r in recs:
        assert r.bar is not None
        assert np.allclose(r.bar, [-0.705, 0.052, 1.576], atol=0.005)
    # interleaved rows: each body keeps about half the rows, ~300 Hz
    r = recs[5]
    rate = len(r.t_drone) / (r.t_drone[-1] - r.t_drone[0])
    assert 250 < rate < 350


def test_wrap_counts_and_labels(recs):
    ms = [demos.measure_flight(r) for r in recs]
    by = {m.name: m for m in ms}
    assert by["2024_05_22-18_16_45"].net_wraps == pytest.approx(2.0, abs=0.15)
    for n in ("2024_05_22-17_20_43", "2024_05_22-17_26_15", "2024_05_22-18_10_51"):
        assert 1.0 <= by[n].net_wraps <= 1.35
    for n in ("2024_05_22-17_00_56", "2024_05_22-17_03_00"):
        assert by[n].net_wraps < 0.5 and by[n].contact
    labels = demos.label_flights(ms)
    assert sorted(labels.values()) == ["A", "A", "A-", "A-", "A-", "F"]
    assert labels["2024_05_22-18_16_45"] == "A"
    assert labels["2024_05_22-18_10_51"] == "F"  # the flight with tracking jumps


def test_rdp_keeps_corners():
    pts = np.array([[0, 0, 0], [1, 0.001, 0], [2, 0, 0], [2, 1, 0], [2, 2, 0]], float)
    assert list(demos.rdp(pts, 0.01)) == [0, 2, 4]


def test_converter_transitions_on_a_real_recording(recs):
    from sim_px4_bridge.training.env import PerchingEnv

    env = PerchingEnv()
    r = recs[5]
    wps = demos.demo_waypoints(r, env.config.branch.position_m, env.interval, env.max_steps, time_scale=1.5)
    assert wps.shape == (61, 3)  # the start and one waypoint per env step
    # it starts at rest, at the hover the drone left: the first steps are below the departure speed
    assert np.linalg.norm(wps[1] - wps[0]) <= 0.25 * env.interval
    # aligned: the crossing waypoint is over the env's branch at the real ~0.57 m height
    k = int(np.argmin(np.abs(wps[:, 0])))
    assert wps[k, 2] - 2.7 == pytest.approx(0.57, abs=0.05)
    # every step of it is a valid offset action: the replay flies the recording exactly
    assert path_limits_exceeded(wps, env.step_limits) == []
    tr, summary = demos.replay_waypoints(env, wps)
    assert summary["max_path_deviation_m"] < 1e-6
    assert summary["transitions"] == len(tr)
    if summary["diverged"]:  # the world's tether blew up: the replay ends there, as a termination
        assert len(tr) < env.max_steps and tr[-1][4] and not tr[-1][5]
        tr = tr[:-1]
    else:
        assert len(tr) == env.max_steps  # 60 waypoints, truncated
    obs, act, rew, nobs, term, trunc = tr[0]
    assert obs.shape == (5,) and act.shape == (3,)
    assert np.all(np.abs(act) <= 1.0)
    if not summary["diverged"]:
        assert tr[-1][5] and not tr[-1][4]  # the last one is the time limit, not a termination
    env.close()


def test_replay_command_takes_config_changes(capsys):
    """``python -m sim_px4_bridge.training.demos --set ...`` replays in the changed world: with the
    cord's and the weight's air drag off (the default is on), the replayed flights end otherwise."""
    import json

    def end_wraps(argv):
        assert demos.main(argv) == 0
        rows = [json.loads(ln) for ln in capsys.readouterr().out.splitlines() if ln.startswith("{")]
        return {r["flight"]: r["sim_wraps_end"] for r in rows}

    drag = end_wraps([])
    plain = end_wraps(["--set", "tether.drag_coefficient=0", "--set", "weight.drag_coefficient=0"])  # at 1.5x
    assert plain.keys() == drag.keys() and len(drag) == 6
    assert any(abs(plain[k] - drag[k]) > 0.1 for k in drag), (plain, drag)  # the --set took effect
    with pytest.raises(SystemExit, match="SECTION.KEY=VALUE"):
        demos.main(["--set", "drag"])
