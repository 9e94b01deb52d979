"""Does a short SACfD run beat uniform random actions? The numbers behind the smoke test's xfail.

Trains ``perch-train --agent sacfd_AA-`` (or ``--agent``) for ``--timesteps`` per seed
(demonstration pre-training first) and evaluates its final and EvalCallback-best models, and seeded uniform random actions,
on the same 10 episodes (random starts, seed 100). ``--bc SETS`` instead fits the actor of the
paper's size to the demonstration sets by plain behaviour cloning (mean squared action error) and
evaluates that: what imitation alone would give.

    python experiments/smoke_vs_random.py --seeds 0 1 2 --timesteps 1500 --pretrain-steps 1000 --learning-starts 200
    python experiments/smoke_vs_random.py --seeds 0 1 2 --timesteps 3000 --pretrain-steps 2000 --learning-starts 500 --eval-freq 500
    python experiments/smoke_vs_random.py --bc A          # and --bc A,A-
    python experiments/smoke_vs_random.py --seeds 0 1 2 --timesteps 3000 --pretrain-steps 1000 \
        --learning-starts 200 --eval-freq 500 --eval-episodes 5 -- --n-critics 5   # after --: more perch-train options

Last line: ``random=<r> <label>=<reward>/<success> ...`` (mean reward / success rate, 10 episodes),
and per seed ``s<k>_training=<warm-up>/<last 1000>``: the run's own training episodes (the
stochastic policy), mean reward over those ending in the random-action warm-up
(``--learning-starts``) and over those ending in the last 1000 timesteps.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch as th

from flightstack.core.overrides import mission_config, parse_sets
from sim_px4_bridge.training.demos import build_demos
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.evaluate import evaluate, load_policy
from sim_px4_bridge.training.train import main as train

EPISODES, SEED = 10, 100


def behaviour_cloning(sets: list[str]):
    env = PerchingEnv()
    demo = build_demos(sets, env=env)
    lo, hi = env.observation_space.low, env.observation_space.high
    env.close()
    mid, half = th.tensor((lo + hi) / 2), th.tensor((hi - lo) / 2)
    x = (th.tensor(demo.obs, dtype=th.float32) - mid) / half
    y = th.tensor(demo.actions, dtype=th.float32)
    th.manual_seed(0)
    net = th.nn.Sequential(th.nn.Linear(x.shape[1], 128), th.nn.ReLU(), th.nn.Linear(128, 128), th.nn.ReLU(),
                           th.nn.Linear(128, y.shape[1]), th.nn.Tanh())
    opt = th.optim.Adam(net.parameters(), 1e-3)
    for _ in range(3000):
        loss = ((net(x) - y) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return lambda o: net((th.tensor(o, dtype=th.float32) - mid) / half).detach().numpy()


def training_rewards(monitor_csv: Path, warmup: int, tail_from: int) -> tuple[float, float]:
    """Mean episode reward of the training run itself (SB3's Monitor file): the episodes that end
    within the random-action warm-up, and those that end after ``tail_from`` timesteps (nan: none)."""
    rows = np.loadtxt(monitor_csv, delimiter=",", skiprows=2, usecols=(0, 1), ndmin=2)
    ends = np.cumsum(rows[:, 1])
    pick = lambda m: float(rows[m, 0].mean()) if m.any() else float("nan")  # noqa: E731
    return pick(ends <= warmup), pick(ends > tail_from)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", default="sacfd_AA-", help="perch-train's --agent (sac, sacfd_A, sacfd_AA-, sacfd_AA-F)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--timesteps", type=int, default=1500)
    ap.add_argument("--pretrain-steps", type=int, default=1000)
    ap.add_argument("--learning-starts", type=int, default=200)
    ap.add_argument("--eval-freq", type=int, default=0, help="0: one evaluation, at the end")
    ap.add_argument("--lam", default="2.0")
    ap.add_argument("--eval-episodes", type=int, default=3, help="the run's EvalCallback episodes")
    ap.add_argument("--bc", help="comma list of demonstration sets (A, A-, F): behaviour cloning instead")
    ap.add_argument("train_args", nargs="*", help="after --: further perch-train options (e.g. --set K=V)")
    a = ap.parse_args()
    sets = [a.train_args[i + 1] for i, x in enumerate(a.train_args[:-1]) if x == "--set"]
    cfg = mission_config(None, parse_sets(sets))
    rand = evaluate(load_policy("random"), episodes=EPISODES, seed=SEED, config=cfg)  # uniform, default_rng(0)
    out = [f"random={rand['mean_reward']:.1f}/{rand['success_rate']:.2f}"]
    if a.bc:
        r = evaluate(behaviour_cloning(a.bc.split(",")), episodes=EPISODES, seed=SEED, config=cfg)
        out.append(f"bc_{a.bc}={r['mean_reward']:.1f}/{r['success_rate']:.2f}")
    for seed in [] if a.bc else a.seeds:
        with tempfile.TemporaryDirectory() as tmp:
            run = Path(tmp) / "run"
            train(["--agent", a.agent, "--seed", str(seed), "--timesteps", str(a.timesteps),
                   "--pretrain-steps", str(a.pretrain_steps), "--learning-starts", str(a.learning_starts),
                   "--eval-freq", str(a.eval_freq or a.timesteps), "--eval-episodes", str(a.eval_episodes),
                   "--lam", a.lam, "--checkpoint-freq", "1000000", "--no-progress", "--out", str(run),
                   *a.train_args])
            warm, last = training_rewards(run / "monitor.monitor.csv", a.learning_starts, a.timesteps - 1000)
            out.append(f"s{seed}_training={warm:.1f}/{last:.1f}")
            for name in ("final_model", "best_model"):
                r = evaluate(load_policy(run / f"{name}.zip"), episodes=EPISODES, seed=SEED, config=cfg)
                out.append(f"s{seed}_{name}={r['mean_reward']:.1f}/{r['success_rate']:.2f}")
                print(out[-1], flush=True)
    print(" ".join(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
