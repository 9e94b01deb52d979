"""The env's gymnasium id, registered without importing the env (gymnasium only).

Why apart from ``env.py``: importing ``sim_px4_bridge.training`` registers the id, and the package
is imported by tools that never build an env (``policy-export inspect``, the provenance and
rollout modules); registration needs only the entry point's name, not pybullet or the world.
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_ID", "ENTRY_POINT", "register_envs"]

ENV_ID = "TetheredPerching-v0"
ENTRY_POINT = "sim_px4_bridge.training.env:PerchingEnv"


def register_envs() -> None:
    """Register ``TetheredPerching-v0`` (idempotent)."""
    if ENV_ID not in gym.registry:
        gym.register(id=ENV_ID, entry_point=ENTRY_POINT)
