"""The velocity optimiser on the paper's numbers, on a real demo path, and on infeasible requests."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.planning.optimiser import Limits, OptimiserError, optimise
from repo_data import data_path

CFG = load_config(CONFIG_DIR / "nominal.toml")
LIM = Limits.from_config(CFG)
VOL = (CFG.flight_volume.min_m, CFG.flight_volume.max_m)
BR = dict(branch_point=CFG.branch.position_m, branch_axis=CFG.branch.axis)
DEMOS = data_path("training_json")


def swoop(n: int = 20) -> np.ndarray:
    """A 20-waypoint path like the policy's: from the start point down over the branch and on."""
    x = np.linspace(2.0, -0.3, n)
    z = 3.15 - 0.25 * np.sin(np.linspace(0.0, np.pi, n))
    return np.stack([x, np.zeros(n), z], axis=1)


def check_tau(tr, lim: Limits, tol: float = 0.02) -> None:
    assert np.all(np.diff(tr.times) > 0) and tr.times[0] == 0.0
    assert np.allclose(tr.velocities[0], 0.0) and np.allclose(tr.velocities[-1], 0.0)
    assert tr.peak_speed <= lim.max_speed + 1e-9
    assert tr.peak_accel <= lim.max_accel * 1.1  # finite differences on the grid
    # velocities are along the path: integrating them reproduces the positions
    p = tr.grid_pos[0] + np.concatenate([[np.zeros(3)], np.cumsum(
        0.5 * (tr.grid_vel[1:] + tr.grid_vel[:-1]) * np.diff(tr.grid_t)[:, None], axis=0)])
    err = np.max(np.linalg.norm(p - tr.grid_pos, axis=1))
    assert err < tol, f"integrated velocity drifts {err:.3f} m from the path"


def test_20_waypoints_timed_to_the_target_inside_the_window():
    tr = optimise(swoop(), LIM, VOL, **BR)
    assert len(tr.times) == 20
    assert tr.duration == pytest.approx(tr.length / CFG.approach.mean_speed_target_mps, rel=1e-6)
    assert LIM.mean_speed_min <= tr.mean_speed <= LIM.mean_speed_max
    assert tr.mean_speed == pytest.approx(CFG.approach.mean_speed_target_mps, rel=1e-6)
    assert tr.crossing_point is not None and abs(tr.crossing_point[0]) < 1e-6
    assert tr.crossing_speed >= CFG.approach.crossing_speed_min_mps
    check_tau(tr, LIM)
    s = tr.summary()
    assert {"waypoints", "duration_s", "mean_speed", "peak_speed", "peak_accel"} <= set(s)


def test_every_demonstration_approach_is_timed_into_the_window_under_the_vehicle_limits():
    """The six recorded approaches, timed under this vehicle's own limits (a_max = 0.7 g tan 45 deg),
    land inside the default window with the crossing speed it asks for: the window
    (experiments/speed_window.py) is one the vehicle can fly them at (the paper's 1.90 m/s floor
    is out of its reach for four of them)."""
    from flightstack.core.overrides import NOMINAL_CONFIG, mission_config
    from sim_px4_bridge.training import demos

    cfg = mission_config(str(NOMINAL_CONFIG), {})
    assert LIM.max_accel == pytest.approx(0.7 * CFG.sim.gravity_mps2 * np.tan(np.radians(45.0)))
    recs = demos.load_all()
    assert len(recs) == 6
    for rec in recs:
        path = demos.demo_approach(rec, cfg.branch.position_m, cfg.training.waypoint_interval_s)
        tr = optimise(path, LIM, VOL, **BR)
        assert LIM.mean_speed_min <= tr.mean_speed <= LIM.mean_speed_max, rec.name
        assert tr.crossing_speed >= LIM.crossing_speed_min, rec.name
        check_tau(tr, LIM, tol=0.08)  # real paths double back by centimetres: a cusp on the grid


