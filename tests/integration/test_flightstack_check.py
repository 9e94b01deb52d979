"""``flightstack check`` against a real ``sim-px4-bridge`` process on loopback (unique ports).

Passes on the nominal config; fails with a named reason when mocap is stopped, when the policy
does not match the config, and when no vehicle answers.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sim_px4_bridge.sitl.bridge_process import REPO_ROOT, BridgeProcess, free_ports

pytestmark = pytest.mark.integration
NOMINAL = "mission_configs/nominal.toml"


def check(br: BridgeProcess | None, *extra: str, config: str = NOMINAL, connect: str | None = None,
          zenoh: str | None = None, timeout: float = 90.0) -> tuple[int, list[str], dict]:
    args = [sys.executable, "-m", "flightstack.app.cli", "check", "--config", config, "--vehicle-timeout", "3",
            "--connect", connect or br.ports.mavsdk_url, "--zenoh", zenoh or br.ports.zenoh_endpoint, *extra]
    r = subprocess.run(args, capture_output=True, text=True, timeout=timeout, cwd=REPO_ROOT)
    lines = [ln for ln in r.stdout.splitlines() if ln.strip()]
    assert lines, r.stderr[-2000:]
    return r.returncode, lines, json.loads(lines[-1])


@pytest.fixture(scope="module")
def bridge():
    with BridgeProcess(config=NOMINAL, extra=["--quiet"]) as br:
        yield br


@pytest.fixture(scope="module")
def standin_policy(tmp_path_factory):
    """A stand-in policy exported for the nominal mission (policy-export's own stand-in path)."""
    pytest.importorskip("torch")
    d = tmp_path_factory.mktemp("policy")
    code = (
        "import torch; torch.set_num_threads(1)\n"
        "from policy_export.standin import train_standin_sac\n"
        f"m = train_standin_sac(120, seed=1, net_arch=(32, 32)); m.save(r'{d}/standin.zip')\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO_ROOT, capture_output=True, timeout=300)
    out = d / "standin.onnx"
    r = subprocess.run([sys.executable, "-m", "policy_export.cli", str(d / "standin.zip"), "-o", str(out), "--env",
                        "standin", "--config", NOMINAL, "--train-command", "train_standin_sac(120, seed=1)",
                        "--seed", "1", "--agent", "SAC stand-in"], cwd=REPO_ROOT, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return out


def test_check_passes_on_nominal(bridge):
    rc, lines, verdict = check(bridge, "--scripted")
    assert rc == 0, "\n".join(lines)
    assert verdict["ok"] is True and verdict["failed"] == []
    assert verdict["warnings"] == {}  # the scripted stand-in has no recorded world to compare
    names = [ln.split("]")[1].split(":")[0].strip() for ln in lines[:-1] if ln.startswith("[")]
    for needed in ("config", "policy", "mocap drone", "mocap weight", "mocap branch", "vehicle", "params",
                   "arming state", "position estimate", "plan"):
        assert needed in names, names
    assert all(ln.startswith("[PASS]") for ln in lines[:-1] if ln.startswith("["))


def test_check_fails_when_no_vehicle_answers(bridge):
    (port,) = free_ports(1)
    rc, lines, verdict = check(bridge, "--scripted", connect=f"udpin://127.0.0.1:{port}")
    assert rc == 1 and "vehicle" in verdict["failed"]
    assert "no vehicle answered" in verdict["reasons"]["vehicle"] and str(port) in verdict["reasons"]["vehicle"]


@pytest.mark.slow  # trains and exports a stand-in policy (torch): about a minute here
def test_check_fails_when_the_policy_does_not_match_the_config(bridge, standin_policy, tmp_path):
    # the same mission with a 1.3 m tether: the policy was trained for 1.0 m
    text = (REPO_ROOT / NOMINAL).read_text().replace("length_m = 1.0", "length_m = 1.3")
    assert "length_m = 1.3" in text
    cfg = tmp_path / "long_tether.toml"
    cfg.write_text(text)
    rc, lines, verdict = check(bridge, "--policy", str(standin_policy), config=str(cfg))
    assert rc == 1 and "policy" in verdict["failed"], lines
    assert "tether" in verdict["reasons"]["policy"]
    assert "pass --allow-untrained-mission" in verdict["reasons"]["policy"]
    # the same file passes the policy item against the config it was made for
    rc, lines, verdict = check(bridge, "--policy", str(standin_policy))
    assert "policy" not in verdict["failed"], lines


def test_check_fails_when_mocap_is_stopped(tmp_path):
    faults = tmp_path / "stop.toml"
    faults.write_text('[[fault]]\nkind = "mocap_stop"\nstart_s = 0.0\nbody = "all"\n')
    with BridgeProcess(config=NOMINAL, extra=["--quiet", "--faults", str(faults)]) as br:
        rc, lines, verdict = check(br, "--scripted")
    assert rc == 1
    assert "mocap drone" in verdict["failed"] and "mocap weight" in verdict["failed"]
    assert "no valid samples" in verdict["reasons"]["mocap drone"]


def test_check_with_nothing_running_names_each_missing_part_once():
    """No bridge at all: one line per problem, each naming what is missing and where (the Zenoh
    endpoint and keys, the MAVSDK URL), not Zenoh's Rust source path or the item's name twice."""
    zport, mport = free_ports(2)
    endpoint, url = f"tcp/127.0.0.1:{zport}", f"udpin://127.0.0.1:{mport}"
    rc, lines, verdict = check(None, "--scripted", connect=url, zenoh=endpoint)
    assert rc == 1 and verdict["failed"] == ["mocap", "vehicle"], lines
    mocap, vehicle = verdict["reasons"]["mocap"], verdict["reasons"]["vehicle"]
    assert mocap.startswith(f"nothing answers on Zenoh {endpoint} within 3 s (keys mocap/drone/pose, "
                            "mocap/weight/pose, mocap/branch/pose, sim/clock)"), mocap
    assert vehicle.startswith(f"no vehicle answered on {url} within 3 s"), vehicle
    assert [ln for ln in lines if ln.startswith("[FAIL]")] == [f"[FAIL] mocap: {mocap}", f"[FAIL] vehicle: {vehicle}"]
    for text in (mocap, vehicle):
        assert ".rs:" not in text and "cargo" not in text and "\n" not in text
    assert "mocap:" not in mocap and "vehicle:" not in vehicle
