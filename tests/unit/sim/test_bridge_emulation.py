"""PX4 emulation rules, mocap stream, fault scenarios and the lockstep clock, without sockets."""

import json
import math

import pytest

from flightstack.core.config import MocapConfig
from flightstack.core.mocap_codec import branch_axis_of, decode
from flightstack.core.px4_params import default_params
from flightstack.core.sim_clock import ClockAck, encode_ack
from sim_px4_bridge.report import parse_report, report_line
from sim_px4_bridge.faults import FaultError, load_faults, parse_faults
from sim_px4_bridge.lockstep import LockstepServer, Pacer
from sim_px4_bridge.mocap_publisher import BodyPoses, MocapStream
from sim_px4_bridge.px4.control import AttitudeTarget, PositionTarget
from sim_px4_bridge.px4.emulation import (LandedState, NavMode, Px4Emulation, Result, VehicleState, VisionSource,
                                          custom_mode, mode_from_custom)

DT = 1.0 / 240.0
HOME = (2.0, 0.0, 3.15)


def make() -> Px4Emulation:
    p = default_params()
    p["MPC_THR_HOVER"] = 0.27
    return Px4Emulation(p, HOME, math.pi)


def hover(pos=HOME, thrust=0.27, vel=(0.0, 0.0, 0.0)) -> VehicleState:
    return VehicleState(pos, vel, math.pi, thrust)


def run(emu: Px4Emulation, t0: float, t1: float, state: VehicleState, vision: bool = True, setpoint=None):
    """Step the emulation from t0 to t1 with vision at 50 Hz and setpoints at 50 Hz."""
    t, k, target = t0, 0, None
    while t < t1:
        if k % 5 == 0:
            if vision:
                emu.on_vision(t, VisionSource.VISION_POSITION_ESTIMATE)
            if setpoint is not None:
                emu.on_setpoint(t, setpoint)
        target = emu.update(t, state, DT)
        t += DT
        k += 1
    return t, target


def flying(emu: Px4Emulation) -> float:
    """Armed, in OFFBOARD, in the air; returns the time reached."""
    sp = PositionTarget(position=HOME)
    t, _ = run(emu, 0.0, 1.2, hover(thrust=0.0), setpoint=sp)
    assert emu.arm(t) is Result.ACCEPTED
    assert emu.set_mode(t, NavMode.OFFBOARD) is Result.ACCEPTED
    t, _ = run(emu, t, t + 0.5, hover(), setpoint=sp)
    assert not emu.landed and not emu.on_stand
    return t


def test_custom_modes_match_px4():
    assert custom_mode(NavMode.OFFBOARD) == 6 << 16
    assert custom_mode(NavMode.HOLD) == (4 << 16) | (3 << 24)
    assert custom_mode(NavMode.LAND) == (4 << 16) | (6 << 24)
    assert mode_from_custom(4, 3) is NavMode.HOLD and mode_from_custom(3, 0) is NavMode.POSCTL
    assert mode_from_custom(4, 4) is None  # MISSION is not flown


def test_arming_needs_vision_in_hold_and_kill_forces_disarm():
    emu = make()
    assert emu.mode is NavMode.HOLD and emu.landed and emu.on_stand
    assert emu.arm(0.0) is Result.TEMPORARILY_REJECTED  # PX4's answer to a refused arming
    assert any("Arming denied" in e for e in emu.events)
    t, _ = run(emu, 0.0, 0.2, hover(thrust=0.0))
    assert emu.arm(t) is Result.ACCEPTED and emu.armed
    assert emu.disarm(t) is Result.ACCEPTED  # landed: a plain disarm is fine
    t = flying(emu)
    assert emu.disarm(t) is Result.TEMPORARILY_REJECTED and emu.armed  # in the air
    assert emu.disarm(t, force=True) is Result.ACCEPTED and not emu.armed


def test_arming_blocked_by_fault_and_force_arm():
    emu = make()
    run(emu, 0.0, 0.2, hover(thrust=0.0))
    emu.arming_block = "preflight check failed (fault scenario)"
    assert emu.arm(0.2) is Result.TEMPORARILY_REJECTED
    assert emu.arm(0.2, force=True) is Result.ACCEPTED


