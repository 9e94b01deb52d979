"""A policy waypoint's velocity feed-forward: ONE definition for training and for flight. Pure.

Why here: the policy learnt to place waypoints for a vehicle that flies each one with this
feed-forward (``sim_px4_bridge.training.env.PerchingEnv``), so the flight stack must send the
same velocity with the same waypoint (``flightstack.mission.closed_loop``) or it flies a different
vehicle from the one the policy was trained on. The two used to carry copies of the rule; the
env imports it from the flight stack (the bridge and the training depend on ``flightstack``,
never the reverse), and the flight stack stays light (numpy only).

The rule, ``[training] waypoint_ff_mode``:

* ``"reach"`` (default): ``(waypoint - position) / interval``, "fly there within this interval"
  (the position: the env's true drone position, the flight stack's estimate);
* ``"difference"``: ``(waypoint - previous waypoint) / interval``, a path's own velocity;

then clipped in norm to ``waypoint_velocity_ff_max_mps`` (direction kept). Which mode and clip
apply in flight is what the policy was trained with: ``feedforward_settings`` reads them from the
policy's recorded ``trained.training`` when it has one, else from the mission config.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

__all__ = ["FF_MODES", "waypoint_feedforward", "feedforward_settings"]

FF_MODES = ("reach", "difference")


def waypoint_feedforward(waypoint: Sequence[float], position: Sequence[float], previous_waypoint: Sequence[float],
                         interval_s: float, mode: str, max_mps: float) -> np.ndarray:
    """The velocity (world ENU, m/s) sent with ``waypoint``; see the module doc for the rule."""
    wp = np.asarray(waypoint, dtype=np.float64)
    if mode == "reach":
        vff = (wp - np.asarray(position, dtype=np.float64)) / interval_s
    elif mode == "difference":
        vff = (wp - np.asarray(previous_waypoint, dtype=np.float64)) / interval_s
    else:
        raise ValueError(f"waypoint feed-forward mode {mode!r}: expected one of {', '.join(FF_MODES)}")
    n = float(np.linalg.norm(vff))
    if n > max_mps:
        vff *= max_mps / n
    return vff


def feedforward_settings(cfg: Any, contract: Any = None) -> tuple[str, float, str]:
    """(mode, clip in m/s, where they came from): the policy's training record
    (``contract.trained["training"]``) key by key where it has them, else the mission config's
    ``[training]``. A policy trained with a 4 m/s clip keeps it in a mission whose config says
    2.5 (the mission check does not compare ``[training]`` feed-forward keys: they are the
    policy's, not the mission's)."""
    tc = cfg.training
    mode, clip = str(tc.waypoint_ff_mode), float(tc.waypoint_velocity_ff_max_mps)
    trained = getattr(contract, "trained", None)
    rec = trained.get("training") if isinstance(trained, dict) else None
    src = []
    if isinstance(rec, dict):
        if isinstance(rec.get("waypoint_ff_mode"), str):
            mode = rec["waypoint_ff_mode"]
            src.append("mode")
        v = rec.get("waypoint_velocity_ff_max_mps")
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            clip = float(v)
            src.append("clip")
    where = ("policy metadata (" + ", ".join(src) + ")") if src else "mission config [training]"
    return mode, clip, where
