"""Does a better-informed critic, or TD3, keep the policy SAC starts with? The measurement behind
"actor-critic updates here follow noise" (docs/training.md).

SAC's untrained actor perches from most arc starts (its waypoints stay near one point beside the
bar, ``finetune_drift.py --from-scratch``), and a few hundred updates lose that. One reading: the
paper's observation (position, wraps, progress) hides the drone's velocity and the weight's
swing, so the critics cannot value an action. This benchmark gives the critics that state and
leaves the actor the paper's five numbers (an asymmetric actor-critic), or swaps SAC for SB3's
TD3 (deterministic actor, delayed updates, target smoothing), and prints each run's validation
curve: SB3's EvalCallback, deterministic, 10 arc starts re-seeded (10_000 + seed) every time.

    python experiments/critic_variants.py --variant sac asym td3 --seeds 0 1 --timesteps 10000

Last line: ``<variant>:s<seed>=<first evaluation>/<mean of the later ones> ...`` (mean reward; the
first evaluation is the untrained actor's, at the end of the 1000-timestep random warm-up).
Prototype only: nothing here is used by perch-train.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.noise import NormalActionNoise
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import DummyVecEnv
from stable_baselines3.sac.policies import SACPolicy

from sim_px4_bridge.training.callbacks import SuccessEnv, SuccessEvalCallback
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.train import Hyper

PRIVILEGED = 9  # drone velocity, weight position relative to the branch, weight velocity


class PrivilegedObservation(gym.Wrapper):
    """Appends the state the paper's observation leaves out; the actor never sees it."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        lo = np.concatenate([env.observation_space.low, np.full(PRIVILEGED, -30.0, np.float32)])
        hi = np.concatenate([env.observation_space.high, np.full(PRIVILEGED, 30.0, np.float32)])
        self.observation_space = spaces.Box(lo, hi, dtype=np.float32)
        self._prev_weight = np.zeros(3)

    def _augment(self, obs: np.ndarray) -> np.ndarray:
        e = self.env.unwrapped
        s = e._state
        weight = np.asarray(s.weight_pos)
        weight_vel = (weight - self._prev_weight) / e.interval
        self._prev_weight = weight
        x = np.concatenate([obs, np.asarray(s.drone_vel), weight - e.branch, weight_vel]).astype(np.float32)
        return np.clip(x, self.observation_space.low, self.observation_space.high)

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        self._prev_weight = np.asarray(self.env.unwrapped._state.weight_pos)
        return self._augment(obs), info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        return self._augment(obs), r, term, trunc, info


def asymmetric_policy(n_actor_obs: int):
    """SB3's SACPolicy whose actor reads only the first ``n_actor_obs`` observation entries."""
    class First(BaseFeaturesExtractor):
        def __init__(self, observation_space: spaces.Box) -> None:
            super().__init__(observation_space, n_actor_obs)

        def forward(self, obs):
            return obs[:, :n_actor_obs]

    class AsymmetricSACPolicy(SACPolicy):
        def make_actor(self, features_extractor=None):
            return super().make_actor(First(self.observation_space))

    return AsymmetricSACPolicy


def run(variant: str, seed: int, timesteps: int, eval_freq: int) -> np.ndarray:
    th.set_num_threads(1)
    h = Hyper()

    def make():
        env = PerchingEnv(training_overrides={"randomise_start": True})
        return Monitor(SuccessEnv(PrivilegedObservation(env) if variant == "asym" else env))

    venv, eval_env = DummyVecEnv([make]), DummyVecEnv([make])
    venv.seed(seed * 1000)
    kw = dict(learning_rate=h.learning_rate, buffer_size=h.buffer_size, batch_size=h.batch_size, gamma=h.gamma,
              tau=h.tau, learning_starts=h.learning_starts, policy_kwargs={"net_arch": list(h.net_arch)}, seed=seed,
              device="cpu")
    if variant == "td3":
        kw["learning_rate"] = 1e-3  # SB3's TD3 default
        model = TD3("MlpPolicy", venv, action_noise=NormalActionNoise(np.zeros(3), 0.1 * np.ones(3)), **kw)
    else:
        model = SAC(asymmetric_policy(5) if variant == "asym" else "MlpPolicy", venv, **kw)

    with tempfile.TemporaryDirectory() as tmp:  # perch-train's validation: re-seeded before every evaluation
        cb = SuccessEvalCallback(eval_env, eval_seed=10_000 + seed, eval_freq=eval_freq, n_eval_episodes=10,
                                 log_path=tmp, deterministic=True, verbose=0)
        model.learn(timesteps, callback=cb)
        curve = np.load(Path(tmp) / "evaluations.npz")["results"].mean(axis=1)
    print(f"{variant} seed {seed}: " + " ".join(f"{x:.0f}" for x in curve), flush=True)
    return curve


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", nargs="+", choices=["sac", "asym", "td3"], default=["sac", "asym", "td3"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--timesteps", type=int, default=10_000)
    ap.add_argument("--eval-freq", type=int, default=1000)
    a = ap.parse_args()
    parts = []
    for v in a.variant:
        for s in a.seeds:
            c = run(v, s, a.timesteps, a.eval_freq)
            parts.append(f"{v}:s{s}={c[0]:.1f}/{c[1:].mean() if len(c) > 1 else float('nan'):.1f}")
    print(" ".join(parts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
