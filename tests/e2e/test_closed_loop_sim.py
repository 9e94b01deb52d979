"""``sim-mission --closed-loop`` end to end: the real bridge and flight stack on loopback, lockstep.

The bundled policy (``sim_px4_bridge.sitl.batch.BUNDLED_POLICY``, the main job's) flown closed loop. What
must hold, and is checked here from the MCAP flight log:

* the approach was flown closed loop: one policy query per waypoint interval, each fed the
  drone's estimate as it was logged (``/estimate/drone``), the progress ``k / max_steps``;
* every query's waypoint is what the ONNX policy gives for that observation (recomputed here
  with onnxruntime; for a path policy, its action through the step rule from the previous
  waypoint, the path's velocity in the observation), and every approach setpoint sent is the
  current query's waypoint and feed-forward, inside the flight volume;
* the mission ends in a defined outcome: perched (exit 0) or an abort whose reason is named
  (exit 1), never a disarm in the air, and the log is complete to the end.
"""

from __future__ import annotations

import bisect
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightstack.core.config import load_config
from flightstack.adapters.flightlog import read_log
from flightstack.planning.policy import load_policy
from flightstack.core.waypoint_ff import feedforward_settings, waypoint_feedforward
from flightstack.core.waypoint_step import next_waypoint, path_feedforward
from flightstack.mission.closed_loop import ClosedLoopSettings
from sim_px4_bridge.sitl.batch import BUNDLED_POLICY

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
POLICY = REPO / BUNDLED_POLICY
CONFIG = "mission_configs/nominal.toml"


