"""The ``flightstack`` command: plan (JSON last line, plot), bad input exit codes, monitor on the bridge."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from sim_px4_bridge.sitl.bridge_process import REPO_ROOT, BridgeProcess


def fs(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flightstack.app.cli", *args], capture_output=True, text=True,
                          cwd=REPO_ROOT, timeout=timeout)


def test_plan_prints_the_path_and_a_json_last_line(tmp_path):
    png = tmp_path / "plan.png"
    r = fs("plan", "--config", "mission_configs/nominal.toml", "--scripted", "--plot", str(png))
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    d = json.loads(lines[-1])
    assert {"waypoints", "duration_s", "mean_speed", "peak_speed", "peak_accel", "crossing_point"} <= set(d)
    assert len(d["waypoints"]) == 20 and 1.90 <= d["mean_speed"] <= 2.07
    assert any("crosses over the branch" in ln for ln in lines)
    assert png.exists() and png.stat().st_size > 10_000


def test_bad_config_and_missing_policy_are_input_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((REPO_ROOT / "mission_configs/nominal.toml").read_text().replace("mass_kg = 0.230", "mass_kg = -1"))
    r = fs("plan", "--config", str(bad), "--scripted")
    assert r.returncode == 2 and "[vehicle] mass_kg" in r.stderr
    r = fs("plan", "--config", "mission_configs/nominal.toml", "--policy", str(tmp_path / "none.onnx"))
    assert r.returncode == 2 and "policy file not found" in r.stderr


def test_plan_refuses_an_infeasible_mission(tmp_path):
    cfg = tmp_path / "slow.toml"
    cfg.write_text((REPO_ROOT / "mission_configs/nominal.toml").read_text() + "\n[approach]\nmax_speed_mps = 1.0\n")
    r = fs("plan", "--config", str(cfg), "--scripted")
    assert r.returncode == 1 and "not reachable" in r.stderr
    assert json.loads(r.stdout.strip().splitlines()[-1])["ok"] is False


@pytest.mark.integration
def test_monitor_prints_json_lines_per_body():
    with BridgeProcess(config="mission_configs/nominal.toml", extra=["--quiet"]) as br:
        r = fs("monitor", "--config", "mission_configs/nominal.toml", "--zenoh", br.ports.zenoh_endpoint,
               "--hz", "5", "--count", "3")
    assert r.returncode == 0, r.stderr[-2000:]
    recs = [json.loads(ln) for ln in r.stdout.strip().splitlines()]
    assert len(recs) == 9 and {x["body"] for x in recs} == {"drone", "weight", "branch"}
    drone = [x for x in recs if x["body"] == "drone"][-1]
    assert drone["position"] == pytest.approx([2.0, 0.0, 3.15], abs=0.01)
    assert 80 <= drone["rate_hz"] <= 120 and drone["age_s"] < 0.1
    assert {"t", "position", "velocity", "rate_hz", "age_s"} <= set(drone)


def test_flightstack_never_imports_torch_pybullet_or_sb3():
    code = (
        "import sys, flightstack.app.cli as c, flightstack.mission.runner, flightstack.mission.preflight, flightstack.adapters.vehicle, "
        "flightstack.adapters.mocap_ingest, flightstack.adapters.flightlog, flightstack.planning.policy, flightstack.mission.descent, "
        "flightstack.planning.optimiser, flightstack.adapters.estimator, flightstack.planning.planner\n"
        "rc = c.main(['plan', '--config', 'mission_configs/nominal.toml', '--scripted'])\n"
        "bad = [m for m in ('torch', 'pybullet', 'stable_baselines3') if m in sys.modules]\n"
        "print('BAD', bad); sys.exit(1 if bad or rc else 0)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO_ROOT, timeout=120)
    assert r.returncode == 0 and "BAD []" in r.stdout, r.stdout[-500:] + r.stderr[-500:]
