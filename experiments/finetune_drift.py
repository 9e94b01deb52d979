"""How fast does SAC move a perching policy? The measurement behind the fine-tuning learning rate.

Starts SACfD [A, A-] from the committed nominal model (``perch-train --init-from``'s copy: actor,
critics, entropy coefficient), trains it on in the nominal env (the distribution it was trained
on) with ``learning_starts=10`` (its own actions fill the buffer, not random ones), and after
each budget of timesteps reports the change of its deterministic action on the states of its
starting trajectories (mean and max |a - a0| over all steps of 10 starts on the arc, in action
units: 2 is the whole box) and its success from those starts. Side by side for each learning
rate, one seed:

    python experiments/finetune_drift.py                       # lr 3e-4 (SB3's default) and 3e-5
    python experiments/finetune_drift.py --lr 3e-4 1e-4 3e-5 --steps 50 100 200 400 800
    python experiments/finetune_drift.py --lr 3e-4 --batch-size 1024   # any perch-train hyper-parameter
    python experiments/finetune_drift.py --lr 3e-4 --actor-lr-scale 0.1   # the actor at 3e-5, critics at 3e-4
    python experiments/finetune_drift.py --lr 3e-4 --carry-optimisers     # the source's Adam state, not fresh
    python experiments/finetune_drift.py --lr 3e-4 --anchors 0 100         # without and with the anchor (anchor.py)
    python experiments/finetune_drift.py --from-scratch --lr 3e-4 3e-5 --steps 1000 1100 1200 1500 2000 3000

``--from-scratch`` starts plain SAC from its untrained networks instead (the actor's
deterministic waypoints then stay within a few tenths of a metre of one point), after SB3's usual random
warm-up (``--learning-starts``, 1000 by default there): the reference trajectories are the
untrained actor's, and each budget counts the warm-up.

Last line: ``drift_ratio=<mean action change of the first run / of the last, averaged over the budgets;
with several --lr and several --anchors the two differ in both>
<lr>[@<anchor weight>]:<budget>=<mean gap>/<successes> ...``; the runs are every ``--lr`` with every
``--anchors`` weight (default: ``--anchor-weight``'s one).
"""

from __future__ import annotations

import argparse
import copy
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
from stable_baselines3 import SAC
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv

from flightstack.core.overrides import mission_config
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.rollout import rollout
from sim_px4_bridge.training.train import add_hyper_arguments, anchor_if_asked, build_model, hyper_from_args, init_from

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "sacfd_AA-_chain_nominal_s0.zip"


def arc_starts(env, n: int = 10) -> list[np.ndarray]:
    """``n`` starts evenly over the inner 18 degrees of the env's 20-degree arc (the same starts for
    every benchmark that flies a policy from "the arc starts")."""
    return [env.start_on_arc(math.radians(d)) for d in np.linspace(-9.0, 9.0, n)]


def fly(env, policy, starts) -> tuple[int, np.ndarray]:
    """Successes from the starts, and every observation met on the way."""
    ok, seen = 0, []
    for st in starts:
        ep = rollout(env, policy, seed=0, options={"start": st})
        seen.extend(s.obs for s in ep.steps)
        ok += bool(ep.info["success"])
    return ok, np.array(seen)


def drift(hyper, budgets: list[int], seed: int, actor_lr_scale: float = 1.0,
          carry_optimisers: bool = False, from_scratch: bool = False) -> list[tuple[int, float, int]]:
    cfg = mission_config(None, {})
    over = {"randomise_start": True}
    venv = DummyVecEnv([lambda: Monitor(PerchingEnv(cfg, training_overrides=over))])
    model, _ = build_model("sac" if from_scratch else "sacfd_AA-", venv, hyper, seed, None, cfg, over)
    if from_scratch:
        src = copy.deepcopy(model.policy)  # a frozen copy of the untrained networks (predict() as a model's)
    else:
        init_from(model, MODEL)
        src = SAC.load(str(MODEL), device="cpu")
    if carry_optimisers:
        for name in ("actor", "critic"):
            getattr(model, name).optimizer.load_state_dict(getattr(src, name).optimizer.state_dict())
        model.ent_coef_optimizer.load_state_dict(src.ent_coef_optimizer.state_dict())
    if actor_lr_scale != 1.0:  # SB3 sets one learning rate for all optimisers each train(): rescale the actor's after it
        update = model._update_learning_rate

        def scaled(optimizers):
            update(optimizers)
            for group in model.actor.optimizer.param_groups:
                group["lr"] *= actor_lr_scale

        model._update_learning_rate = scaled
    anchor_if_asked(model, hyper)  # --anchor-weight: pull the actor back towards where it starts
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
        print(f"lr {hyper.learning_rate:g} anchor {hyper.anchor_weight:g} after {n} timesteps: mean action change {gap:.3f}, "
              f"{ok}/{len(starts)} perched", flush=True)
    env.close()
    venv.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lr", type=float, nargs="+", default=[3e-4, 3e-5])
    ap.add_argument("--steps", type=int, nargs="+", default=[50, 100, 200, 400, 800])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--actor-lr-scale", type=float, default=1.0, help="the actor's learning rate / the critics'")
    ap.add_argument("--carry-optimisers", action="store_true", help="start from the source model's Adam state")
    ap.add_argument("--from-scratch", action="store_true", help="plain SAC from untrained networks, after a random warm-up")
    ap.add_argument("--anchors", type=float, nargs="+", default=None,
                    help="anchor weights to run side by side (0: none; default: --anchor-weight)")
    add_hyper_arguments(ap)  # perch-train's hyper-parameter options; --learning-rate is replaced by --lr
    ap.set_defaults(learning_starts=None)  # unset: 10 (the model's own actions), 1000 from scratch
    a = ap.parse_args()
    if a.learning_starts is None:
        a.learning_starts = 1000 if a.from_scratch else 10
    base = hyper_from_args(a)
    anchors = list(dict.fromkeys(a.anchors if a.anchors is not None else [base.anchor_weight]))  # each weight once
    if not all(math.isfinite(w) and w >= 0.0 for w in anchors):
        raise SystemExit(f"finetune_drift: --anchors {anchors}: weights must be finite numbers >= 0")
    runs = [(lr, w) for lr in a.lr for w in anchors]
    rows = {(lr, w): drift(replace(base, learning_rate=lr, anchor_weight=w), sorted(a.steps), a.seed,
                           a.actor_lr_scale, a.carry_optimisers, a.from_scratch) for lr, w in runs}
    first, last = (float(np.mean([g for _, g, _ in rows[k]])) for k in (runs[0], runs[-1]))
    label = (lambda lr, w: f"{lr:g}@{w:g}") if len(anchors) > 1 or anchors[0] > 0 else (lambda lr, w: f"{lr:g}")
    parts = [f"{label(*k)}:{n}={g:.3f}/{ok}" for k, rs in rows.items() for n, g, ok in rs]
    print(f"drift_ratio={first / max(last, 1e-9):.2f} " + " ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
