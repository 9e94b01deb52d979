"""``perch-sweep``: robustness sweeps over tether length and weight mass (issue 8).

    perch-sweep --agent baseline --agent random --agent sacfd_AA-=models/sacfd_AA-.zip [--episodes 5]
                [--out results/sweeps] [--workers N | --ray ADDRESS | --ray local]
                [--grid paper | --tether-pct -50,0,50 --mass-pct 0,100 [--full-grid]]
                [--set SECTION.KEY=VALUE ...] [--no-recorded-sets]
    perch-sweep --plot-only --out results/sweeps

Why this shape:

* **Grid** (the paper's): percentages of the nominal value in steps of 5 % from -100 % to +100 %,
  then +20 % steps beyond (``--tether-beyond-pct``, ``--mass-beyond-pct``). Each axis is swept
  on its own with the other at nominal (the paper's figure reads one range per axis; a full
  product would cost 45 x 51 cells per agent). A tether cannot be 0 m: the config's minimum is
  0.05 m (-95 %), so the tether axis starts at -95 %; a weight of 0 kg is clamped to the
  config's minimum (1e-5 kg, -99.9 %). The tether axis stops at +200 % by default: beyond about
  +215 % the weight would start below the floor (the drone starts 3.15 m up with the tether
  hanging straight down). ``--full-grid`` sweeps the product instead (the tests' 2 x 2).
* **Episodes** are seeded from (agent, cell, episode index) only (``episode_seed``), and every
  episode runs in a fresh env, so a result does not depend on the worker, the machine or the
  order. What the seed varies: the start position on the env's arc about the branch
  (``randomise_start``, as ``perch-eval``'s default). The baseline is an open-loop plan from its
  own fixed start (``baseline.py``), so its episodes are identical in this deterministic world.
* **World**: the mission config (``--config``, default nominal) changed by ``--set`` exactly as
  perch-train's (``train.parse_sets`` and ``train.mission_config``: TOML values, unknown keys and
  out-of-range values refused before anything runs); the grid is centred on the result's tether
  length and weight mass. A policy also flies with the [sim] ``--set`` values its training run
  recorded (``evaluate.recorded_sets``: ``"sets"`` in its ``<stem>.json`` card or ``run.json``),
  so a model is not measured in a world whose numerics differ from the one it learnt in (e.g.
  without ``sim.tether_max_joint_rate_radps=60``); an explicit ``--set`` wins key by key,
  ``--no-recorded-sets`` skips them, and what was applied is printed per agent and written into
  each cell's row (``sets``). The baseline has no run record: it flies what ``--set`` says. For
  a like-for-like comparison of agents, give the same ``--set`` to all of them.
* **Success** by both criteria of ``criteria.py`` (strict: the training issue's plus the world's
  ``diverged`` flag; loose: the paper's). An episode whose world diverges ends there (failure),
  and its final w is the last physical one (``run_episode``).
* **Results as they come**: each finished cell is one JSON line appended (and fsync'ed) to
  ``episodes.jsonl``; a restarted sweep reads it and skips the cells already there (same
  agent, cell, episodes and run signature); ``sweep.csv`` / ``sweep.json`` (one row per agent,
  tether length, weight mass) are rewritten from it at the end, then the figures.
* **Scale**: a local process pool (all cores by default) or Ray (``--ray local`` starts one in
  this process, ``--ray ADDRESS`` joins a cluster); the same ``run_cell`` runs in both.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from sim_px4_bridge.world.perching_world import tether_of_length
from sim_px4_bridge.training.criteria import (EpisodeOutcome, loose_success, strict_success, weight_hits_drone,
                                              weight_hits_tether)

__all__ = ["paper_percents", "Cell", "build_cells", "episode_seed", "run_episode", "run_cell", "run_sweep",
           "resolve_sets", "summarise", "promising_range", "main"]

PROMISING = 0.8  # the paper's ">= 4 of 5 episodes"
TETHER_MIN_M = 0.05  # TetherConfig.length_m's range minimum
MASS_MIN_KG = 1e-5  # WeightConfig.mass_kg's range minimum


# ---- grid ------------------------------------------------------------------------------------
def paper_percents(beyond_max_pct: float, lo_pct: float = -100.0) -> list[float]:
    """-100..+100 % in 5 % steps, then +20 % steps up to ``beyond_max_pct``."""
    vals = [float(p) for p in range(-100, 101, 5) if p >= lo_pct - 1e-9]
    p = 120.0
    while p <= beyond_max_pct + 1e-9:
        vals.append(p)
        p += 20.0
    return vals


@dataclass(frozen=True)
class Cell:
    """One (tether length, weight mass) pair of the grid, as percentages and values."""

    axis: str  # "tether", "mass", "nominal" or "grid" (full product)
    tether_pct: float
    mass_pct: float
    tether_m: float
    mass_kg: float


def _cell(axis: str, tp: float, mp: float, L0: float, m0: float) -> Cell:
    L = max(TETHER_MIN_M, round(L0 * (1.0 + tp / 100.0), 6))
    m = max(MASS_MIN_KG, round(m0 * (1.0 + mp / 100.0), 9))
    return Cell(axis, float(tp), float(mp), L, m)


def build_cells(L0: float, m0: float, tether_pct: Iterable[float], mass_pct: Iterable[float],
                full: bool = False) -> list[Cell]:
    """The sweep's cells: each axis at the other's nominal (one shared nominal cell), or the product."""
    tp, mp = list(tether_pct), list(mass_pct)
    cells: list[Cell] = []
    if full:
        cells = [_cell("grid", a, b, L0, m0) for a in tp for b in mp]
    else:
        cells.append(_cell("nominal", 0.0, 0.0, L0, m0))
        cells += [_cell("tether", a, 0.0, L0, m0) for a in tp if a != 0.0]
        cells += [_cell("mass", 0.0, b, L0, m0) for b in mp if b != 0.0]
    seen, out = set(), []
    for c in cells:  # clamping can map two percentages to one value: keep the first
        k = (c.tether_m, c.mass_kg)
        if k not in seen:
            seen.add(k)
            out.append(c)
    return out


def episode_seed(agent: str, tether_m: float, mass_kg: float, k: int) -> int:
    """A 31-bit seed from (agent, cell, episode index) alone."""
    h = hashlib.sha256(f"{agent}|{tether_m:.6f}|{mass_kg:.9f}|{k}".encode()).digest()
    return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


# ---- agents ------------------------------------------------------------------------------------
_AGENT_CACHE: dict[str, Any] = {}


# agents that are not a policy file, and what each adds to a cell's key (a changed agent re-runs on resume)
BUILTIN_KEYS = {"baseline": "", "random": "|uniform2"}
BUILTIN_AGENTS = tuple(BUILTIN_KEYS)
RANDOM_AGENT_STREAM = 0x52414E44  # "RAND": the random agent's generator is its own, not the env's


def _predictor(spec: str, env: Any, seed: int = 0) -> tuple[Callable[[np.ndarray], np.ndarray], np.ndarray | None]:
    """``(obs -> action, fixed start or None)`` for ``baseline``, ``random`` or a policy file (cached per process).

    ``random``: uniform actions over the action box from a generator seeded by the episode's own
    seed, so its episodes, like every other agent's, do not depend on the worker or the order.
    The seed is tagged (``RANDOM_AGENT_STREAM``): ``default_rng(seed)`` alone is the very stream
    gymnasium's ``reset(seed=seed)`` gives the env, which draws the start (and any randomised
    tether and mass) from it, so the actions would replay those draws.
    Why it is an agent: in this world random waypoints wrap the tether in about half the
    episodes, so a sweep without it cannot say what an agent's range owes to the agent."""
    if spec == "random":
        from sim_px4_bridge.training.evaluate import uniform_actions

        return uniform_actions(np.random.default_rng([seed, RANDOM_AGENT_STREAM])), None
    if spec == "baseline":
        from sim_px4_bridge.training.baseline import BaselineAgent

        ag = BaselineAgent.for_env(env)
        return ag, ag.start()
    if spec not in _AGENT_CACHE:
        from sim_px4_bridge.training.evaluate import load_policy  # the training worker's loader

        _AGENT_CACHE[spec] = load_policy(spec, env.config)
    return _AGENT_CACHE[spec], None


