"""The SB3 pieces of a training run: success reporting, the re-seeded evaluation, a time budget.

Why apart from ``train.py``: the experiments train with perch-train's own evaluation (the same
starts at every evaluation, the success-best model kept) without going through its command line.
"""

from __future__ import annotations

import os
import time

import gymnasium as gym
import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback

__all__ = ["SuccessEnv", "SuccessEvalCallback", "WallClockStop"]


class SuccessEnv(gym.Wrapper):
    """Copies the env's ``success`` into ``is_success`` (what EvalCallback records)."""

    def step(self, action):
        obs, r, te, tr, info = self.env.step(action)
        if "success" in info:
            info["is_success"] = info["success"]
        return obs, r, te, tr, info


class WallClockStop(BaseCallback):
    """Ends ``learn`` after a wall-clock budget (perch-train --max-minutes)."""

    def __init__(self, seconds: float):
        super().__init__()
        self.seconds = float(seconds)
        self.t0 = 0.0

    def _on_training_start(self) -> None:
        self.t0 = time.time()

    def _on_step(self) -> bool:
        return time.time() - self.t0 < self.seconds


class SuccessEvalCallback(EvalCallback):
    """SB3's EvalCallback, re-seeded before each evaluation (the same starts every time, so the
    curve compares policies, not luck), also keeping the success-best model
    (``best_success_model.zip``: the highest success rate, ties to the higher mean reward)."""

    def __init__(self, eval_env, eval_seed: int, **kw):
        super().__init__(eval_env, **kw)
        self.eval_seed = int(eval_seed)
        self.best_success = (-1.0, -float("inf"))
        self.best_success_timestep = -1

    def _on_step(self) -> bool:
        due = self.eval_freq > 0 and self.n_calls % self.eval_freq == 0
        if due:
            self.eval_env.seed(self.eval_seed)  # same starts at every evaluation
        n_before = len(self.evaluations_successes)
        ok = super()._on_step()
        if due and len(self.evaluations_successes) > n_before:
            key = (float(np.mean(self.evaluations_successes[-1])), float(self.last_mean_reward))
            if key > self.best_success:
                self.best_success = key
                self.best_success_timestep = int(self.num_timesteps)
                if self.best_model_save_path is not None:
                    self.model.save(os.path.join(self.best_model_save_path, "best_success_model"))
                if self.verbose:
                    print(f"new best success rate {key[0]:.2f} (mean reward {key[1]:.1f}) at {self.num_timesteps}")
        return ok
