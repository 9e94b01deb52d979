"""Figures like the paper's: the R_approach heatmap and the training-performance curves.

    python -m sim_px4_bridge.training.plots heatmap [--config FILE] [--out runs/reward_heatmap.png]
    python -m sim_px4_bridge.training.plots curves RUN_DIR [RUN_DIR ...] [--out runs/training_curves.png]

``heatmap`` draws R_approach over the x-z plane through the branch (w = 0, no collision): left
without tether contact, right with a full contact streak touching in the tether's last third.
``curves`` reads each run's ``evaluations.npz`` (SB3 EvalCallback) and plots the mean evaluation
reward against timesteps on one set of axes, and prints, per run, the area under that curve
(trapezoid, divided by the span: a mean reward over training) and the final and best success rates.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from flightstack.core.config import load_config
from flightstack.core.overrides import NOMINAL_CONFIG
from sim_px4_bridge.training.rewards import RewardInputs, r_approach


def heatmap(config: str | None, out: str) -> str:
    import matplotlib  # the optional [sim] dependency: only the figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = load_config(config or NOMINAL_CONFIG)
    tc = cfg.training
    b = np.asarray(cfg.branch.position_m)
    xs = np.linspace(tc.action_min_m[0], tc.action_max_m[0], 251) - b[0]
    zs = np.linspace(tc.action_min_m[2], tc.action_max_m[2], 201) - b[2]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
    for ax, (streak, frac, title) in zip(axes, [(0, None, "no tether contact"),
                                                 (tc.tether_streak_steps, 0.8, "contact streak, last third")]):
        grid = np.array([[r_approach(RewardInputs(x, 0.0, z, 0.0, streak, frac, False), tc) for x in xs] for z in zs])
        im = ax.pcolormesh(xs, zs, grid, cmap="viridis", vmin=-1, vmax=1, shading="auto")
        ax.plot([0], [0], "o", color="saddlebrown", ms=8, label="branch")
        s = np.asarray(cfg.start.position_m) - b
        ax.plot([s[0]], [s[2]], "r^", label="nominal start")
        ax.set_title(f"R_approach, {title}")
        ax.set_xlabel("x relative to the branch (m), approach from +x")
        ax.set_aspect("equal")
    axes[0].set_ylabel("z relative to the branch (m)")
    axes[0].legend(loc="lower left")
    fig.colorbar(im, ax=axes, shrink=0.8, label="R_approach")
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    return out


def curves(runs: list[str], out: str) -> dict[str, dict[str, float]]:
    import matplotlib  # the optional [sim] dependency: only the figures need it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    summary: dict[str, dict[str, float]] = {}
    for r in runs:
        d = np.load(Path(r) / "evaluations.npz")
        t = d["timesteps"].astype(float)
        mean = d["results"].mean(axis=1)
        std = d["results"].std(axis=1)
        succ = d["successes"].mean(axis=1) if "successes" in d and len(d["successes"]) else np.full_like(mean, np.nan)
        name = Path(r).name
        try:
            rec = json.loads((Path(r) / "run.json").read_text())
            name = rec["agent"] if "seed" not in rec else f"{rec['agent']} seed {rec['seed']}"
        except Exception:
            pass
        ax.plot(t, mean, marker="o", label=name)
        ax.fill_between(t, mean - std, mean + std, alpha=0.15)
        auc = float(np.trapezoid(mean, t) / (t[-1] - t[0])) if len(t) > 1 else float(mean[0])
        auc_succ = float(np.trapezoid(succ, t) / (t[-1] - t[0])) if len(t) > 1 else float(succ[0])
        summary[name] = {"auc_mean_reward": auc, "auc_success_rate": auc_succ,
                         "final_mean_reward": float(mean[-1]), "final_success_rate": float(succ[-1]),
                         "best_success_rate": float(np.nanmax(succ)), "evaluations": int(len(t)), "last_timestep": int(t[-1])}
    ax.set_xlabel("timesteps")
    ax.set_ylabel("mean evaluation reward (deterministic)")
    ax.set_title("Training performance")
    ax.grid(alpha=0.3)
    ax.legend()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120, bbox_inches="tight")
    return summary


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_px4_bridge.training.plots")
    sub = ap.add_subparsers(dest="cmd", required=True)
    h = sub.add_parser("heatmap")
    h.add_argument("--config", default=None)
    h.add_argument("--out", default="runs/reward_heatmap.png")
    c = sub.add_parser("curves")
    c.add_argument("runs", nargs="+")
    c.add_argument("--out", default="runs/training_curves.png")
    a = ap.parse_args(argv)
    if a.cmd == "heatmap":
        print(heatmap(a.config, a.out))
    else:
        s = curves(a.runs, a.out)
        for k, v in s.items():
            print(json.dumps({"agent": k, **v}))
        print(a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