def test_sample_interpolates_and_clamps():
    tr = optimise(swoop(), LIM, VOL, **BR)
    p0, v0 = tr.sample(-1.0)
    assert np.allclose(p0, tr.waypoints[0]) and np.allclose(v0, 0)
    p, v = tr.sample(tr.times[7])
    assert np.allclose(p, tr.waypoints[7], atol=1e-6) and np.allclose(v, tr.velocities[7], atol=1e-6)
    pe, ve = tr.sample(tr.duration + 5)
    assert np.allclose(pe, tr.waypoints[-1]) and np.allclose(ve, 0)


def test_infeasible_mean_speed_names_the_best_achievable():
    lim = dataclasses.replace(LIM, max_accel=1.5)
    with pytest.raises(OptimiserError, match=r"mean speed window \[1.15, 1.25\] m/s not reachable.*mean speed of"):
        optimise(swoop(), lim, VOL, **BR)
    with pytest.raises(OptimiserError, match="not reachable"):
        optimise(swoop(), dataclasses.replace(LIM, max_speed=1.0), VOL, **BR)


def test_crossing_speed_requirement():
    with pytest.raises(OptimiserError, match="speed over the branch"):
        optimise(swoop(), dataclasses.replace(LIM, crossing_speed_min=4.0), VOL, **BR)
    far = swoop() + np.array([3.0, 0.0, 0.0])  # never passes the branch
    with pytest.raises(OptimiserError, match="never passes over the branch"):
        optimise(far, dataclasses.replace(LIM), ([-10, -10, 0], [10, 10, 10]), **BR)


def test_invalid_inputs():
    bad = swoop()
    bad[5, 2] = np.nan
    with pytest.raises(OptimiserError, match="waypoint 5 is not finite"):
        optimise(bad, LIM, VOL, **BR)
    with pytest.raises(OptimiserError, match="fewer than two distinct"):
        optimise([[1, 0, 3]] * 5, LIM, VOL, **BR)
    with pytest.raises(OptimiserError, match="leaves the flight volume"):
        optimise(swoop() + np.array([0, 0, 2.5]), LIM, VOL, **BR)
    with pytest.raises(OptimiserError, match="shape"):
        optimise([[1, 2], [3, 4]], LIM)
    with pytest.raises(OptimiserError, match="empty"):
        optimise(swoop(), dataclasses.replace(LIM, mean_speed_min=2.5, mean_speed_max=2.0))


def test_px4_limits_tighten():
    assert LIM.max_accel == pytest.approx(0.7 * 9.81 * 1.0)  # MPC_TILTMAX_AIR 45 deg, margin 0.7
    assert Limits.from_config(CFG, {"MPC_TILTMAX_AIR": 60.0}).max_accel == pytest.approx(0.7 * 9.81 * 3 ** 0.5)
    lim = Limits.from_config(CFG, {"MPC_XY_VEL_MAX": 3.0})
    assert lim.max_speed == 3.0
    tr = optimise(swoop(), lim, VOL, **BR)
    assert tr.peak_speed <= 3.0 + 1e-9


def test_solve_time_20_waypoints():
    P = swoop()
    optimise(P, LIM, VOL, **BR)
    ts = []
    for _ in range(15):
        t0 = time.perf_counter()
        optimise(P, LIM, VOL, **BR)
        ts.append(time.perf_counter() - t0)
    # target 5 ms; the bound leaves room for the shared 2-core machine
    assert np.median(ts) < 0.015, f"median solve {np.median(ts) * 1e3:.2f} ms"


def test_positions_of_many_times_are_sample_of_each_bit_for_bit():
    """The health check's path window samples 16 times every step in one call: the same numbers
    as ``sample`` one by one, before, on and after the path."""
    from flightstack.planning.planner import make_plan, scripted_policy

    cfg = load_config(CONFIG_DIR / "nominal.toml")
    tr = make_plan(scripted_policy(cfg), cfg).trajectory
    ts = np.concatenate([[-1.0, 0.0], tr.grid_t[:7], np.linspace(0.0, tr.duration, 301), [tr.duration, tr.duration + 2.0]])
    assert np.array_equal(tr.positions(ts), np.array([tr.sample(t)[0] for t in ts]))
