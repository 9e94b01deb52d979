"""SACfD on stable-baselines3's SAC: a dual (online + offline) replay buffer and offline pre-training.

Why this shape: the paper's SACfD is SAC whose batches mix the agent's own transitions with
demonstrations. SB3's SAC already samples its batches through ``replay_buffer.sample``, so the
whole method is a replay buffer (``DualReplayBuffer``, an SB3 ``ReplayBuffer`` whose own storage
is the online buffer and which holds a second SB3 ``ReplayBuffer`` of demonstrations) plus
gradient steps on the demonstrations before the first interaction (``pretrain``). SAC itself is
untouched; ``SACfD`` only adds ``pretrain`` and keeps the demonstrations out of saved models, so
every saved zip loads with plain ``stable_baselines3.SAC.load``.

Batch split (paper): of a batch of N, ``N_o = min(floor(N / lambda), 10**6)`` transitions are
online and ``N - N_o`` offline (``split_batch``). lambda = 1 is plain SAC's all-online batch;
lambda = 2 is half and half. While the online buffer is empty (pre-training) the whole batch is
offline; without demonstrations it is all online.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import NStepReplayBuffer, ReplayBuffer
from stable_baselines3.common.logger import Logger, configure
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

__all__ = ["split_batch", "DualReplayBuffer", "SACfD", "demos_to_buffer_dict"]

MAX_ONLINE = 10**6


def split_batch(n: int, lam: float) -> tuple[int, int]:
    """(online, offline) counts for a batch of n: N_o = min(floor(n / lambda), 1e6), N - N_o."""
    if lam <= 0.0:
        raise ValueError("lambda must be > 0")
    n_on = min(int(math.floor(n / lam)), MAX_ONLINE, n)
    return n_on, n - n_on


def demos_to_buffer_dict(demo: Any) -> dict[str, np.ndarray]:
    """A ``DemoSet`` as plain arrays (what ``DualReplayBuffer`` takes)."""
    return {"obs": demo.obs, "next_obs": demo.next_obs, "actions": demo.actions, "rewards": demo.rewards,
            "dones": demo.dones, "timeouts": demo.timeouts}


class DualReplayBuffer(NStepReplayBuffer):
    """Online SB3 replay buffer (this object's storage) plus an offline one of demonstrations.

    ``offline``: dict of arrays ``obs, next_obs, actions, rewards, dones, timeouts`` (one row a
    transition, ``dones`` = terminated, ``timeouts`` = truncated), or None for plain SAC.
    ``lam``: the paper's lambda. ``n_steps`` > 1: both halves of a batch carry n-step returns
    (SB3's ``NStepReplayBuffer``, stopping at each episode's end, demonstrations included);
    ``n_steps`` = 1 samples exactly as SB3's plain ``ReplayBuffer`` does, bit for bit.
    ``handle_timeout_termination``: as SB3's, for both buffers (False: an episode's time limit
    ends its return, the demonstrations' too; ``train.Hyper.finite_horizon``).
    """

    def __init__(self, buffer_size: int, observation_space: spaces.Space, action_space: spaces.Space,
                 device: th.device | str = "auto", n_envs: int = 1, optimize_memory_usage: bool = False,
                 handle_timeout_termination: bool = True, offline: dict[str, np.ndarray] | None = None,
                 lam: float = 2.0, n_steps: int = 1, gamma: float = 0.99) -> None:
        if int(n_steps) < 1:
            raise ValueError(f"n_steps must be >= 1, got {n_steps!r}")
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=n_envs,
                         optimize_memory_usage=optimize_memory_usage,
                         handle_timeout_termination=handle_timeout_termination, n_steps=int(n_steps), gamma=gamma)
        self.lam = float(lam)
        self.offline: ReplayBuffer | None = None
        if offline is not None and len(offline["rewards"]) > 0:
            n = len(offline["rewards"])
            nstep = {"n_steps": self.n_steps, "gamma": gamma} if self.n_steps > 1 else {}
            self.offline = (NStepReplayBuffer if nstep else ReplayBuffer)(
                n, observation_space, action_space, device, n_envs=1,
                handle_timeout_termination=handle_timeout_termination, **nstep)
            for i in range(n):
                self.offline.add(offline["obs"][i:i + 1], offline["next_obs"][i:i + 1], offline["actions"][i:i + 1],
                                 np.asarray([offline["rewards"][i]]), np.asarray([bool(offline["dones"][i] or offline["timeouts"][i])]),
                                 [{"TimeLimit.truncated": bool(offline["timeouts"][i])}])
        self.last_split: tuple[int, int] = (0, 0)

    def online_size(self) -> int:
        return self.size()

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        if self.n_steps == 1:
            return ReplayBuffer._get_samples(self, batch_inds, env=env)
        return super()._get_samples(batch_inds, env=env)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> ReplayBufferSamples:
        n_on, n_off = split_batch(batch_size, self.lam)
        if self.offline is None:
            n_on, n_off = batch_size, 0
        elif self.size() == 0:
            n_on, n_off = 0, batch_size
        self.last_split = (n_on, n_off)
        parts = []
        if n_on > 0:
            parts.append(super().sample(n_on, env=env))
        if n_off > 0:
            assert self.offline is not None
            parts.append(self.offline.sample(n_off, env=env))
        if len(parts) == 1:
            return parts[0]
        return ReplayBufferSamples(*(_cat([getattr(p, f) for p in parts]) for f in ReplayBufferSamples._fields))


def _cat(xs: list[Any]) -> Any:
    """Concatenate one field of several sample batches (SB3 leaves optional fields None)."""
    if any(x is None for x in xs):
        return None
    return th.cat(xs, dim=0)


class SACfD(SAC):
    """SB3's SAC with offline pre-training; demonstrations never go into a saved zip."""

    def _excluded_save_params(self) -> list[str]:
        return super()._excluded_save_params() + ["replay_buffer_kwargs", "replay_buffer_class"]

    def pretrain(self, gradient_steps: int, logger: Logger | None = None) -> None:
        """Gradient steps on the offline buffer alone, before any interaction (paper: pre-training)."""
        if gradient_steps <= 0:
            return
        rb = self.replay_buffer
        if not isinstance(rb, DualReplayBuffer) or rb.offline is None:
            raise ValueError("pretrain needs a DualReplayBuffer with demonstrations")
        if logger is None and getattr(self, "_logger", None) is None:
            logger = configure(None, [""])
        if logger is not None:
            self.set_logger(logger)
        self.train(gradient_steps=gradient_steps, batch_size=self.batch_size)
