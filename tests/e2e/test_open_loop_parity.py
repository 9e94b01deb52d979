"""The open-loop mission flies the vehicle the policy was trained on.

The bundled path policy rolled out (``flightstack.planning.planner.make_plan``) and flown by the
whole stack open loop (``sim-mission``, no flag) must move the vehicle as ``PerchingEnv`` moves it
when the env flies the same rollout (``evaluate.open_loop``): the env is where the policy learnt which paths
wrap without touching the vehicle, so a mission that flies the path as another vehicle would
(the path sampled at its own time, smoothed and up to an interval behind) fouls the cord on the
hull where the env's flight does not. Checked from the MCAP's ground truth: the drone's track over
the approach against the env's, and every approach setpoint a waypoint of the plan.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightstack.app.logplot import load as load_log
from flightstack.core.config import load_config
from flightstack.planning.planner import make_plan
from flightstack.planning.policy import load_policy
from sim_px4_bridge.sitl.batch import BUNDLED_POLICY

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
CONFIG = REPO / "mission_configs/nominal.toml"
#: the drone's track, mission against env, over 0.2 .. 1.3 s of the approach (until the cord
#: meets the bar): 0.0005 m as the env flies it; sampled at its own time, the path is flown
#: tenths of a metre off it
PARITY_RMSE_M = 0.01


def _env_track() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times from the approach's start, drone positions, the path flown) of ``PerchingEnv``
    flying the bundled policy open loop from the nominal start (``evaluate.open_loop``: the
    stack's rollout, its actions played in turn), every world step, to the hand-over."""
    from sim_px4_bridge.training.env import PerchingEnv
    from sim_px4_bridge.training.evaluate import open_loop
    from sim_px4_bridge.training.policies import load_policy as load_predict
    from sim_px4_bridge.training.provenance import recorded_training, task_of

    cfg = load_config(CONFIG)
    cfg = cfg.replace(training=task_of(recorded_training(str(REPO / BUNDLED_POLICY))))
    env = PerchingEnv(cfg, training_overrides={"randomise_start": False, "check_descent": False})
    act = open_loop(load_predict(str(REPO / BUNDLED_POLICY), cfg), env)
    track: list[tuple[float, np.ndarray]] = []
    obs, _ = env.reset(seed=0)
    path = [env.episode_start]
    env.world_step_hook = lambda s: track.append((s.t, np.array(s.drone_pos)))
    while True:
        obs, _, terminated, truncated, info = env.step(act(obs))
        if not info["policy_flying"] or terminated or truncated:
            break
        path.append(np.array(info["waypoint"]))
    t0 = track[0][0] - env.world.dt
    env.close()
    return np.array([t - t0 for t, _ in track]), np.array([p for _, p in track]), np.array(path)


def test_the_open_loop_mission_moves_the_vehicle_as_the_env_does(tmp_path):
    cfg = load_config(CONFIG)
    policy = load_policy(REPO / BUNDLED_POLICY, cfg)
    plan = make_plan(policy, cfg)
    r = subprocess.run([sys.executable, "-u", "-m", "sim_px4_bridge.sitl.mission", "--config", str(CONFIG),
                        "--policy", str(REPO / BUNDLED_POLICY), "--seed", "1", "--speed", "0",
                        "--log-dir", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=240)
    js = [ln for ln in r.stdout.splitlines() if ln.startswith("{")]
    assert js, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(js[-1])
    log = load_log(out["log"])
    t_approach = next(p["t"] for p in log["/phase"] if p["to"] == "approach" and not p.get("ignored"))

    # every approach setpoint is a waypoint of the plan (the next one, held through its interval)
    sps = [np.array(s["position"]) for s in log["/setpoint"] if s.get("phase") == "approach"]
    assert len(sps) > 20
    gaps = [float(np.min(np.linalg.norm(plan.waypoints - p, axis=1))) for p in sps]
    assert max(gaps) < 1e-6, max(gaps)

    # the env flies the plan's own path, and the drone's track against the env's before the cord meets the bar
    et, ep, env_path = _env_track()
    assert np.array_equal(env_path, plan.waypoints[:len(env_path)]) and len(env_path) > 20
    truth = log["/truth"]
    mt = np.array([x["t"] for x in truth]) - t_approach
    mp = np.array([x["drone_pos"] for x in truth])
    ts = np.arange(0.2, 1.3, 0.01)
    mission = np.column_stack([np.interp(ts, mt, mp[:, i]) for i in range(3)])
    env = np.column_stack([np.interp(ts, et, ep[:, i]) for i in range(3)])
    rmse = float(np.sqrt(np.mean(np.sum((mission - env) ** 2, axis=1))))
    print(f"\ndrone track, open-loop mission against the env: RMSE {rmse:.4f} m over 0.2 .. 1.3 s; "
          f"outcome {out['outcome']}, perch definition {out['truth_perch']}")
    assert rmse <= PARITY_RMSE_M, rmse
