"""``perch-eval``: evaluate a policy in ``PerchingEnv`` from random starts; last line one JSON record.

    perch-eval --policy models/sacfd_AA-.zip [--episodes 10] [--seed 0] [--config FILE] [--nominal-start]
               [--set SECTION.KEY=VALUE ...]

``--set`` changes mission-config values as perch-train's does: evaluate a model in the config it
was trained with (its card's ``sets``, e.g. ``--set sim.tether_max_joint_rate_radps=60``).

Success: the env's ``info["success"]`` at the episode's end, the physical perch of
``sim_px4_bridge.perch`` with the descent always flown (``check_descent``): the JSON gives each
sub-criterion's rate apart (``on_bar_rate``, ``clearance_rate``, ``no_fouling_rate``,
``descends_rate``) and ``success_rate`` for all together. ``two_wrap_rate``: success with final w >= 2. Episode k is reset with seed ``seed + k``
and actions are deterministic, so the same seed gives the same episodes.

The policy's path, up to the hand-over: ``max_waypoint_step_m`` and ``max_implied_accel_mps2``
(what the path asks), ``max_tracking_error_m`` (whether the vehicle flies it: the flight stack's
own closed-loop check, the drone's distance to the path commanded over the last ``[approach]
tracking_lag_s``, which aborts a mission above ``tracking_error_max_m``) and
``max_waypoint_lag_m`` (the drone's distance to each interval's waypoint at its end).

Policies: an SB3 zip (SAC/SACfD), an ONNX file (the flight stack's own loader) or ``random``
(``policies.load_policy``).

``--open-loop``: each episode flown as the flight stack's open loop flies it (``open_loop``): the
policy rolled out from the episode's start on its own path before the first step (the flight
stack's rollout, ``flightstack.planning.planner.rollout``: as the position the previous
waypoint, or with ``[approach] rollout_vehicle = "tracked"`` the tracked vehicle's; no wraps),
and the env handed those actions in turn, whatever it observes. The env commands each
waypoint as the open-loop mission does (``Trajectory.setpoint``), so this is the main job's
approach from random starts, for a path (offset) policy.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from flightstack.core.cli_errors import run_cli
from flightstack.core.errors import ConfigError
from flightstack.core.overrides import mission_config, parse_sets
from flightstack.core.policy_contract import observation_layout, tune_mismatches
from flightstack.core.waypoint_step import path_extremes
from flightstack.planning.planner import PlanError, rollout as plan_rollout, rollout_tracker
from sim_px4_bridge.perch import CRITERIA, perch_rates
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.policies import RANDOM, Predict, load_policy
from sim_px4_bridge.training.provenance import EVALUATION_CHOSEN_KEYS, recorded_training, task_of
from sim_px4_bridge.training.rollout import Episode, rollout, tracking

__all__ = ["evaluate", "episode_row", "load_policy", "main"]  # load_policy: the loader perch-eval flies


def _own_world_hint(px4: dict | None, trained_on: str | None) -> str:
    """How to evaluate a policy in its own tune: its mission file, where that file still holds
    the tune it was trained with (a mission file edited since names another world)."""
    if not trained_on:
        return ""
    try:
        now = mission_config(trained_on, {}).px4
    except (ConfigError, OSError):
        return f" ({trained_on} is not readable here)"
    if tune_mismatches(px4, now):
        return f" ({trained_on} has another tune now: set the policy's with --set px4.NAME=VALUE)"
    return f" (--config {trained_on} for its own)"


def episode_row(ep: Episode, interval_s: float) -> dict[str, Any]:
    """perch-eval's record of one episode; ``interval_s``: the env's waypoint interval, for the
    path's largest step and implied acceleration (``waypoint_step.path_extremes``); the tracking
    error is the env's own per step (``rollout.tracking``)."""
    info = ep.info
    # the policy's path: up to the hand-over (the stack's hold after it is not a policy waypoint)
    path = [ep.reset_info["start"]] + [s.info["waypoint"] for s in ep.steps if s.info.get("policy_flying", True)]
    step_m, accel = path_extremes(np.asarray(path), interval_s)
    err, lag = tracking(ep)
    return {"seed": ep.seed, "start": [round(x, 3) for x in ep.reset_info["start"]], "return": ep.total_return,
            "steps": len(ep), "wraps": info["wraps"], "peak_wraps": info["peak_wraps"], "success": bool(info["success"]),
            "two_wraps": bool(info["two_wraps"]), "collision": bool(info["collision"]),
            "diverged": bool(info.get("diverged", False)), "min_hull_axis_m": info["min_hull_axis_m"],
            "descent_end": info.get("descent_end"), "max_waypoint_step_m": step_m, "max_implied_accel_mps2": accel,
            "max_tracking_error_m": err, "max_waypoint_lag_m": lag, **{k: info[k] for k in CRITERIA}}


