"""``perch-campaign``: the paper's agent comparison in one command, every agent on every seed.

    perch-campaign [--agents sac sacfd_A sacfd_AA- sacfd_AA-F] [--seeds 0 1 2] [--timesteps 40000]
                   [--workers N | --ray ADDRESS | --ray local] [--out runs/campaign] [-- PERCH-TRAIN OPTIONS]

Why a command and not a loop in a shell script: the runs are independent processes (one
``perch-train`` each, one core each), so they go through the sweep's executors (a local process
pool by default, Ray with ``--ray``) and a campaign is resumable: a run whose ``run.json`` says
it finished is not trained again. Each run's log is ``OUT/<agent>_s<seed>.log``; a line is printed
as each run finishes, with a count of what is left (the progress).

At the end (and with ``--plot-only``) it reads every run's ``evaluations.npz`` (validation under
the perch definition, the descent flown: ``perch-train``'s evaluation) and draws the paper's
training-performance figure: validation success rate and mean reward against timesteps, one line
per agent (the mean over seeds) with a band from the lowest to the highest seed, all agents on one
figure (``OUT/training_curves.png``); ``OUT/campaign.json`` holds the command, every run's best
and final numbers and the curves' means.

Runs are queued agent by agent in the order given (``sacfd_AA-``, the bundled policy's agent,
first by default), so a campaign cut short still has its most wanted runs.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from flightstack.core.cli_errors import run_cli
from flightstack.core.errors import ConfigError
from flightstack.core.overrides import mission_config, parse_sets
from sim_px4_bridge.training.agents import AGENTS
from sim_px4_bridge.training.provenance import command_line, utc_now

__all__ = ["DEFAULT_AGENTS", "TRAIN_DEFAULTS", "run_one", "collect", "plot", "main"]

DEFAULT_AGENTS = ("sacfd_AA-", "sac", "sacfd_A", "sacfd_AA-F")
#: perch-train options every run gets unless the user passes their own after ``--``
TRAIN_DEFAULTS = ("--train-freq", "1", "--pretrain-steps", "2000", "--learning-starts", "1000", "--eval-freq", "2500",
                  "--eval-episodes", "10", "--checkpoint-freq", "1000000", "--no-progress")


def _run_dir(out: Path, agent: str, seed: int) -> Path:
    return out / f"{agent}_s{seed}"


def finished(run_dir: Path) -> bool:
    """A run is done when its ``run.json`` records a finish time."""
    p = run_dir / "run.json"
    if not p.is_file():
        return False
    try:
        return bool(json.loads(p.read_text()).get("finished_utc"))
    except json.JSONDecodeError:
        return False


def _merged(extra: Sequence[str]) -> list[str]:
    """The defaults with the user's options after them (a later option wins in argparse)."""
    return list(TRAIN_DEFAULTS) + list(extra)


def _bad_train_args(extra: Sequence[str]) -> str | None:
    """What is wrong with the perch-train options after ``--`` that every run would fail on (its
    ``--config`` and ``--set``s, read as perch-train reads them), or None."""
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", action="append", default=[])
    known, _rest = ap.parse_known_args(list(extra))
    try:
        mission_config(known.config, parse_sets(known.set))
    except (ConfigError, OSError, ValueError) as exc:
        return f"{'--config ' + str(known.config) if known.config else '--set'}: {exc}".replace("\n", " ")
    return None


def run_one(task: dict[str, Any]) -> dict[str, Any]:
    """Train one (agent, seed) in a ``perch-train`` process of its own; never raises (a failed run
    is reported, the campaign goes on). Module level, so a process pool and Ray can run it."""
    out = Path(task["out"])
    d = _run_dir(out, task["agent"], task["seed"])
    t0 = time.time()
    argv = [sys.executable, "-m", "sim_px4_bridge.training.train", "--agent", task["agent"], "--seed", str(task["seed"]),
            "--timesteps", str(task["timesteps"]), "--out", str(d), *task["train_args"]]
    with open(out / f"{task['agent']}_s{task['seed']}.log", "w") as log:
        rc = subprocess.run(argv, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "OMP_NUM_THREADS": "1"}).returncode
    return {"agent": task["agent"], "seed": task["seed"], "rc": rc, "wall_s": time.time() - t0, "dir": str(d)}


def collect(out: Path, agents: Sequence[str], seeds: Sequence[int]) -> dict[str, Any]:
    """Every finished run's validation curve, and per agent the mean, lowest and highest over seeds
    on the timesteps all its seeds share."""
    per_agent: dict[str, Any] = {}
    for agent in agents:
        runs = []
        for seed in seeds:
            f = _run_dir(out, agent, seed) / "evaluations.npz"
            if not f.is_file():
                continue
            z = np.load(f)
            succ = z["successes"].mean(axis=1) if "successes" in z.files and z["successes"].size else None
            runs.append({"seed": seed, "t": z["timesteps"].astype(int), "reward": z["results"].mean(axis=1),
                         "success": succ})
        if not runs:
            continue
        n = min(len(r["t"]) for r in runs)
        t = runs[0]["t"][:n]
        rew = np.array([r["reward"][:n] for r in runs])
        suc = np.array([r["success"][:n] for r in runs if r["success"] is not None])
        per_agent[agent] = {
            "seeds": [r["seed"] for r in runs], "timesteps": t.tolist(),
            "reward_mean": rew.mean(0).tolist(), "reward_min": rew.min(0).tolist(), "reward_max": rew.max(0).tolist(),
            "success_mean": suc.mean(0).tolist() if len(suc) else None,
            "success_min": suc.min(0).tolist() if len(suc) else None,
            "success_max": suc.max(0).tolist() if len(suc) else None,
            "runs": {str(r["seed"]): {"best_success": float(np.max(r["success"])) if r["success"] is not None else None,
                                      "final_success": float(r["success"][-1]) if r["success"] is not None else None,
                                      "best_reward": float(np.max(r["reward"])), "final_reward": float(r["reward"][-1])}
                     for r in runs},
        }
    return per_agent


