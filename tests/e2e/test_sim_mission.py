"""``sim-mission`` end to end: real bridge and flight-stack processes on loopback, lockstep.

Each test runs the command as a user would (a subprocess, unique free ports, ``--speed 0``: as
fast as lockstep sustains) and checks the JSON last line, the bridge's own log of what the
vehicle did, and the MCAP flight log.

The nominal and robustness missions fly the bundled policy (``sim_px4_bridge.sitl.batch.BUNDLED_POLICY``) as
``./run mission`` does: open loop, the paper's pipeline (the policy rolled out, the path timed by
the optimiser). Nominal: every one of 5 seeds must perch by the stack's own decision and then
*hang* below the branch by the simulator's ground truth; closed loop (the policy on the live
estimate), two seeds, with the approach's setpoints a path. Robustness: the
same policy on the paper's four off-nominal cases (``--allow-untrained-mission``); they need not
all pass, the test checks the invariants and prints the table docs/missions.md quotes. The fault
scenarios fly the scripted stand-in path (they test the stack's reactions, not the policy).
"""

from __future__ import annotations

import json
import re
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
from sim_px4_bridge.sitl.bridge_process import BridgePorts, BridgeProcess
from sim_px4_bridge.sitl.mission import TAIL_S, bridge_final, build_parser, flightstack_run_args, truth_perch

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
POLICY = ("--policy", BUNDLED_POLICY)  # open loop, as ./run mission flies it
FAITHFUL_POLICY = "policies/sacfd_AA-_path_faithful_s6.onnx"  # trained where the vehicle tracks its path
KEYS = {"outcome", "wraps_final", "disarmed", "hang_offset_m", "approach_mean_speed", "sim_time_s", "wall_time_s",
        "diverged", "phase_durations_s", "wraps_end_of_wrapping", "approach_peak_speed", "disarm_time_s"}
TRACKING_BOUND_M = 0.75  # [wrapping] tracking_error_max_m, the larger of the two limits: the stack aborts above it


def sim_mission(tmp_path: Path, *extra: str, config: str = "mission_configs/nominal.toml", seed: int = 0,
                timeout: float = 240.0) -> tuple[int, dict, list[str], list[str]]:
    """(exit code, JSON last line, stdout lines, bridge log lines)."""
    r = subprocess.run([sys.executable, "-u", "-m", "sim_px4_bridge.sitl.mission", "--config", config,
                        "--seed", str(seed), "--speed", "0", "--log-dir", str(tmp_path), *extra],
                       cwd=REPO, capture_output=True, text=True, timeout=timeout)
    lines = r.stdout.splitlines()
    js = [ln for ln in lines if ln.startswith("{")]
    assert js, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(js[-1])
    blog = Path(out["bridge_log"]).read_text().splitlines() if out.get("bridge_log") else []
    return r.returncode, out, lines, blog


def topics(log: str) -> dict[str, list[dict]]:
    return load_log(log)


def disarm_lines(blog: list[str]) -> list[str]:
    return [ln for ln in blog if "Disarmed" in ln]


def air_disarm_lines(blog: list[str]) -> list[str]:
    """Disarms that were not on the ground: PX4's auto-disarm after the failsafe landed the
    vehicle (COM_DISARM_LAND) is the safe end, and a fast run reaches it before the bridge stops;
    a plain disarm "by command" PX4 accepts only landed (the stack's, on the floor)."""
    return [ln for ln in disarm_lines(blog) if "after landing" not in ln and "by command" not in ln]


