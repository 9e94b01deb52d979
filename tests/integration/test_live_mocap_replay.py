"""Real recordings through the live stack: ``flightstack replay-mocap`` (a process, Zenoh on
loopback) into the ingest, estimators and wrap counter (``flightstack.mission.replay_check``).

* the ROS 2 path (PoseStamped CDR under rmw_zenoh keys and under zenoh-bridge-ros2dds keys)
  gives the estimates the project's codec gives, sample for sample;
* short windows of the six recordings (a 1.2 s preflight, then 1.0 s before to 1.4 s after the
  first contact): the live wrap count equals the offline count of the same frames within 0.1
  turn, and the preflight's mocap check passes on the window's first 1.2 s, before the wrap (the
  weight's occlusions while it wraps would fail it, rightly: a preflight is before a flight; a
  0.5 s preflight read 122 Hz from bursty loopback delivery on a loaded machine). The full flights:
  ``experiments/live_mocap_replay.py``, ``results/live_mocap_replay``;
* ``flightstack check --mocap-only`` and ``flightstack monitor`` against a replay.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightstack.adapters.mocap_recording import load_recording
from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.mission.replay_check import free_port, offline_wraps, run_live

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
REC_DIR = ROOT / "sim_px4_bridge" / "training" / "data" / "recordings"
LAB = CONFIG_DIR / "lab_vicon.toml"
#: the preflight's 1.2 s (its mocap wait before a flight, both bodies tracked throughout), then 1.0 s
#: before to 1.4 s after the first contact of the full flight's offline count (17_00_56 has no
#: straight-line contact: its window holds the weight's occlusion at 10.63 s)
PREFLIGHT_S = 1.2
WINDOWS = {"17_00_56": (8.4, 12.0), "17_03_00": (4.95, 8.55), "17_20_43": (5.47, 9.07),
           "17_26_15": (3.32, 6.92), "18_10_51": (6.53, 10.13), "18_16_45": (8.06, 11.66)}
#: the ROS 2 against codec comparison: a preflight, then 17_20_43's fastest 1.5 s (its full wrap)
FAST = (5.87, 8.57)


def rec_path(stamp: str) -> Path:
    return REC_DIR / f"rosbag2_2024_05_22-{stamp}_filtered_normalized.csv.gz"


def live(stamp, fmt=None, keys=None, listeners=(), preflight_s=PREFLIGHT_S, window=None):
    a, b = window or WINDOWS[stamp]
    n = len(load_recording(rec_path(stamp)).window(a, b).frames)
    return asyncio.run(run_live(LAB, rec_path(stamp), fmt, a, b, ros2_keys=keys, listeners=listeners,
                                preflight_s=preflight_s, frames=n, timeout_s=40.0))


def test_ros2_path_gives_the_codecs_estimates():
    runs = {}
    for fmt, keys in (("codec", None), ("ros2", "rmw_zenoh"), ("ros2", "zenoh_bridge_ros2dds")):
        got: list[tuple[str, np.ndarray, np.ndarray]] = []

        def on(body, est, ok, perf, got=got):
            if ok:
                e = est.estimate(est.t_last)
                got.append((body, np.array(e.position), np.array(e.velocity)))

        res = live("17_20_43", fmt, keys, listeners=[on], window=FAST)
        runs[(fmt, keys)] = (res, got)
    (ref, ref_got) = runs[("codec", None)]
    assert len(ref_got) > 700  # 2.7 s of drone and weight at 100 Hz (and the branch)
    for key in (("ros2", "rmw_zenoh"), ("ros2", "zenoh_bridge_ros2dds")):
        res, got = runs[key]
        assert [g[0] for g in got] == [g[0] for g in ref_got], key  # every sample, in the same order
        dp = max(float(np.abs(a[1] - b[1]).max()) for a, b in zip(got, ref_got))
        dv = max(float(np.abs(a[2] - b[2]).max()) for a, b in zip(got, ref_got))
        # the same filters on the same positions: only the capture times differ, by the stamp's
        # mapping (the two clocks read together) and its ns rounding
        assert dp < 1e-4 and dv < 0.02, (key, dp, dv)
        assert res.wraps == pytest.approx(ref.wraps, abs=0.005), key
        assert res.preflight_ok, [i.line() for i in res.preflight]


@pytest.mark.parametrize("stamp", sorted(WINDOWS))
def test_live_wraps_match_the_offline_count(stamp):
    a, b = WINDOWS[stamp]
    cfg = load_config(LAB)
    off = offline_wraps(load_recording(rec_path(stamp)).window(a, b).frames, cfg)
    res = live(stamp)
    print(f"{stamp}: offline {off.wraps:+.3f}, live {res.wraps:+.3f}; {json.dumps(res.health)}")
    assert abs(res.wraps - off.wraps) <= 0.1, (off.wraps, res.wraps)
    assert res.contact == off.started
    assert res.preflight_ok, [i.line() for i in res.preflight]
    for body in ("drone", "weight"):
        h = res.health[body]
        assert h["accepted"] > 150 and h["rejected"]["decode"] == 0
    # the drone is tracked throughout (the weight is not: its occlusions are in the windows)
    assert res.health["drone"]["rate_hz_median"] == pytest.approx(100.0, abs=5.0)


def test_check_mocap_only_and_monitor_against_a_replay(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = dict(os.environ)
    replay = subprocess.Popen([sys.executable, "-m", "flightstack.app.cli", "replay-mocap", str(rec_path("17_20_43")),
                               "--zenoh", endpoint, "--ros2-keys", "zenoh_bridge_ros2dds", "--start", "0", "--end", "30",
                               "--loop"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        cfg_args = ["--config", str(LAB), "--zenoh", endpoint, "--clock", "monotonic"]
        # the config's rmw_zenoh keys would see nothing on the bridge's keys: the check says so
        wrong = subprocess.run([sys.executable, "-m", "flightstack.app.cli", "check", "--mocap-only", "--mocap-wait", "0.5",
                                *cfg_args], capture_output=True, text=True, timeout=60, env=env)
        assert wrong.returncode == 1 and "no valid samples on 0/vrpn_mocap/drone/pose" in wrong.stdout, wrong.stdout
        bridge_cfg = tmp_path / "lab_ros2dds.toml"
        bridge_cfg.write_text(LAB.read_text().replace('ros2_keys = "rmw_zenoh"', 'ros2_keys = "zenoh_bridge_ros2dds"'))
        cfg_args[1] = str(bridge_cfg)
        ok = subprocess.run([sys.executable, "-m", "flightstack.app.cli", "check", "--mocap-only", *cfg_args],
                            capture_output=True, text=True, timeout=60, env=env)
        assert ok.returncode == 0, ok.stdout + ok.stderr
        lines = ok.stdout.splitlines()
        assert any(ln.startswith("[PASS] mocap weight: ") for ln in lines)
        assert any(ln.startswith("[PASS] branch position: ") for ln in lines)
        assert json.loads(lines[-1]) == {"ok": True, "failed": [], "reasons": {}}
        mon = subprocess.run([sys.executable, "-m", "flightstack.app.cli", "monitor", *cfg_args, "--count", "3"],
                             capture_output=True, text=True, timeout=60, env=env)
        recs = [json.loads(ln) for ln in mon.stdout.splitlines() if ln.startswith("{")]
        assert mon.returncode == 0 and {r["body"] for r in recs} == {"drone", "weight", "branch"}
        assert all(r.get("rate_hz", 0) > 50 for r in recs[-3:]), recs[-3:]
    finally:
        replay.terminate()
        replay.communicate(timeout=10)
