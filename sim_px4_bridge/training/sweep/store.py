"""The sweep's results on disk: the append-only episode log, the summary table, promising ranges.

Why this shape: each finished cell is one JSON line appended (and fsync'ed) to
``episodes.jsonl`` as it comes, so a killed sweep loses at most the cells in flight, and a
restarted one reads the log and skips the cells already there. ``sweep.csv`` / ``sweep.json``
(one row per agent, tether length, weight mass) are rewritten from the log, with the success
criteria re-applied to the recorded outcomes, so a summary always uses ``sim_px4_bridge.perch``'s
rules. ``trajectories.json`` holds each agent's nominal episode, merged by agent.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

from sim_px4_bridge.perch import CRITERIA, EpisodeOutcome, loose_success, strict_success

__all__ = ["EPISODES", "ERRORS", "TRAJECTORIES", "PROMISING", "SUMMARY_FIELDS", "read_jsonl", "append_jsonl",
           "summarise", "promising_range", "merge_trajectories", "cell_criteria"]

EPISODES = "episodes.jsonl"
ERRORS = "errors.jsonl"
TRAJECTORIES = "trajectories.json"
PROMISING = 0.8  # the paper's ">= 4 of 5 episodes"
SUMMARY_FIELDS = ["agent", "axis", "tether_pct", "mass_pct", "tether_m", "mass_kg", "episodes", "successes_strict",
                  "successes_loose", *CRITERIA, "diverged", "mean_final_wraps"]


def read_jsonl(path: Path) -> list[dict]:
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


def cell_criteria(episodes: list[dict]) -> dict[str, int]:
    """Per cell, how many episodes passed each perch sub-criterion (``sim_px4_bridge.perch.CRITERIA``)."""
    return {k: sum(e.get(k) is True for e in episodes) for k in CRITERIA}


def append_jsonl(path: Path, row: dict) -> None:
    """One line, flushed and fsync'ed before the next cell is logged."""
    with open(path, "a") as f:
        f.write(json.dumps(row, separators=(",", ":")) + "\n")
        f.flush()
        os.fsync(f.fileno())


def summarise(out_dir: Path) -> list[dict]:
    """``sweep.csv`` and ``sweep.json`` from ``episodes.jsonl``: one row per agent, tether, mass (latest kept)."""
    rows = {}
    fields = EpisodeOutcome.__dataclass_fields__
    for r in read_jsonl(out_dir / EPISODES):
        # the criteria are re-applied to the recorded outcomes, so a summary always uses perch.py's rules
        outs = [EpisodeOutcome(**{k: e[k] for k in fields}) for e in r["per_episode"]]
        r["successes_strict"] = sum(strict_success(o) for o in outs)
        r["successes_loose"] = sum(loose_success(o) for o in outs)
        r.update(cell_criteria(r["per_episode"]))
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


def merge_trajectories(out_dir: Path, rows: list[dict]) -> list[dict]:
    """Write ``rows`` (one per agent) into ``trajectories.json``, keeping other agents' earlier rows."""
    path = out_dir / TRAJECTORIES
    # merge by agent: a later sweep of other agents keeps the earlier agents' trajectories
    old = json.loads(path.read_text()) if path.exists() else []
    names = {r["agent"] for r in rows}
    merged = sorted([r for r in old if r["agent"] not in names] + rows, key=lambda r: r["agent"])
    with open(path, "w") as f:
        json.dump(merged, f)
    return merged
