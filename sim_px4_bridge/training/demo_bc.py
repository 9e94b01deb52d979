"""A Q-filtered behaviour-cloning term on the demonstrations, for SACfD's actor.

Why: measured here, SACfD [A, A-] reaches 0.4 to 0.7 validation success within 5k to 10k
timesteps of the demonstrations and then loses it (``runs``' validation curves in
docs/training.md: reward and success fall together, so it is the critics moving the actor, not a
reward that pays something else). The dual replay buffer puts the demonstrations in the critics'
batches, but nothing keeps the actor near them once its critics err. The demonstrations' own
term of Nair et al. (2018, "Overcoming exploration in reinforcement learning with
demonstrations") does:

    weight * mean_d [ Q(s_d, a_d) > Q(s_d, mu(s_d)) ] * || mu(s_d) - a_d ||^2

over demonstration transitions ``(s_d, a_d)`` (``mu``: the actor's deterministic, squashed
action; ``Q``: the minimum over SAC's critics). The Q-filter keeps the pull only where the
critics themselves rate the demonstrated action above the actor's: the sub-optimal set A- and
anything the agent has learned to do better are left to SAC.

How: a step pre-hook on the actor's optimiser, as ``anchor.PolicyAnchor``: SB3's ``SAC.train``
has back-propagated its own actor loss when Adam is about to step, the hook adds this term's
gradient. SAC's code stays SB3's; weight 0 registers nothing.

Measured (docs/training.md, "The time limit as the task's end"): at weight 50 it does not keep
the early perches either.
"""

from __future__ import annotations

import math
from typing import Any

import torch as th

__all__ = ["DemoCloning", "q_filtered_bc"]


def q_filtered_bc(mu: th.Tensor, demo_actions: th.Tensor, q_demo: th.Tensor, q_mu: th.Tensor) -> tuple[th.Tensor, float]:
    """The term (before its weight) and the share of the batch the filter keeps: the mean over
    the batch of ``|| mu - a_d ||^2`` where ``q_demo > q_mu``, 0 elsewhere."""
    keep = (q_demo > q_mu).to(mu.dtype).reshape(-1)
    sq = ((mu - demo_actions) ** 2).sum(dim=1)
    return (keep * sq).mean(), float(keep.mean())


class DemoCloning:
    """Adds the Q-filtered cloning term to every actor step of ``model`` (an ``SACfD`` with a
    ``DualReplayBuffer`` holding demonstrations). ``last_kept``: the share of the latest batch
    the filter kept; ``steps``: actor steps it added to."""

    def __init__(self, model: Any, weight: float, batch_size: int | None = None) -> None:
        if not (math.isfinite(weight) and weight > 0.0):
            raise ValueError(f"demonstration cloning weight must be a finite number > 0, got {weight!r}")
        offline = getattr(model.replay_buffer, "offline", None)
        if offline is None:
            raise ValueError("demonstration cloning needs demonstrations (an SACfD agent's dual replay buffer)")
        self.model = model
        self.offline = offline
        self.weight = float(weight)
        self.batch_size = int(batch_size or model.batch_size)
        self.last_kept = float("nan")
        self.steps = 0
        self._handle = model.actor.optimizer.register_step_pre_hook(self._before_step)

    def remove(self) -> None:
        self._handle.remove()

    def _q(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """The minimum over the critics (SB3's clipped double Q)."""
        return th.min(th.cat(self.model.critic(obs, actions), dim=1), dim=1, keepdim=True)[0]

    def _before_step(self, optimizer: th.optim.Optimizer, args: Any, kwargs: Any) -> None:
        batch = self.offline.sample(self.batch_size, env=self.model._vec_normalize_env)
        mu = self.model.actor(batch.observations, deterministic=True)
        with th.no_grad():
            q_demo = self._q(batch.observations, batch.actions)
            q_mu = self._q(batch.observations, mu.detach())
        term, kept = q_filtered_bc(mu, batch.actions, q_demo, q_mu)
        (self.weight * term).backward()
        self.last_kept = kept
        self.steps += 1
