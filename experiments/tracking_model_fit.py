"""How well the rollout's tracking model puts the vehicle where the simulated vehicle flies.

Why: the open-loop rollout feeds a path policy the position of ``flightstack.planning.tracking_model``
(``[approach] rollout_vehicle = "tracked"``), whose thrust direction lags the position loop's
demand by the attitude loop's time constant, 1 / MC_ROLL_P. This flies ``--episodes`` closed-loop
env episodes of the policy from random starts (``perch-eval``'s seeds), replays each episode's
waypoints up to the hand-over through the model, with that time constant (``tau_s=derived``)
and with each ``--tau`` in its place, and prints a line each:
``tau_s=<derived|s> free_max_error_m=<m> free_mean_error_m=<m> free_max_lag_m=<m> caught_max_error_m=<m>``:
the model's distance to the vehicle at each interval's end (largest, mean) while the cord is
free of the bar, beside the vehicle's own distance to its waypoint there (what the "waypoint"
rollout assumes is zero), and the largest once the cord is on the bar (its pull, which the model
leaves out, drags the vehicle off: the wrap is then under way).

    python experiments/tracking_model_fit.py [--policy P] [--episodes N] [--seed S] [--tau T ...] [--set K=V ...]

A flight's own log (a real one included) is checked with ``flightstack log FLIGHT.mcap --config
MISSION.toml --tracking`` (``flightstack.app.tracking_check``).

``--set`` as perch-eval's, after the policy's task: the world a PX4 vehicle tracks is
``--set sim.px4_thrust_floor=collective`` with a policy trained there (its contract turns the
acceleration feed-forward off).
"""

from __future__ import annotations

import argparse
from typing import Sequence

import numpy as np

from flightstack.core.config import MissionConfig
from flightstack.core.overrides import parse_sets
from flightstack.core.waypoint_step import path_feedforward
from flightstack.planning.planner import vehicle_model
from sim_px4_bridge.sitl.batch import BUNDLED_POLICY
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.policies import load_policy
from sim_px4_bridge.training.provenance import policy_world
from sim_px4_bridge.training.rollout import rollout


def model_error(cfg: MissionConfig, start: Sequence[float], waypoints: np.ndarray, flown: np.ndarray,
                interval_s: float, accel_ff: bool, tau: float | None) -> np.ndarray:
    """The model's distance to the flown vehicle at each interval's end (``flown[k]``: after
    ``waypoints[k]``); ``tau``: the thrust direction's time constant (None: the derived one)."""
    tracker = vehicle_model(cfg, tilt_time_constant_s=tau).tracker(start)
    prev, prev_step, out = np.asarray(start, float), np.zeros(3), []
    for wp, here in zip(waypoints, flown):
        step = wp - prev
        vff, aff = path_feedforward(step, prev_step, interval_s, accel_ff)
        out.append(float(np.linalg.norm(tracker.fly(wp, vff, aff, interval_s) - here)))
        prev, prev_step = wp, step
    return np.asarray(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=BUNDLED_POLICY)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1000)
    ap.add_argument("--tau", type=float, action="append", default=[])
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args(argv)
    cfg = policy_world(a.policy, parse_sets(a.set))
    predict = load_policy(a.policy, cfg)
    env = PerchingEnv(cfg, training_overrides={"randomise_start": True, "check_descent": False})
    episodes = []
    for k in range(a.episodes):
        ep = rollout(env, lambda o: np.asarray(predict(np.asarray(o, np.float32))), seed=a.seed + k)
        flying = [s for s in ep.steps if s.info.get("policy_flying", True)]
        episodes.append((ep.reset_info["start"], np.array([s.info["waypoint"] for s in flying]),
                         np.array([s.next_obs[:3] for s in flying]), np.array([s.info["wraps"] == 0.0 for s in flying])))
    env.close()
    accel = env.step_limits.accel_feedforward
    lag = max(float(np.max(np.linalg.norm(f - w, axis=1)[free])) for _, w, f, free in episodes)
    for tau in [None, *a.tau]:
        errs = [(model_error(cfg, s, w, f, env.interval, accel, tau), free) for s, w, f, free in episodes]
        free_err = np.concatenate([e[m] for e, m in errs])
        caught = np.concatenate([e[~m] for e, m in errs])
        print(f"tau_s={'derived' if tau is None else f'{tau:g}'} free_max_error_m={free_err.max():.3f} free_mean_error_m={free_err.mean():.3f} "
              f"free_max_lag_m={lag:.3f} caught_max_error_m={caught.max() if caught.size else 0.0:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
