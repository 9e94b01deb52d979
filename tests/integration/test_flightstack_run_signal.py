"""``flightstack run`` against the bridge, SIGTERM mid-flight: safe state, non-zero exit, no disarm in the air."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import pytest

from sim_px4_bridge.sitl.batch import BUNDLED_POLICY
from sim_px4_bridge.sitl.bridge_process import REPO_ROOT, BridgeProcess

pytestmark = pytest.mark.integration


def test_sigterm_during_takeoff_holds_and_exits_nonzero(tmp_path):
    with BridgeProcess(config="mission_configs/nominal.toml", extra=["--quiet"]) as br:
        p = subprocess.Popen([sys.executable, "-u", "-m", "flightstack.app.cli", "run", "--config",
                              "mission_configs/nominal.toml", "--scripted", "--connect", br.ports.mavsdk_url,
                              "--zenoh", br.ports.zenoh_endpoint, "--log-dir", str(tmp_path)],
                             cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        lines: list[str] = []
        th = threading.Thread(target=lambda: lines.extend(ln.rstrip() for ln in p.stdout), daemon=True)
        th.start()
        t_end = time.monotonic() + 90
        while not any("-> takeoff" in ln for ln in lines) and time.monotonic() < t_end and p.poll() is None:
            time.sleep(0.05)
        assert any("-> takeoff" in ln for ln in lines), "\n".join(lines[-30:])
        try:
            br.wait_for(r"Released from the launch stand", 60)  # armed, offboard, flying
        except TimeoutError:
            p.kill()
            raise AssertionError("flightstack:\n" + "\n".join(lines[-30:])) from None
        time.sleep(0.3)
        p.send_signal(signal.SIGTERM)
        rc = p.wait(60)
        th.join(5)
        time.sleep(0.5)
        bridge_out = list(br.lines)
    assert rc == 1, "\n".join(lines[-30:])
    out = json.loads([ln for ln in lines if ln.startswith("{")][-1])  # MAVSDK may log after it
    assert "stopped by signal in takeoff" in out["outcome"] and out["disarmed"] is False
    assert not any("Disarmed" in ln for ln in bridge_out), "\n".join(bridge_out[-20:])
    assert any("Mode HOLD" in ln for ln in bridge_out[-10:] + bridge_out)  # handed to PX4's HOLD
    logs = list(tmp_path.glob("*.mcap"))
    assert len(logs) == 1
    from flightstack.adapters.flightlog import read_log

    topics = {t for t, _ in read_log(logs[0])}
    assert {"/phase", "/setpoint", "/telemetry", "/mocap/drone", "/preflight"} <= topics


def test_scripted_mission_perches_through_mavsdk_in_lockstep(tmp_path):
    """The whole stack on the bridge, lockstep: approach, wraps, descent, forced disarm, exit 0;
    the point here is the real MAVSDK/Zenoh path through every phase.

    The bundled policy (the main job), not the scripted stand-in, on a bridge started as the
    simulated mission starts it: simulated time held at 0 until the stack's first ack, and 30 s
    for a stack that holds the bridge while it awaits wall-time things. That makes this flight
    the main job's seed-0 realisation (``./run mission``) whatever the machine's load; a bridge
    that runs free until the stack joins is joined at a wall-time-dependent tick (the bridge's
    "lockstep: engaged (first ack for step N" line names it; a loaded CI run's flight joined that
    way wound a turn less and slid in the load test), a different flight each time."""
    with BridgeProcess(config="mission_configs/nominal.toml", extra=["--quiet"], wait_for_ack_s=60.0,
                       lockstep_timeout_s=30.0) as br:
        r = subprocess.run([sys.executable, "-u", "-m", "flightstack.app.cli", "run", "--config",
                            "mission_configs/nominal.toml", "--policy", str(BUNDLED_POLICY), "--lockstep", "--connect",
                            br.ports.mavsdk_url, "--zenoh", br.ports.zenoh_endpoint, "--log-dir", str(tmp_path)],
                           cwd=REPO_ROOT, capture_output=True, text=True, timeout=180)
        time.sleep(0.5)
        bridge_out = list(br.lines)
    lines = r.stdout.splitlines()
    out = json.loads([ln for ln in lines if ln.startswith("{")][-1])
    assert r.returncode == 0 and out["outcome"] == "perched", "\n".join(lines[-20:])
    assert out["disarmed"] and out["wraps_end_of_wrapping"] >= 1.0
    assert [k for k in out["phase_times"]] == ["preflight", "takeoff", "approach", "wrapping", "descent", "hanging"]
    assert any("lockstep: engaged (first ack for step 0," in ln for ln in bridge_out), "\n".join(bridge_out[-20:])
    assert not any("running free until" in ln for ln in bridge_out)  # held throughout: one realisation
    assert any("Disarmed forced (kill)" in ln for ln in bridge_out)
