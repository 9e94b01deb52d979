"""What flies an episode: a trained model (SB3 zip or ONNX), or seeded uniform random actions.

Why one loader: perch-eval and perch-sweep measure the same files, and a model must act the same
in both (deterministic actions, one torch thread); the random reference must be the same uniform
draw over the action box in both, with each caller owning how its generator is seeded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from flightstack.planning.policy import load_policy as load_onnx
from sim_px4_bridge.training.agents import RANDOM

__all__ = ["Predict", "uniform_actions", "load_policy"]

#: ``obs -> action in [-1, 1]^3``
Predict = Callable[[np.ndarray], np.ndarray]


def uniform_actions(rng: np.random.Generator) -> Predict:
    """``obs -> action``: uniform over the action box [-1, 1]^3 from ``rng`` (the random reference
    of perch-eval and perch-sweep; each caller owns how its generator is seeded)."""
    return lambda obs: rng.uniform(-1.0, 1.0, 3).astype(np.float32)


def load_policy(path: str | Path, config: Any = None) -> Predict:
    """``obs -> action in [-1, 1]^3`` for an SB3 ``.zip`` or an ``.onnx`` policy, or ``random``:
    uniform actions from ``numpy.random.default_rng(0)`` (the reference every trained agent must
    beat; a fresh generator per call, so the same seed gives the same episodes).

    An ONNX file goes through the flight stack's own loader (``flightstack.planning.policy``), which
    checks its contract against ``config``."""
    if str(path) == RANDOM:
        return uniform_actions(np.random.default_rng(0))
    path = Path(path)
    if path.suffix == ".onnx":
        pol = load_onnx(path, config)
        return lambda obs: np.asarray(pol.predict(obs, deterministic=True)[0], dtype=np.float32)
    # torch and stable-baselines3 are the optional [train] dependencies: loaded for a zip only
    import torch
    from stable_baselines3 import SAC

    torch.set_num_threads(1)
    model = SAC.load(str(path), device="cpu")
    return lambda obs: model.predict(obs, deterministic=True)[0]