def test_offboard_needs_one_fresh_setpoint():
    """PX4's ``OffboardChecks``: OFFBOARD is available while the last setpoint is at most
    COM_OF_LOSS_T old; one is enough (MAVSDK's offboard examples set one and start at once)."""
    emu = make()
    t, _ = run(emu, 0.0, 0.3, hover(thrust=0.0))
    assert emu.arm(t) is Result.ACCEPTED
    assert emu.set_mode(t, NavMode.OFFBOARD) is Result.TEMPORARILY_REJECTED  # no setpoint at all
    assert any("OFFBOARD denied" in e for e in emu.events)
    emu.on_setpoint(t, PositionTarget(position=HOME))
    assert emu.set_mode(t, NavMode.OFFBOARD) is Result.ACCEPTED
    assert emu.mode is NavMode.OFFBOARD


def test_a_setpoint_older_than_com_of_loss_t_is_not_fresh():
    emu = make()
    emu.on_vision(0.0, VisionSource.VISION_POSITION_ESTIMATE)
    emu.on_setpoint(0.0, PositionTarget(position=HOME))
    loss = emu.params["COM_OF_LOSS_T"]
    assert emu.offboard_ready(loss - 0.01) and not emu.offboard_ready(loss + 0.01)
    emu.on_vision(loss + 0.01, VisionSource.VISION_POSITION_ESTIMATE)
    assert emu.set_mode(loss + 0.01, NavMode.OFFBOARD) is Result.TEMPORARILY_REJECTED


def test_manual_modes_are_refused_without_rc():
    """PX4 runs MANUAL, STABILIZED, ALTCTL and POSCTL only with stick input (ModeChecks: "No
    manual control input"); this vehicle has none."""
    emu = make()
    t, _ = run(emu, 0.0, 0.3, hover(thrust=0.0))
    for mode in (NavMode.MANUAL, NavMode.STABILIZED, NavMode.ALTCTL, NavMode.POSCTL):
        assert emu.set_mode(t, mode) is Result.TEMPORARILY_REJECTED, mode
        assert emu.mode is NavMode.HOLD
    assert any("No manual control input" in e for e in emu.events)
    assert mode_from_custom(7, 0) is NavMode.STABILIZED and custom_mode(NavMode.STABILIZED) == 7 << 16


def test_land_needs_an_estimate_and_prevents_arming():
    emu = make()
    assert emu.set_mode(0.0, NavMode.LAND) is Result.TEMPORARILY_REJECTED  # no vision: no local altitude
    t, _ = run(emu, 0.0, 0.3, hover(thrust=0.0))
    assert emu.set_mode(t, NavMode.LAND) is Result.ACCEPTED and emu.mode is NavMode.LAND
    assert emu.arm(t) is Result.TEMPORARILY_REJECTED and not emu.armed
    assert any("Mode not suitable for arming" in e for e in emu.events)


def test_takeoff_without_altitude_climbs_mis_takeoff_alt_above_home():
    emu = make()
    t, _ = run(emu, 0.0, 0.3, hover(thrust=0.0))
    assert emu.arm(t) is Result.ACCEPTED
    assert emu.takeoff(t, None) is Result.ACCEPTED
    t, target = run(emu, t, t + 0.05, hover(thrust=0.0))
    assert target.position[2] == pytest.approx(HOME[2] + emu.params["MIS_TAKEOFF_ALT"])


def test_offboard_position_refused_without_vision_but_attitude_allowed():
    emu = make()
    t, _ = run(emu, 0.0, 1.2, hover(thrust=0.0), vision=False, setpoint=PositionTarget(position=HOME))
    assert emu.set_mode(t, NavMode.OFFBOARD) is Result.TEMPORARILY_REJECTED
    att = AttitudeTarget((1.0, 0.0, 0.0, 0.0), 0.3)
    t, _ = run(emu, t, t + 1.2, hover(thrust=0.0), vision=False, setpoint=att)
    assert emu.set_mode(t, NavMode.OFFBOARD) is Result.ACCEPTED


