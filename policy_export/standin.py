"""A tiny env with ``PerchingEnv``'s interface, for fast export tests and the latency benchmark.

Why: exporting needs a trained SAC model, and training one on the PyBullet world takes longer
than a unit test should. This env has the same spaces (observation [x, y, z, w, eta] with
bounds, action [-1, 1]^3 scaled to the config's waypoint box), the same helpers the exporter
reads (``action_to_waypoint``, ``interval``, ``max_steps``, ``config``) and puts the commanded
waypoint in ``info["waypoint"]``, but its "physics" is a first-order lag towards the waypoint
and w is a made-up function of the path. It is no model of perching.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from flightstack.core.config import MissionConfig


class StandInPerchingEnv(gym.Env):
    """Same spaces and exporter-facing attributes as ``PerchingEnv``; trivial dynamics."""

    metadata = {"render_modes": []}

    def __init__(self, config: MissionConfig | None = None) -> None:
        super().__init__()
        cfg = config if config is not None else MissionConfig()
        # its actions name places, and it makes the paper's observation
        self.config = cfg = cfg.replace(training={"action_mode": "box", "observation_mode": "paper"})
        tc = cfg.training
        self.branch = np.asarray(cfg.branch.position_m, dtype=np.float64)
        self.act_lo = np.asarray(tc.action_min_m, dtype=np.float64)
        self.act_hi = np.asarray(tc.action_max_m, dtype=np.float64)
        self.interval = float(tc.waypoint_interval_s)
        self.max_steps = int(tc.max_steps)
        lo = np.minimum(np.asarray(cfg.flight_volume.min_m), self.branch - tc.early_stop_distance_m) - 1.0
        hi = np.maximum(np.asarray(cfg.flight_volume.max_m), self.branch + tc.early_stop_distance_m) + 1.0
        self.obs_lo = np.concatenate([lo, [-10.0, 0.0]]).astype(np.float32)
        self.obs_hi = np.concatenate([hi, [10.0, 1.0]]).astype(np.float32)
        self.observation_space = spaces.Box(self.obs_lo, self.obs_hi, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        self._p = np.asarray(cfg.start.position_m, dtype=np.float64)
        self._k = 0
        self._w = 0.0

    def action_to_waypoint(self, action: np.ndarray) -> np.ndarray:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        return self.act_lo + (a + 1.0) * 0.5 * (self.act_hi - self.act_lo)

    action_output = action_to_waypoint  # a box policy: the graph's waypoint_m is the waypoint

    def _obs(self) -> np.ndarray:
        o = np.array([*self._p, self._w, self._k / self.max_steps], dtype=np.float32)
        return np.clip(o, self.obs_lo, self.obs_hi)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        self._p = np.asarray(self.config.start.position_m, dtype=np.float64) + self.np_random.uniform(-0.2, 0.2, 3)
        self._k = 0
        self._w = 0.0
        return self._obs(), {}

    def step(self, action):
        wp = self.action_to_waypoint(action)
        self._p = self._p + 0.4 * (wp - self._p)
        self._k += 1
        rel = self._p - self.branch
        self._w = max(self._w, float(np.clip(-rel[0] - rel[2], -1.0, 3.0)))  # made up: "over and down"
        reward = -float(np.hypot(rel[0], rel[2] + 0.5)) + self._w
        truncated = self._k >= self.max_steps
        return self._obs(), reward, False, truncated, {"waypoint": wp.tolist(), "wraps": self._w}


def train_standin_sac(steps: int = 300, seed: int = 0, net_arch: tuple[int, ...] = (128, 128, 64),
                      config: MissionConfig | None = None) -> Any:
    """A few-hundred-step SAC on the stand-in env (seconds): a real SB3 model to export."""
    from stable_baselines3 import SAC

    env = StandInPerchingEnv(config)
    model = SAC("MlpPolicy", env, learning_starts=min(100, steps // 2), batch_size=64, seed=seed, device="cpu",
                policy_kwargs={"net_arch": list(net_arch)}, buffer_size=10_000, verbose=0)
    model.learn(steps)
    return model
