"""Wall time of the nominal simulated mission at ``--speed 1`` and as fast as lockstep sustains,
and (optionally) the wall time of the mission CI suite.

    python benchmarks/mission_speed.py [--config mission_configs/nominal.toml] [--seed 0]
                                       [--scripted | --policy P [--open-loop]] [--suite]

By default it flies the main job: the bundled policy, closed loop (``./run mission``).

Each mission is ``sim-mission`` in a subprocess (bridge + flight stack, lockstep,
loopback), exactly what a user runs; the numbers come from its JSON line (sim_time_s,
wall_time_s). ``--speed 0`` is the bridge's "as fast as possible": in lockstep the flight stack's
acks pace it, so that is the fastest speed lockstep sustains on this machine. ``--suite`` also
times ``pytest tests/e2e/test_sim_mission.py`` (the missions the CI runs, slow ones included).

Last line (machine-readable):
``speed1_wall_s=<w> speed1_sim_s=<s> fastest_wall_s=<w> fastest_sim_s=<s> fastest_rtf=<r> suite_wall_s=<w|nan>``
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def mission(config: str, seed: int, speed: float, source: list[str], log_dir: str) -> dict:
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "sim_px4_bridge.sitl.mission", "--config", config, "--seed", str(seed),
                        "--speed", str(speed), "--log-dir", log_dir, *source],
                       cwd=REPO, capture_output=True, text=True, timeout=900)
    wall = time.monotonic() - t0
    js = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    out = json.loads(js[-1]) if js else {}
    out["process_wall_s"] = wall
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="mission_configs/nominal.toml")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", default="policies/sacfd_AA-_chain_nominal_s0.onnx")
    ap.add_argument("--open-loop", action="store_true", help="the policy's open-loop plan (default: --closed-loop)")
    ap.add_argument("--scripted", action="store_true")
    ap.add_argument("--suite", action="store_true", help="also time the mission test suite")
    ap.add_argument("--log-dir", default="/tmp/mission_speed_logs")
    a = ap.parse_args()
    source = ["--scripted"] if a.scripted else ["--policy", a.policy] + ([] if a.open_loop else ["--closed-loop"])
    res = {}
    for name, speed in (("speed1", 1.0), ("fastest", 0.0)):
        out = mission(a.config, a.seed, speed, source, a.log_dir)
        res[name] = out
        print(f"--speed {speed:g}: {out.get('outcome', '?')[:80]}; sim {out.get('sim_time_s')} s, "
              f"wall {out.get('wall_time_s')} s (process {out['process_wall_s']:.1f} s)", flush=True)
    suite = float("nan")
    if a.suite:
        t0 = time.monotonic()
        subprocess.run([sys.executable, "-m", "pytest", "-q", "tests/e2e/test_sim_mission.py"], cwd=REPO)
        suite = time.monotonic() - t0
        print(f"suite: {suite:.1f} s")
    f = res["fastest"]
    rtf = (f.get("sim_time_s") or 0.0) / f["wall_time_s"] if f.get("wall_time_s") else float("nan")
    print(f"speed1_wall_s={res['speed1'].get('wall_time_s')} speed1_sim_s={res['speed1'].get('sim_time_s')} "
          f"fastest_wall_s={f.get('wall_time_s')} fastest_sim_s={f.get('sim_time_s')} fastest_rtf={rtf:.2f} "
          f"suite_wall_s={suite:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
