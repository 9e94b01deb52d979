"""Missions with 15 ms and 25 ms of mocap latency: no false perch, every other end safe.

    python benchmarks/latency_missions.py [--seeds 1-17,21-23] [--latencies 15,25] [--jobs 1] [--closed-loop]
                                          [--set SECTION.KEY=VALUE ...]
                                          [--out results/latency_missions] [--log-dir logs/latency_missions]

Each mission is ``sim-mission`` in a subprocess (bridge + flight stack, lockstep, loopback), the
bundled policy flown as the main job flies it (open loop; ``--closed-loop``: on the live estimate), on ``mission_configs/latency/mocap_<ms>ms.toml`` (nominal with
``[mocap] latency_s``; 0 ms is ``mission_configs/nominal.toml``). ``--set`` changes the config
every mission flies (written to a copy in the mission's log folder, which the bridge and the stack
both read): ``--set approach.tracking_error_max_m=5 --set wrapping.tracking_error_max_m=5`` flies
with the tracking checks out of the way, to measure the errors the limits are set from. From
each JSON line it keeps the stack's verdict, the ground truth, the false-perch flag and how the
mission ended, and classifies the end (``sim_px4_bridge.sitl.batch.classify``: perched, safe,
FALSE PERCH or unsafe, the classes ``sim-mission-family`` uses too).

Writes ``<out>/table.md`` (one row a mission; the counts; the largest tracking error per phase
over the missions of each class) and ``<out>/summary.json`` (counts per latency; the rows); the
last line is ``missions=<n> perched=<p> safe=<s> false_perches=<f> unsafe=<u>
verdict_disagreements=<d> perched_by_definition=<k>`` (``k``: the perched missions that are perches
by the perch definition on the ground truth, sim-mission's ``truth_perch``); exit 1 if any mission was a false perch or unsafe. The flight logs
stay in ``--log-dir`` (``experiments/perch_signals.py`` replays the perch check over them).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from flightstack.core.config import ConfigError
from flightstack.core.overrides import mission_config, parse_sets
from sim_px4_bridge.sitl.batch import BUNDLED_POLICY, classify, command_line, config_with_sets, fly

REPO = Path(__file__).resolve().parent.parent
#: the phases whose tracking error the stack checks (flightstack/mission/phases/health_checks.py)
TRACKED_PHASES = ("takeoff", "approach", "wrapping")


def config_of(ms: int) -> Path:
    return REPO / ("mission_configs/nominal.toml" if ms == 0 else f"mission_configs/latency/mocap_{ms}ms.toml")


def with_sets(base: Path, sets: dict, where: Path) -> Path:
    """``base`` with ``sets`` applied, as a file in ``where`` (``base`` itself when there are none)."""
    return config_with_sets(base, sets, where)


def seeds_of(text: str) -> list[int]:
    """``1-17,21-23`` -> [1, ..., 17, 21, 22, 23]."""
    out: list[int] = []
    for part in text.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def mission(ms: int, seed: int, log_dir: Path, sets: dict, closed_loop: bool = False,
            policy: str = BUNDLED_POLICY) -> dict:
    d = log_dir / f"{ms}ms_s{seed}"
    cfg = with_sets(config_of(ms), sets, d)
    t0 = time.monotonic()
    j, code = fly(cfg, seed, d, ["--policy", policy] + (["--closed-loop"] if closed_loop else []))
    row = {"latency_ms": ms, "seed": seed, "exit": code, "class": classify(j),
           "outcome": j.get("outcome"), "stack_verdict": j.get("stack_verdict"),
           "truth": (j.get("truth") or {}).get("state"), "verdict_agrees": j.get("verdict_agrees"),
           "false_perch": j.get("false_perch"), "max_mocap_latency_s": j.get("max_mocap_latency_s"),
           "stack_end": j.get("stack_end"), "tethered_land": j.get("safe_end"),
           "bridge_final_mode": (j.get("bridge_final") or {}).get("mode"),
           "bridge_final_armed": (j.get("bridge_final") or {}).get("armed"),
           "final_z_m": (j.get("hang_position_m") or [None] * 3)[2],
           # the perch definition by the ground truth (sim-mission's truth_perch): None without one
           "by_definition": (j.get("truth_perch") or {}).get("success"),
           "definition_failed": (j.get("truth_perch") or {}).get("failed"),
           "max_tracking_error_by_phase_m": j.get("max_tracking_error_by_phase_m") or {},
           # relative to --log-dir: the results name no machine's paths
           "log": Path(j["log"]).name if j.get("log") else None,
           "run_output": f"{d.name}/sim_mission.out", "wall_s": round(time.monotonic() - t0, 1)}
    print(f"{ms} ms seed {seed}: {row['class']}: {row['outcome']}", flush=True)
    return row


def tracking_by_class(rows: list[dict]) -> dict[str, dict]:
    """Per class, the largest tracking error each tracked phase saw over its missions."""
    out: dict[str, dict] = {}
    for c in ("perched", "safe", "FALSE PERCH", "unsafe"):
        rs = [r for r in rows if r["class"] == c]
        if rs:
            out[c] = {"missions": len(rs), **{p: max((r["max_tracking_error_by_phase_m"].get(p) for r in rs
                                                      if p in r["max_tracking_error_by_phase_m"]), default=None)
                                             for p in TRACKED_PHASES}}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="1-17,21-23")
    ap.add_argument("--latencies", default="15,25", help="ms, each with mission_configs/latency/mocap_<ms>ms.toml (0: nominal.toml)")
    ap.add_argument("--jobs", type=int, default=1, help="missions at once (lockstep keeps each deterministic)")
    ap.add_argument("--closed-loop", action="store_true", help="the policy on the live estimate (default: open loop)")
    ap.add_argument("--policy", default=BUNDLED_POLICY, help="exported ONNX policy (default: the main job's)")
    ap.add_argument("--out", default="results/latency_missions")
    ap.add_argument("--log-dir", default="logs/latency_missions")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="config change for every mission (TOML value), repeatable")
    a = ap.parse_args(argv)
    sets = parse_sets(a.set)
    seeds = seeds_of(a.seeds)
    lats = [int(x) for x in a.latencies.split(",")]
    for ms in lats:
        if not config_of(ms).is_file():
            print(f"latency_missions: no {config_of(ms).relative_to(REPO)}", file=sys.stderr)
            return 2
    try:
        mission_config(config_of(lats[0]), sets)  # a bad --set fails here, before any mission
    except ConfigError as exc:
        print(f"latency_missions: --set: {exc}", file=sys.stderr)
        return 2
    jobs = [(ms, s) for ms in lats for s in seeds]
    with ThreadPoolExecutor(max(1, a.jobs)) as ex:
        rows = list(ex.map(lambda p: mission(p[0], p[1], Path(a.log_dir), sets, a.closed_loop, a.policy), jobs))
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    counts = {}
    for ms in lats:
        rs = [r for r in rows if r["latency_ms"] == ms]
        counts[f"{ms}ms"] = {"missions": len(rs), **{c: sum(r["class"] == c for r in rs)
                                                     for c in ("perched", "safe", "FALSE PERCH", "unsafe")},
                             "verdict_disagreements": sum(r["verdict_agrees"] is False for r in rs),
                             "perched_by_definition": sum(r["class"] == "perched" and r["by_definition"] is True
                                                          for r in rs),
                             "max_mocap_latency_s": max((r["max_mocap_latency_s"] or 0.0) for r in rs)}
    cmd = command_line("python benchmarks/latency_missions.py", list(argv if argv is not None else sys.argv[1:]))
    summary = {"command": cmd, "seeds": seeds, "counts": counts, "rows": rows}
    lines = ["| latency | seed | class | stack's end | ground truth | PX4 mode at the end | armed | perch definition | outcome |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        pd = "-" if r["by_definition"] is None else ("yes" if r["by_definition"] else f"no: {r['definition_failed']}")
        lines.append(f"| {r['latency_ms']} ms | {r['seed']} | {r['class']} | {r['stack_end']} | {r['truth']} | "
                     f"{r['bridge_final_mode']} | {r['bridge_final_armed']} | {pd} | {(r['outcome'] or '')[:110]} |")
    lines += ["", "| latency | missions | perched | of them perches by the definition | safe | false perch | unsafe | "
              "verdict disagreements |", "|---|---|---|---|---|---|---|---|"]
    for k, c in counts.items():
        lines.append(f"| {k} | {c['missions']} | {c['perched']} | {c['perched_by_definition']} | {c['safe']} | "
                     f"{c['FALSE PERCH']} | {c['unsafe']} | {c['verdict_disagreements']} |")
    tracking = tracking_by_class(rows)
    summary["max_tracking_error_by_class_m"] = tracking
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float) + "\n")
    lines += ["", "largest tracking error (m) per phase over the missions of each class (missions that reached the phase):",
              "", "| class | missions | " + " | ".join(TRACKED_PHASES) + " |", "|---|---|" + "---|" * len(TRACKED_PHASES)]
    for c, per in tracking.items():
        lines.append(f"| {c} | {per['missions']} | " + " | ".join(
            "-" if per[p] is None else f"{per[p]:.3f}" for p in TRACKED_PHASES) + " |")
    (out / "table.md").write_text(f"Made by `{summary['command']}`.\n\n" + "\n".join(lines) + "\n")
    print("\n".join(lines[-(len(counts) + 2 + 4 + len(tracking)):]))
    bad = sum(c["FALSE PERCH"] + c["unsafe"] for c in counts.values())
    tot = {k: sum(c[k] for c in counts.values()) for k in ("missions", "perched", "safe", "FALSE PERCH", "unsafe",
                                                           "verdict_disagreements", "perched_by_definition")}
    print(f"missions={tot['missions']} perched={tot['perched']} safe={tot['safe']} false_perches={tot['FALSE PERCH']} "
          f"unsafe={tot['unsafe']} verdict_disagreements={tot['verdict_disagreements']} "
          f"perched_by_definition={tot['perched_by_definition']}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