# ---- one episode -------------------------------------------------------------------------------
def run_episode(env: Any, predict: Callable[[np.ndarray], np.ndarray], seed: int, start: np.ndarray | None = None,
                record_every: int = 0) -> dict[str, Any]:
    """One deterministic episode; its outcome, both criteria, and (``record_every`` > 0) the drone path.

    The world's ``step`` is wrapped on this env instance to look at every control step: the
    ``diverged`` flag, the weight-tether / weight-drone overlap the loose criterion needs, and the
    path. The env itself is not changed.

    A diverged episode (``diverged`` true, ``diverged_t`` the world time of the flagged step)
    records the last physical outcome: ``final_wraps`` and ``tether_contact`` as they were at the
    end of the last env step before the one that diverged, the value the env reports
    (``info["wraps"]``) and perch-eval records, not the wrap counter's count after the blow-up (a
    non-physical weight jump). The world step right before the flag is no better: the energy
    audit (docs/world.md) sees energy made 4 to 13 ms before the flag, one world step is 4.2 ms.
    """
    world = env.world
    cfg = env.config
    w_r, t_r, half = cfg.weight.radius_m, cfg.tether.radius_m, cfg.vehicle.body_half_extents_m
    flags: dict[str, Any] = {"diverged": False, "hit_tether": False, "hit_drone": False, "diverged_t": None}
    path: list[list[float]] = []
    own = "step" in vars(world)  # someone else's wrapper on this instance: put it back afterwards
    orig = world.step

    def probed(n: int = 1):
        s = orig(n)
        if s.diverged and not flags["diverged"]:
            flags["diverged"] = True
            flags["diverged_t"] = round(float(s.t), 6)
        if world.wrap_counter.started and not flags["diverged"]:
            if not flags["hit_tether"]:
                flags["hit_tether"] = weight_hits_tether(s.weight_pos, world.tether_points(), w_r, t_r)
            if not flags["hit_drone"]:
                flags["hit_drone"] = weight_hits_drone(s.weight_pos, s.drone_pos, s.drone_quat, half, w_r)
        if record_every and world.steps % record_every == 0:
            path.append([round(s.t, 5), *[round(x, 5) for x in s.drone_pos],
                         round(math.hypot(*s.drone_vel), 5), *[round(x, 5) for x in s.weight_pos]])
        return s

    world.step = probed  # type: ignore[method-assign]
    try:
        opts = {"start": np.asarray(start, dtype=np.float64)} if start is not None else None
        obs, info0 = env.reset(seed=seed, options=opts)
        # what this episode's world is (the env may draw tether length and weight mass per episode)
        flown = {"episode_tether_m": round(float(world.config.tether.length_m), 6),
                 "episode_mass_kg": round(float(world.config.weight.mass_kg), 9)}
        total, steps, info = 0.0, 0, {}
        physical = (float(world.wrap_counter.wraps), bool(world.wrap_counter.started))
        while True:
            obs, r, te, tr, info = env.step(predict(obs))
            total += float(r)
            steps += 1
            if flags["diverged"]:
                break  # the last physical outcome stays the one before this step
            physical = (float(world.wrap_counter.wraps), bool(world.wrap_counter.started))
            if te or tr:
                break
    finally:
        if own:
            world.step = orig  # type: ignore[method-assign]
        else:
            del world.step  # back to the class's method
    o = EpisodeOutcome(final_wraps=physical[0], peak_wraps=float(info.get("peak_wraps", 0.0)),
                       tether_contact=physical[1], collision=bool(info.get("collision", False)),
                       physics_fault=bool(info.get("physics_fault", False)), diverged=flags["diverged"],
                       weight_hit_tether=flags["hit_tether"], weight_hit_drone=flags["hit_drone"])
    rec = {"seed": seed, "start": [round(float(x), 4) for x in info0["start"]], **flown, "steps": steps,
           "return": total, **o.to_dict(), "diverged_t": flags["diverged_t"], "strict": strict_success(o),
           "loose": loose_success(o), "env_success": bool(info.get("success", False))}
    if record_every:
        rec["path"] = path
    return rec


