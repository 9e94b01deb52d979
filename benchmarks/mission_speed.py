"""Wall time of the nominal simulated mission at ``--speed 1`` and as fast as lockstep sustains,
and (optionally) the wall time of the mission CI suite.

    python benchmarks/mission_speed.py [--config mission_configs/nominal.toml] [--seed 0]
                                       [--scripted | --policy P [--closed-loop]] [--suite]

By default it flies the main job: the bundled policy, open loop (``./run mission``).

Each mission is ``sim-mission`` in a subprocess (bridge + flight stack, lockstep,
loopback), exactly what a user runs; the numbers come from its JSON line (sim_time_s,
wall_time_s, wall_marks_s). ``--speed 0`` is the bridge's "as fast as possible": in lockstep the
flight stack's acks pace it, so that is the fastest speed lockstep sustains on this machine.
``--suite`` also times ``pytest tests/e2e/test_sim_mission.py`` (the missions the CI runs, slow
ones included). The two missions run one after the other (2 cores are enough).

For each run it prints where the wall time went (``wall_marks_s``): start-up (``sim-mission``'s
start to the stack's first clock tick, the bridge's ready report inside it), preflight (to the
tick the mission's phases start at), flight (to the disarm, or the mission's end without one),
teardown (to the end), and the real-time factors of the lockstep flight and of the whole run.
Then it compares the two runs' JSON field by field, leaving out the wall-time facts
(``WALL_FIELDS``): a seed's mission is the same at any speed, so any other difference is named.

Last line (machine-readable):
``speed1_wall_s=<w> speed1_sim_s=<s> fastest_wall_s=<w> fastest_sim_s=<s> fastest_rtf=<r> suite_wall_s=<w|nan>
flight_rtf=<r> identical=<true|false>`` (one line; ``fastest_rtf``: the whole fastest run,
``sim_time_s / wall_time_s``; ``flight_rtf``: its lockstep flight)
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from sim_px4_bridge.sitl.batch import BUNDLED_POLICY

REPO = Path(__file__).resolve().parent.parent
#: the summary's fields that are facts of wall time, not of the simulated mission
WALL_FIELDS = frozenset({"wall_time_s", "wall_marks_s", "log", "bridge_log", "process_wall_s"})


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


def breakdown(out: dict) -> dict[str, float | None]:
    """Wall seconds of start-up, preflight, flight and teardown, and the flight's real-time factor."""
    m = out.get("wall_marks_s") or {}
    end = m.get("end")
    flight_end = m.get("disarm") if m.get("disarm") is not None else m.get("mission_end")

    def span(a, b):
        return None if a is None or b is None else round(b - a, 3)

    res = {"startup": span(0.0, m.get("first_tick")), "bridge_ready": m.get("bridge_ready"),
           "preflight": span(m.get("first_tick"), m.get("preflight_end")),
           "flight": span(m.get("preflight_end"), flight_end), "teardown": span(flight_end, end)}
    t_pre = (out.get("phase_durations_s") or {}).get("preflight")
    t_end = out.get("disarm_time_s")
    res["flight_rtf"] = (round((t_end - t_pre) / res["flight"], 2)
                         if None not in (t_pre, t_end, res["flight"]) and res["flight"] > 0 else None)
    res["run_rtf"] = (round(out["sim_time_s"] / out["wall_time_s"], 2)
                      if out.get("sim_time_s") and out.get("wall_time_s") else None)
    return res


def differences(a: dict, b: dict) -> list[str]:
    """The fields (outside ``WALL_FIELDS``) in which two missions' summaries differ."""
    keys = sorted((set(a) | set(b)) - WALL_FIELDS)
    return [k for k in keys if a.get(k) != b.get(k)]


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="mission_configs/nominal.toml")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--policy", default=BUNDLED_POLICY)
    ap.add_argument("--closed-loop", action="store_true", help="the policy on the live estimate (default: its open-loop plan)")
    ap.add_argument("--scripted", action="store_true")
    ap.add_argument("--suite", action="store_true", help="also time the mission test suite")
    ap.add_argument("--log-dir", default="/tmp/mission_speed_logs")
    a = ap.parse_args()
    source = ["--scripted"] if a.scripted else ["--policy", a.policy] + (["--closed-loop"] if a.closed_loop else [])
    res = {}
    for name, speed in (("speed1", 1.0), ("fastest", 0.0)):
        out = mission(a.config, a.seed, speed, source, a.log_dir)
        res[name] = out
        b = breakdown(out)
        print(f"--speed {speed:g}: {out.get('outcome', '?')[:80]}; sim {out.get('sim_time_s')} s, "
              f"wall {out.get('wall_time_s')} s (process {out['process_wall_s']:.2f} s)", flush=True)
        print(f"  wall: start-up {b['startup']} s (bridge ready at {b['bridge_ready']} s), preflight {b['preflight']} s, "
              f"flight {b['flight']} s, teardown {b['teardown']} s; rtf: flight {b['flight_rtf']}, "
              f"whole run {b['run_rtf']}", flush=True)
    suite = float("nan")
    if a.suite:
        t0 = time.monotonic()
        subprocess.run([sys.executable, "-m", "pytest", "-q", "tests/e2e/test_sim_mission.py"], cwd=REPO)
        suite = time.monotonic() - t0
        print(f"suite: {suite:.1f} s")
    f = res["fastest"]
    rtf = (f.get("sim_time_s") or 0.0) / f["wall_time_s"] if f.get("wall_time_s") else float("nan")
    diff = differences(res["speed1"], f)
    identical = not diff and bool(f.get("sim_time_s"))
    for k in diff:
        print(f"differs: {k}: --speed 1 {res['speed1'].get(k)!r} vs --speed 0 {f.get(k)!r}")
    flight_rtf = breakdown(f)["flight_rtf"]
    print(f"speed1_wall_s={res['speed1'].get('wall_time_s')} speed1_sim_s={res['speed1'].get('sim_time_s')} "
          f"fastest_wall_s={f.get('wall_time_s')} fastest_sim_s={f.get('sim_time_s')} fastest_rtf={rtf:.2f} "
          f"suite_wall_s={suite:.1f} flight_rtf={flight_rtf if flight_rtf is not None else float('nan')} "
          f"identical={'true' if identical else 'false'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