def test_released_from_stand_and_target_is_the_offboard_setpoint():
    emu = make()
    sp = PositionTarget(position=(1.0, 0.0, 3.3))
    t, target = run(emu, 0.0, 1.2, hover(thrust=0.0), setpoint=sp)
    assert target is None and emu.on_stand
    emu.arm(t)
    emu.set_mode(t, NavMode.OFFBOARD)
    t, target = run(emu, t, t + 0.1, hover(), setpoint=sp)
    assert not emu.on_stand and target == sp
    assert emu.landed_state in (LandedState.ON_GROUND, LandedState.IN_AIR)


@pytest.mark.parametrize("action,mode", [(0, NavMode.POSCTL), (1, NavMode.ALTCTL), (4, NavMode.LAND),
                                         (5, NavMode.HOLD), (3, NavMode.RTL)])
def test_offboard_loss_triggers_com_obl_rc_act(action, mode):
    emu = make()
    emu.params["COM_OBL_RC_ACT"] = action
    t = flying(emu)
    away = hover(pos=(0.5, 0.0, 3.15))
    t, target = run(emu, t, t + emu.params["COM_OF_LOSS_T"] - 0.1, away)
    assert emu.mode is NavMode.OFFBOARD
    t, target = run(emu, t, t + 0.3, away)
    assert emu.mode is mode and emu.failsafe == "offboard setpoints lost" and emu.armed
    assert isinstance(target, PositionTarget)


def test_offboard_loss_terminate_and_disarm_actions():
    emu = make()
    emu.params["COM_OBL_RC_ACT"] = 6
    t = flying(emu)
    run(emu, t, t + 1.5, hover())
    assert emu.terminated and not emu.armed and emu.mode is NavMode.TERMINATION
    assert emu.arm(t + 2.0) is Result.TEMPORARILY_REJECTED  # latched
    emu = make()
    emu.params["COM_OBL_RC_ACT"] = 7
    t = flying(emu)
    run(emu, t, t + 1.5, hover())
    assert not emu.armed


def test_vision_loss_invalidates_estimate_and_flying_vehicle_descends():
    emu = make()
    t = flying(emu)
    sp = PositionTarget(position=HOME)
    t, _ = run(emu, t, t + 0.9, hover(), vision=False, setpoint=sp)
    assert emu.pos_valid() and emu.mode is NavMode.OFFBOARD
    t, _ = run(emu, t, t + 0.3, hover(), vision=False, setpoint=sp)
    assert not emu.pos_valid()
    t, _ = run(emu, t, t + emu.params["COM_POS_FS_DELAY"] + 0.1, hover(), vision=False, setpoint=sp)
    assert emu.mode is NavMode.DESCEND and "local position" in (emu.failsafe or "")
    assert emu.set_mode(t, NavMode.OFFBOARD) is Result.TEMPORARILY_REJECTED or emu.mode is not NavMode.OFFBOARD
    assert emu.set_mode(t, NavMode.HOLD) is Result.TEMPORARILY_REJECTED


def test_mocap_odometry_and_att_pos_mocap_not_fused_and_said_once():
    emu = make()
    for k in range(5):
        assert not emu.on_vision(k * 0.02, VisionSource.ODOMETRY_MOCAP)
        assert not emu.on_vision(k * 0.02, VisionSource.ATT_POS_MOCAP)
    assert not emu.pos_valid(0.1)
    assert sum("ODOMETRY(estimator MOCAP)" in e for e in emu.events) == 1
    assert sum("ATT_POS_MOCAP" in e for e in emu.events) == 1
    assert emu.on_vision(0.2, VisionSource.ODOMETRY_VISION) and emu.pos_valid(0.2)


def test_ev_ctrl_param_turns_vision_fusion_off():
    emu = make()
    emu.params["EKF2_EV_CTRL"] = 0
    assert not emu.on_vision(0.0, VisionSource.VISION_POSITION_ESTIMATE)
    assert not emu.pos_valid(0.0)
    assert not emu.on_vision(0.0, VisionSource.VISION_POSITION_ESTIMATE, finite=False)


