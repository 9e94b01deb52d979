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

Policies: an SB3 zip (SAC/SACfD), an ONNX file (the flight stack's own loader) or ``random``
(``policies.load_policy``).
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from flightstack.core.overrides import mission_config, parse_sets
from sim_px4_bridge.perch import CRITERIA, perch_rates
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.policies import Predict, load_policy
from sim_px4_bridge.training.rollout import Episode, rollout

__all__ = ["evaluate", "episode_row", "load_policy", "main"]  # load_policy: the loader perch-eval flies


def episode_row(ep: Episode) -> dict[str, Any]:
    """perch-eval's record of one episode."""
    info = ep.info
    return {"seed": ep.seed, "start": [round(x, 3) for x in ep.reset_info["start"]], "return": ep.total_return,
            "steps": len(ep), "wraps": info["wraps"], "peak_wraps": info["peak_wraps"], "success": bool(info["success"]),
            "two_wraps": bool(info["two_wraps"]), "collision": bool(info["collision"]),
            "diverged": bool(info.get("diverged", False)), "min_hull_axis_m": info["min_hull_axis_m"],
            **{k: info[k] for k in CRITERIA}}


def evaluate(predict: Predict, episodes: int = 10, seed: int = 0, config: Any = None,
             random_start: bool = True, env: Any = None) -> dict[str, Any]:
    """Run ``episodes`` deterministic episodes; per-episode results and the rates."""
    own = env is None
    if own:
        env = PerchingEnv(config, training_overrides={"randomise_start": random_start, "check_descent": True})
    rows = [episode_row(rollout(env, predict, seed=seed + k)) for k in range(episodes)]
    if own:
        env.close()
    n = len(rows)
    return {**perch_rates(rows), "two_wrap_rate": sum(r["two_wraps"] for r in rows) / n,
            "mean_wraps": float(np.mean([r["wraps"] for r in rows])), "mean_reward": float(np.mean([r["return"] for r in rows])),
            "diverged_rate": sum(r["diverged"] for r in rows) / n, "episodes": n, "seed": seed, "random_start": random_start, "per_episode": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="perch-eval", description="Evaluate a perching policy (SB3 zip or ONNX).")
    ap.add_argument("--policy", required=True, help="SB3 .zip, .onnx, or random (seeded uniform actions)")
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", default=None)
    ap.add_argument("--nominal-start", action="store_true", help="every episode from the nominal start")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="change a mission-config value (repeatable), as perch-train --set")
    a = ap.parse_args(argv)
    cfg = mission_config(a.config, parse_sets(a.set))
    res = evaluate(load_policy(a.policy, cfg), a.episodes, a.seed, cfg, not a.nominal_start)
    for r in res["per_episode"]:
        print(f"episode seed={r['seed']} start={r['start']} return={r['return']:.1f} wraps={r['wraps']:.2f} "
              f"peak={r['peak_wraps']:.2f} success={r['success']} on_bar={r['on_bar']} clearance={r['clearance']} "
              f"no_fouling={r['no_fouling']} descends={r['descends']} collision={r['collision']} diverged={r['diverged']}")
    summary = {k: v for k, v in res.items() if k != "per_episode"}
    summary["policy"] = str(a.policy)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