def open_loop(predict: Predict, env: Any) -> Predict:
    """``predict`` flown open loop in ``env`` (a ``PerchingEnv`` with the offset action): at an
    episode's first step (progress 0) the policy is rolled out from the episode's start by the
    flight stack's own rollout, its actions recorded; each step then gets the next of them, the
    observation ignored. Why the stack's rollout and not a copy: it is what the main job flies
    (``planner.make_plan``), so an env episode and an open-loop mission from the same start fly
    one path. A rollout the stack would refuse (a waypoint outside the flight volume) raises its
    ``PlanError``."""
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    if not base.offset_action:
        raise ValueError("open loop: the policy's action is a place in the box, not a path step: "
                         "the open loop times such a path with the velocity optimiser, which the env does not fly")
    progress = [f.name for f in observation_layout(base.observation_mode)].index("progress")
    actions: list[np.ndarray] = []

    def record(obs: np.ndarray) -> np.ndarray:
        a = np.asarray(predict(np.asarray(obs, dtype=np.float32)), dtype=np.float64).reshape(-1)
        actions.append(a)
        return a

    def act(obs: np.ndarray) -> np.ndarray:
        k = int(round(float(obs[progress]) * base.max_steps))  # the step's index
        if k == 0:  # a new episode: roll the policy out from its start
            actions.clear()
            fv = base.config.flight_volume
            wcfg = base.world.config  # the episode's own world (its drawn tether), the vehicle the stack reads
            plan_rollout(record, base.episode_start, base.max_steps + 1, base.max_steps, (fv.min_m, fv.max_m),
                         base.step_limits, (base.act_lo, base.act_hi), base.observation_mode,
                         float(wcfg.tether.length_m), rollout_tracker(wcfg, base.episode_start))
        return np.asarray(actions[k] if k < len(actions) else np.zeros(3), dtype=np.float32)

    return act


def evaluate(predict: Predict, episodes: int = 10, seed: int = 0, config: Any = None,
             random_start: bool = True, env: Any = None, open_loop_flight: bool = False) -> dict[str, Any]:
    """Run ``episodes`` deterministic episodes; per-episode results and the rates. With
    ``open_loop_flight`` each is flown as the stack's open loop (``open_loop``)."""
    own = env is None
    if own:
        env = PerchingEnv(config, training_overrides={"randomise_start": random_start, "check_descent": True})
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    if open_loop_flight:
        predict = open_loop(predict, env)
    rows = [episode_row(rollout(env, predict, seed=seed + k), base.interval) for k in range(episodes)]
    if own:
        env.close()
    n = len(rows)
    return {**perch_rates(rows), "two_wrap_rate": sum(r["two_wraps"] for r in rows) / n,
            "mean_wraps": float(np.mean([r["wraps"] for r in rows])), "mean_reward": float(np.mean([r["return"] for r in rows])),
            "diverged_rate": sum(r["diverged"] for r in rows) / n,
            "max_waypoint_step_m": max(r["max_waypoint_step_m"] for r in rows),
            "max_implied_accel_mps2": max(r["max_implied_accel_mps2"] for r in rows),
            "max_tracking_error_m": max(r["max_tracking_error_m"] for r in rows),
            "max_waypoint_lag_m": max(r["max_waypoint_lag_m"] for r in rows), "episodes": n, "seed": seed, "random_start": random_start,
            "open_loop": open_loop_flight,
            # where the open loop's rollout had the vehicle ([approach] rollout_vehicle), None closed loop
            "rollout_vehicle": base.config.approach.rollout_vehicle if open_loop_flight else None,
            "per_episode": rows}


