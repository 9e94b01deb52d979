"""The analytical baseline of Hauf et al. (ICRA 2023) as an agent of ``PerchingEnv``.

Why an agent with the policies' interface (``obs -> action``): the sweep then runs the baseline
and the learned policies through exactly the same env, world and success criteria.

The trajectory (``data/baseline/simple_baseline_traj.csv``, provenance beside it) is a circular
arc of 20 waypoints meant to be flown at 20 Hz (0.1 m apart: 2.0 m/s). The paper's code fed one
waypoint per 1/120 s control step, about six times too fast; here waypoint k is due at
``k / 20 Hz`` after the start, and the env's waypoint at step j (due at ``(j + 1) * interval``) is
the trajectory interpolated at that time, so the timing holds for any ``waypoint_interval_s``
(the nominal 0.05 s gives the file's waypoints one per env step). After the last waypoint (0.95 s)
the agent holds it to the end of the episode. The episode starts at the first waypoint (the
baseline is an open-loop plan from a fixed start): ``start()`` gives it, pass it as the env's
``options={"start": ...}``.

The agent is stateless: the env step index is read from the observation's task progress
``eta = step / max_steps``, so one agent object can serve any number of episodes and pickles.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

__all__ = ["BASELINE_CSV", "BASELINE_RATE_HZ", "load_baseline", "BaselineAgent"]

BASELINE_CSV = Path(__file__).resolve().parent / "data" / "baseline" / "simple_baseline_traj.csv"
BASELINE_RATE_HZ = 20.0  # the trajectory's intended waypoint rate (Hauf et al.; the data set's README)


def load_baseline(path: str | Path = BASELINE_CSV) -> np.ndarray:
    """The baseline's waypoints, shape (20, 3), world frame (m); velocity columns are ignored."""
    d = np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64)
    return d[:, :3].copy()


class BaselineAgent:
    """Time-indexed open-loop waypoint follower of the baseline trajectory."""

    def __init__(self, interval_s: float, max_steps: int, act_lo: Sequence[float], act_hi: Sequence[float],
                 waypoints: np.ndarray | None = None, rate_hz: float = BASELINE_RATE_HZ,
                 to_action: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.waypoints = load_baseline() if waypoints is None else np.asarray(waypoints, dtype=np.float64)
        self.times = np.arange(len(self.waypoints)) / float(rate_hz)
        self.interval_s = float(interval_s)
        self.max_steps = int(max_steps)
        self.act_lo = np.asarray(act_lo, dtype=np.float64)
        self.act_hi = np.asarray(act_hi, dtype=np.float64)
        # the env's own waypoint -> action map (``PerchingEnv.waypoint_to_action``: with the offset
        # action the step from the waypoint flown last, so it must be asked right before each step);
        # without an env, the box map
        self.to_action = to_action

    @classmethod
    def for_env(cls, env: Any, **kw: Any) -> "BaselineAgent":
        base = env.unwrapped if hasattr(env, "unwrapped") else env
        return cls(base.interval, base.max_steps, base.act_lo, base.act_hi, to_action=base.waypoint_to_action, **kw)

    def start(self) -> np.ndarray:
        """Where the episode starts: the trajectory's first waypoint."""
        return self.waypoints[0].copy()

    def step_index(self, obs: np.ndarray) -> int:
        """The env step about to be taken (0-based), from the observation's eta."""
        return int(round(float(obs[4]) * self.max_steps))

    def waypoint_at(self, t: float) -> np.ndarray:
        """The trajectory at time t after the start (held at its end)."""
        return np.array([np.interp(t, self.times, self.waypoints[:, k]) for k in range(3)])

    def waypoint_for_step(self, j: int) -> np.ndarray:
        """The waypoint the env tracks during step j: the one due when step j ends."""
        return self.waypoint_at((j + 1) * self.interval_s)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        wp = self.waypoint_for_step(self.step_index(obs))
        if self.to_action is not None:
            return np.asarray(self.to_action(wp), dtype=np.float32)
        a = 2.0 * (wp - self.act_lo) / (self.act_hi - self.act_lo) - 1.0
        return np.clip(a, -1.0, 1.0).astype(np.float32)

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        """SB3's signature, so the baseline plugs in wherever a policy does."""
        return self(obs), None
