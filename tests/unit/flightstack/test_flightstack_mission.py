"""The real Mission loop against an in-process PerchingWorld (no sockets): phases, aborts, signals."""

from __future__ import annotations

import asyncio

import pytest

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.planning.planner import make_plan, scripted_policy
from flightstack.mission.state_machine import Phase, Stream

pytest.importorskip("pybullet")
from flightstack_harness import make_mission  # noqa: E402

CFG = load_config(CONFIG_DIR / "nominal.toml")
PLAN = make_plan(scripted_policy(CFG), CFG)


def run(mission):
    return asyncio.run(mission.run([]))


def test_nominal_mission_flies_every_phase_in_order():
    mission, world, vehicle, ingest, ticker = make_mission(CFG, PLAN)
    res = run(mission)
    phases = [s.next.value for s in mission.sm.history if not s.ignored]
    print(res.as_dict(), phases, vehicle.commands)
    world.close()
    assert phases[:3] == ["takeoff", "approach", "wrapping"]
    assert "arm" in vehicle.commands and "offboard_start" in vehicle.commands
    if res.outcome == "perched":
        assert phases == ["takeoff", "approach", "wrapping", "descent", "hanging"]
        assert vehicle.commands.count("kill") == 1 and res.exit_code == 0 and res.disarmed
        d = mission.last_descent  # ended by one of the paper's criteria, the wrap holding
        assert d.done and res.wraps_end_of_wrapping >= CFG.wrapping.target_wraps
        print("descent ended:", d.done_reason, "kill at z", vehicle.killed_at_z)
    else:  # the scripted path need not wrap: then it must have held, never killed
        assert "kill" not in vehicle.commands and res.exit_code == 1
        assert mission.sm.stream is Stream.POSITION or mission.sm.phase is Phase.ABORT


@pytest.mark.parametrize("stop_in", ["takeoff", "approach", "wrapping"])
def test_signal_in_each_phase_holds_and_never_disarms(stop_in):
    mission, world, vehicle, ingest, ticker = make_mission(CFG, PLAN)

    def on_tick(t):
        if mission.sm.phase.value == stop_in and mission.clock.now() - mission.t_phase > 0.1:
            mission.request_stop()

    ticker.on_tick = on_tick
    res = run(mission)
    world.close()
    assert res.exit_code == 1 and mission.sm.phase is Phase.ABORT
    assert "stopped by signal" in res.outcome and stop_in in res.outcome
    assert "kill" not in vehicle.commands and "disarm" not in vehicle.commands
    if "offboard_start" in vehicle.commands:  # flying: held, then handed to PX4's HOLD
        assert vehicle.commands[-1] == "offboard_stop" and vehicle.state.armed
        assert mission.sm.stream is Stream.POSITION
    else:  # stopped before the switch: nothing armed, nothing streamed
        assert "arm" not in vehicle.commands and mission.sm.stream is Stream.NONE


def test_mocap_loss_mid_approach_holds():
    mission, world, vehicle, ingest, ticker = make_mission(CFG, PLAN)

    def on_tick(t):
        if mission.sm.phase is Phase.APPROACH and mission.clock.now() - mission.t_phase > 0.3:
            ingest.mocap_enabled = False

    ticker.on_tick = on_tick
    res = run(mission)
    world.close()
    assert "health check failed in approach" in res.outcome and "mocap drone stale" in res.outcome
    assert "kill" not in vehicle.commands


def test_arming_denied_aborts_without_flying():
    mission, world, vehicle, ingest, ticker = make_mission(CFG, PLAN, deny_arm=True)
    res = run(mission)
    world.close()
    assert res.exit_code == 1 and "arming denied" in res.outcome
    assert "offboard_start" not in vehicle.commands


def test_offboard_denied_on_the_ground_disarms():
    mission, world, vehicle, ingest, ticker = make_mission(CFG, PLAN, deny_offboard=True)
    res = run(mission)
    world.close()
    assert "offboard denied" in res.outcome and res.exit_code == 1
    assert "disarm" in vehicle.commands and "kill" not in vehicle.commands


