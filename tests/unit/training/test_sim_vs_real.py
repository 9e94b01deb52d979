"""Sim-against-real error metrics (sim_vs_real.py): the formulas by hand, and one real recording."""

import math

import numpy as np
import pytest

from sim_px4_bridge.training.sim_vs_real import error_metrics


def test_error_metrics_by_hand():
    real = np.zeros((4, 3))
    sim = np.array([[1.0, 0.0, -2.0], [1.0, 0.0, 2.0], [-1.0, 0.0, -2.0], [3.0, 0.0, 2.0]])
    m = error_metrics(sim, real)
    assert m["x"] == pytest.approx({"MBE": 1.0, "MAE": 1.5, "MSE": 3.0, "RMSE": math.sqrt(3.0)})
    assert m["y"] == pytest.approx({"MBE": 0.0, "MAE": 0.0, "MSE": 0.0, "RMSE": 0.0})
    assert m["z"] == pytest.approx({"MBE": 0.0, "MAE": 2.0, "MSE": 4.0, "RMSE": 2.0})
    # total pools the 12 components: MSE is the mean of the axes' MSEs
    assert m["total"]["MSE"] == pytest.approx((3.0 + 0.0 + 4.0) / 3.0)
    assert m["total"]["MBE"] == pytest.approx(1.0 / 3.0)
    assert m["total"]["MAE"] == pytest.approx(3.5 / 3.0)
    assert m["total"]["mean_dist_m"] == pytest.approx(np.mean(np.linalg.norm(sim, axis=1)))
    with pytest.raises(ValueError):
        error_metrics(sim[:, :2], real[:, :2])


def test_replay_of_a_real_flight_tracks_it():
    from sim_px4_bridge.training import demos
    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.sim_vs_real import compare_flight

    from sim_px4_bridge.training.sim_vs_real import LEGACY_WAYPOINT_REPLAY

    import dataclasses

    from sim_px4_bridge.training.env import default_config

    rec = next(r for r in demos.load_all() if "17_20_43" in r.name)
    # the legacy waypoint replay (a box waypoint, the drone told to reach it at up to 4 m/s) with
    # the PX4 position gains it was made for: nominal's stiffer loop overshoots those jumps (0.60 m)
    legacy_world = dataclasses.replace(default_config(), px4={"MPC_XY_VEL_I_ACC": 0.2})
    env = PerchingEnv(legacy_world, training_overrides=LEGACY_WAYPOINT_REPLAY)
    try:
        row = compare_flight(rec, env)
    finally:
        env.close()
    assert row["samples"] >= 20  # at least a second of the approach compared
    d = row["drone"]
    assert set(d) == {"x", "y", "z", "total"}
    assert d["total"]["RMSE"] == pytest.approx(math.sqrt(d["total"]["MSE"]))
    # the replay follows the human's path to within a few decimetres (measured: RMSE 0.20 m)
    assert d["total"]["RMSE"] < 0.5
    assert abs(d["y"]["MBE"]) < 0.1


# ---- the flown replay (replay.flown_replay): the recorded path as a PX4 trajectory setpoint ----
def _line_recording(speed: float, t_start: float = 1.0, t_ramp: float = 1.0, t_cross: float = 5.0):
    """A constructed recording: the drone at rest, its speed ramped up (smoothstep over
    ``t_ramp``) to ``speed`` along -x, then constant, crossing the bar (at 2.7 m) 1.5 m above it
    at ``t_cross`` (the weight passes 0.5 m over it), sampled at 300 Hz, the weight hanging below."""
    from sim_px4_bridge.training import demos

    t = np.arange(0.0, 8.0, 1.0 / 300.0)
    u = np.clip((t - t_start) / t_ramp, 0.0, 1.0)
    vel = speed * (3.0 * u ** 2 - 2.0 * u ** 3)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (vel[1:] + vel[:-1]) * np.diff(t))])
    drone = np.stack([np.interp(t_cross, t, x) - x, np.zeros_like(t), np.full_like(t, 4.2)], 1)
    return demos.Recording("line", t, drone, t.copy(), drone - np.array([0.0, 0.0, 1.025]), np.array([0.0, 0.0, 2.7]))


