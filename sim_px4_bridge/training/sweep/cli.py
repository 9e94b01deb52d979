"""``perch-sweep``: robustness sweeps over tether length and weight mass.

    perch-sweep --agent baseline --agent random --agent sacfd_AA-=models/sacfd_AA-.zip [--episodes 5]
                [--out results/sweeps] [--workers N | --ray ADDRESS | --ray local]
                [--tether-pct -50,0,50 --mass-pct 0,100 [--full-grid]]   (default: the paper's grid)
                [--set SECTION.KEY=VALUE ...] [--no-recorded-sets]
    perch-sweep --plot-only --out results/sweeps

The grid is the paper's (``grid.py``), centred on the result's tether length and weight mass
after ``--set``; every change is checked before a worker starts (``schedule.py``); the episodes
and their success criteria are ``runner.py``'s, the results ``store.py``'s (resumable), the
figures ``figures.py``'s. Last line: one JSON record of what ran.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from flightstack.core.cli_errors import run_cli
from flightstack.core.errors import ConfigError
from flightstack.core.overrides import mission_config, parse_sets
from sim_px4_bridge.training.agents import REFERENCE_AGENTS
from sim_px4_bridge.training.provenance import RunRecordError
from sim_px4_bridge.training.sweep.figures import make_figures
from sim_px4_bridge.training.sweep.grid import build_cells, paper_percents
from sim_px4_bridge.training.sweep.runner import nominal_trajectories
from sim_px4_bridge.training.sweep.schedule import resolve_sets, run_sweep
from sim_px4_bridge.training.sweep.store import summarise

__all__ = ["parse_agents", "main"]


def _pcts(s: str) -> list[float]:
    return [float(x) for x in s.split(",") if x.strip()]


def parse_agents(specs: list[str]) -> dict[str, str]:
    """``--agent`` values -> ``{name: spec}``: a reference agent, ``NAME=PATH``, or a path (named by its stem)."""
    out = {}
    for s in specs:
        if "=" in s:
            name, path = s.split("=", 1)
        elif s in REFERENCE_AGENTS:
            name, path = s, s
        else:
            name, path = Path(s).stem, s
        out[name] = path
    return out


def _main(argv: list[str] | None = None) -> int:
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
    ap.add_argument("--fresh", action="store_true",
                    help="run every cell again, the folder's earlier records set aside as *.<UTC time>.old "
                         "(a resume skips cells by config signature only, blind to code changes)")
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
    agents = parse_agents(a.agent)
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
    except RunRecordError as e:
        raise SystemExit(str(e)) from None
    L0, m0 = cfg.tether.length_m, cfg.weight.mass_kg
    tp = a.tether_pct if a.tether_pct is not None else paper_percents(a.tether_beyond_pct, lo_pct=-95.0)
    mp = a.mass_pct if a.mass_pct is not None else paper_percents(a.mass_beyond_pct)
    cells = build_cells(L0, m0, tp, mp, full=a.full_grid)
    t0 = time.perf_counter()
    table = run_sweep(agents, cells, out, a.episodes, a.config, overrides, a.workers, a.ray, agent_sets=agent_sets,
                      fresh=a.fresh)
    wall = time.perf_counter() - t0
    if not a.no_trajectories:
        nominal_trajectories(agents, out, a.config, overrides, agent_sets=agent_sets)
    if not a.no_plot:
        make_figures(out)
    print(json.dumps({"cells": len(table), "agents": sorted(agents), "episodes": a.episodes, "wall_s": round(wall, 1),
                      "workers": a.workers or os.cpu_count(), "ray": a.ray, "out": str(out),
                      "sets": {n: v for n, v in agent_sets.items() if v}}))
    return 0



def main(argv: list[str] | None = None) -> int:
    """The console script ``perch-sweep``: bad input is one line naming it, exit 2 (``flightstack.core.cli_errors``)."""
    return run_cli("perch-sweep", _main, argv)

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
