"""``sim-mission-family``: N missions drawn from ranges, each flown through the full loop.

    sim-mission-family --ranges mission_configs/families/lab.toml --missions 30 --seed 0
                       (--policy FILE.onnx [--closed-loop] [--allow-untrained-mission] | --scripted)
                       [--set SECTION.KEY=VALUE ...]
                       [--out results/mission_family] [--log-dir logs/mission_family]

Why: one mission says little about a policy; the missions a lab meets differ in the tether, the
weight, the branch and the mocap at once. Each drawn mission is the base config with the drawn
values, flown by ``sim-mission`` in a subprocess (bridge, MAVSDK, flight stack, lockstep on
loopback; ``sim_px4_bridge.sitl.batch``), so the family is what a user would fly one by one.

The ranges file (TOML)::

    config = "mission_configs/nominal.toml"   # the base mission (relative to the repository)
    [ranges]                                  # each value drawn uniformly from [low, high]
    "tether.length_m" = [0.7, 1.5]            # any numeric key of the mission config, SECTION.KEY
    "mocap.latency_s" = [0.0, 0.025]
    branch_height_m = [2.0, 3.5]              # the branch's height; the start moves with it
    start_distance_m = [1.5, 2.5]             # the start's horizontal distance from the branch
    start_bearing_deg = [-30.0, 30.0]         # the start turned about the branch (0: the base's),
                                              # the vehicle facing the branch

An empty ``[ranges]`` flies the base mission itself N times, seeds ``seed`` to ``seed + N - 1``
(``mission_configs/families/nominal.toml``: a policy's rate on one mission). A range that names no config key, is not two numbers low <= high, or draws a mission the config
refuses is an error naming it, before any mission flies. Mission k flies seed ``seed + k``; its
values come from ``numpy.random.default_rng(seed)`` in file order, so the same file and seed
draw the same family.

``--set`` changes the base config for every mission, as perch-eval's does (e.g. ``--set
approach.rollout_vehicle=waypoint``), before the draws: a key the ranges file draws (or moves,
``DERIVED``) is refused, and so is a value the config refuses, before any mission flies.

Writes ``<out>/table.md`` (a row a mission: the drawn values, the class of its end as
``sim_px4_bridge.sitl.batch.classify``, the stack's verdict, hanging by the ground truth, wraps,
the largest tracking error, the outcome in the stack's words) and ``<out>/summary.json``; the last
line is ``missions=<n> perched=<p> hanging_truth=<h> safe=<s> false_perches=<f> unsafe=<u>
max_approach_setpoint_step_m=<m> perched_by_definition=<k>`` (``k``: the perched missions whose
ground truth also passes the perch definition, ``sim_px4_bridge.perch``: nothing fouled, the hull
clear; the others and why are ``summary.json``'s ``perched_off_definition``).
Exit 1 if any mission was a false perch or unsafe.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flightstack.core.config import ConfigError, MissionConfig, min_chain_segments
from flightstack.core.overrides import Sets, mission_config, parse_sets
from sim_px4_bridge.sitl.batch import CLASSES, REPO, classify, command_line, config_with_sets, fly

__all__ = ["DERIVED", "FamilyRanges", "draw", "mission_sets", "user_sets", "main"]

#: ranges that are not one config key: what each moves
DERIVED = {
    "branch_height_m": "the branch's height (branch.position_m z); the start keeps its height above the branch",
    "start_distance_m": "the start's horizontal distance from the branch",
    "start_bearing_deg": "the start turned about the branch's vertical, 0 the base's bearing; the vehicle faces the branch",
}


class FamilyError(ValueError):
    """A ranges file that cannot draw a family: the message names the file and the key."""


@dataclass(frozen=True)
class FamilyRanges:
    """The base config (its file and the config it loads to) and the ranges, in file order."""

    config: Path
    base: MissionConfig
    ranges: tuple[tuple[str, float, float], ...]

    @staticmethod
    def load(path: str | Path) -> "FamilyRanges":
        p = Path(path)
        try:
            doc = tomllib.loads(p.read_text())
        except OSError as exc:
            raise FamilyError(f"{p}: {exc.strerror or exc}") from None
        except tomllib.TOMLDecodeError as exc:
            raise FamilyError(f"{p}: not TOML: {exc}") from None
        base = Path(doc.get("config", "mission_configs/nominal.toml"))
        base = base if base.is_absolute() else REPO / base
        if not base.is_file():
            raise FamilyError(f"{p}: config = {doc.get('config')!r}: no such file")
        table = doc.get("ranges")
        if not isinstance(table, dict):
            raise FamilyError(f"{p}: no [ranges] table (each key SECTION.KEY or one of {', '.join(DERIVED)}: [low, high])")
        unknown = sorted(set(doc) - {"config", "ranges"})
        if unknown:
            raise FamilyError(f"{p}: unknown top-level key(s) {', '.join(unknown)} (config, [ranges])")
        cfg = mission_config(base)
        out = []
        for key, val in table.items():
            where = f"{p}: [ranges] {key}"
            if not (isinstance(val, list) and len(val) == 2 and all(isinstance(v, (int, float)) and
                                                                     not isinstance(v, bool) for v in val)):
                raise FamilyError(f"{where} = {val!r}: expected [low, high], two numbers")
            lo, hi = float(val[0]), float(val[1])
            if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
                raise FamilyError(f"{where} = {val!r}: expected low <= high, both finite")
            if key not in DERIVED:
                section, dot, name = key.partition(".")
                sec = getattr(cfg, section, None) if dot else None
                if sec is None or not hasattr(sec, name) or isinstance(getattr(sec, name), (bool, str, list)):
                    raise FamilyError(f"{where}: not a numeric key of the mission config "
                                      f"(SECTION.KEY, e.g. tether.length_m, or one of {', '.join(DERIVED)})")
            out.append((key, lo, hi))
        return FamilyRanges(base, cfg, tuple(out))


def draw(ranges: FamilyRanges, missions: int, seed: int) -> list[dict[str, float]]:
    """``missions`` draws, each a value per range, uniform, in file order (module doc)."""
    rng = np.random.default_rng(seed)
    return [{k: float(rng.uniform(lo, hi)) if hi > lo else lo for k, lo, hi in ranges.ranges} for _ in range(missions)]


def mission_sets(base: MissionConfig, values: dict[str, float]) -> Sets:
    """The config changes of one drawn mission: config keys as they are, the derived ones moved
    into the branch and start positions and the start's heading (``DERIVED``), and the chain's
    segments raised where the drawn tether and bar need more (``min_chain_segments``)."""
    sets: Sets = {}
    for k, v in values.items():
        if k in DERIVED:
            continue
        section, _, name = k.partition(".")
        cur = getattr(getattr(base, section), name)
        sets.setdefault(section, {})[name] = int(round(v)) if isinstance(cur, int) and not isinstance(cur, bool) else v
    # the chain's numerics follow the drawn geometry: enough segments for the tether and bar drawn
    length = float(sets.get("tether", {}).get("length_m", base.tether.length_m))
    need = min_chain_segments(length, float(sets.get("branch", {}).get("radius_m", base.branch.radius_m)),
                              float(sets.get("tether", {}).get("radius_m", base.tether.radius_m)))
    if base.sim.tether_model == "chain" and base.tether.segments and need > base.tether.segments:
        sets.setdefault("tether", {})["segments"] = need
    bx, by, bz = (float(x) for x in base.branch.position_m)
    sx, sy, sz = (float(x) for x in base.start.position_m)
    dx, dy = sx - bx, sy - by
    height = values.get("branch_height_m", bz)
    dist = values.get("start_distance_m", math.hypot(dx, dy))
    bearing = math.atan2(dy, dx) + math.radians(values.get("start_bearing_deg", 0.0))
    moved = set(DERIVED) & set(values)
    if "branch_height_m" in values:
        sets.setdefault("branch", {})["position_m"] = [bx, by, height]
    if moved:
        start = [bx + dist * math.cos(bearing), by + dist * math.sin(bearing), height + (sz - bz)]
        sets.setdefault("start", {})["position_m"] = [round(c, 6) for c in start]
        yaw = math.degrees(math.atan2(-math.sin(bearing), -math.cos(bearing)))  # facing the branch
        yaw = yaw + 360.0 if yaw <= -180.0 else yaw  # in (-180, 180], as the config's
        sets["start"]["yaw_deg"] = round(yaw, 6)
    return sets


def user_sets(fam: FamilyRanges, user: Sets) -> Sets:
    """``--set``'s changes (``parse_sets``) checked against the family, or ``FamilyError`` naming
    the key: one the ranges file draws or moves (its draw would overwrite the user's value
    unseen), or a value the config refuses."""
    keys = {k for k, _lo, _hi in fam.ranges}
    drawn = keys - set(DERIVED)
    if keys & set(DERIVED):  # a derived range moves the start (mission_sets), the branch's height the branch
        drawn |= {"start.position_m", "start.yaw_deg"} | ({"branch.position_m"} if "branch_height_m" in keys else set())
    for section, kv in user.items():
        for name in kv:
            if f"{section}.{name}" in drawn:
                raise FamilyError(f"--set {section}.{name}: the ranges file draws it ([ranges]); change its range instead")
    try:
        fam.base.replace(**user)
    except ConfigError as exc:
        raise FamilyError(f"--set: {exc}") from None
    return user


def _merged(user: Sets, drawn: Sets) -> Sets:
    """The user's changes with one mission's drawn ones (no key is in both: ``user_sets``)."""
    out: Sets = {k: dict(v) for k, v in user.items()}
    for section, kv in drawn.items():
        out.setdefault(section, {}).update(kv)
    return out


def _row(k: int, seed: int, values: dict[str, float], j: dict[str, Any], code: int, wall: float, log: str) -> dict:
    return {"mission": k, "seed": seed, "values": values, "exit": code, "class": classify(j),
            "outcome": j.get("outcome"), "stack_verdict": j.get("stack_verdict"),
            "hanging_truth": (j.get("truth") or {}).get("perched"), "truth": (j.get("truth") or {}).get("state"),
            "by_definition": (j.get("truth_perch") or {}).get("success"),
            "definition_failed": (j.get("truth_perch") or {}).get("failed"),
            "wraps_end_of_wrapping": j.get("wraps_end_of_wrapping"), "wraps_truth_final": j.get("wraps_truth_final"),
            "max_tracking_error_m": j.get("max_tracking_error_m"),
            "max_tracking_error_by_phase_m": j.get("max_tracking_error_by_phase_m") or {},
            "max_approach_setpoint_step_m": j.get("max_approach_setpoint_step_m"),
            "run_output": f"{log}/sim_mission.out", "wall_s": round(wall, 1)}


def _fmt(v: Any, nd: int = 3) -> str:
    return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def _table(rows: list[dict], keys: list[str]) -> list[str]:
    head = ["mission", "seed", *keys, "class", "stack's verdict", "hanging (truth)", "wraps", "max tracking (m)", "outcome"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r["mission"]), str(r["seed"]), *(_fmt(r["values"][k], 4) for k in keys), r["class"],
                 _fmt(r["stack_verdict"]), _fmt(r["hanging_truth"]), _fmt(r["wraps_truth_final"], 2),
                 _fmt(r["max_tracking_error_m"]), (r["outcome"] or "").replace("|", "/")[:120]]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim-mission-family", description=__doc__.split("\n\n")[0])
    ap.add_argument("--ranges", required=True, help="TOML: the base config and [ranges] (module doc)")
    ap.add_argument("--missions", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0, help="draws the values; mission k flies seed + k")
    who = ap.add_mutually_exclusive_group(required=True)
    who.add_argument("--policy", help="exported ONNX policy")
    who.add_argument("--scripted", action="store_true", help="the scripted stand-in path")
    ap.add_argument("--closed-loop", action="store_true")
    ap.add_argument("--allow-untrained-mission", action="store_true")
    ap.add_argument("--jobs", type=int, default=1, help="missions at once (lockstep keeps each deterministic)")
    ap.add_argument("--out", default="results/mission_family")
    ap.add_argument("--log-dir", default="logs/mission_family")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="change a value of the base config for every mission (repeatable), as perch-eval --set")
    a = ap.parse_args(argv)
    if a.missions < 1:
        print(f"sim-mission-family: --missions {a.missions}: at least 1", file=sys.stderr)
        return 2
    if a.policy and not Path(a.policy).is_file():
        print(f"sim-mission-family: --policy {a.policy}: no such file", file=sys.stderr)
        return 2
    try:
        fam = FamilyRanges.load(a.ranges)
        draws = draw(fam, a.missions, a.seed)
        user = user_sets(fam, parse_sets(a.set))  # a malformed line exits as argparse does
        base = fam.base.replace(**user) if user else fam.base
        sets = [_merged(user, mission_sets(base, d)) for d in draws]
        for k, s in enumerate(sets):  # every drawn mission must be a valid config before any flies
            try:
                fam.base.replace(**s)
            except ConfigError as exc:
                raise FamilyError(f"{a.ranges}: mission {k} ({draws[k]}): {exc}") from None
    except (FamilyError, ConfigError) as exc:
        print(f"sim-mission-family: {exc}", file=sys.stderr)
        return 2
    extra = (["--policy", a.policy] if a.policy else ["--scripted"]) + (["--closed-loop"] if a.closed_loop else []) \
        + (["--allow-untrained-mission"] if a.allow_untrained_mission else [])
    logs = Path(a.log_dir)

    def one(k: int) -> dict:
        d = logs / f"mission_{k:03d}"
        cfg = config_with_sets(fam.config, sets[k], d, "mission.toml")
        t0 = time.monotonic()
        j, code = fly(cfg, a.seed + k, d, extra)
        r = _row(k, a.seed + k, draws[k], j, code, time.monotonic() - t0, d.name)
        print(f"mission {k} (seed {a.seed + k}): {r['class']}: {r['outcome']}", flush=True)
        return r

    with ThreadPoolExecutor(max(1, a.jobs)) as ex:
        rows = list(ex.map(one, range(a.missions)))
    counts = {c: sum(r["class"] == c for r in rows) for c in CLASSES}
    hanging = sum(r["hanging_truth"] is True for r in rows)
    failures = {f"mission {r['mission']}": r["outcome"] for r in rows if r["class"] != "perched"}
    # a perch the stack and the ground truth agree on can still fail the perch definition (a
    # weight that hit the drone on its way round the bar): counted apart, never hidden in perched
    off_definition = {f"mission {r['mission']}": r["definition_failed"] for r in rows
                      if r["class"] == "perched" and r["by_definition"] is not True}
    by_definition = counts["perched"] - len(off_definition)
    steps = [r["max_approach_setpoint_step_m"] for r in rows if r["max_approach_setpoint_step_m"] is not None]
    cmd = command_line("sim-mission-family", list(argv if argv is not None else sys.argv[1:]))
    base_name = str(fam.config.relative_to(REPO)) if fam.config.is_relative_to(REPO) else str(fam.config)
    summary = {"command": cmd, "ranges": {k: [lo, hi] for k, lo, hi in fam.ranges}, "base": base_name, "sets": user,
               "missions": len(rows), **counts, "hanging_truth": hanging, "perched_by_definition": by_definition,
               "perched_rate": counts["perched"] / len(rows),
               # the approach's setpoints over every mission: a learned path is flown as it is
               "max_approach_setpoint_step_m": max(steps) if steps else None,
               "why_not_perched": failures, "perched_off_definition": off_definition, "rows": rows}
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    keys = [k for k, _lo, _hi in fam.ranges]
    lines = _table(rows, keys)
    tail = (f"missions={len(rows)} perched={counts['perched']} hanging_truth={hanging} safe={counts['safe']} "
            f"false_perches={counts['FALSE PERCH']} unsafe={counts['unsafe']} "
            f"max_approach_setpoint_step_m={_fmt(summary['max_approach_setpoint_step_m'], 4)} "
            f"perched_by_definition={by_definition}")
    (out / "table.md").write_text(f"Made by `{summary['command']}`.\n\n" + "\n".join(lines) + f"\n\n{tail}\n")
    print(tail)
    return 1 if counts["FALSE PERCH"] + counts["unsafe"] else 0


if __name__ == "__main__":
    sys.exit(main())
