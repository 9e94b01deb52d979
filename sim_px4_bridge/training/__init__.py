"""Training: the gymnasium perching env, the paper's reward, demonstrations, SAC and SACfD.

The only place (with ``policy_export``) that imports torch and stable-baselines3; the env and the
rewards themselves need neither. Importing the package registers ``TetheredPerching-v0``
(``registration``: gymnasium only, the env module and its world load when an env is made).
"""

from sim_px4_bridge.training.registration import ENV_ID, register_envs

register_envs()

__all__ = ["ENV_ID", "register_envs"]