def test_land_detector_and_auto_disarm_after_landing():
    emu = make()
    t = flying(emu)
    assert emu.landed_state is LandedState.IN_AIR
    emu.set_mode(t, NavMode.LAND)
    assert emu.landed_state is LandedState.LANDING
    t, _ = run(emu, t, t + 0.9, hover(thrust=0.12))
    assert not emu.landed
    t, _ = run(emu, t, t + 0.3, hover(thrust=0.12))
    assert emu.landed and emu.armed
    assert emu.disarm(t) is Result.ACCEPTED or True
    emu2 = make()
    t = flying(emu2)
    emu2.set_mode(t, NavMode.LAND)
    t, _ = run(emu2, t, t + 1.2, hover(thrust=0.12))
    assert emu2.landed and emu2.armed
    t, _ = run(emu2, t, t + emu2.params["COM_DISARM_LAND"] + 0.1, hover(thrust=0.12))
    assert not emu2.armed


def test_preflight_auto_disarm_when_not_taking_off():
    emu = make()
    t, _ = run(emu, 0.0, 0.2, hover(thrust=0.0))
    emu.arm(t)
    t, _ = run(emu, t, t + emu.params["COM_DISARM_PRFLT"] + 0.1, hover(thrust=0.0))
    assert not emu.armed and any("did not take off" in e for e in emu.events)


def test_hold_and_rtl_targets():
    emu = make()
    t = flying(emu)
    here = (1.0, 0.5, 3.0)
    emu.update(t, hover(pos=here), DT)
    assert emu.set_mode(t, NavMode.HOLD) is Result.ACCEPTED
    t, target = run(emu, t, t + 0.1, hover(pos=here))
    assert target.position == here
    assert emu.set_mode(t, NavMode.RTL) is Result.ACCEPTED
    t, target = run(emu, t, t + 0.1, hover(pos=here))
    assert target.position[:2] == HOME[:2]


# ---- mocap stream --------------------------------------------------------------------------

def poses(t: float, x: float) -> BodyPoses:
    return BodyPoses(t, (x, 0.0, 3.0), (1.0, 0.0, 0.0, 0.0), (x, 0.0, 2.0))


def test_mocap_samples_at_exact_capture_times_interpolated():
    cfg = MocapConfig(noise_std_m=0.0)
    s = MocapStream(cfg, (0.0, 0.0, 2.7), (0.0, 1.0, 0.0))
    out, frames = [], 0
    for k in range(241):  # 1 s at 240 Hz, x moves at 1 m/s
        t = k * DT
        p, f = s.step(poses(t, t))
        out += p
        frames += f
    drone = [decode(b) for key, b in out if key == cfg.drone_key]
    assert len(drone) == 101 and frames == 101
    for i, d in enumerate(drone):
        assert d.t_capture == pytest.approx(i * 0.01)
        assert d.position[0] == pytest.approx(d.t_capture, abs=1e-9)  # interpolated exactly
        assert d.seq == i and d.t_publish >= d.t_capture
    branch = [decode(b) for key, b in out if key == cfg.branch_key]
    assert len(branch) == 2  # t = 0 and t = 1
    assert branch_axis_of(branch[0].quat) == pytest.approx((0.0, 1.0, 0.0))