def check_invariants(rc: int, out: dict, blog: list[str]) -> None:
    """What must hold in every mission, whatever the world did."""
    assert KEYS <= set(out), sorted(KEYS - set(out))
    # the stack's verdict against the ground truth: never a false perch, never a disagreement
    assert out["false_perch"] is False and out["verdict_agrees"] is not False, (out["stack_verdict"], out["truth"])
    assert (rc == 0) == (out["outcome"] == "perched"), (rc, out["outcome"])
    if out["outcome"] == "perched" or out["outcome"].startswith("fell after the disarm"):
        # the stack perched; the simulator's ground truth says whether the drone then hung
        assert out["disarmed"] and out["disarm_time_s"] is not None
        assert out["wraps_end_of_wrapping"] >= 1.0  # the stack's own count when it decided
        assert any("Disarmed forced (kill)" in ln for ln in blog)  # the stack's own decision
        assert out["hanging_truth"] is (out["outcome"] == "perched") or out["diverged"]
        if out["outcome"] == "perched" and not out["diverged"]:  # the definition's hang is the truth's
            assert out["truth_perch"]["descends"] is True, out["truth_perch"]
        if out["hanging_truth"] is False:
            assert out["hang_position_m"][2] <= 0.15 or out["hang_position_m"][2] >= 2.7  # what "fell" means
    else:
        # an abort: never a disarm in the air (a disarm on the ground before take-off is allowed),
        # but the tethered letdown's kill after its load test, which must then hang
        took_off = any("Released from the launch stand" in ln for ln in blog)
        se = out.get("safe_end") or {}
        letdown_kill = se.get("kind") == "tethered letdown" and se.get("end") in ("hangs", "on_the_ground")
        if letdown_kill:  # its kill after the load test, or on the floor where PX4 did not see it land
            want = "hanging" if se["end"] == "hangs" else "on the floor"
            assert out["truth"]["state"] == want, (out["stack_end"], out["truth"])
            assert [ln for ln in air_disarm_lines(blog) if "kill" not in ln] == [], disarm_lines(blog)
        else:
            assert not (took_off and air_disarm_lines(blog)), disarm_lines(blog)
        assert out["outcome"] and out["outcome"] != "perched"


# ------------------------------------------------------------------------------------ the harness's parts
def test_the_stack_is_run_with_what_a_user_would_type(tmp_path):
    """``sim-mission`` calls ``run_mission`` with ``flightstack run``'s own parse of the command
    line a user would type against the bridge it started."""
    args = build_parser().parse_args(["--config", "mission_configs/nominal.toml", "--policy", "p.onnx",
                                      "--closed-loop", "--log-dir", str(tmp_path)])
    bridge = BridgeProcess(ports=BridgePorts(14001, 14002, 14003))  # not started: only its ports
    ns = vars(flightstack_run_args(args, bridge))
    want = {"cmd": "run", "config": "mission_configs/nominal.toml", "policy": "p.onnx", "scripted": False,
            "zenoh": "tcp/127.0.0.1:14003", "connect": "udpin://127.0.0.1:14002", "vehicle_timeout": 10.0,
            "clock": "sim", "log_dir": str(tmp_path), "lockstep": True, "closed_loop": True,
            "allow_untrained_mission": False}
    assert {k: ns.get(k) for k in want} == want
    args = build_parser().parse_args(["--config", "c.toml", "--scripted", "--allow-untrained-mission"])
    ns = vars(flightstack_run_args(args, bridge))
    assert (ns["policy"], ns["scripted"], ns["closed_loop"], ns["allow_untrained_mission"]) == (None, True, False, True)
    assert ns["log_dir"] == "logs"


