"""How well the rollout's tracking model predicted a flown approach, from the flight log alone.

Why: the open-loop rollout feeds a path policy where ``flightstack.planning.tracking_model`` says
the vehicle would be (``[approach] rollout_vehicle = "tracked"``); on a real vehicle that model is
only as good as its match to the vehicle's own tracking. A flight log holds both halves: the
setpoints the stack sent in the approach and where mocap had the drone. ``flightstack log LOG
--config MISSION.toml --tracking`` replays those setpoints, each held until the next, through
the model of the config's vehicle (its PX4 table; the gains PX4 reported are not in the log)
from where mocap had the drone when the approach began, and reports the model's distance to
the drone while the cord was free of the bar (the log's ``tether_contact`` event), beside the
drone's own distance to its setpoint there (what the "waypoint" rollout takes as zero), and the
largest once the cord was on the bar (its pull, which the model leaves out).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from flightstack.core.config import MissionConfig
from flightstack.planning.planner import vehicle_model

__all__ = ["approach_tracking"]


def approach_tracking(data: dict[str, list[dict[str, Any]]], cfg: MissionConfig) -> dict[str, Any] | None:
    """The model against a logged approach (module doc): ``free_max_error_m``,
    ``free_mean_error_m``, ``free_max_lag_m``, ``caught_max_error_m`` and the sample counts;
    None where the log holds no approach flown on position setpoints, or no mocap of the drone."""
    sps = [s for s in data.get("/setpoint", []) if s.get("phase") == "approach" and s.get("kind") == "position_velocity"]
    drone = [m for m in data.get("/mocap/drone", []) if m.get("accepted", True) and m.get("position") is not None]
    if len(sps) < 2 or len(drone) < 2:
        return None
    times = np.array([float(s["t"]) for s in sps])
    pos = np.array([s["position"] for s in sps], dtype=float)
    vel = np.array([s.get("velocity") or (0.0, 0.0, 0.0) for s in sps], dtype=float)
    acc = np.array([s.get("acceleration") or (0.0, 0.0, 0.0) for s in sps], dtype=float)
    contact = [float(e["t"]) for e in data.get("/event", []) if e.get("event") == "tether_contact"]
    free = times[1:] < (contact[0] if contact else np.inf)
    if not free.any():
        return None
    mt = np.array([float(m["t"]) for m in drone])
    mp = np.array([m["position"] for m in drone], dtype=float)
    at = np.column_stack([np.interp(times, mt, mp[:, i]) for i in range(3)])
    model = vehicle_model(cfg).tracker(at[0]).follow(times, pos, vel, acc)
    err = np.linalg.norm(model - at[1:], axis=1)
    lag = np.linalg.norm(pos[:-1] - at[1:], axis=1)
    caught = err[~free]
    return {"free_max_error_m": round(float(err[free].max()), 4), "free_mean_error_m": round(float(err[free].mean()), 4),
            "free_max_lag_m": round(float(lag[free].max()), 4),
            "caught_max_error_m": round(float(caught.max()), 4) if caught.size else None,
            "free_samples": int(free.sum()), "caught_samples": int((~free).sum())}