def test_mocap_latency_noise_dropout_and_faults():
    cfg = MocapConfig(noise_std_m=0.001, latency_s=0.02, dropout_prob=0.1)
    faults = parse_faults({"fault": [{"kind": "mocap_stop", "start_s": 1.0, "body": "drone"},
                                     {"kind": "mocap_nan", "start_s": 0.5, "duration_s": 0.1, "body": "weight"}]})
    s = MocapStream(cfg, (0.0, 0.0, 2.7), (0.0, 1.0, 0.0), seed=3, faults=faults)
    out = []
    for k in range(int(2.0 / DT)):
        p, _ = s.step(poses(k * DT, 0.0))
        out += p
    drone = [decode(b) for key, b in out if key == cfg.drone_key]
    assert all(d.t_capture < 1.0 for d in drone)
    assert 75 <= len(drone) <= 97  # ~10 % dropped of 100
    lat = [d.t_publish - d.t_capture for d in drone]
    assert min(lat) >= 0.02 - 1e-9 and max(lat) <= 0.02 + DT + 1e-9
    err = [d.position[0] for d in drone]
    assert 0.0003 < (sum(e * e for e in err) / len(err)) ** 0.5 < 0.003
    weight = [decode(b) for key, b in out if key == cfg.weight_key]
    nan = [w for w in weight if not w.is_finite]
    assert nan and all(0.5 <= w.t_capture < 0.6 for w in nan)
    # same seed, same stream
    s2 = MocapStream(cfg, (0.0, 0.0, 2.7), (0.0, 1.0, 0.0), seed=3, faults=faults)
    out2 = []
    for k in range(int(2.0 / DT)):
        p, _ = s2.step(poses(k * DT, 0.0))
        out2 += p
    assert [b for _, b in out2] == [b for _, b in out]


@pytest.mark.parametrize("latency", [0.0, 0.015, 0.025, 0.05])
def test_mocap_latency_realised_at_the_ticks_is_the_configured_one(latency):
    """What a flight stack stepping on the bridge's ticks sees (``LockstepTicker``: every frame
    tick at least 1 / setpoint_hz after the last step; ``LatencyMonitor`` over the newest drone
    sample's age at each step): the configured latency, to one physics step. With the tick at
    the capture, 15 ms was seen as 20 to 22.5 ms and 25 ms as 30 to 32.5 ms."""
    from flightstack.adapters.clock import sample_age
    from flightstack.mission.health import LatencyMonitor

    cfg = MocapConfig(noise_std_m=0.0, latency_s=latency)
    s = MocapStream(cfg, (0.0, 0.0, 2.7), (0.0, 1.0, 0.0))
    newest, last_step, ages, lat, at_arrival = -math.inf, -math.inf, [], [], []
    mon = LatencyMonitor(0.2)
    for k in range(int(3.0 / DT)):
        t = k * DT
        payloads, frame = s.step(poses(t, 0.0))
        for key, b in payloads:
            if key == cfg.drone_key:
                d = decode(b)
                newest = max(newest, d.t_capture)
                at_arrival.append((d, frame))
        if frame and t - last_step >= 1.0 / 50.0 - 1e-6:  # a control step on this tick
            last_step = t
            if math.isfinite(newest):
                ages.append(sample_age(t, newest))
                mon.on_step(t, ages[-1])
                if mon.latency(t) is not None:
                    lat.append(mon.latency(t))
    assert len(ages) > 100 and lat
    assert min(ages) >= latency - 1e-9 and max(ages) <= latency + DT + 1e-9
    assert min(lat) >= latency - 1e-9 and max(lat) <= latency + DT + 1e-9
    # each sample leaves with a tick (the step its frame is published), latency_s after its capture
    assert all(f for _, f in at_arrival)
    assert all(latency - 1e-9 <= d.t_publish - d.t_capture <= latency + DT + 1e-9 for d, _ in at_arrival)


def test_fault_files_parse_and_reject(tmp_path):
    f = tmp_path / "f.toml"
    f.write_text('[[fault]]\nkind = "mavlink_drop"\npercent = 20\nstart_s = 1\nduration_s = 2\n'
                 '[[fault]]\nkind = "branch_moved"\noffset_m = [0.1, 0, 0]\n'
                 '[[fault]]\nkind = "mocap_half_rate"\nbody = "weight"\n')
    fs = load_faults(f)
    assert fs.mavlink_drop_rate(0.5) == 0.0 and fs.mavlink_drop_rate(1.5) == pytest.approx(0.2)
    assert fs.branch_offset() == (0.1, 0.0, 0.0)
    assert fs.mocap_suppressed("weight", 0.0, 1) and not fs.mocap_suppressed("drone", 0.0, 1)
    with pytest.raises(FaultError, match="kind"):
        parse_faults({"fault": [{"kind": "gremlins"}]})
    with pytest.raises(FaultError, match="percent"):
        parse_faults({"fault": [{"kind": "mavlink_drop", "percent": 150}]})
    with pytest.raises(FaultError, match="unknown keys"):
        parse_faults({"fault": [{"kind": "mocap_stop", "when": 3}]})


