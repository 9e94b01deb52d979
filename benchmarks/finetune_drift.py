"""How fast does SAC move a perching policy? The measurement behind the fine-tuning learning rate.

Starts SACfD [A, A-] from the committed nominal model (``perch-train --init-from``'s copy: actor,
critics, entropy coefficient), trains it on in the nominal env (the distribution it was trained
on) with ``learning_starts=10`` (its own actions fill the buffer, not random ones), and after
each budget of timesteps reports the change of its deterministic action on the states of its
starting trajectories (mean and max |a - a0| over all steps of 10 starts on the arc, in action
units: 2 is the whole box) and its success from those starts. Side by side for each learning
rate, one seed:

    python benchmarks/finetune_drift.py                       # lr 3e-4 (SB3's default) and 3e-5
    python benchmarks/finetune_drift.py --lr 3e-4 1e-4 3e-5 --steps 50 100 200 400 800
    python benchmarks/finetune_drift.py --lr 3e-4 --hyper batch_size=1024   # one setting, one lr

Last line: ``drift_ratio=<mean action change at the first lr / at the last lr, averaged over the budgets>
<lr>:<budget>=<mean gap>/<successes> ...``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "sacfd_AA-_chain_s0.zip"


def arc_starts(env, n: int = 10, half_deg: float = 9.0) -> list[np.ndarray]:
    """Starts spread over the env's start arc (the same radius and plane as ``sample_start``)."""
    b, s0 = env.branch, env._nominal_start
    rel = s0 - b
    r, el0 = math.hypot(rel[0], rel[2]), math.atan2(rel[2], rel[0])
    return [b + np.array([r * math.cos(el0 + math.radians(d)), rel[1], r * math.sin(el0 + math.radians(d))])
            for d in np.linspace(-half_deg, half_deg, n)]


def fly(env, policy, starts) -> tuple[int, np.ndarray]:
    """Successes from the starts, and every observation met on the way."""
    ok, seen = 0, []
    for st in starts:
        obs, _ = env.reset(seed=0, options={"start": st})
        while True:
            seen.append(obs)
            obs, _, term, trunc, info = env.step(policy(obs))
            if term or trunc:
                break
        ok += bool(info["success"])
    return ok, np.array(seen)


def drift(lr: float, budgets: list[int], seed: int, hyper: dict | None = None) -> list[tuple[int, float, int]]:
    from stable_baselines3 import SAC
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.train import Hyper, build_model, init_from, mission_config

    cfg = mission_config(None, {})
    over = {"randomise_start": True}
    venv = DummyVecEnv([lambda: Monitor(PerchingEnv(cfg, training_overrides=over))])
    model, _ = build_model("sacfd_AA-", venv, Hyper(**{"learning_starts": 10, **(hyper or {}), "learning_rate": lr}), seed, None, cfg, over)
    init_from(model, MODEL)
    src = SAC.load(str(MODEL), device="cpu")
    env = PerchingEnv(cfg)
    starts = arc_starts(env)
    _, seen = fly(env, lambda o: src.predict(o, deterministic=True)[0], starts)
    a0 = src.predict(seen, deterministic=True)[0]
    out, done = [], 0
    for n in budgets:
        model.learn(n - done, reset_num_timesteps=done == 0)
        done = n
        gap = float(np.abs(model.predict(seen, deterministic=True)[0] - a0).mean())
        ok, _ = fly(env, lambda o: model.predict(o, deterministic=True)[0], starts)
        out.append((n, gap, ok))
        print(f"lr {lr:g} after {n} timesteps: mean action change {gap:.3f}, {ok}/{len(starts)} perched", flush=True)
    env.close()
    venv.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lr", type=float, nargs="+", default=[3e-4, 3e-5])
    ap.add_argument("--steps", type=int, nargs="+", default=[50, 100, 200, 400, 800])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hyper", action="append", default=[], metavar="NAME=VALUE",
                    help="another perch-train hyper-parameter for every run (train.Hyper's names), e.g. batch_size=1024")
    a = ap.parse_args()
    from dataclasses import fields

    from sim_px4_bridge.training.train import Hyper

    types = {f.name: type(f.default) for f in fields(Hyper)}
    hyper = {}
    for item in a.hyper:
        k, _, v = item.partition("=")
        if k not in types:
            ap.error(f"--hyper {item}: no hyper-parameter {k!r} (known: {', '.join(types)})")
        hyper[k] = types[k](v)
    rows = {lr: drift(lr, sorted(a.steps), a.seed, hyper) for lr in a.lr}
    first, last = (float(np.mean([g for _, g, _ in rows[lr]])) for lr in (a.lr[0], a.lr[-1]))
    parts = [f"{lr:g}:{n}={g:.3f}/{ok}" for lr, rs in rows.items() for n, g, ok in rs]
    print(f"drift_ratio={first / max(last, 1e-9):.2f} " + " ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
