"""Where does "fly to one point and stop" perch? The policy SAC starts with, mapped over the box.

A constant action is a constant waypoint: the drone flies there at the feed-forward's speed and
stops. SAC's untrained actor is nearly such a policy and perches 9/10 (docs/training.md). This flies every point of an x-z grid over the config's waypoint box (y = the
branch's) from the same arc starts as ``finetune_drift.py`` and counts the perches, so the size of
the region that a three-number policy solves is on record.

    python experiments/stop_point_map.py [--nx 11 --nz 11] [--starts 10] [--set K=V ...]
    python experiments/stop_point_map.py --untrained-seeds 0 1 2   # and where SAC's untrained actors sit

``--untrained-seeds`` also prints, for each seed, the untrained SAC actor's (perch-train's networks,
``build_model``) waypoints from the nominal start (mean and spread per axis) and its
``perch-eval``-style result on 10 random-start episodes of seed 100, before the last line.

Last line: ``points=<n> perch_9of10=<points with >= 90 % perched> perch_any=<points with any>
best=<x>,<z>:<perched>/<starts> random=<perched>/<starts>`` (world x, z of the best point; random:
uniform actions from the same starts).
"""

from __future__ import annotations

import argparse

import numpy as np

from finetune_drift import arc_starts, fly  # this folder: the same starts and successes
from flightstack.core.overrides import mission_config, parse_sets
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.evaluate import evaluate
from sim_px4_bridge.training.rollout import rollout
from sim_px4_bridge.training.train import untrained_sac


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nx", type=int, default=11)
    ap.add_argument("--nz", type=int, default=11)
    ap.add_argument("--starts", type=int, default=10)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    ap.add_argument("--untrained-seeds", type=int, nargs="*", default=[])
    a = ap.parse_args()
    cfg = mission_config(None, parse_sets(a.set))
    env = PerchingEnv(cfg)
    starts = arc_starts(env, a.starts)
    y = float(env.waypoint_to_action(env.branch)[1])

    def perched(policy) -> int:
        return fly(env, policy, starts)[0]

    grid = np.zeros((a.nz, a.nx), dtype=int)
    for j, az in enumerate(np.linspace(-1.0, 1.0, a.nz)):
        for i, ax in enumerate(np.linspace(-1.0, 1.0, a.nx)):
            act = np.array([ax, y, az], dtype=np.float32)
            grid[j, i] = perched(lambda o, act=act: act)
    rng = np.random.default_rng(0)
    rand = perched(lambda o: rng.uniform(-1.0, 1.0, 3).astype(np.float32))
    xs = np.linspace(env.act_lo[0], env.act_hi[0], a.nx)
    zs = np.linspace(env.act_lo[2], env.act_hi[2], a.nz)
    print("perched of", a.starts, "per stop point; rows z (m, world) high to low, columns x", np.round(xs, 2).tolist())
    for j in range(a.nz - 1, -1, -1):
        print(f"z={zs[j]:5.2f} " + " ".join(f"{v:2d}" for v in grid[j]))
    for seed in a.untrained_seeds:
        pol = untrained_sac(cfg, seed)
        ep = rollout(env, pol, seed=0, options={"start": env.start_on_arc(0.0)})
        info = ep.info
        w = np.array([env.action_to_waypoint(s.action) for s in ep.steps])
        res = evaluate(pol, episodes=10, seed=100, config=cfg)
        print(f"untrained seed {seed}: waypoints from the nominal start mean {np.round(w.mean(0), 2).tolist()} m, "
              f"spread {np.round(w.std(0), 3).tolist()} m, perched from it {bool(info['success'])}; "
              f"10 episodes of seed 100: success {res['success_rate']:.1f}, reward {res['mean_reward']:.1f}; "
              f"arc starts {perched(pol)}/{a.starts}")
    jb, ib = np.unravel_index(int(np.argmax(grid)), grid.shape)
    print(f"points={grid.size} perch_9of10={int((grid >= 0.9 * a.starts).sum())} perch_any={int((grid > 0).sum())} "
          f"best={xs[ib]:.2f},{zs[jb]:.2f}:{grid[jb, ib]}/{a.starts} random={rand}/{a.starts}")
    env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