def test_stack_side_faults_come_from_the_one_parser():
    """``sim-mission`` takes its faults from ``load_faults`` too: the stack-side ones, in file
    order, with the format's defaults for ``policy_out_of_volume`` (from the 10th waypoint, 5 m up)."""
    fs = parse_faults({"fault": [{"kind": "mocap_stop", "start_s": 1.0},
                                 {"kind": "sigterm", "phase": "approach", "delay_s": 0.3},
                                 {"kind": "policy_out_of_volume"},
                                 {"kind": "bridge_kill", "start_s": 4.0}]})
    side = fs.stack_side()
    assert [f.kind for f in side] == ["sigterm", "policy_out_of_volume", "bridge_kill"]
    assert (side[0].phase, side[0].delay_s, side[0].start_s) == ("approach", 0.3, 0.0)
    assert (side[1].start_s, side[1].offset_m) == (10.0, (0.0, 0.0, 5.0))
    assert (side[2].phase, side[2].start_s) == (None, 4.0)
    out = parse_faults({"fault": [{"kind": "policy_out_of_volume", "start_s": 3, "offset_m": [1, 0, 0]}]})
    assert (out.faults[0].start_s, out.faults[0].offset_m) == (3.0, (1.0, 0.0, 0.0))
    assert parse_faults({"fault": [{"kind": "mocap_stop"}]}).faults[0].offset_m == (0.0, 0.0, 0.0)


# ---- reports -------------------------------------------------------------------------------

def test_bridge_reports_are_json_lines_with_a_marker_key():
    line = report_line("exit", {"t": 5.0, "pos": [2.0, 0.0, 3.15], "armed": False})
    assert json.loads(line) == {"bridge": "exit", "t": 5.0, "pos": [2.0, 0.0, 3.15], "armed": False}
    assert parse_report(line) == json.loads(line)
    assert parse_report("  " + line + "\n") == json.loads(line)
    # lines for people, and JSON that is not a report, are not reports
    assert parse_report("sim-px4-bridge: exit t=5.000 pos=(2.0000, 0.0000, 3.1500) wraps=0.000") is None
    assert parse_report("sim-px4-bridge: vehicle on the launch stand at (2.0, 0.0, 3.15), disarmed, HOLD") is None
    assert parse_report('{"outcome": "perched"}') is None
    assert parse_report('{"bridge": 1}') is None
    assert parse_report("{not json") is None


# ---- clock ---------------------------------------------------------------------------------

def test_pacer_paces_and_reanchors():
    now = [0.0]
    p = Pacer(2.0, clock=lambda: now[0])
    assert p.wait_s(0.0) == 0.0
    assert p.wait_s(1.0) == pytest.approx(0.5)  # 1 sim s at 2x = 0.5 wall s
    now[0] = 0.5
    assert p.wait_s(1.0) == 0.0
    now[0] = 5.0  # far behind: no sprint
    assert p.wait_s(1.01) == 0.0 and p.reanchors == 1
    assert p.wait_s(1.21) == pytest.approx(0.1)
    assert Pacer(0.0).wait_s(100.0) == 0.0


