"""The one episode loop: reset, act, step until the episode ends, with an observer hook.

Why one loop: perch-eval, perch-sweep, the export's parity episodes, the demonstration replay,
sim-vs-real, the training benchmark and the experiments all fly episodes, and each used to write
its own ``reset``/``step`` loop with its own idea of when an episode ends and what its return is.
Here an episode ends when the env says so (``terminated`` or ``truncated``) or after
``max_steps`` actions, its return is the rewards summed in order, and whatever a caller wants to
measure on the way goes into an ``EpisodeObserver`` instead of a copy of the loop.

An observer sees the reset, every env step and, in an env with a ``world_step_hook`` attribute
(``PerchingEnv``), every world step inside an env step: the control steps where a criterion like
the sweep's weight-tether overlap has to be checked. The hook is set for the episode and put
back afterwards; the env and the world are not changed. Nothing here needs torch, SB3 or pybullet:
any gymnasium-style env and any ``obs -> action`` callable fly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np


__all__ = ["Act", "Step", "Episode", "EpisodeObserver", "rollout", "tracking"]

#: ``obs -> action``: a policy, a baseline, a replayed flight, random actions
Act = Callable[[np.ndarray], Any]


@dataclass(frozen=True)
class Step:
    """One env step: the observation the action was chosen from, the action as handed to the env,
    and what the env returned."""

    obs: np.ndarray
    action: Any
    reward: float
    next_obs: np.ndarray
    terminated: bool
    truncated: bool
    info: dict[str, Any]


@dataclass
class Episode:
    """A finished episode: its seed, what the reset returned, and its steps in order."""

    seed: int | None
    first_obs: np.ndarray
    reset_info: dict[str, Any]
    steps: list[Step] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def total_return(self) -> float:
        """The rewards summed in the order they came (the same float as a running ``+=``)."""
        total = 0.0
        for s in self.steps:
            total += float(s.reward)
        return total

    @property
    def info(self) -> dict[str, Any]:
        """The last step's info (the episode's outcome); ``{}`` before any step."""
        return self.steps[-1].info if self.steps else {}

    @property
    def ended(self) -> bool:
        """The env ended it (terminated or truncated), rather than ``max_steps``."""
        return bool(self.steps) and (self.steps[-1].terminated or self.steps[-1].truncated)


class EpisodeObserver:
    """Hooks into one episode; every method is optional (the defaults do nothing)."""

    def on_reset(self, env: Any, obs: np.ndarray, info: dict[str, Any]) -> None:
        """After ``env.reset``."""

    def on_world_step(self, env: Any, state: Any) -> None:
        """After every world step inside an env step (envs with a ``world_step_hook`` only)."""

    def on_step(self, env: Any, step: Step) -> None:
        """After every env step."""


def _watches_world(observer: EpisodeObserver | None) -> bool:
    return observer is not None and type(observer).on_world_step is not EpisodeObserver.on_world_step


def rollout(env: Any, act: Act, *, seed: int | None, observer: EpisodeObserver | None = None,
            options: dict[str, Any] | None = None, max_steps: int | None = None) -> Episode:
    """Fly one episode of ``env`` with ``act`` from ``env.reset(seed=seed, options=options)``.

    ``act`` gets each observation and its return value goes to ``env.step`` as it is (cast it
    there if the env must see a given dtype). ``max_steps`` stops the episode after that many
    actions even if the env would go on (None: until the env ends it).
    """
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    watch = _watches_world(observer)
    if watch and not hasattr(base, "world_step_hook"):
        raise TypeError(f"{type(base).__name__} has no world_step_hook: its world steps cannot be observed")
    prev_hook = getattr(base, "world_step_hook", None)
    if watch:
        assert observer is not None
        base.world_step_hook = lambda state: observer.on_world_step(env, state)
    try:
        obs, info = env.reset(seed=seed, options=options)
        ep = Episode(seed, obs, info)
        if observer is not None:
            observer.on_reset(env, obs, info)
        while max_steps is None or len(ep.steps) < max_steps:
            a = act(obs)
            nobs, r, term, trunc, info = env.step(a)
            step = Step(obs, a, r, nobs, bool(term), bool(trunc), info)
            ep.steps.append(step)
            if observer is not None:
                observer.on_step(env, step)
            obs = nobs
            if term or trunc:
                break
    finally:
        if watch:
            base.world_step_hook = prev_hook
    return ep


def tracking(ep: Episode) -> tuple[float, float]:
    """(largest tracking error, largest lag) of the episode's policy path: the env's
    ``info["tracking_error_m"]`` at each step the policy flew (the drone at the end of the interval
    against the path commanded up to then, by the flight stack's own closed-loop check,
    ``closed_loop.commanded_path_error``, the last ``[approach] tracking_lag_s`` allowed), and the
    drone's distance to the interval's waypoint (where it should be by then)."""
    err = lag = 0.0
    for s in ep.steps:
        info = s.info
        if info.get("tracking_error_m") is None:  # the stack's hold after the hand-over
            continue
        err = max(err, float(info["tracking_error_m"]))
        lag = max(lag, float(np.linalg.norm(np.subtract(info["drone_pos"], info["waypoint"]))))
    return err, lag
