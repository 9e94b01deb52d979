"""Training speed: env steps/s (one process), vectorised over the cores, and SAC training steps/s.

    python benchmarks/training_speed.py [--steps 600] [--train-steps 1500]

Env steps are waypoints (12 world steps each at 240 Hz), random actions, resets included (the
episodes are ``rollout``'s, the loop every tool flies).
``train_steps_per_s`` is SAC.learn with one gradient step per env step (train_freq 1; perch-train
defaults to train_freq 2) on the project's default network (128x128, batch 256), after 200
warm-up steps. The machine is shared: the numbers are what it gave at the time, with its
load average printed beside them. The paper's code measured on this machine: 470 env steps/s,
266 with resets, 62 SAC training steps/s.

The env runs in the training configuration: the nominal mission (the chain tether, which does
not diverge; the multibody tether needs the joint-rate clamp
``--set sim.tether_max_joint_rate_radps=60``, else most episodes diverge within 30 waypoints).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.vec_env import SubprocVecEnv

from flightstack.core.overrides import mission_config
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.policies import uniform_actions
from sim_px4_bridge.training.rollout import rollout

TRAINING_SETS: dict = {}  # the nominal mission as perch-train runs it


def _env():
    return PerchingEnv(mission_config(None, TRAINING_SETS))


def env_speed(steps: int) -> float:
    """Env steps per second over ``steps`` random actions: episodes back to back (the first reset
    seeded 0, the next ones unseeded), each reset counted in the time."""
    env = _env()
    act = uniform_actions(np.random.default_rng(0))
    done, seed = 0, 0
    t0 = time.perf_counter()
    while done < steps:
        done += len(rollout(env, act, seed=seed, max_steps=steps - done))
        seed = None
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def _make(i: int):
    def f():
        e = _env()
        e.reset(seed=i)
        return e
    return f


def vec_speed(steps: int, n_envs: int) -> float:
    venv = SubprocVecEnv([_make(i) for i in range(n_envs)])
    venv.reset()
    rng = np.random.default_rng(0)
    per = max(1, steps // n_envs)
    t0 = time.perf_counter()
    for _ in range(per):
        venv.step(rng.uniform(-1, 1, (n_envs, 3)).astype(np.float32))  # auto-reset inside
    dt = time.perf_counter() - t0
    venv.close()
    return per * n_envs / dt


def train_speed(steps: int) -> float:
    torch.set_num_threads(1)
    env = _env()
    model = SAC("MlpPolicy", env, learning_starts=100, policy_kwargs={"net_arch": [128, 128]}, seed=0, device="cpu")
    model.learn(200)
    t0 = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    dt = time.perf_counter() - t0
    env.close()
    return steps / dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--train-steps", type=int, default=1500)
    ap.add_argument("--n-envs", type=int, default=os.cpu_count() or 2)
    a = ap.parse_args()
    e = env_speed(a.steps)
    v = vec_speed(a.steps, a.n_envs)
    t = train_speed(a.train_steps)
    print(f"load_average={os.getloadavg()[0]:.2f} cores={os.cpu_count()} n_envs={a.n_envs}")
    print(f"env_steps_per_s={e:.1f} vec_env_steps_per_s={v:.1f} train_steps_per_s={t:.1f}")


if __name__ == "__main__":
    main()