def test_flown_replay_tracks_a_straight_line_at_constant_speed():
    from flightstack.core.config import CONFIG_DIR, load_config
    from sim_px4_bridge.training.replay import flown_replay

    cfg = load_config(CONFIG_DIR / "nominal.toml")
    # from rest (0.5 s before the ramp) to 1 s past the crossing: 3.5 s at 1 m/s
    r = flown_replay(_line_recording(1.0), cfg, before_s=3.5, after_s=1.0)
    assert r["samples"] == 1081 and not r["diverged"] and not r["drone_contact"]
    d = r["drone"]
    # measured: total RMSE 0.047 m; x lags by 0.077 m on average (MBE > 0 against a -x flight):
    # the rotor and hull drag (0.15 1/s times the speed, plus the hull's) are not fed forward, and
    # the velocity integrator (MPC_XY_VEL_I_ACC 0.2) takes seconds to take them up
    assert d["total"]["RMSE"] < 0.06
    assert 0.0 < d["x"]["MBE"] < 0.1 and d["x"]["RMSE"] < 0.1
    assert d["y"]["RMSE"] < 0.005 and d["z"]["RMSE"] < 0.01
    assert r["sim_wraps"] == 0.0 and r["rec_wraps"] == 0.0 and r["outcome_ok"]


def test_flown_replay_of_a_short_window_of_a_real_flight():
    from flightstack.core.config import CONFIG_DIR, load_config
    from sim_px4_bridge.training import demos
    from sim_px4_bridge.training.replay import flight_config, flown_replay

    cfg = load_config(CONFIG_DIR / "nominal.toml")
    rec = next(r for r in demos.load_all() if "17_20_43" in r.name)
    # the second before the crossing, the tether not yet on the bar (measured: drone RMSE total
    # 0.094 m, x 0.162 m, y 0.005 m, z 0.015 m; weight 0.113 m)
    r = flown_replay(rec, flight_config(rec, cfg), before_s=1.0, after_s=-0.2)
    assert r["samples"] == 193 and r["weight_samples"] > 150
    d, w = r["drone"], r["weight"]
    assert set(d) == set(w) == {"x", "y", "z", "total"}
    assert r["drone_rmse_m"] == d["total"]["RMSE"] == pytest.approx(math.sqrt(d["total"]["MSE"]))
    assert d["total"]["RMSE"] < 0.167  # the paper's sim-to-real figure
    assert d["y"]["RMSE"] < 0.02 and d["z"]["RMSE"] < 0.05
    assert r["weight_rmse_m"] < 0.2
    assert r["rec_wraps"] == 0.0 and r["sim_wraps"] == 0.0 and r["outcome_ok"]


def test_sim_vs_real_command_writes_the_flown_tables(tmp_path, capsys):
    from sim_px4_bridge.training.sim_vs_real import main

    assert main(["--flight", "17_26_15", "--out", str(tmp_path)]) == 0
    md = (tmp_path / "sim_vs_real.md").read_text()
    assert "## drone" in md and "## weight (payload)" in md and "| 2024_05_22-17_26_15 | total |" in md
    import json

    rows = json.loads((tmp_path / "sim_vs_real.json").read_text())
    assert len(rows) == 1 and rows[0]["samples"] == 961 and rows[0]["drone"]["total"]["RMSE"] < 0.167


def test_flown_replay_iterations_take_the_tracking_lag_out():
    from flightstack.core.config import CONFIG_DIR, load_config
    from sim_px4_bridge.training.replay import flown_replay

    cfg = load_config(CONFIG_DIR / "nominal.toml")
    rec = _line_recording(2.0)
    plain = flown_replay(rec, cfg, before_s=3.5, after_s=1.0)
    ilc = flown_replay(rec, cfg, before_s=3.5, after_s=1.0, iterations=3)
    assert plain["passes"] == 1 and ilc["passes"] == 4
    # measured with nominal's stiff position loop: x MBE 0.049 m plain (the drag and the attitude
    # loop's lag at 2 m/s), 0.005 m after 3 corrections (total RMSE 0.032 -> 0.004 m)
    assert plain["drone"]["x"]["MBE"] > 0.03
    assert ilc["drone"]["total"]["RMSE"] < 0.5 * plain["drone"]["total"]["RMSE"]
