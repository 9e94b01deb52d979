"""Is a trained policy fragile in its start, and can its critics tell a good pass from a bad one?

Two probes of one SB3 model (default: the committed SACfD [A, A-]) in the nominal env:

* starts: its deterministic episodes from 81 starts over the env's start arc (-10..+10 deg in
  0.25 deg steps) and from the nominal start moved 0..7.8 cm in x (2 mm steps); one character an
  episode, ``S`` perched, ``.`` not.
* critics: for episodes from random starts (seeds 500..503), the minimum of its critics'
  Q(s_t, a_t) against the discounted return G_t actually collected from step t, at a few steps.
  SAC's Q is the soft value (it also counts the entropy bonus of the steps to come), so only
  the comparison between episodes that perch and episodes that fail says anything.

    python experiments/policy_probe.py [--model models/sacfd_AA-_chain_nominal_s0.zip]

Last line: ``arc_perched=<k>/81 shifted_perched=<k>/40 q_spread_first20=<max - min of Q over the
episodes, the largest over steps 0, 5, 10, 15, 20>``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3 import SAC

from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.rollout import rollout

ROOT = Path(__file__).resolve().parents[1]


def episode(env, model, seed: int, options: dict | None = None) -> tuple[list, list, list, dict]:
    """The model's deterministic episode: observations, actions, rewards, the last info."""
    ep = rollout(env, lambda o: model.predict(o, deterministic=True)[0], seed=seed, options=options)
    return [s.obs for s in ep.steps], [s.action for s in ep.steps], [s.reward for s in ep.steps], ep.info


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(ROOT / "models" / "sacfd_AA-_chain_nominal_s0.zip"))
    a = ap.parse_args()
    model = SAC.load(a.model, device="cpu")
    env = PerchingEnv()
    arc = "".join("S" if episode(env, model, seed=0, options={"start": env.start_on_arc(math.radians(d))})[3]["success"]
                  else "." for d in np.linspace(-10.0, 10.0, 81))
    shifted = "".join("S" if episode(env, model, seed=0, options={"start": env._nominal_start + [0.002 * k, 0.0, 0.0]})[3]
                      ["success"] else "." for k in range(40))
    print(f"arc -10..+10 deg, 0.25 deg steps: {arc}")
    print(f"x + 0..7.8 cm, 2 mm steps:        {shifted}")
    env.close()

    env = PerchingEnv(training_overrides={"randomise_start": True})
    at = [0, 5, 10, 15, 20]
    q_at = []
    for seed in range(500, 504):
        seen, acts, rewards, info = episode(env, model, seed=seed)
        ret, acc = np.zeros(len(rewards)), 0.0
        for t in reversed(range(len(rewards))):
            acc = rewards[t] + model.gamma * acc
            ret[t] = acc
        with th.no_grad():
            q = th.min(*model.critic(th.tensor(np.array(seen)), th.tensor(np.array(acts)))).numpy().ravel()
        steps = at + [len(rewards) - 2]
        q_at.append([q[t] for t in at])
        print(f"seed {seed}: perched {bool(info['success'])}, {len(rewards)} steps; at steps {steps}: "
              f"Q {[round(float(q[t])) for t in steps]}, return {[round(float(ret[t])) for t in steps]}")
    env.close()
    spread = float(np.max(np.ptp(np.array(q_at), axis=0)))
    print(f"arc_perched={arc.count('S')}/81 shifted_perched={shifted.count('S')}/40 q_spread_first20={spread:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