def plot(curves: dict[str, Any], path: Path) -> Path:
    """The training-performance figure: success and reward against timesteps, mean and seed band."""
    import matplotlib  # the optional [sim] dependency: only the figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 4.5))
    for agent, c in curves.items():
        t = np.asarray(c["timesteps"])
        label = f"{agent} ({len(c['seeds'])} seeds)"
        if c["success_mean"] is not None:
            (ln,) = a1.plot(t, c["success_mean"], label=label)
            a1.fill_between(t, c["success_min"], c["success_max"], color=ln.get_color(), alpha=0.2)
        (ln,) = a2.plot(t, c["reward_mean"], label=label)
        a2.fill_between(t, c["reward_min"], c["reward_max"], color=ln.get_color(), alpha=0.2)
    a1.set_ylabel("validation success rate (perch definition)")
    a2.set_ylabel("validation mean episode reward")
    for a in (a1, a2):
        a.set_xlabel("timesteps")
        a.grid(alpha=0.3)
    a1.set_ylim(-0.02, 1.02)
    a1.legend(loc="upper left", fontsize=8)
    fig.suptitle("Training performance: mean over seeds, band from the lowest to the highest seed")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def _main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    own, extra = (argv[:argv.index("--")], argv[argv.index("--") + 1:]) if "--" in argv else (argv, [])
    ap = argparse.ArgumentParser(prog="perch-campaign", description=__doc__.split("\n")[0])
    ap.add_argument("--agents", nargs="+", default=list(DEFAULT_AGENTS), choices=sorted(AGENTS))
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--timesteps", type=int, default=40_000)
    ap.add_argument("--workers", type=int, default=0, help="local processes (default: one per core)")
    ap.add_argument("--ray", default=None, metavar="ADDRESS", help="run on Ray: a cluster address, or 'local'")
    ap.add_argument("--out", default="runs/campaign")
    ap.add_argument("--plot-only", action="store_true", help="redraw the figure and summary from finished runs")
    a = ap.parse_args(own)
    if a.timesteps < 1:
        print(f"perch-campaign: --timesteps {a.timesteps}: at least 1", file=sys.stderr)
        return 2
    problem = _bad_train_args(extra)
    if problem:  # refused before any run starts, not by every run's log
        print(f"perch-campaign: {problem}", file=sys.stderr)
        return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    workers = a.workers or os.cpu_count() or 1
    train_args = _merged(extra)
    tasks = [{"agent": ag, "seed": s, "timesteps": a.timesteps, "out": str(out), "train_args": train_args}
             for s in a.seeds for ag in a.agents]  # a worker's own environment runs it (a Ray node's, not ours)
    tasks.sort(key=lambda t: (a.agents.index(t["agent"]), t["seed"]))
    todo = [t for t in tasks if not finished(_run_dir(out, t["agent"], t["seed"]))]
    results: list[dict[str, Any]] = []
    if not a.plot_only and todo:
        print(f"perch-campaign: {len(todo)} of {len(tasks)} runs to train ({len(tasks) - len(todo)} finished before), "
              f"{'Ray ' + a.ray if a.ray else f'{workers} local processes'}; logs in {out}/", flush=True)

        def done(r: dict[str, Any]) -> None:
            results.append(r)
            state = "ok" if r["rc"] == 0 else f"FAILED (exit {r['rc']}, see {r['dir']}.log)"
            print(f"[{len(results)}/{len(todo)}] {r['agent']} seed {r['seed']}: {state} in {r['wall_s'] / 60:.1f} min",
                  flush=True)

        from sim_px4_bridge.training.sweep import executors  # deferred: Ray is optional and the pool spawns

        if a.ray:
            executors.run_ray(todo, a.ray, workers, done, fn=run_one)
        else:
            executors.run_pool(todo, workers, done, fn=run_one)
    curves = collect(out, a.agents, a.seeds)
    fig = plot(curves, out / "training_curves.png") if curves else None
    summary = {"command": command_line("perch-campaign", argv), "argv": argv, "train_args": train_args,
               "agents": a.agents, "seeds": a.seeds, "timesteps": a.timesteps, "finished_utc": utc_now(),
               "failed": [r for r in results if r["rc"] != 0],
               "curves": curves, "figure": str(fig) if fig else None}
    (out / "campaign.json").write_text(json.dumps(summary, indent=1))
    for agent, c in curves.items():
        best = [v["best_success"] for v in c["runs"].values()]
        print(f"{agent}: seeds {c['seeds']} best validation success {best}, final mean "
              f"{c['success_mean'][-1] if c['success_mean'] else float('nan'):.2f}")
    print(json.dumps({"out": str(out), "figure": summary["figure"], "failed": len(summary["failed"])}))
    return 1 if summary["failed"] else 0


def main(argv: list[str] | None = None) -> int:
    """The console script ``perch-campaign``: bad input is one line naming it, exit 2."""
    return run_cli("perch-campaign", _main, argv)


if __name__ == "__main__":
    raise SystemExit(main())
