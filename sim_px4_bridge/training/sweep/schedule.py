"""Which (agent, cell) tasks a sweep runs, in which world, and resuming where it stopped.

Why this shape:

* **World**: the mission config (``--config``, default nominal) changed by ``--set`` exactly as
  perch-train's (``flightstack.core.overrides``: TOML values, unknown keys and out-of-range values
  refused before anything runs). A policy also flies with the [sim] ``--set`` values its training
  run recorded (``provenance.recorded_sets``: ``"sets"`` in its run card), so a model is not
  measured in a world whose numerics differ from the one it learnt in (e.g. without
  ``sim.tether_max_joint_rate_radps=60``); an explicit ``--set`` wins key by key, ``recorded=False``
  skips them, and what was applied is logged per agent and written into each cell's row
  (``sets``). The reference agents have no run record: they fly what ``--set`` says. For a
  like-for-like comparison of agents, give the same ``--set`` to all of them.
* **Resuming**: a cell's key names the agent, the cell, the episode count, the run signature (the
  sections of the effective config an episode reads, the env overrides, ``RECORD_VERSION``) and
  what the agent is (a policy file's content hash, a reference agent's revision); a restarted
  sweep skips the keys already in ``episodes.jsonl``.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path
from typing import Any, Callable

from flightstack.core.overrides import Sets, mission_config
from sim_px4_bridge.training.agents import REFERENCE_AGENTS
from sim_px4_bridge.training.provenance import recorded_sets
from sim_px4_bridge.training.sweep.executors import run_pool, run_ray
from sim_px4_bridge.training.sweep.grid import Cell
from sim_px4_bridge.training.sweep.store import EPISODES, ERRORS, TRAJECTORIES, append_jsonl, read_jsonl, summarise

__all__ = ["SIM_SECTIONS", "RECORD_VERSION", "signature", "agent_tag", "resolve_sets", "run_sweep"]

#: the config sections an episode reads: the world, and the flight stack's own approach, hold and
#: descent, which the env flies (its tracking lag, the wrapping hold, the descent check)
SIM_SECTIONS = ("vehicle", "tether", "weight", "branch", "sim", "start", "training", "mocap", "flight_volume", "px4",
                "approach", "wrapping", "descent")
# What an episode record means; bump it when a recorded value changes meaning, so a resumed sweep
# re-runs the cells recorded the old way. 2: a diverged episode's final_wraps / tether_contact are
# the last physical values (before: the wrap counter after the blow-up); episode_tether_m,
# episode_mass_kg and diverged_t per episode. 3: a path (offset) policy is flown at the step bounds it
# was trained with (``provenance.trained_task``), not the config's default.
RECORD_VERSION = 3


def signature(config: str | None, overrides: dict[str, Any], sets: Sets | None = None) -> str:
    """12 hex digits of what an episode's world is: a resumed sweep redoes a cell when it changes."""
    cfg = mission_config(config, sets)
    # only the sections the simulated episode reads (a field of another, the mavlink link's say,
    # must not make a resumed sweep redo its cells), and a --set that leaves the world as it was
    # does not either (the effective config is hashed). A code change is not in it: ``fresh``
    used = {k: repr(getattr(cfg, k, None)) for k in SIM_SECTIONS}
    blob = json.dumps({"config": used, "overrides": overrides, "record": RECORD_VERSION}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def agent_tag(spec: str) -> str:
    """What a cell's key says the agent is: a reference agent's revision, or a policy file's
    content (a retrained model under the same name is re-run)."""
    if spec in REFERENCE_AGENTS:
        return REFERENCE_AGENTS[spec].revision
    return "|" + hashlib.sha256(Path(spec).read_bytes()).hexdigest()[:12]


def resolve_sets(agents: dict[str, str], sets: Sets | None = None, config: str | None = None,
                 recorded: bool = True, log: Callable[[str], None] | None = None) -> dict[str, Sets]:
    """Each agent's config changes: its training run's recorded [sim] ``--set`` values, then ``sets``.

    An explicit ``--set`` wins key by key. Every agent's result is validated here as perch-train
    validates its own (``mission_config``: unknown keys and out-of-range values raise
    ``ConfigError``), before any worker starts. What was applied is logged per agent.
    """
    log = log or (lambda m: print(m, flush=True))
    explicit = {k: dict(v) for k, v in (sets or {}).items()}
    out: dict[str, Sets] = {}
    for name, spec in agents.items():
        rec, where = recorded_sets(spec) if recorded else ({}, None)
        eff = {k: dict(v) for k, v in rec.items()}
        for sec, kv in explicit.items():
            eff.setdefault(sec, {}).update(kv)
        if rec:
            items = [f"{sec}.{k}={v!r}" + (f" (--set wins: {explicit[sec][k]!r})" if k in explicit.get(sec, {}) else "")
                     for sec, kv in rec.items() for k, v in kv.items()]
            log(f"perch-sweep: {name}: training run's recorded overrides from {where}: {', '.join(items)}")
        elif recorded and where is not None:
            log(f"perch-sweep: {name}: no [sim] overrides recorded in {where}")
        elif recorded and spec not in REFERENCE_AGENTS:
            log(f"perch-sweep: {name}: no run record beside {spec}: no recorded overrides")
        if explicit:
            log(f"perch-sweep: {name}: --set " + ", ".join(f"{sec}.{k}={v!r}" for sec, kv in explicit.items()
                                                          for k, v in kv.items()))
        mission_config(config, eff)  # raises ConfigError naming the [section] key and range
        out[name] = eff
    return out


def run_sweep(agents: dict[str, str], cells: list[Cell], out_dir: str | Path, episodes: int = 5,
              config: str | None = None, overrides: dict[str, Any] | None = None, workers: int | None = None,
              ray_address: str | None = None, log: Callable[[str], None] | None = None,
              agent_sets: dict[str, Sets] | None = None, fresh: bool = False) -> list[dict]:
    """Run every (agent, cell) not already in ``out_dir/episodes.jsonl``; returns the summary table.

    ``agent_sets``: each agent's mission-config changes (``resolve_sets``; none: the config as is).
    ``fresh``: the folder's earlier records (episodes, errors, trajectories) are set aside, renamed
    with the time (``episodes.jsonl.<UTC time>.old``: a second fresh run keeps the first's), and
    every cell runs: what a re-run after a code change needs, since the signature sees the config
    only.
    """
    log = log or (lambda m: print(m, flush=True))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    overrides = dict(overrides or {})
    agent_sets = agent_sets or {}
    jl = out / EPISODES
    if fresh:
        stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
        for name in (EPISODES, ERRORS, TRAJECTORIES):
            if (out / name).exists():
                aside = out / f"{name}.{stamp}.old"
                if aside.exists():
                    raise FileExistsError(f"perch-sweep --fresh: {aside} exists already; nothing set aside")
                (out / name).rename(aside)
    done = {r["key"] for r in read_jsonl(jl)}
    tasks = []
    sigs = {}
    for name, spec in agents.items():
        sets = agent_sets.get(name) or {}
        sig = sigs[name] = signature(config, overrides, sets)
        ph = agent_tag(spec)
        for c in cells:
            key = f"{name}|{c.tether_m:.6f}|{c.mass_kg:.9f}|n{episodes}|{sig}{ph}"
            if key in done:
                continue
            tasks.append({"key": key, "agent": name, "spec": spec, "axis": c.axis, "tether_pct": c.tether_pct,
                          "mass_pct": c.mass_pct, "tether_m": c.tether_m, "mass_kg": c.mass_kg, "episodes": episodes,
                          "config": config, "sets": sets, "overrides": overrides, "signature": sig})
    total = len(agents) * len(cells)
    workers = workers or os.cpu_count() or 1
    sig_s = (next(iter(sigs.values())) if len(set(sigs.values())) == 1
             else ", ".join(f"{n} {s}" for n, s in sigs.items()))
    log(f"perch-sweep: {total} cells, {total - len(tasks)} already done, {len(tasks)} to run, {episodes} episodes each, "
        f"{'ray ' + ray_address if ray_address else f'{workers} processes'}, signature {sig_s}")
    t0 = time.perf_counter()
    n = [0]

    def on_result(r: dict) -> None:
        if "error" in r:
            append_jsonl(out / ERRORS, r)
            log(f"ERROR {r['agent']} L={r['tether_m']} m={r['mass_kg']}: {r['error']}")
            return
        append_jsonl(jl, r)
        n[0] += 1
        log(f"[{n[0]}/{len(tasks)}] {r['agent']} L={r['tether_m']:.3f} m={r['mass_kg'] * 1000:.3f} g: "
            f"strict {r['successes_strict']}/{r['episodes']} loose {r['successes_loose']}/{r['episodes']} "
            f"diverged {r['diverged']} ({r['wall_s']:.1f} s)")

    if tasks:
        if ray_address:
            run_ray(tasks, ray_address, workers, on_result)
        else:
            run_pool(tasks, workers, on_result)
    log(f"perch-sweep: ran {len(tasks)} cells in {time.perf_counter() - t0:.1f} s")
    return summarise(out)