# ---- one cell (the unit of work, of results and of resuming) ----------------------------------
def cell_config(base: Any, tether_m: float, mass_kg: float) -> Any:
    """The mission config of a cell (the tether's discretisation: ``world.tether_of_length``)."""
    return base.replace(tether=tether_of_length(base, tether_m), weight={"mass_kg": mass_kg})


def run_cell(task: dict[str, Any]) -> dict[str, Any]:
    """All episodes of one (agent, cell); plain dicts in and out so it crosses processes and Ray.

    An exception is returned as ``{"error": ...}`` (logged, kept out of the results, so a resumed
    sweep tries the cell again) instead of stopping the whole sweep."""
    try:
        return _run_cell(task)
    except Exception as e:  # noqa: BLE001 - reported, never swallowed
        import traceback

        return {"key": task["key"], "agent": task["agent"], "tether_m": task["tether_m"], "mass_kg": task["mass_kg"],
                "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()}


def _run_cell(task: dict[str, Any]) -> dict[str, Any]:
    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.train import mission_config

    t0 = time.perf_counter()
    cfg = cell_config(mission_config(task.get("config"), task.get("sets")), task["tether_m"], task["mass_kg"])
    over = {"randomise_start": True, "randomise_tether": False, "randomise_mass": False, **task.get("overrides", {})}
    episodes = []
    for k in range(int(task["episodes"])):
        env = PerchingEnv(cfg, training_overrides=over)  # fresh per episode: nothing carries over
        try:
            seed = episode_seed(task["agent"], task["tether_m"], task["mass_kg"], k)
            predict, start = _predictor(task["spec"], env, seed)
            episodes.append({"k": k, **run_episode(env, predict, seed, start, int(task.get("record_every", 0)))})
        finally:
            env.close()
    out = {key: task[key] for key in ("key", "agent", "spec", "axis", "tether_pct", "mass_pct", "tether_m", "mass_kg",
                                      "episodes", "signature")}
    out["sets"] = task.get("sets") or {}  # the config changes this cell flew with (its world)
    out.update(successes_strict=sum(e["strict"] for e in episodes), successes_loose=sum(e["loose"] for e in episodes),
               diverged=sum(e["diverged"] for e in episodes), mean_final_wraps=float(np.mean([e["final_wraps"] for e in episodes])),
               wall_s=round(time.perf_counter() - t0, 3), pid=os.getpid(), per_episode=episodes)
    return out


# ---- executors --------------------------------------------------------------------------------
def _run_pool(tasks: list[dict], workers: int, on_result: Callable[[dict], None]) -> None:
    import multiprocessing as mp

    if workers <= 1:
        for t in tasks:
            on_result(run_cell(t))
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
        futs = [ex.submit(run_cell, t) for t in tasks]
        for f in as_completed(futs):
            on_result(f.result())  # run_cell catches its own errors: a failed cell never stops the sweep


def _run_ray(tasks: list[dict], address: str, workers: int, on_result: Callable[[dict], None]) -> None:
    import ray

    started = False
    if not ray.is_initialized():
        if address == "local":
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False,
                     configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1)(run_cell)
        pending = [remote.remote(t) for t in tasks]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for d in done:
                on_result(ray.get(d))
    finally:
        if started:
            ray.shutdown()


