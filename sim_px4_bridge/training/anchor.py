"""A behaviour-cloning anchor: SAC fine-tuning that pulls the actor back towards a reference policy.

Why: measured in this env, SAC's critics move the deterministic policy
faster than they improve it (``experiments/finetune_drift.py``): a perching policy fine-tuned
under tether and mass randomisation lost its perches within 1k timesteps at every learning rate
tried, and only one checkpoint of eleven runs was better than where it started. The anchor adds

    weight * mean_s || mu(s) - mu_ref(s) ||^2

to every actor step (``mu``: the actor's deterministic, squashed action; ``s``: replay states,
online and demonstrations alike), the regulariser of TD3+BC and of policy-regularised
fine-tuning. The actor then moves only where the critics' gradient outweighs the pull back.

How: a step pre-hook on the actor's torch optimiser. SB3's ``SAC.train`` has just
back-propagated its own actor loss when Adam is about to step; the hook back-propagates the
anchor term into the same gradients. SAC's code stays SB3's, and without an anchor nothing is
registered, so a run with weight 0 is bit-identical to one without this module.
"""

from __future__ import annotations

import math
from typing import Any

import torch as th

__all__ = ["PolicyAnchor"]


class PolicyAnchor:
    """Holds a frozen copy of ``model``'s actor as it is now and anchors later actor steps to it.

    ``batch_size``: replay states per anchor term (SB3's batch size by default; a separate sample
    from the one SAC's loss used, since the hook cannot see that one). That sample draws from
    numpy's global generator, as SB3's own do, so an anchored run's SAC batches differ from an
    unanchored run's of the same seed (each is still reproducible). ``last_deviation`` is the
    mean squared action distance of the latest step, before the step (action units squared).
    """

    def __init__(self, model: Any, weight: float, batch_size: int | None = None) -> None:
        if not (math.isfinite(weight) and weight > 0.0):  # inf would make inf * 0 = NaN gradients at the first step
            raise ValueError(f"anchor weight must be a finite number > 0, got {weight!r}")
        self.model = model
        self.weight = float(weight)
        self.batch_size = int(batch_size or model.batch_size)
        # a new actor with the current weights (a deepcopy fails once the actor has run: its
        # distribution object holds that forward pass's tensors)
        self.reference = model.policy.make_actor()
        self.reference.load_state_dict(model.actor.state_dict())
        self.reference.requires_grad_(False)
        self.reference.set_training_mode(False)
        self.last_deviation = float("nan")
        self.steps = 0
        self._handle = model.actor.optimizer.register_step_pre_hook(self._before_step)

    def remove(self) -> None:
        """Stop anchoring (the reference copy is kept for ``deviation``)."""
        self._handle.remove()

    def deviation(self, obs: th.Tensor) -> th.Tensor:
        """Mean squared distance between the actor's and the reference's deterministic actions."""
        with th.no_grad():
            ref = self.reference(obs, deterministic=True)
        return ((self.model.actor(obs, deterministic=True) - ref) ** 2).sum(dim=1).mean()

    def _before_step(self, optimizer: th.optim.Optimizer, args: Any, kwargs: Any) -> None:
        rb = self.model.replay_buffer
        if rb is None or (rb.size() == 0 and getattr(rb, "offline", None) is None):
            return
        obs = rb.sample(self.batch_size, env=self.model._vec_normalize_env).observations
        dev = self.deviation(obs)
        (self.weight * dev).backward()
        self.last_deviation = float(dev.detach())
        self.steps += 1
