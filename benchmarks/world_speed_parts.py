"""What each physics addition costs: the world step with and without air drag and the drone
contact, measured side by side in one process, alternating, best of ``--rounds`` rounds (so
other work on the machine slows every variant alike and the best round is the least disturbed).

    python benchmarks/world_speed_parts.py [--rounds 6] [--steps 1200]

A hovering drone with its tether hanging (the state most of an episode is in). One line per
variant (``us_per_step``, ``realtime_factor``, ``cost`` against the world without either), last
``drag_cost=<+x%> contact_cost=<+y%> both_cost=<+z%>``.
"""

from __future__ import annotations

import argparse
import time

from flightstack.core.config import CONFIG_DIR, load_config
from sim_px4_bridge.px4.control import PositionTarget
from sim_px4_bridge.world.perching_world import PerchingWorld


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--steps", type=int, default=1200)
    a = ap.parse_args()
    base = load_config(CONFIG_DIR / "nominal.toml")
    no_drag = {"tether": {"drag_coefficient": 0.0}, "weight": {"drag_coefficient": 0.0}}
    variants = {
        "neither": base.replace(sim={"tether_drone_contact": False}, **no_drag),
        "drag": base.replace(sim={"tether_drone_contact": False}),
        "contact": base.replace(sim={"tether_drone_contact": True}, **no_drag),
        "both": base.replace(sim={"tether_drone_contact": True}),
    }
    worlds = {k: PerchingWorld(c, seed=0) for k, c in variants.items()}
    best = {k: float("inf") for k in variants}
    for _ in range(a.rounds):
        for k, w in worlds.items():
            w.reset()
            w.set_target(PositionTarget(position=(0.0, 0.0, 3.5)))
            t = time.perf_counter()
            for _ in range(a.steps):
                w.step()
            best[k] = min(best[k], (time.perf_counter() - t) / a.steps)
    for w in worlds.values():
        w.close()
    cost = {k: best[k] / best["neither"] - 1.0 for k in variants}
    for k in variants:
        print(f"{k}: us_per_step={best[k] * 1e6:.1f} realtime_factor={1.0 / (best[k] * 240.0):.1f} cost={cost[k]:+.1%}")
    print(f"drag_cost={cost['drag']:+.1%} contact_cost={cost['contact']:+.1%} both_cost={cost['both']:+.1%}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