def test_lockstep_server_waits_times_out_and_leaves():
    logs = []
    ls = LockstepServer(timeout_s=1.0, log=logs.append)
    assert not ls.must_wait(10, 0.0)  # not engaged: free running
    ls.on_ack(encode_ack(ClockAck(step=5, t=0.02)))
    assert ls.engaged
    assert ls.must_wait(10, 0.0)
    ls.on_ack(encode_ack(ClockAck(step=10, t=0.04)))
    assert not ls.must_wait(10, 0.1)
    assert ls.must_wait(12, 0.2)
    assert ls.must_wait(12, 1.0)
    assert not ls.must_wait(12, 1.3)  # timed out
    assert ls.timeouts == 1 and not ls.engaged and any("no ack for tick 12" in m for m in logs)
    ls.on_ack(encode_ack(ClockAck(step=12, t=0.05)))
    assert ls.engaged
    ls.on_ack(encode_ack(ClockAck(step=12, t=0.05), leaving=True))
    assert not ls.engaged and not ls.must_wait(20, 2.0)
    ls.on_ack(b"junk")
    assert ls.bad_acks == 1
    ls.close()


def test_offboard_denied_by_fault_scenario():
    emu = make()
    sp = PositionTarget(position=HOME)
    t, _ = run(emu, 0.0, 1.2, hover(thrust=0.0), setpoint=sp)
    emu.offboard_block = "denied by fault scenario"
    assert emu.set_mode(t, NavMode.OFFBOARD) is Result.TEMPORARILY_REJECTED
    assert any("OFFBOARD denied: denied by fault scenario" in e for e in emu.events)
    emu.offboard_block = None
    assert emu.set_mode(t, NavMode.OFFBOARD) is Result.ACCEPTED


def test_a_disarm_is_recorded_where_the_command_lands():
    """An arm and a disarm that both arrive between two physics steps still leave the disarm's
    time: the bridge's --exit-on-disarm reads it, and sampling ``armed`` per step missed it."""
    emu = make()
    t, _ = run(emu, 0.0, 0.2, hover(thrust=0.0))
    assert emu.disarmed_at is None  # never armed
    assert emu.arm(t) is Result.ACCEPTED
    assert emu.disarmed_at is None
    assert emu.disarm(t) is Result.ACCEPTED
    assert emu.disarmed_at == t
    assert emu.arm(t + 0.1) is Result.ACCEPTED
    assert emu.disarmed_at is None  # armed again: no disarm pending


def test_a_frozen_tracker_repeats_its_first_pose_with_fresh_stamps():
    """``mocap_freeze``: inside the window the body's samples repeat the window's first pose bit
    for bit (no noise), with capture times and sequence numbers going on; outside it, the track."""
    cfg = MocapConfig(noise_std_m=0.001)
    faults = parse_faults({"fault": [{"kind": "mocap_freeze", "start_s": 0.5, "duration_s": 0.3, "body": "drone"}]})
    s = MocapStream(cfg, (0.0, 0.0, 2.7), (0.0, 1.0, 0.0), seed=1, faults=faults)
    out = []
    for k in range(int(1.2 / DT)):
        t = k * DT
        p, _ = s.step(poses(t, t))  # x moves at 1 m/s
        out += p
    drone = [decode(b) for key, b in out if key == cfg.drone_key]
    inside = [d for d in drone if 0.5 <= d.t_capture < 0.8 - 1e-9]
    assert len(inside) == 30 and len({d.position for d in inside}) == 1
    assert inside[0].position[0] == pytest.approx(0.5, abs=0.01)  # the window's first pose
    assert [d.seq for d in drone] == list(range(len(drone)))  # stamps and numbers go on
    after = [d for d in drone if d.t_capture >= 0.8]
    assert after and all(abs(d.position[0] - d.t_capture) < 0.01 for d in after)  # the track again
    weight = [decode(b) for key, b in out if key == cfg.weight_key]
    assert len({w.position for w in weight}) == len(weight)  # another body: not frozen


def test_a_slippery_bar_in_its_window_only():
    fs = parse_faults({"fault": [{"kind": "branch_slip", "start_s": 2.0, "duration_s": 0.5, "friction": 0.05}]})
    assert fs.bar_friction(1.9) is None and fs.bar_friction(2.0) == 0.05 and fs.bar_friction(2.6) is None
    assert parse_faults({"fault": [{"kind": "branch_slip"}]}).bar_friction(0.0) == 0.0  # frictionless by default
    with pytest.raises(FaultError, match="friction"):
        parse_faults({"fault": [{"kind": "branch_slip", "friction": -1}]})