def test_closed_loop_mission_flies_the_policy_waypoints_on_live_estimates(tmp_path):
    # the launch stand 0.6 m along the bar from the policy's start: the take-off brings the vehicle
    # there (flightstack.core.policy_frame) and the approach must begin where it holds it
    mission = tmp_path / "stand_along_the_bar.toml"
    text = (REPO / CONFIG).read_text()
    assert "position_m = [2.0, 0.0, 3.15]" in text
    mission.write_text(text.replace("position_m = [2.0, 0.0, 3.15]", "position_m = [2.0, 0.6, 3.15]"))
    r = subprocess.run([sys.executable, "-u", "-m", "sim_px4_bridge.sitl.mission", "--config", str(mission),
                        "--policy", str(POLICY), "--closed-loop", "--seed", "0", "--speed", "0",
                        "--log-dir", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=300)
    js = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert js, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(js[-1])
    print(json.dumps({k: out.get(k) for k in ("outcome", "exit_code", "phase_durations_s", "wraps_final",
                                              "max_tracking_error_m", "diverged", "diverged_at_s")}))

    # ---- a defined outcome
    assert (r.returncode == 0) == (out["outcome"] == "perched"), (r.returncode, out["outcome"])
    assert out["phase"] in ("hanging", "abort") and out["outcome"]
    if out["outcome"].startswith("fell after the disarm"):
        assert r.returncode == 1 and out["hanging_truth"] is False  # the stack perched; the wrap did not hold
    elif out["outcome"] != "perched":
        assert r.returncode == 1
        blog = Path(out["bridge_log"]).read_text().splitlines()
        took_off = any("Released from the launch stand" in ln for ln in blog)
        air_disarms = [ln for ln in blog if "Disarmed" in ln and "after landing" not in ln]
        assert not (took_off and air_disarms), air_disarms
    assert "approach" in out["phase_durations_s"], out  # it got to fly the policy

    # ---- the log: queries, estimates, setpoints
    log = out["log"]
    recs: dict[str, list[dict]] = {}
    for topic, rec in read_log(log):
        recs.setdefault(topic, []).append(rec)
    phases = [p for p in recs["/phase"] if not p.get("ignored")]
    assert phases[-1]["to"] == out["phase"]  # the log runs to the end
    t_approach = next(p["t"] for p in phases if p["to"] == "approach")
    t_left = next(p["t"] for p in phases if p["from"] == "approach" and p["to"] != "approach")
    queries = recs.get("/closed_loop", [])
    assert len(queries) >= 5, f"{len(queries)} policy queries in the approach"

    cfg = load_config(REPO / CONFIG)
    pol = load_policy(POLICY, cfg)
    c = pol.contract
    lo, hi = np.asarray(cfg.flight_volume.min_m), np.asarray(cfg.flight_volume.max_m)
    est = [e for e in recs["/estimate/drone"]]
    est_t = [e["t"] for e in est]
    ks = [q["k"] for q in queries]
    ff_mode, ff_max, _src = feedforward_settings(cfg, c)
    assert ff_max == c.trained["training"]["waypoint_velocity_ff_max_mps"]
    st = ClosedLoopSettings.from_config(cfg, pol)
    offset = st.action_mode == "offset"
    prev_wp = queries[0]["observation"][:3]  # "difference" starts from where the approach began
    prev_step = (0.0, 0.0, 0.0)  # offset: the path starts at rest
    assert ks == sorted(set(ks)) and ks[0] == 0
    for q in queries:
        assert t_approach <= q["t"] + t_approach <= t_left + 1e-9
        obs = np.asarray(q["observation"])
        # fed what the stack estimated then (the latest /estimate/drone logged at or before it)
        i = bisect.bisect_right(est_t, q["t"] + t_approach + 1e-9) - 1
        assert i >= 0
        np.testing.assert_allclose(obs[:3], est[i]["position"], atol=2e-5)  # as_dict rounds to 1e-5
        assert obs[4] == pytest.approx(min(1.0, q["k"] / c.max_steps))
        assert q["k"] == int(np.floor(q["t"] / c.waypoint_interval_s + 1e-9))  # one per interval, on time
        assert np.all(np.asarray(q["waypoint"]) >= lo) and np.all(np.asarray(q["waypoint"]) <= hi)
        if offset:
            # its waypoint is the step rule applied to the ONNX policy's action for that observation,
            # from the previous waypoint; the feed-forward is the path's own velocity and acceleration
            np.testing.assert_allclose(obs[5:8], np.asarray(prev_step) / st.interval_s, atol=2e-5)
            wp, step = next_waypoint(pol.action(obs), prev_wp, prev_step, st.step_limits, st.box_min, st.box_max)
            np.testing.assert_allclose(q["waypoint"], wp, atol=1e-9)
            v, acc = path_feedforward(step, prev_step, st.interval_s)
            np.testing.assert_allclose(q["velocity"], v, atol=1e-9)
            np.testing.assert_allclose(q["acceleration"], acc, atol=1e-9)
            assert np.linalg.norm(step) <= st.step_limits.step_max_m + 1e-9
            prev_step = step
        else:
            # its waypoint is the ONNX policy's output for that observation
            np.testing.assert_array_equal(np.asarray(q["waypoint"]), pol.waypoint(obs))
            # the feed-forward the policy was trained with (its metadata), from where the drone was
            v = waypoint_feedforward(q["waypoint"], obs[:3], prev_wp, c.waypoint_interval_s, ff_mode, ff_max)
            np.testing.assert_allclose(q["velocity"], v, rtol=1e-9, atol=1e-9)
            assert np.linalg.norm(q["velocity"]) <= ff_max + 1e-9
        prev_wp = q["waypoint"]

    # every setpoint sent in the approach is the current query's waypoint and feed-forward
    sps = [s for s in recs["/setpoint"] if s.get("phase") == "approach" and s["kind"] == "position_velocity"]
    assert len(sps) >= len(queries)
    q_t = [q["t"] + t_approach for q in queries]
    takeoff_sps = [s for s in recs["/setpoint"] if s.get("phase") == "takeoff" and s["kind"] == "position_velocity"]
    assert np.linalg.norm(np.asarray(takeoff_sps[-1]["position"]) - np.asarray(cfg.start.position_m)) < 0.01
    for s in sps:
        j = bisect.bisect_right(q_t, s["t"] + 1e-9) - 1
        if j < 0:  # the step that entered the approach (before the first query): the hold, still,
            # where the take-off left the vehicle (not the launch stand)
            assert s["t"] == pytest.approx(t_approach) and s["velocity"] == [0.0, 0.0, 0.0], s
            assert s["position"] == takeoff_sps[-1]["position"], (s, takeoff_sps[-1])
            continue
        assert s["position"] == queries[j]["waypoint"]
        assert s["velocity"] == queries[j]["velocity"]
        assert s.get("acceleration") == queries[j].get("acceleration")  # the path's (offset), else none
    steps = np.linalg.norm(np.diff(np.array([s["position"] for s in sps]), axis=0), axis=1)
    assert steps.max() <= st.step_limits.step_max_m + 1e-9 and out["max_approach_setpoint_step_m"] == pytest.approx(
        steps.max(), abs=1e-4)  # a path from where the take-off left it, as the result says
    # and the query steps' setpoints were sent in the same step (the waypoint flew at once)
    sent_t = {round(s["t"], 9) for s in sps}
    assert sum(round(t, 9) in sent_t for t in q_t) >= len(q_t) - 1  # the last may be the step that left