def test_flight_log_holds_mocap_estimates_setpoints_and_phase_reasons(tmp_path):
    from flightstack.adapters.flightlog import FlightLog, read_log

    mission, world, vehicle, ingest, ticker = make_mission(CFG, PLAN)
    mission.log = FlightLog(tmp_path / "f.mcap")

    def on_tick(t):
        if mission.sm.phase is Phase.APPROACH and mission.clock.now() - mission.t_phase > 0.2:
            mission.request_stop()

    ticker.on_tick = on_tick
    run(mission)
    mission.log.close()
    world.close()
    recs = list(read_log(tmp_path / "f.mcap"))
    topics = {t for t, _ in recs}
    assert {"/mocap/drone", "/mocap/weight", "/estimate/drone", "/setpoint", "/phase", "/event"} <= topics
    phases = [r for t, r in recs if t == "/phase" and not r["ignored"]]
    assert [p["to"] for p in phases] == ["takeoff", "approach", "abort"]
    assert "stopped by signal in approach" in phases[-1]["reason"]
    sps = [r for t, r in recs if t == "/setpoint"]
    assert len(sps) == vehicle.setpoints_sent and any(r["phase"] == "approach" for r in sps)
    ts = [r["t"] for t, r in recs]
    assert all(b >= a - 1e-6 for a, b in zip(ts, ts[1:]))  # log-time order (estimates round t to 1 us)


def test_wraps_from_the_weight_track_lead_to_descent_kill_and_hanging():
    """Scripted weight circling the branch 2 turns (counted from contact): descent, forced disarm, exit 0."""
    from flightstack_harness import make_kinematic_mission

    mission, world, vehicle, ingest, ticker = make_kinematic_mission(CFG, PLAN, turns=2.0, sink_mps=0.01)  # held: a slow settle, no payout
    res = run(mission)
    phases = [s.next.value for s in mission.sm.history if not s.ignored]
    assert phases == ["takeoff", "approach", "wrapping", "descent", "hanging"], (phases, res.outcome)
    assert res.exit_code == 0 and res.outcome == "perched" and res.disarmed
    assert vehicle.commands.count("kill") == 1 and "disarm" not in vehicle.commands
    assert res.wraps_end_of_wrapping >= CFG.wrapping.target_wraps
    # the wrap target reached, the hold settled for settle_s while moving to the descent entry:
    # level with the branch, entry_distance_fraction x the tether length from its axis
    w = CFG.wrapping
    assert mission.phase_times["descent"] - mission.wrapping.wrapped_at >= w.settle_s - 1e-9
    entry = mission.wrapping.entry_to
    assert entry[2] == pytest.approx(CFG.branch.position_m[2])
    assert abs(entry[0] - CFG.branch.position_m[0]) == pytest.approx(w.entry_distance_fraction * CFG.tether.length_m)
    # the descent ran its attitude law until an end criterion, then kill and stop streaming
    d = mission.last_descent
    assert d.done and any(k in d.done_reason for k in ("thrust", "clearance", "hanging still"))
    assert vehicle.commands[-1] == "offboard_stop"


def test_weight_that_never_wraps_times_out_into_hold():
    from flightstack_harness import make_kinematic_mission

    mission, world, vehicle, ingest, ticker = make_kinematic_mission(CFG, PLAN, turns=0.4)
    res = run(mission)
    assert "wrap timeout" in res.outcome and res.exit_code == 1
    assert "kill" not in vehicle.commands and mission.sm.stream is Stream.POSITION


def test_wrap_slipping_during_descent_refuses_the_kill():
    """The drone falls (sink faster than the limit): the tether is not holding: hold, no kill."""
    from flightstack_harness import make_kinematic_mission

    mission, world, vehicle, ingest, ticker = make_kinematic_mission(CFG, PLAN, turns=2.0, sink_mps=1.5)
    res = run(mission)
    assert "kill" not in vehicle.commands
    assert mission.sm.phase is Phase.ABORT
    # either the sink check fires first, or (starting 0.45 m above the bar and falling 1.5 m/s)
    # the clearance criterion ends the descent within 0.1 s and the kill guard refuses
    assert ("health check failed in descent" in res.outcome and "tether not holding" in res.outcome) or \
        ("descent done but the tether does not hold" in res.outcome), res.outcome
