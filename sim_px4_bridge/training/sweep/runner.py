"""The sweep's unit of work: one episode, one (agent, cell), the agents' policies; what workers run.

Why this shape:

* **Fresh env per episode**: every episode of a cell runs in a new ``PerchingEnv``, so nothing
  carries over from one episode (or one worker's previous cell) to the next. What the episode's
  seed varies: the start position on the env's arc about the branch (``randomise_start``, as
  ``perch-eval``'s default). The baseline is an open-loop plan from its own fixed start
  (``baseline.py``), so its episodes are identical in this deterministic world.
* **Success** by both criteria of ``sim_px4_bridge.perch`` (strict: the env's own perch test;
  loose: the paper's). The loose criterion needs the weight-tether and weight-drone overlap at
  every control step: an ``EpisodeObserver`` of the one episode loop (``rollout``) sees every
  world step through the env's ``world_step_hook``; the env and the world are not changed.
* **The descent is always flown** (``check_descent``): the strict criterion is the physical perch,
  and each cell counts every sub-criterion apart (``on_bar``, ``clearance``, ``no_fouling``,
  ``descends``: episodes that passed it).
* **A diverged episode** ends there (failure), and its final w is the last physical one.
* **Plain dicts in and out** (``run_cell``), so a cell crosses processes and Ray unchanged.
"""

from __future__ import annotations

import math
import os
import time
import traceback
from pathlib import Path
from typing import Any, Callable

import numpy as np

from flightstack.core.overrides import Sets, mission_config
from sim_px4_bridge.perch import CRITERIA, EpisodeOutcome, loose_success, strict_success, weight_hits_drone, weight_hits_tether
from sim_px4_bridge.training.agents import BASELINE, RANDOM
from sim_px4_bridge.training.baseline import BaselineAgent
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.policies import load_policy, uniform_actions
from sim_px4_bridge.training.provenance import trained_task
from sim_px4_bridge.training.rollout import EpisodeObserver, Step, rollout
from sim_px4_bridge.training.sweep.grid import cell_config, episode_seed
from sim_px4_bridge.training.sweep.store import cell_criteria, merge_trajectories

__all__ = ["RANDOM_AGENT_STREAM", "agent_policy", "run_episode", "run_cell", "nominal_trajectories"]

RANDOM_AGENT_STREAM = 0x52414E44  # "RAND": the random agent's generator is its own, not the env's

_AGENT_CACHE: dict[str, Any] = {}


def agent_policy(spec: str, env: Any, seed: int = 0) -> tuple[Callable[[np.ndarray], np.ndarray], np.ndarray | None]:
    """``(obs -> action, fixed start or None)`` for ``baseline``, ``random`` or a policy file (cached per process).

    ``random``: uniform actions over the action box from a generator seeded by the episode's own
    seed, so its episodes, like every other agent's, do not depend on the worker or the order.
    The seed is tagged (``RANDOM_AGENT_STREAM``): ``default_rng(seed)`` alone is the very stream
    gymnasium's ``reset(seed=seed)`` gives the env, which draws the start (and any randomised
    tether and mass) from it, so the actions would replay those draws.
    Why it is an agent: in this world random waypoints wrap the tether in about half the
    episodes, so a sweep without it cannot say what an agent's range owes to the agent."""
    if spec == RANDOM:
        return uniform_actions(np.random.default_rng([seed, RANDOM_AGENT_STREAM])), None
    if spec == BASELINE:
        ag = BaselineAgent.for_env(env)
        return ag, ag.start()
    if spec not in _AGENT_CACHE:
        _AGENT_CACHE[spec] = load_policy(spec, env.config)
    return _AGENT_CACHE[spec], None


class _Probe(EpisodeObserver):
    """What one sweep episode records beyond the env's own report (see ``run_episode``)."""

    def __init__(self, record_every: int) -> None:
        self.record_every = int(record_every)
        self.diverged = False
        self.diverged_t: float | None = None
        self.hit_tether = False
        self.hit_drone = False
        self.path: list[list[float]] = []
        self.flown: dict[str, float] = {}
        self.physical = (0.0, False)

    def on_reset(self, env: Any, obs: np.ndarray, info: dict[str, Any]) -> None:
        cfg, world = env.config, env.world
        self._radii = (cfg.weight.radius_m, cfg.tether.radius_m, cfg.vehicle.body_half_extents_m)
        # what this episode's world is (the env may draw tether length and weight mass per episode)
        self.flown = {"episode_tether_m": round(float(world.config.tether.length_m), 6),
                      "episode_mass_kg": round(float(world.config.weight.mass_kg), 9)}
        self.physical = (float(world.wrap_counter.wraps), bool(world.wrap_counter.started))

    def on_world_step(self, env: Any, s: Any) -> None:
        world = env.world
        w_r, t_r, half = self._radii
        if s.diverged and not self.diverged:
            self.diverged = True
            self.diverged_t = round(float(s.t), 6)
        if world.wrap_counter.started and not self.diverged:
            if not self.hit_tether:
                self.hit_tether = weight_hits_tether(s.weight_pos, world.tether_points(), w_r, t_r)
            if not self.hit_drone:
                self.hit_drone = weight_hits_drone(s.weight_pos, s.drone_pos, s.drone_quat, half, w_r)
        if self.record_every and world.steps % self.record_every == 0:
            self.path.append([round(s.t, 5), *[round(x, 5) for x in s.drone_pos],
                              round(math.hypot(*s.drone_vel), 5), *[round(x, 5) for x in s.weight_pos]])

    def on_step(self, env: Any, step: Step) -> None:
        if not self.diverged:  # after a divergence the last physical outcome stays the one before it
            wc = env.world.wrap_counter
            self.physical = (float(wc.wraps), bool(wc.started))