def test_a_fault_a_path_policy_cannot_have_is_refused_before_the_bridge(tmp_path, capsys):
    """``policy_out_of_volume`` moves a box policy's waypoints; a path (offset) policy's waypoints
    are made by the stack's step rule inside its box, so the scenario with one is bad input (exit
    2, the fault and the policy named), before a bridge is started or a log written."""
    from sim_px4_bridge.sitl.mission import main as sim_mission

    rc = sim_mission(["--config", str(REPO / "mission_configs/nominal.toml"),
                      "--policy", str(REPO / "policies/sacfd_AA-_path_s1.onnx"),
                      "--faults", str(REPO / "mission_configs/faults/policy_out_of_volume.toml"), "--log-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2
    assert "policy_out_of_volume" in err and "sacfd_AA-_path_s1.onnx" in err and "offset" in err
    assert not any(tmp_path.iterdir())


def test_bridge_final_keeps_the_exit_reports_simulated_facts():
    report = {"bridge": "exit", "t": 12.345, "pos": [2.1, 0.0, 1.9], "wraps": 2.25, "armed": False, "mode": "HOLD",
              "diverged": False, "diverged_at": None, "disarmed_at": 10.3, "steps": 2963, "rtf": 4.1,
              "lockstep_timeouts": 0, "perch": {"on_bar": True, "clearance": True, "no_fouling": True,
                                                "min_hull_axis_m": 0.21, "body_contact": False}}
    assert bridge_final(report) == {"t": 12.345, "pos": [2.1, 0.0, 1.9], "wraps": 2.25, "armed": False, "mode": "HOLD",
                                    "diverged": False, "diverged_at": None,
                                    "perch": report["perch"]}  # no wall-time facts (rtf)
    assert bridge_final(None) is None  # killed: no exit report


# ------------------------------------------------------------------------------------ nominal
@pytest.mark.slow
@pytest.mark.parametrize("seed", [22, 23])
def test_no_kill_in_the_air_with_15_ms_of_latency(tmp_path, seed):
    """Seeds whose descent the clearance criterion alone once ended 0.2 m above the bar while
    falling: the stack kills only on a perch its own check agrees on. If it kills, the drone was
    at or below the branch and not falling at the kill, and it hangs; if it does not, it ends in
    the tethered letdown; either way its word agrees with the truth."""
    rc, out, lines, blog = sim_mission(tmp_path, *POLICY, config="mission_configs/latency/mocap_15ms.toml", seed=seed)
    check_invariants(rc, out, blog)
    assert out["verdict_agrees"] is True and out["false_perch"] is False
    if out["outcome"] == "perched":
        log = topics(out["log"])
        t_kill = next(r["t"] for r in log["/phase"] if r["to"] == "hanging")
        at_kill = min(log["/estimate/drone"], key=lambda r: abs(r["t"] - t_kill))
        branch_z = load_config(REPO / "mission_configs/latency/mocap_15ms.toml").branch.position_m[2]
        assert at_kill["position"][2] <= branch_z + 0.05 and at_kill["velocity"][2] >= -0.9, at_kill
        assert out["stack_verdict"] == "perched" and out["hanging_truth"] is True
    else:  # no kill in the descent (the check or its load test refused, or the tether let go)
        assert out["outcome"].startswith("health check failed in descent"), out["outcome"]
        assert not any("descent -> hanging" in ln for ln in lines)
        se = out["safe_end"]
        assert out["stack_verdict"] != "perched" and se["kind"] == "tethered letdown" and se["disarmed"], se
        assert out["truth"]["state"] == ("hanging" if se["end"] == "hangs" else "on the floor"), out["truth"]


@pytest.mark.slow
def test_a_kill_that_falls_is_a_false_perch_recorded_in_the_log(tmp_path):
    """The main job's perch, then the bar turning frictionless 0.8 s after the kill
    (``branch_slip_after_kill``): the stack judged a perch that held, and the drone falls to the
    floor after it. sim-mission counts a false perch and fails; the flight log records on after
    the kill, and ``flightstack log`` says the drone fell."""
    rc, out, lines, blog = sim_mission(tmp_path, *POLICY, "--faults",
                                       "mission_configs/faults/branch_slip_after_kill.toml", seed=0)
    assert rc == 1 and out["false_perch"] is True and out["verdict_agrees"] is False
    assert out["stack_verdict"] == "perched" and out["truth"]["state"] == "on the floor"
    log = topics(out["log"])
    t_kill = next(r["t"] for r in log["/phase"] if r["to"] == "hanging")
    assert t_kill < 16.0  # the kill came before the bar turned slippery: on a perch that held
    rec = [e for e in log["/event"] if e.get("event") == "recorded_after_disarm"]
    assert rec and rec[0]["after_s"] >= 1.5  # recorded on for the fall (it does not come to rest above the floor)
    assert min(r["position"][2] for r in log["/estimate/drone"] if r["t"] > t_kill) < 0.15  # the fall is in it
    r = subprocess.run([sys.executable, "-m", "flightstack.app.cli", "log", out["log"]], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "FELL after the disarm" in r.stdout, r.stdout[-2000:]
    assert json.loads(r.stdout.splitlines()[-1])["after_disarm"]["state"] == "fall"


@pytest.mark.slow
def test_nominal_five_seeds(tmp_path):
    rows = []
    for seed in range(5):
        rc, out, lines, blog = sim_mission(tmp_path / f"s{seed}", *POLICY, seed=seed)
        check_invariants(rc, out, blog)
        rows.append((seed, out["outcome"][:70], out["wraps_end_of_wrapping"], out["wraps_final"],
                     out["wraps_truth_final"], out["disarm_time_s"], out["hang_offset_m"], out["max_tracking_error_m"],
                     out["wall_time_s"]))
        # every seed ends hanging: perched (the stack's kill after its load test, then the ground
        # truth 3 s later), or, where the descent's load test refused, the tethered letdown's kill
        # after its own load test
        se = out.get("safe_end") or {}
        if out["outcome"] == "perched":
            assert rc == 0 and out["hanging_truth"] is True, out["outcome"]
        else:
            assert out["outcome"].startswith("health check failed in descent: hold position in the air: load test failed")
            assert se.get("kind") == "tethered letdown" and se.get("end") == "hangs", se
            assert out["truth"]["state"] == "hanging" and out["verdict_agrees"] is True
        assert not out["diverged"]
        assert out["max_tracking_error_m"] <= TRACKING_BOUND_M
        off = out["hang_offset_m"]
        assert off[2] < -0.2 and abs(off[0]) < abs(off[2]), off  # below the branch (swinging), not beside it
    assert sum(r[1] == "perched" for r in rows) >= 4, rows  # the load test refuses the odd one
    print("\nseed | outcome | wraps end of wrapping | wraps final (stack) | wraps final (truth) | disarm t | "
          "hang offset | max tracking error | wall s")
    for r in rows:
        print(" | ".join(str(v) for v in r))
    print(f"wraps >= 2 at the end of wrapping: {sum(r[2] >= 2.0 for r in rows)}/5")


CLOSED_LOOP = (*POLICY, "--closed-loop")


@pytest.mark.slow
@pytest.mark.parametrize("seed", [2, 3])
def test_the_path_policy_perches_and_its_approach_is_a_path(tmp_path, seed):
    """The bundled path (offset) SACfD [A, A-] policy flown by the whole stack closed loop: it
    perches and hangs by the ground truth, its approach within the stack's tracking limit, and the
    approach's consecutive setpoints (what the stack sent PX4) at most 0.2 m apart: the path the
    policy made, flown as it is."""
    rc, out, lines, blog = sim_mission(tmp_path, *CLOSED_LOOP, seed=seed)
    check_invariants(rc, out, blog)
    assert rc == 0 and out["outcome"] == "perched" and out["hanging_truth"] is True, out["outcome"]
    assert out["max_tracking_error_by_phase_m"]["approach"] <= 0.6
    log = topics(out["log"])
    sps = [s for s in log["/setpoint"] if s.get("phase") == "approach" and s["kind"] == "position_velocity"]
    assert len(sps) > 20
    steps = np.linalg.norm(np.diff(np.array([s["position"] for s in sps]), axis=0), axis=1)
    assert steps.max() <= 0.2 + 1e-9, steps.max()
    assert out["max_approach_setpoint_step_m"] == pytest.approx(steps.max(), abs=1e-4)  # the result says the same


@pytest.mark.slow
def test_where_the_vehicle_tracks_its_path_the_open_loop_flies_the_tracked_rollout_and_perches(tmp_path):
    """``mission_configs/nominal_px4_floor.toml`` (PX4's thrust floor; its open-loop rollout feeds
    the policy where PX4's position loop would have the vehicle, ``[approach] rollout_vehicle``)
    with the policy trained there, open loop through the whole stack: the approach's setpoints are
    that tracked rollout's waypoints (the plan made here from the same file and config; each
    waypoint is held for its interval, so consecutive equal setpoints are one), not the
    waypoint rollout's, the vehicle follows them within 0.4 m, it perches and hangs, and the
    flight's own log says the model predicted the vehicle (``flightstack log --tracking``)."""
    cfg = load_config(REPO / "mission_configs/nominal_px4_floor.toml")
    policy = load_policy(REPO / FAITHFUL_POLICY, cfg)
    tracked = make_plan(policy, cfg).waypoints
    untracked = make_plan(policy, cfg.replace(approach={"rollout_vehicle": "waypoint"})).waypoints
    rc, out, lines, blog = sim_mission(tmp_path, "--policy", FAITHFUL_POLICY,
                                       config="mission_configs/nominal_px4_floor.toml")
    check_invariants(rc, out, blog)
    assert rc == 0 and out["outcome"] == "perched" and out["hanging_truth"] is True, out["outcome"]
    assert out["max_tracking_error_by_phase_m"]["approach"] <= 0.4
    sps = [np.array(s["position"]) for s in topics(out["log"])["/setpoint"]
           if s.get("phase") == "approach" and s["kind"] == "position_velocity"]
    flown = [p for k, p in enumerate(sps) if k == 0 or not np.allclose(p, sps[k - 1])]  # each waypoint once
    n = min(len(flown), 20)
    # to 0.1 mm: the vehicle's gains come back over MAVLink as float32
    assert n >= 15 and np.abs(np.array(flown[:n]) - tracked[1:n + 1]).max() < 1e-4
    assert np.abs(untracked[1:n + 1] - tracked[1:n + 1]).max() > 0.05  # the rollouts differ: this one flew
    # the model against this flight's own log (flightstack log --tracking): centimetres where the
    # vehicle ran tenths of a metre behind its setpoints
    r = subprocess.run([sys.executable, "-m", "flightstack.app.cli", "log", out["log"], "--config",
                        "mission_configs/nominal_px4_floor.toml", "--tracking"], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    fit = json.loads(r.stdout.splitlines()[-1])["tracking_model"]
    assert fit["free_max_lag_m"] > 0.4 and fit["free_max_error_m"] < 0.12 and fit["free_samples"] >= 20, fit


@pytest.mark.slow
@pytest.mark.parametrize("case", ["tether_0.8m", "tether_1.2m", "weight_5g", "weight_20g"])
def test_robustness_case(tmp_path, case):
    rc, out, lines, blog = sim_mission(tmp_path, *POLICY, "--allow-untrained-mission",
                                       config=f"mission_configs/robustness/{case}.toml")
    check_invariants(rc, out, blog)
    assert any("[WARN] policy:" in ln and "OUTSIDE what it was trained for" in ln for ln in lines)
    print(f"\n{case}: {out['outcome'][:90]} wraps={out['wraps_end_of_wrapping']}/{out['wraps_final']} "
          f"hanging={out['hanging_truth']} offset={out['hang_offset_m']}")


# ------------------------------------------------------------------------------------ faults
# scenario -> (regex the stack's reason must match, what the vehicle's end state must be)
#   "ground": never armed or disarmed on the ground; "air": armed in the air at the end (the
#   stack's hold, then PX4's HOLD, or the bridge's failsafe); "gone": the bridge was killed;
#   "tethered": an abort with the tether round the branch: hold clear of it, then the stack's
#   letdown (PX4's auto-disarm off) until the load test shows the tether carries it and the
#   stack's kill (a hang here); never PX4's land-detector disarm on the tether;
#   "ground or air": the phase the stack detects it in is chance (20 % random loss from t = 0:
#   the preflight's 1 s window reads above the 10 % limit in about 95 % of runs, else the
#   in-flight monitor does), the safe state of that phase either way.
FAULTS = {
    "mocap_dropout_approach": (r"mocap \w+ stale", "tethered"),
    "mocap_stopped": (r"mocap \w+ stale", "air"),
    "mocap_half_rate": (r"rate .* outside", "ground"),
    "mocap_latency_50ms": (r"mocap drone latency (4[5-9]|5\d) ms > 30 ms", "air"),
    "mocap_nan": (r"non-finite \(NaN\)", "tethered"),
    "mavlink_drop_20": (r"MAVLink link lossy: \d+ % of the requested ATTITUDE_QUATERNION stream lost", "ground or air"),
    "mavlink_drop_20_takeoff": (r"in (takeoff|approach|wrapping|descent): hold position in the air: MAVLink link lossy", "air"),
    "bridge_killed_approach": (r"mocap \w+ stale|heartbeat", "gone"),
    "offboard_denied": (r"offboard", "ground"),
    "arming_denied": (r"arm", "ground"),
    "policy_out_of_volume": (r"flight volume", "ground"),
    "branch_moved": (r"branch", "ground"),
    "sigterm_preflight": (r"signal", "ground"),
    "sigterm_takeoff": (r"signal", "air"),
    "sigterm_approach": (r"signal", "air"),
    "sigterm_wrapping": (r"signal", "tethered"),
    "tethered_abort_wrapping": (r"signal", "tethered"),
}


# offboard_denied once hung 240 s in a clean CI run: the process had printed its result
# and hung at exit, joining a thread blocked in MAVSDK's offboard stop, which was still in flight
# when MAVSDK was destroyed (a native call in flight at destroy() never returns: measured). The
# adapter's threads are daemons, commands are awaited in the step with a timeout, and close() waits
# for the ones in flight; the test's timeout is below the mission's so a hang is a failure here.
@pytest.mark.parametrize("scenario", sorted(FAULTS))
def test_fault_scenario_ends_safe_and_named(tmp_path, scenario):
    pattern, end = FAULTS[scenario]
    rc, out, lines, blog = sim_mission(tmp_path, "--scripted", "--faults", f"mission_configs/faults/{scenario}.toml",
                                       timeout=150.0)
    check_invariants(rc, out, blog)
    assert rc == 1, out["outcome"]
    assert out["outcome"].startswith("fault "), out["outcome"]
    assert re.search(pattern, out["outcome"], re.I), out["outcome"]
    bf = out["bridge_final"]
    if end == "ground or air":
        end = "air" if any("Released from the launch stand" in ln for ln in blog) else "ground"
    if end == "ground":
        assert not any("Released from the launch stand" in ln for ln in blog), blog[-10:]
        assert bf is not None and not bf["armed"]
    elif end == "air":
        assert any("Released from the launch stand" in ln for ln in blog)
        landed = any("after landing" in ln for ln in disarm_lines(blog))
        # where the fault's timing lets the approach carry the weight over the bar before the abort,
        # the abort is tethered: the stack's letdown, ending with its kill still on the floor
        se = out.get("safe_end") or {}
        floored = (se.get("kind") == "tethered letdown" and se.get("end") == "on_the_ground"
                   and out["truth"]["state"] == "on the floor")
        assert bf is not None and (bf["armed"] or landed or floored), (bf, disarm_lines(blog))
        assert floored or not air_disarm_lines(blog), disarm_lines(blog)
        assert bf["mode"] in ("HOLD", "DESCEND", "LAND", "OFFBOARD"), bf
    elif end == "tethered":
        assert any("tethered abort" in ln and "the stack lets it down" in ln for ln in lines), lines[-8:]
        assert any("load test" in ln for ln in lines), lines[-8:]
        assert not any("after landing" in ln for ln in blog)  # PX4's auto-disarm was off
        params = [i for i, ln in enumerate(blog) if "param COM_DISARM_LAND" in ln]
        kill = next(i for i, ln in enumerate(blog) if "Disarmed forced (kill)" in ln)
        assert [blog[i].split("= ")[-1] for i in params] == ["-1", "2"] and params[0] < kill < params[1], blog[-8:]
        assert bf is not None and not bf["armed"], bf
        assert out["safe_end"]["end"] == "hangs" and out["safe_end"]["com_disarm_land_restored"]
        assert out["stack_end"] == "hanging, disarmed by the stack" and out["truth"]["state"] == "hanging", out["truth"]
    else:  # the vehicle vanished: the stack must still end in its own hold and say so
        assert bf is None
    log = topics(out["log"])
    assert {"/phase", "/preflight", "/mocap/drone", "/truth"} <= set(log), sorted(log)
    ends = [p for p in log["/phase"] if p.get("to") == "abort"]
    assert ends, log["/phase"][-3:]
    if end != "ground":
        assert {"/setpoint", "/telemetry", "/estimate/drone"} <= set(log)
        # the log runs to the end: the last setpoint was written after the abort
        assert log["/setpoint"][-1]["t"] >= ends[0]["t"]


# descent faults -> how the scripted mission must end. Each fault begins about 1.5 s into the
# descent (from_release 5.0 s; the descent runs 3.6 to 8.6 s after the release).
#   "blind": the mocap stops or freezes: the stack aborts (stale), PX4's failsafe DESCEND lets the
#   vehicle down and its land detector disarms it; the stack says it does not know where it ended;
#   "let down": the cord slid off the bar: the stack sees the vehicle fall away, aborts, and its
#   letdown takes it to the floor (or to a wrap the load test shows holding) and disarms it;
#   "hang": the wraps slid and held again: the perch check waits for the hold, then the kill.
DESCENT_FAULTS = {
    "mocap_stopped_descent": (r"in descent: .*mocap drone stale", "blind"),
    "mocap_freeze_descent": (r"in descent: .*frozen tracker", "blind"),
    "branch_slip_descent": (r"in descent: .*tether not holding", "let down"),
    # a partial slip: the stack's perch, or its load test seeing the slide and the letdown after it
    "branch_slip_partial_descent": (r"in descent: .*(load test failed|tether not holding)", "hang or let down"),
}


@pytest.mark.slow
@pytest.mark.parametrize("scenario", sorted(DESCENT_FAULTS))
def test_a_descent_fault_ends_safe_with_nothing_lost(tmp_path, scenario):
    pattern, end = DESCENT_FAULTS[scenario]
    rc, out, lines, blog = sim_mission(tmp_path, "--scripted", "--faults", f"mission_configs/faults/{scenario}.toml",
                                       timeout=150.0)
    check_invariants(rc, out, blog)
    assert out["phase_durations_s"].get("descent"), out["phase_durations_s"]  # it reached the descent
    bf = out["bridge_final"]
    assert bf is not None and not bf["armed"], bf  # never left armed
    if end == "hang or let down":
        end = "hang" if rc == 0 else "let down"
    if end == "hang":
        assert rc == 0 and out["outcome"] == "perched" and out["truth"]["state"] == "hanging", out["outcome"]
        assert out["verdict_agrees"] is True
        return
    assert rc == 1 and re.search(pattern, out["outcome"]), out["outcome"]
    se = out["safe_end"]
    assert se and se["disarmed"], se
    if end == "blind":  # no estimate: PX4's failsafe lets it down and PX4's land detector disarms it
        assert not any("Disarmed forced (kill)" in ln for ln in blog)  # no kill by the stack
        assert any("Disarmed after landing" in ln for ln in blog), blog[-8:]
        assert se["kind"] == "tethered land" and se["letdown"].startswith("PX4 DESCEND") and out["stack_blind"] is True
        assert out["stack_end"] == "unknown (no fresh mocap), disarmed by PX4"
        assert out["truth"]["state"] in ("hanging", "on the floor"), out["truth"]
    else:  # the stack's letdown: its disarm on the floor, or its kill after the load test
        assert not any("after landing" in ln for ln in blog)  # PX4's auto-disarm was off
        assert se["kind"] == "tethered letdown" and se["end"] in ("on_the_ground", "hangs") and out["verdict_agrees"] is True
        assert out["truth"]["state"] == ("on the floor" if se["end"] == "on_the_ground" else "hanging"), out["truth"]
        assert "fell" not in out["stack_end"] and se["com_disarm_land_restored"], out
    # the log keeps what happened after the abort
    log = topics(out["log"])
    assert any(r.get("event") == "tethered_land_end" for r in log["/event"])


def _sim_records(log: str) -> dict[str, list[dict]]:
    """The flight log's records that are on simulated time: all but ``/telemetry`` (stamped when
    MAVSDK's callback reached the loop, a wall-time arrival) and the vehicle check's URL (the
    run's free port)."""
    out = {k: v for k, v in topics(log).items() if k != "/telemetry"}
    out["/preflight"] = [r for r in out.get("/preflight", []) if r.get("name") != "vehicle"]
    return out


def test_fault_run_is_reproducible_with_a_cpu_hog(tmp_path):
    """A fault run with a seed gives the same result twice, the second beside a CPU hog: the JSON
    line (but wall time and file names) and every simulated-time record of the flight log. The
    scenario stops mocap mid-approach, so the vision stream to PX4 stops with it and the bridge's
    failsafe (DESCEND 1 s after the last vision estimate) lands on the same tick only if the
    forwarder runs on the lockstep clock (it ran on wall time: the failsafe moved by several
    ticks between runs); the bridge's end is TAIL_S simulated seconds after the abort."""
    import subprocess as sp

    runs = []
    for name, hog in (("alone", False), ("hog", True)):
        hog_proc = sp.Popen([sys.executable, "-c", "while True: pass"]) if hog else None
        try:
            rc, out, lines, blog = sim_mission(tmp_path / name, "--scripted", "--faults",
                                               "mission_configs/faults/mocap_stopped.toml", seed=3, timeout=150.0)
        finally:
            if hog_proc is not None:
                hog_proc.kill()
                hog_proc.wait()
        check_invariants(rc, out, blog)
        runs.append((out, _sim_records(out["log"]), blog))
    (a, la, ba), (b, lb, bb) = runs
    assert re.search(r"mocap \w+ stale", a["outcome"]), a["outcome"]
    assert any("Mode DESCEND (failsafe" in ln for ln in ba), ba[-8:]  # the vision loss reached PX4
    volatile = {"wall_time_s", "wall_marks_s", "log", "bridge_log"}
    assert {k: v for k, v in a.items() if k not in volatile} == {k: v for k, v in b.items() if k not in volatile}
    # the bridge was stopped TAIL_S simulated seconds after the hand-over to PX4, held at a tick
    handed = [r for r in la["/event"] if r.get("event") == "handed_to_px4"]
    assert handed and a["bridge_final"]["t"] == pytest.approx(handed[0]["t"] + TAIL_S, abs=0.011)
    assert sorted(la) == sorted(lb)
    for topic in la:
        assert la[topic] == lb[topic], topic
    modes = [(r["step"], r["mode"]) for r in la["/truth"]]
    first_descend = next(st for st, m in modes if m == "DESCEND")
    print(f"\nidentical: {len(la['/truth'])} truth records, DESCEND from step {first_descend}, "
          f"bridge end t = {a['bridge_final']['t']} s; wall {a['wall_time_s']} s / {b['wall_time_s']} s (hog)")


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["sigterm_descent"])
def test_faults_the_mission_may_fly_through(tmp_path, scenario):
    """The descent lasts a step or two (docs/missions.md), so a SIGTERM in it may come after the
    perch: whatever happens, the invariants hold and an abort names its cause. (20 % MAVLink loss
    and 50 ms of mocap latency are no longer flown through: test_fault_scenario_ends_safe_and_named.)"""
    rc, out, lines, blog = sim_mission(tmp_path, "--scripted", "--faults", f"mission_configs/faults/{scenario}.toml")
    check_invariants(rc, out, blog)
    if scenario == "sigterm_descent" and out["faults_fired"]:
        assert rc == 1 and "signal" in out["outcome"]
    print(f"\n{scenario}: rc={rc} {out['outcome'][:100]} fired={out['faults_fired']}")


def test_log_plot_writes_three_pngs(tmp_path):
    rc, out, lines, blog = sim_mission(tmp_path, "--scripted", "--faults", "mission_configs/faults/sigterm_wrapping.toml")
    r = subprocess.run([sys.executable, "-m", "flightstack.app.cli", "log", out["log"], "--plot", "--config",
                        "mission_configs/nominal.toml", "--out-dir", str(tmp_path / "png")],
                       cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads(r.stdout.splitlines()[-1])
    assert len(res["plots"]) == 3 and all(Path(p).stat().st_size > 10000 for p in res["plots"])
    assert res["topics"]["/truth"] > 100 and res["topics"]["/setpoint"] > 50


def test_truth_perch_applies_the_perch_definition_to_the_ground_truth():
    """The bridge's sub-criteria of the armed flight and the hang at its exit: all must hold, and
    each one that does not is named."""
    from flightstack.core.config import load_config

    cfg = load_config("mission_configs/nominal.toml")
    below = [0.0, 0.0, cfg.branch.position_m[2] - 0.6]  # hanging 0.6 m under the bar
    good = {"on_bar": True, "clearance": True, "no_fouling": True, "min_hull_axis_m": 0.21, "body_contact": False}
    tp = truth_perch(good, below, cfg)
    assert tp["success"] and tp["failed"] is None and tp["descends"]
    tp = truth_perch({**good, "clearance": False, "min_hull_axis_m": 0.07}, below, cfg)
    assert not tp["success"] and "within 0.07 m of the branch axis (limit 0.15 m)" in tp["failed"]
    tp = truth_perch({**good, "no_fouling": False}, [0.0, 0.0, 0.1], cfg)  # fouled, and on the floor
    assert not tp["success"] and "touched the drone" in tp["failed"] and "does not hang" in tp["failed"]
    assert truth_perch(None, below, cfg) is None  # no exit report from the bridge