# ---- results ----------------------------------------------------------------------------------
def _read_jsonl(path: Path) -> list[dict]:
    """Complete lines only: a sweep killed mid-write leaves at most one torn last line."""
    rows = []
    if path.exists():
        with open(path) as f:
            for line in f:
                try:
                    rows.append(json.loads(line))
                except json.JSONDecodeError:
                    continue
    return rows


def _append_jsonl(path: Path, row: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(row, separators=(",", ":")) + "\n")
        f.flush()
        os.fsync(f.fileno())


SUMMARY_FIELDS = ["agent", "axis", "tether_pct", "mass_pct", "tether_m", "mass_kg", "episodes", "successes_strict",
                  "successes_loose", "diverged", "mean_final_wraps"]


def summarise(out_dir: Path) -> list[dict]:
    """``sweep.csv`` and ``sweep.json`` from ``episodes.jsonl``: one row per agent, tether, mass (latest kept)."""
    rows = {}
    fields = EpisodeOutcome.__dataclass_fields__
    for r in _read_jsonl(out_dir / "episodes.jsonl"):
        # the criteria are re-applied to the recorded outcomes, so a summary always uses criteria.py's rules
        outs = [EpisodeOutcome(**{k: e[k] for k in fields}) for e in r["per_episode"]]
        r["successes_strict"] = sum(strict_success(o) for o in outs)
        r["successes_loose"] = sum(loose_success(o) for o in outs)
        rows[(r["agent"], r["tether_m"], r["mass_kg"])] = {k: r[k] for k in SUMMARY_FIELDS}
    order = {"nominal": 0, "tether": 1, "mass": 2, "grid": 3}
    table = sorted(rows.values(), key=lambda r: (r["agent"], order.get(r["axis"], 9), r["tether_pct"], r["mass_pct"]))
    with open(out_dir / "sweep.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SUMMARY_FIELDS)
        w.writeheader()
        w.writerows(table)
    (out_dir / "sweep.json").write_text(json.dumps(table, indent=1) + "\n")
    return table


def promising_range(table: list[dict], agent: str, axis: str, key: str = "successes_strict") -> dict[str, Any]:
    """Percentages of one axis where >= 80 % of episodes succeed; the contiguous run around nominal."""
    pk = "tether_pct" if axis == "tether" else "mass_pct"
    rows = [r for r in table if r["agent"] == agent and (r["axis"] in (axis, "nominal"))]
    rows.sort(key=lambda r: r[pk])
    ok = [(r[pk], r[key] >= PROMISING * r["episodes"]) for r in rows]
    cells = [p for p, good in ok if good]
    lo = hi = None
    i0 = next((i for i, (p, _) in enumerate(ok) if p == 0.0), None)
    if i0 is not None and ok[i0][1]:
        a = b = i0
        while a > 0 and ok[a - 1][1]:
            a -= 1
        while b < len(ok) - 1 and ok[b + 1][1]:
            b += 1
        lo, hi = ok[a][0], ok[b][0]
    return {"agent": agent, "axis": axis, "criterion": key, "contiguous": [lo, hi], "promising_cells": cells,
            "tested": [p for p, _ in ok]}


# ---- the sweep --------------------------------------------------------------------------------
SIM_SECTIONS = ("vehicle", "tether", "weight", "branch", "sim", "start", "training", "mocap", "flight_volume", "px4")
# What an episode record means; bump it when a recorded value changes meaning, so a resumed sweep
# re-runs the cells recorded the old way. 2: a diverged episode's final_wraps / tether_contact are
# the last physical values (before: the wrap counter after the blow-up); episode_tether_m,
# episode_mass_kg and diverged_t per episode.
RECORD_VERSION = 2


def _signature(config: str | None, overrides: dict[str, Any], sets: dict[str, dict[str, Any]] | None = None) -> str:
    from sim_px4_bridge.training.train import mission_config

    cfg = mission_config(config, sets)
    # only the sections the simulated episode reads: a field added to the flight stack's own
    # sections (approach, wrapping, descent, ...) must not make a resumed sweep redo its cells,
    # and a --set that leaves the world as it was does not either (the effective config is hashed)
    used = {k: repr(getattr(cfg, k, None)) for k in SIM_SECTIONS}
    blob = json.dumps({"config": used, "overrides": overrides, "record": RECORD_VERSION}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def resolve_sets(agents: dict[str, str], sets: dict[str, dict[str, Any]] | None = None, config: str | None = None,
                 recorded: bool = True, log: Callable[[str], None] | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    """Each agent's config changes: its training run's recorded [sim] ``--set`` values, then ``sets``.

    An explicit ``--set`` wins key by key. Every agent's result is validated here as perch-train
    validates its own (``train.mission_config``: unknown keys and out-of-range values raise
    ``ConfigError``), before any worker starts. What was applied is logged per agent.
    """
    from sim_px4_bridge.training.evaluate import recorded_sets
    from sim_px4_bridge.training.train import mission_config

    log = log or (lambda m: print(m, flush=True))
    explicit = {k: dict(v) for k, v in (sets or {}).items()}
    out: dict[str, dict[str, dict[str, Any]]] = {}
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
        elif recorded and spec not in BUILTIN_AGENTS:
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
              agent_sets: dict[str, dict[str, dict[str, Any]]] | None = None) -> list[dict]:
    """Run every (agent, cell) not already in ``out_dir/episodes.jsonl``; returns the summary table.

    ``agent_sets``: each agent's mission-config changes (``resolve_sets``; none: the config as is).
    """
    log = log or (lambda m: print(m, flush=True))
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    overrides = dict(overrides or {})
    agent_sets = agent_sets or {}
    jl = out / "episodes.jsonl"
    done = {r["key"] for r in _read_jsonl(jl)}
    tasks = []
    sigs = {}
    for name, spec in agents.items():
        sets = agent_sets.get(name) or {}
        sig = sigs[name] = _signature(config, overrides, sets)
        # a policy's key names its file's content: a retrained model under the same name is re-run
        ph = BUILTIN_KEYS[spec] if spec in BUILTIN_AGENTS else "|" + hashlib.sha256(Path(spec).read_bytes()).hexdigest()[:12]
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
            _append_jsonl(out / "errors.jsonl", r)
            log(f"ERROR {r['agent']} L={r['tether_m']} m={r['mass_kg']}: {r['error']}")
            return
        _append_jsonl(jl, r)
        n[0] += 1
        log(f"[{n[0]}/{len(tasks)}] {r['agent']} L={r['tether_m']:.3f} m={r['mass_kg'] * 1000:.3f} g: "
            f"strict {r['successes_strict']}/{r['episodes']} loose {r['successes_loose']}/{r['episodes']} "
            f"diverged {r['diverged']} ({r['wall_s']:.1f} s)")

    if tasks:
        if ray_address:
            _run_ray(tasks, ray_address, workers, on_result)
        else:
            _run_pool(tasks, workers, on_result)
    log(f"perch-sweep: ran {len(tasks)} cells in {time.perf_counter() - t0:.1f} s")
    return summarise(out)


def nominal_trajectories(agents: dict[str, str], out_dir: str | Path, config: str | None = None,
                         overrides: dict[str, Any] | None = None, record_every: int = 4,
                         agent_sets: dict[str, dict[str, dict[str, Any]]] | None = None) -> list[dict]:
    """Each agent's nominal-cell episode from the nominal start (baseline: its own), path at 60 Hz."""
    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.train import mission_config

    out = Path(out_dir)
    rows = []
    for name, spec in agents.items():
        sets = (agent_sets or {}).get(name) or {}
        env = PerchingEnv(mission_config(config, sets),
                          training_overrides={"randomise_start": False, **(overrides or {})})
        try:
            seed = episode_seed(name, -1.0, -1.0, 0)
            predict, start = _predictor(spec, env, seed)
            rec = run_episode(env, predict, seed, start, record_every)
        finally:
            env.close()
        rows.append({"agent": name, "spec": spec, "sets": sets, **rec})
    path = out / "trajectories.json"
    # merge by agent: a later sweep of other agents keeps the earlier agents' trajectories
    old = json.loads(path.read_text()) if path.exists() else []
    names = {r["agent"] for r in rows}
    merged = sorted([r for r in old if r["agent"] not in names] + rows, key=lambda r: r["agent"])
    with open(path, "w") as f:
        json.dump(merged, f)
    return merged


# ---- figures ----------------------------------------------------------------------------------
def make_figures(out_dir: str | Path) -> list[str]:
    """Promising-range bars, success heatmaps per axis, velocity-magnitude trajectories."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    table = json.loads((out / "sweep.json").read_text())
    agents = sorted({r["agent"] for r in table})
    files = []
    ranges = []
    # 1. promising range per agent and axis (strict solid, loose light), as the paper's figure
    fig, axs = plt.subplots(1, 2, figsize=(11, 0.6 * len(agents) + 1.8))
    for ax, axis in zip(axs, ("tether", "mass")):
        labelled: set[str] = set()  # the legend names each criterion at its first bar, whichever agent has it
        for i, a in enumerate(agents):
            for key, off, col in (("successes_strict", -0.17, "tab:blue"), ("successes_loose", 0.17, "tab:orange")):
                pr = promising_range(table, a, axis, key)
                ranges.append(pr)
                if pr["contiguous"][0] is not None:
                    lo, hi = pr["contiguous"]
                    ax.barh(i + off, max(hi - lo, 2.0), left=lo - (1.0 if hi == lo else 0.0), height=0.3, color=col,
                            label=None if key in labelled else ("strict" if key.endswith("strict") else "loose (paper)"))
                    labelled.add(key)
                other = [p for p in pr["promising_cells"] if pr["contiguous"][0] is None or not (pr["contiguous"][0] <= p <= pr["contiguous"][1])]
                ax.plot(other, [i + off] * len(other), "|", color=col, ms=8)
                if pr["tested"]:
                    ax.plot([min(pr["tested"]), max(pr["tested"])], [i + off] * 2, ":", color="0.6", lw=0.8)
        ax.axvline(0.0, color="k", lw=0.6)
        ax.set_yticks(range(len(agents)), agents)
        ax.set_xlabel(f"{'tether length' if axis == 'tether' else 'weight mass'} (% of nominal)")
        ax.set_title(f"promising range (>= 4/5), {axis}")
    legend = {lab: h for ax in axs for h, lab in zip(*ax.get_legend_handles_labels())}  # a criterion may have bars on one axis only
    if legend:
        axs[0].legend(list(legend.values()), list(legend.keys()), loc="lower right", fontsize=8)
    fig.tight_layout()
    f1 = out / "promising_range.png"
    fig.savefig(f1, dpi=120)
    plt.close(fig)
    files.append(str(f1))
    (out / "promising_ranges.json").write_text(json.dumps(ranges, indent=1) + "\n")
    # 2. success heatmaps: rows agents, columns the axis' percentages, both criteria
    fig, axs = plt.subplots(3, 2, figsize=(14, 3 * (0.45 * len(agents) + 1.2)), squeeze=False, constrained_layout=True)
    for col, axis in enumerate(("tether", "mass")):
        pk = "tether_pct" if axis == "tether" else "mass_pct"
        pcts = sorted({r[pk] for r in table if r["axis"] in (axis, "nominal")})
        for row, key in enumerate(("successes_strict", "successes_loose", "diverged")):
            m = np.full((len(agents), max(1, len(pcts))), np.nan)
            for r in table:
                if r["axis"] in (axis, "nominal") and r[pk] in pcts:
                    m[agents.index(r["agent"]), pcts.index(r[pk])] = r[key] / r["episodes"]
            ax = axs[row][col]
            im = ax.imshow(m, aspect="auto", cmap="viridis", vmin=0, vmax=1, interpolation="nearest")
            ax.set_yticks(range(len(agents)), agents)
            step = max(1, len(pcts) // 12)
            ax.set_xticks(range(0, len(pcts), step), [f"{p:g}" for p in pcts[::step]], fontsize=7)
            ax.set_xlabel(f"{axis} (% of nominal)")
            what = ("success rate, strict", "success rate, loose (paper)", "diverged world (fraction of episodes)")[row]
            ax.set_title(f"{what}, {axis} axis", fontsize=10)
    fig.colorbar(im, ax=axs, shrink=0.6, label="fraction of episodes")
    f2 = out / "success_heatmap.png"
    fig.savefig(f2, dpi=120)
    plt.close(fig)
    files.append(str(f2))
    # 3. velocity magnitude along each agent's nominal trajectory (x-z plane)
    tj = out / "trajectories.json"
    if tj.exists():
        trs = json.loads(tj.read_text())
        fig, axs = plt.subplots(1, len(trs), figsize=(4.2 * len(trs), 3.8), squeeze=False)
        sc = None
        vmax = max((max(p[4] for p in t["path"]) for t in trs if t["path"]), default=1.0)
        for ax, t in zip(axs[0], trs):
            p = np.array(t["path"]) if t["path"] else np.zeros((0, 8))
            if len(p):
                sc = ax.scatter(p[:, 1], p[:, 3], c=p[:, 4], s=4, cmap="plasma", vmin=0, vmax=vmax)
                ax.plot(p[:, 5], p[:, 7], color="0.7", lw=0.6)
            ax.plot([0], [2.7], "ko", ms=4)
            ax.set_aspect("equal")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("z (m)")
            ax.set_title(f"{t['agent']}: w={t['final_wraps']:.2f} {'ok' if t['strict'] else 'fail'}"
                         f"{' diverged' if t['diverged'] else ''}", fontsize=9)
        if sc is not None:
            fig.colorbar(sc, ax=axs, shrink=0.8, label="drone speed (m/s)")
        f3 = out / "velocity_heatmap.png"
        fig.savefig(f3, dpi=120)
        plt.close(fig)
        files.append(str(f3))
    return files


# ---- command ----------------------------------------------------------------------------------
def _pcts(s: str) -> list[float]:
    return [float(x) for x in s.split(",") if x.strip()]


def _agents(specs: list[str]) -> dict[str, str]:
    out = {}
    for s in specs:
        if "=" in s:
            name, path = s.split("=", 1)
        elif s in BUILTIN_AGENTS:
            name, path = s, s
        else:
            name, path = Path(s).stem, s
        out[name] = path
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="perch-sweep", description=__doc__.split("\n")[0])
    ap.add_argument("--agent", action="append", default=[], help="baseline, random (seeded uniform actions), PATH (.zip/.onnx) or NAME=PATH; repeatable")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--out", default="results/sweeps")
    ap.add_argument("--config", default=None, help="mission TOML (default nominal)")
    ap.add_argument("--workers", type=int, default=None, help="process pool size (default: all cores)")
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="run on Ray: a cluster address, or 'local'")
    ap.add_argument("--tether-pct", type=_pcts, default=None, help="comma list (default: the paper's grid)")
    ap.add_argument("--mass-pct", type=_pcts, default=None)
    ap.add_argument("--tether-beyond-pct", type=float, default=200.0)
    ap.add_argument("--mass-beyond-pct", type=float, default=300.0)
    ap.add_argument("--full-grid", action="store_true", help="the product of both axes instead of one axis at a time")
    ap.add_argument("--max-steps", type=int, default=None, help="override the env's episode length (tests)")
    ap.add_argument("--training", action="append", default=[], metavar="KEY=VALUE",
                    help="override a [training] value of the env for every episode (JSON value), repeatable")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="change a mission-config value for every agent (repeatable), as perch-train --set; "
                         "wins over a model's recorded [sim] overrides")
    ap.add_argument("--no-recorded-sets", action="store_true",
                    help="do not apply the [sim] --set values recorded in each model's training run record")
    ap.add_argument("--no-trajectories", action="store_true")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--plot-only", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if a.plot_only:
        summarise(out)
        for f in make_figures(out):
            print(f)
        return 0
    if not a.agent:
        ap.error("at least one --agent")
    from flightstack.core.errors import ConfigError
    from sim_px4_bridge.training.train import mission_config, parse_sets

    agents = _agents(a.agent)
    sets = parse_sets(a.set)
    overrides: dict[str, Any] = {"max_steps": a.max_steps} if a.max_steps else {}
    for kv in a.training:
        k, _, v = kv.partition("=")
        overrides[k.strip()] = json.loads(v)
    try:  # every change is checked here, before a worker starts (as perch-train checks its own)
        cfg = mission_config(a.config, sets)  # the grid is centred on the --set tether and weight
        mission_config(a.config, sets, overrides)
        agent_sets = resolve_sets(agents, sets, a.config, recorded=not a.no_recorded_sets)
    except ConfigError as e:
        raise SystemExit(f"perch-sweep: {e}") from None
    L0, m0 = cfg.tether.length_m, cfg.weight.mass_kg
    tp = a.tether_pct if a.tether_pct is not None else paper_percents(a.tether_beyond_pct, lo_pct=-95.0)
    mp = a.mass_pct if a.mass_pct is not None else paper_percents(a.mass_beyond_pct)
    cells = build_cells(L0, m0, tp, mp, full=a.full_grid)
    t0 = time.perf_counter()
    table = run_sweep(agents, cells, out, a.episodes, a.config, overrides, a.workers, a.ray, agent_sets=agent_sets)
    wall = time.perf_counter() - t0
    if not a.no_trajectories:
        nominal_trajectories(agents, out, a.config, overrides, agent_sets=agent_sets)
    if not a.no_plot:
        make_figures(out)
    print(json.dumps({"cells": len(table), "agents": sorted(agents), "episodes": a.episodes, "wall_s": round(wall, 1),
                      "workers": a.workers or os.cpu_count(), "ray": a.ray, "out": str(out),
                      "sets": {n: v for n, v in agent_sets.items() if v}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