def run_episode(env: Any, predict: Callable[[np.ndarray], np.ndarray], seed: int, start: np.ndarray | None = None,
                record_every: int = 0) -> dict[str, Any]:
    """One deterministic episode; its outcome, both criteria, and (``record_every`` > 0) the drone path.

    Every control step is looked at (``_Probe``, through the env's world-step hook): the
    ``diverged`` flag, the weight-tether / weight-drone overlap the loose criterion needs, and the
    path every ``record_every`` world steps.

    A diverged episode (``diverged`` true, ``diverged_t`` the world time of the flagged step)
    records the last physical outcome: ``final_wraps`` and ``tether_contact`` as they were at the
    end of the last env step before the one that diverged, the value the env reports
    (``info["wraps"]``) and perch-eval records, not the wrap counter's count after the blow-up (a
    non-physical weight jump). The world step right before the flag is no better: the energy
    audit (docs/world.md) sees energy made 4 to 13 ms before the flag, one world step is 4.2 ms.
    """
    probe = _Probe(record_every)
    opts = {"start": np.asarray(start, dtype=np.float64)} if start is not None else None
    ep = rollout(env, predict, seed=seed, options=opts, observer=probe)
    info = ep.info
    o = EpisodeOutcome(final_wraps=probe.physical[0], peak_wraps=float(info.get("peak_wraps", 0.0)),
                       tether_contact=probe.physical[1], collision=bool(info.get("collision", False)),
                       physics_fault=bool(info.get("physics_fault", False)), diverged=probe.diverged,
                       weight_hit_tether=probe.hit_tether, weight_hit_drone=probe.hit_drone,
                       **{k: info.get(k) for k in CRITERIA})
    rec = {"seed": seed, "start": [round(float(x), 4) for x in ep.reset_info["start"]], **probe.flown,
           "steps": len(ep), "return": ep.total_return, **o.to_dict(), "diverged_t": probe.diverged_t,
           "strict": strict_success(o), "loose": loose_success(o), "env_success": bool(info.get("success", False))}
    if record_every:
        rec["path"] = probe.path
    return rec


def run_cell(task: dict[str, Any]) -> dict[str, Any]:
    """All episodes of one (agent, cell); plain dicts in and out so it crosses processes and Ray.

    An exception is returned as ``{"error": ...}`` (logged, kept out of the results, so a resumed
    sweep tries the cell again) instead of stopping the whole sweep."""
    try:
        return _run_cell(task)
    except Exception as e:  # noqa: BLE001 - reported, never swallowed
        return {"key": task["key"], "agent": task["agent"], "tether_m": task["tether_m"], "mass_kg": task["mass_kg"],
                "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()}


def _run_cell(task: dict[str, Any]) -> dict[str, Any]:
    t0 = time.perf_counter()
    cfg = cell_config(mission_config(task.get("config"), task.get("sets")), task["tether_m"], task["mass_kg"])
    over = {"randomise_start": True, "randomise_tether": False, "randomise_mass": False, "check_descent": True,
            **trained_task(task["spec"]), **task.get("overrides", {})}
    episodes = []
    for k in range(int(task["episodes"])):
        env = PerchingEnv(cfg, training_overrides=over)  # fresh per episode: nothing carries over
        try:
            seed = episode_seed(task["agent"], task["tether_m"], task["mass_kg"], k)
            predict, start = agent_policy(task["spec"], env, seed)
            episodes.append({"k": k, **run_episode(env, predict, seed, start, int(task.get("record_every", 0)))})
        finally:
            env.close()
    out = {key: task[key] for key in ("key", "agent", "spec", "axis", "tether_pct", "mass_pct", "tether_m", "mass_kg",
                                      "episodes", "signature")}
    out["sets"] = task.get("sets") or {}  # the config changes this cell flew with (its world)
    out.update(successes_strict=sum(e["strict"] for e in episodes), successes_loose=sum(e["loose"] for e in episodes),
               diverged=sum(e["diverged"] for e in episodes), **cell_criteria(episodes), mean_final_wraps=float(np.mean([e["final_wraps"] for e in episodes])),
               wall_s=round(time.perf_counter() - t0, 3), pid=os.getpid(), per_episode=episodes)
    return out


def nominal_trajectories(agents: dict[str, str], out_dir: str | Path, config: str | None = None,
                         overrides: dict[str, Any] | None = None, record_every: int = 4,
                         agent_sets: dict[str, Sets] | None = None) -> list[dict]:
    """Each agent's nominal-cell episode from the nominal start (baseline: its own), path at 60 Hz;
    merged by agent into ``out_dir/trajectories.json``."""
    rows = []
    for name, spec in agents.items():
        sets = (agent_sets or {}).get(name) or {}
        env = PerchingEnv(mission_config(config, sets),
                          training_overrides={"randomise_start": False, **trained_task(spec), **(overrides or {})})
        try:
            seed = episode_seed(name, -1.0, -1.0, 0)
            predict, start = agent_policy(spec, env, seed)
            rec = run_episode(env, predict, seed, start, record_every)
        finally:
            env.close()
        rows.append({"agent": name, "spec": spec, "sets": sets, **rec})
    return merge_trajectories(Path(out_dir), rows)
