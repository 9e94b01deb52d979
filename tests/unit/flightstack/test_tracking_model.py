"""The rollout's tracking model: PX4's position loop on a point mass, and the rollout that feeds it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightstack.app.tracking_check import approach_tracking
from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.core.px4_params import params_for
from flightstack.core.waypoint_step import StepLimits
from flightstack.planning.planner import PlanError, make_plan, rollout, rollout_tracker
from flightstack.mission.preflight import PLANNING_PARAMS, PreflightResult, check_plan
from flightstack.planning.policy import load_policy
from flightstack.planning.tracking_model import TRACKING_PARAMS, TrackingModel

CFG = load_config(CONFIG_DIR / "nominal.toml")
TRACKED = CFG.replace(approach={"rollout_vehicle": "tracked"})
VOL = (CFG.flight_volume.min_m, CFG.flight_volume.max_m)
PARAMS = params_for(CFG.hover_thrust_fraction, CFG.px4)


def _model(**params: float) -> TrackingModel:
    return TrackingModel.from_params({**PARAMS, **params}, 0.02)


def test_a_held_setpoint_is_reached_and_held_with_the_tunes_small_overshoot():
    tr = _model().tracker((0.0, 0.0, 2.0))
    xs = [tr.fly((1.0, 0.0, 2.0), (0, 0, 0), (0, 0, 0), 0.05)[0] for _ in range(100)]  # 5 s
    assert abs(xs[-1] - 1.0) < 0.01 and np.linalg.norm(tr.velocity) < 0.02
    assert 1.0 < max(xs) < 1.15  # the tune overshoots a 1 m step a little, as the simulated vehicle does


def _peaks(model: TrackingModel, seconds: float) -> tuple[float, float]:
    """(peak horizontal speed, peak horizontal acceleration) flying at a setpoint 50 m away."""
    tr = model.tracker((0.0, 0.0, 2.0))
    v_prev, peak_speed, peak_acc = np.zeros(3), 0.0, 0.0
    for _ in range(int(seconds / 0.05)):
        tr.fly((50.0, 0.0, 2.0), (0, 0, 0), (0, 0, 0), 0.05)  # 12 ticks of 1/240 s
        peak_speed = max(peak_speed, float(np.hypot(*tr.velocity[:2])))
        peak_acc = max(peak_acc, float(np.linalg.norm(tr.velocity[:2] - v_prev[:2])) / 0.05)
        v_prev = tr.velocity.copy()
    return peak_speed, peak_acc


def test_a_far_setpoint_is_flown_at_the_velocity_limit():
    speed, _ = _peaks(_model(MPC_XY_VEL_MAX=2.0), 2.0)
    assert 1.95 < speed < 2.1  # MPC_XY_VEL_MAX, with the velocity loop's small overshoot


def test_the_tilt_limit_caps_the_horizontal_acceleration_at_g_tan_tilt():
    for tilt in (15.0, 30.0):
        _, acc = _peaks(_model(MPC_TILTMAX_AIR=tilt), 1.5)  # the speed limit far off: the tilt binds
        assert 0.97 < acc / (9.81 * math.tan(math.radians(tilt))) <= 1.01, (tilt, acc)


def test_the_thrust_direction_turns_at_the_attitude_loops_gain():
    """The time constant is 1 / MC_ROLL_P: a softer attitude loop reaches the tilt limit later."""
    assert _model().tilt_time_constant_s == pytest.approx(1.0 / PARAMS["MC_ROLL_P"])
    assert _model(MC_PITCH_P=3.0).tilt_time_constant_s == pytest.approx(1.0 / 3.0)
    stiff, soft = _model().tracker((0, 0, 2)), _model(MC_ROLL_P=2.0, MC_PITCH_P=2.0).tracker((0, 0, 2))
    assert stiff.fly((5, 0, 2), (0, 0, 0), (0, 0, 0), 0.3)[0] > soft.fly((5, 0, 2), (0, 0, 0), (0, 0, 0), 0.3)[0]


def test_without_the_feed_forward_a_moving_path_is_followed_speed_over_gain_behind():
    def lag(feed_forward: bool) -> float:
        tr = _model().tracker((0.0, 0.0, 2.0))
        for k in range(1, 41):  # 2 m/s for 2 s, a waypoint each 0.05 s
            wp = (0.1 * k, 0.0, 2.0)
            p = tr.fly(wp, (2.0 if feed_forward else 0.0, 0.0, 0.0), (0, 0, 0), 0.05)
        return float(wp[0] - p[0])

    # without: a position loop alone needs an error of v / MPC_XY_P to fly v; with the feed-forward
    # the vehicle is at its held waypoint within that waypoint's own step
    assert abs(lag(False) - 2.0 / PARAMS["MPC_XY_P"]) < 0.15
    assert abs(lag(True)) < 0.15


def test_the_models_gains_are_the_vehicles():
    assert set(TRACKING_PARAMS) <= set(PARAMS)
    stiff, soft = _model(MPC_XY_P=1.8).tracker((0, 0, 2)), _model(MPC_XY_P=0.5).tracker((0, 0, 2))
    assert stiff.fly((1, 0, 2), (0, 0, 0), (0, 0, 0), 1.0)[0] > soft.fly((1, 0, 2), (0, 0, 0), (0, 0, 0), 1.0)[0]
    assert rollout_tracker(CFG, (0, 0, 2)) is None  # "waypoint": the rollout's vehicle is at its waypoint
    read = rollout_tracker(TRACKED, (0, 0, 2), {"MPC_XY_P": 0.5})  # what the vehicle answered wins
    assert read is not None and read.model.k_pos[0] == 0.5 and read.model.k_pos[2] == PARAMS["MPC_Z_P"]


def test_the_tracked_rollout_feeds_the_policy_where_the_tracked_vehicle_is():
    limits = StepLimits(0.19, 9.8, 0.05, accel_feedforward=False)
    seen: list[np.ndarray] = []

    def pol(obs):
        seen.append(np.array(obs))
        return np.array([-1.0, 0.0, 0.0])

    start = (2.0, 0.0, 3.15)
    box = ((-3.0, -3.0, 1.0), (3.0, 3.0, 4.0))
    tracker = rollout_tracker(TRACKED, start)
    path = rollout(pol, start, 11, 60, VOL, limits, box, "path", None, tracker)
    replay = rollout_tracker(TRACKED, start)
    prev, where = np.asarray(start), [np.asarray(start)]
    for wp in path[1:]:  # each waypoint held for its interval with the path's velocity feed-forward
        where.append(replay.fly(wp, (wp - prev) / 0.05, (0, 0, 0), 0.05))
        prev = wp
    assert np.allclose([o[:3] for o in seen], where[:-1])
    assert np.allclose(seen[0][:3], start)  # from rest at the start
    assert all(o[0] > w[0] + 0.01 for o, w in zip(seen[3:], path[3:]))  # behind its waypoints on the way
    untracked: list[np.ndarray] = []
    rollout(lambda o: untracked.append(np.array(o)) or np.array([-1.0, 0.0, 0.0]), start, 11, 60, VOL, limits, box,
            "path")
    assert np.allclose([o[:3] for o in untracked], path[:-1])  # without: the previous waypoint is the position
    with pytest.raises(PlanError, match="tracked vehicle needs an offset policy"):
        rollout(lambda o: o[:3], start, 3, 60, VOL, tracker=rollout_tracker(TRACKED, start))


def test_the_plan_says_how_far_its_tracked_vehicle_fell_behind():
    """The preflight's plan line reports it: where the rollout tracks the vehicle, the policy trained
    where the vehicle tracks its path falls tenths of a metre behind its waypoints; untracked, None."""
    cfg = load_config(CONFIG_DIR / "nominal_px4_floor.toml")
    policy = load_policy(CONFIG_DIR.parent / "policies" / "sacfd_AA-_path_faithful_s6.onnx", cfg)
    plan = make_plan(policy, cfg)
    assert plan.rollout_lag_m is not None and 0.3 < plan.rollout_lag_m < 0.8
    assert make_plan(policy, cfg.replace(approach={"rollout_vehicle": "waypoint"})).rollout_lag_m is None


def test_the_preflight_plans_with_the_gains_it_read_and_says_the_rollout_tracked():
    """``check_plan`` makes the plan with the parameters ``check_vehicle`` read (``PLANNING_PARAMS``:
    the optimiser's and the tracking model's), and its line says how far the tracked vehicle fell
    behind; a softer position loop read from the vehicle is another plan."""
    assert set(TRACKING_PARAMS) <= set(PLANNING_PARAMS) and {"MPC_XY_VEL_MAX", "MPC_TILTMAX_AIR"} <= set(PLANNING_PARAMS)
    cfg = load_config(CONFIG_DIR / "nominal_px4_floor.toml")
    policy = load_policy(CONFIG_DIR.parent / "policies" / "sacfd_AA-_path_faithful_s6.onnx", cfg)
    plans = []
    for read in ({}, {"MPC_XY_P": 1.0}):
        res = PreflightResult(policy=policy, px4_params=dict(read))
        check_plan(cfg, res)
        (item,) = [i for i in res.items if i.name == "plan"]
        assert item.ok and "rolled out for the tracked vehicle, at most" in item.detail, item.detail
        plans.append(res.plan.waypoints)
    assert np.abs(plans[0] - plans[1]).max() > 0.01


def test_a_logged_setpoint_stream_is_followed_as_the_path_it_held():
    """``Tracker.follow``: setpoints at uneven times (a log's 50 Hz with jitter) fly the vehicle
    where the same setpoints held for their intervals do, whatever the ticks' rounding."""
    times = np.cumsum([0.0] + [0.02 + (0.003 if k % 3 else -0.002) for k in range(60)])
    pos = [(2.0 - 0.5 * t * t, 0.0, 3.0) for t in times]
    vel = [(-1.0 * t, 0.0, 0.0) for t in times]
    acc = [(0.0, 0.0, 0.0)] * len(times)
    got = _model().tracker((2.0, 0.0, 3.0)).follow(times, pos, vel, acc)
    assert got.shape == (60, 3)
    ref = _model().tracker((2.0, 0.0, 3.0))
    dt = ref.model.dt_s
    t, want = 0.0, []
    for k in range(60):  # the same held setpoints, tick by tick
        while t < times[k + 1] - dt / 2:
            ref.fly(pos[k], vel[k], acc[k], dt)
            t += dt
        want.append(ref.position.copy())
    assert np.allclose(got, want, atol=1e-9)
    assert got[-1][0] < 1.6 and abs(got[-1][0] - pos[-1][0]) < 0.3  # it follows the path, behind it


def test_a_log_whose_drone_is_the_model_itself_is_predicted_exactly():
    """``approach_tracking`` on a log made by the model (the mocap is where the model flew the
    logged setpoints): zero error while free, the lag the model's own; the contact event splits
    free from caught; no approach, no verdict."""
    cfg = TRACKED
    vehicle = rollout_tracker(cfg, (2.0, 0.0, 3.0))
    sps, mocap, t = [], [{"t": 0.0, "position": [2.0, 0.0, 3.0], "accepted": True}], 0.0
    for k in range(40):
        p, v = (2.0 - 0.1 * k, 0.0, 3.0), (-2.0 if k else 0.0, 0.0, 0.0)
        sps.append({"t": t, "kind": "position_velocity", "phase": "approach", "position": p, "velocity": v,
                    "acceleration": None})
        here = vehicle.fly(p, v, (0, 0, 0), 0.05)
        t += 0.05
        mocap.append({"t": t, "position": here.tolist(), "accepted": True})
    data = {"/setpoint": sps, "/mocap/drone": mocap, "/event": [{"t": 1.5, "event": "tether_contact"}]}
    fit = approach_tracking(data, cfg)
    assert fit is not None and fit["free_max_error_m"] < 1e-6 and fit["free_max_lag_m"] > 0.1
    assert fit["free_samples"] == 29 and fit["caught_samples"] == 10
    assert approach_tracking({"/mocap/drone": mocap}, cfg) is None
