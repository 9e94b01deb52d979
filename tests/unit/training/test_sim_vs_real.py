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

    rec = next(r for r in demos.load_all() if "17_20_43" in r.name)
    env = PerchingEnv()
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
