"""calibrate's measurement choices as grid dimensions: the attach point where the hover's hang
puts it and the recorded start swing, each a point of its own beside the replay's defaults."""

from __future__ import annotations

from flightstack.core.config import CONFIG_DIR, load_config
from sim_px4_bridge.training import demos
from sim_px4_bridge.training.calibrate import grid_rows
from sim_px4_bridge.training.replay import flight_config, kinematic_replay

CFG = load_config(CONFIG_DIR / "nominal.toml")


def test_the_choices_are_grid_points_and_the_default_point_is_the_plain_replay():
    rec = next(r for r in demos.load_all() if "17_20_43" in r.name)
    grid = grid_rows([rec], CFG, [0.3], [1.0], [0.0], after_s=-0.2, hang_attaches=(0, 1), swing_starts=(0, 1))
    assert sorted(k[6:] for k in grid) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    plain = kinematic_replay(rec, flight_config(rec, CFG), after_s=-0.2)
    base = grid[(0.3, 1.0, 0.0, 1.0, 0.0, None, 0, 0)][0]
    assert base["weight_rmse_m"] == plain["weight_rmse_m"] and base["sim_wraps"] == plain["sim_wraps"]
    rmses = {k[6:]: rows[0]["weight_rmse_m"] for k, rows in grid.items()}
    assert len(set(rmses.values())) == 4  # each choice is a replay of its own