def _positive_int(text: str) -> int:
    """argparse type: an integer of at least 1 (an evaluation of no episode has no rate)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{n}: at least 1 episode")
    return n


def _main(argv: list[str] | None = None) -> int:
    """The console script: bad input (a config, a --set, a policy file that is missing, is not a
    policy or does not fit the mission) is one line naming it, exit 2; never a traceback."""
    ap = argparse.ArgumentParser(prog="perch-eval", description="Evaluate a perching policy (SB3 zip or ONNX).")
    ap.add_argument("--policy", required=True, help="SB3 .zip, .onnx, or random (seeded uniform actions)")
    ap.add_argument("--episodes", type=_positive_int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", default=None)
    ap.add_argument("--nominal-start", action="store_true", help="every episode from the nominal start")
    ap.add_argument("--open-loop", action="store_true",
                    help="fly each episode as the flight stack's open loop: the policy rolled out from the start, "
                         "its actions played whatever the env observes (a path policy)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="change a mission-config value (repeatable), as perch-train --set")
    a = ap.parse_args(argv)
    try:
        sets = parse_sets(a.set)
        cfg = mission_config(a.config, sets)
    except (ConfigError, OSError, ValueError) as exc:
        print(f"perch-eval: {'--config ' + str(a.config) if a.config else '--set'}: {exc}", file=sys.stderr)
        return 2
    if str(a.policy) != RANDOM and not Path(a.policy).is_file():
        print(f"perch-eval: --policy {a.policy}: no such file", file=sys.stderr)
        return 2
    try:
        record = recorded_training(a.policy)  # its task and world, one read
    except Exception:  # noqa: BLE001 - an unreadable file is the loader's to name, just below
        record = None
    task = task_of(record)
    px4, trained_on = (record["px4"], record["config_path"]) if record is not None else (None, None)
    # the modes always follow the policy; a step bound or feed-forward rule the user --set is the user's to choose
    asked = sets.get("training", {})
    task = {k: v for k, v in task.items()
            if v != getattr(cfg.training, k) and not (k in EVALUATION_CHOSEN_KEYS and k in asked)}
    if task:
        for k, v in task.items():
            print(f"perch-eval: {a.policy} was trained with {k} {v!r}: evaluated with it", file=sys.stderr)
        cfg = cfg.replace(training=task)
    tune = tune_mismatches(px4, cfg.px4)
    if tune:
        print(f"perch-eval: {a.policy} was trained with the PX4 parameters {px4}"
              + (f" ({trained_on})" if trained_on else "") + f"; this world has {cfg.px4} ({'; '.join(tune)}): "
              "evaluated in this one" + _own_world_hint(px4, trained_on), file=sys.stderr)
    try:
        predict = load_policy(a.policy, cfg)
    except Exception as exc:  # whatever a file that is not a fitting policy makes the loaders raise
        print(f"perch-eval: --policy {a.policy}: not a policy for this mission ({type(exc).__name__}: {exc})".replace("\n", " "),
              file=sys.stderr)
        return 2
    if a.open_loop and cfg.training.action_mode != "offset":
        print(f"perch-eval: --open-loop: --policy {a.policy} names a place in the box, not a path step: the stack "
              "times such a path with the velocity optimiser, which the env does not fly", file=sys.stderr)
        return 2
    try:
        res = evaluate(predict, a.episodes, a.seed, cfg, not a.nominal_start, open_loop_flight=a.open_loop)
    except PlanError as exc:  # a rollout the stack would refuse before take-off
        print(f"perch-eval: --open-loop: --policy {a.policy}: {exc}", file=sys.stderr)
        return 2
    for r in res["per_episode"]:
        print(f"episode seed={r['seed']} start={r['start']} return={r['return']:.1f} wraps={r['wraps']:.2f} "
              f"peak={r['peak_wraps']:.2f} success={r['success']} on_bar={r['on_bar']} clearance={r['clearance']} "
              f"no_fouling={r['no_fouling']} descends={r['descends']} collision={r['collision']} diverged={r['diverged']}"
              + (f" descent: {r['descent_end']}" if r["descent_end"] and not r["descends"] else ""))
    summary = {k: v for k, v in res.items() if k != "per_episode"}
    summary["policy"] = str(a.policy)
    print(json.dumps(summary))
    return 0



def main(argv: list[str] | None = None) -> int:
    """The console script ``perch-eval``: bad input is one line naming it, exit 2 (``flightstack.core.cli_errors``)."""
    return run_cli("perch-eval", _main, argv)

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
