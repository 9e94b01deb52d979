"""The live wrap count on the six real recordings: each flight replayed (``flightstack
replay-mocap``, a separate process, Zenoh on loopback) into the stack's ingest, estimators and
wrap counter, against the offline count of the same frames, with the mocap health the stack
measured (``flightstack.mission.replay_check``).

    python experiments/live_mocap_replay.py --out results/live_mocap_replay

writes ``results.json`` (everything) and ``table.md`` (the table of the README). ``--format``
picks the payload (``ros2``: PoseStamped under rmw_zenoh keys, the lab config's; ``codec``: the
project's), ``--speed`` the time scale.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import platform
import subprocess
import time
from pathlib import Path

from flightstack.adapters.mocap_recording import load_recording
from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.mission.replay_check import offline_wraps, run_live

ROOT = Path(__file__).resolve().parents[1]
RECORDINGS = ROOT / "sim_px4_bridge" / "training" / "data" / "recordings"
CONFIG = CONFIG_DIR / "lab_vicon.toml"
#: a drift between the two counts above this fails the check (the issue's tolerance)
TOLERANCE_TURNS = 0.1


def one(path: Path, fmt: str, keys: str, speed: float) -> dict:
    cfg = load_config(CONFIG)
    rec = load_recording(path)
    off = offline_wraps(rec.frames, cfg)
    t0 = time.monotonic()
    live = asyncio.run(run_live(CONFIG, path, fmt, speed=speed, ros2_keys=keys, frames=len(rec.frames),
                                timeout_s=rec.duration / speed + 60.0))
    h = live.health
    row = {
        "recording": rec.name, "duration_s": round(rec.duration, 2), "branch": rec.branch_from,
        "offline_wraps": round(off.wraps, 3), "live_wraps": round(live.wraps, 3),
        "difference": round(live.wraps - off.wraps, 3),
        "within_tolerance": abs(live.wraps - off.wraps) <= TOLERANCE_TURNS,
        "offline_contact_s": None if off.contact_time is None else round(off.contact_time, 3),
        "live_contact": live.contact,
        "preflight_mocap": [i.line() for i in live.preflight], "preflight_ok": live.preflight_ok,
        "health": h, "replay": live.replay, "wall_s": round(time.monotonic() - t0, 1),
    }
    print(json.dumps({k: row[k] for k in ("recording", "offline_wraps", "live_wraps", "difference", "preflight_ok")}),
          flush=True)
    return row


def _cell(h: dict, key: str) -> str:
    v = h.get(key)
    return "-" if v is None else f"{v:g}"


def table(rows: list[dict], fmt: str, speed: float) -> str:
    lines = [f"Format `{fmt}`, speed {speed:g}. Rate: median (min) over 50 Hz steps after the first second; age: "
             "median / max; latency: the largest freshest-sample age over 0.2 s.", "",
             "| recording | offline net wraps | live wraps | difference | preflight mocap | drone rate (Hz) | "
             "weight rate (Hz) | drone age (ms) | weight age (ms) | latency max (ms) drone / weight |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d, w = r["health"]["drone"], r["health"]["weight"]
        lines.append(
            f"| {r['recording']} | {r['offline_wraps']:+.3f} | {r['live_wraps']:+.3f} | {r['difference']:+.3f} | "
            f"{'PASS' if r['preflight_ok'] else 'FAIL'} | {_cell(d, 'rate_hz_median')} ({_cell(d, 'rate_hz_min')}) | "
            f"{_cell(w, 'rate_hz_median')} ({_cell(w, 'rate_hz_min')}) | {_cell(d, 'age_ms_median')} / "
            f"{_cell(d, 'age_ms_max')} | {_cell(w, 'age_ms_median')} / {_cell(w, 'age_ms_max')} | "
            f"{_cell(d, 'latency_ms_max')} / {_cell(w, 'latency_ms_max')} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default="results/live_mocap_replay")
    ap.add_argument("--format", choices=("ros2", "codec"), default="ros2")
    ap.add_argument("--ros2-keys", choices=("rmw_zenoh", "zenoh_bridge_ros2dds"), default="rmw_zenoh")
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--recordings", default=str(RECORDINGS))
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = [one(p, a.format, a.ros2_keys, a.speed) for p in sorted(Path(a.recordings).glob("*.csv*"))]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = ""
    tag = f"{a.format}" + (f"_{a.ros2_keys}" if a.format == "ros2" else "") + (f"_x{a.speed:g}" if a.speed != 1 else "")
    doc = {"format": a.format, "ros2_keys": a.ros2_keys if a.format == "ros2" else None, "speed": a.speed,
           "config": str(CONFIG.relative_to(ROOT)), "tolerance_turns": TOLERANCE_TURNS, "commit": commit,
           "machine": platform.platform(), "rows": rows,
           "all_within_tolerance": all(r["within_tolerance"] for r in rows),
           "all_preflight_ok": all(r["preflight_ok"] for r in rows)}
    (out / f"results_{tag}.json").write_text(json.dumps(doc, indent=1) + "\n")
    (out / f"table_{tag}.md").write_text(table(rows, a.format, a.speed))
    print(table(rows, a.format, a.speed))
    return 0 if doc["all_within_tolerance"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
