"""The bridge as PX4, seen by the real MAVSDK 4.1 on loopback (each test on its own ports)."""

import asyncio
import contextlib
import math
import time

import pytest

pytest.importorskip("mavsdk")
pytest.importorskip("pybullet")

from mavsdk.asyncio import Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync  # noqa: E402
from mavsdk.asyncio.plugins.param import ParamAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.component_type import ComponentType  # noqa: E402
from mavsdk.plugins.action import ActionError  # noqa: E402
from mavsdk.plugins.offboard import Attitude, OffboardError, PositionNedYaw, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, LandedState  # noqa: E402

from flightstack.core.config import load_config  # noqa: E402
from sim_px4_bridge.sitl.bridge_process import REPO_ROOT, BridgeProcess, PymavlinkVision, start_vision  # noqa: E402

pytestmark = pytest.mark.integration
CFG = load_config(REPO_ROOT / "mission_configs/nominal.toml")
HOVER = CFG.hover_thrust_fraction
STAND_NED = (CFG.start.position_m[1], CFG.start.position_m[0], -CFG.start.position_m[2])


@contextlib.asynccontextmanager
async def connected(bridge: BridgeProcess):
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)) as m:
        await m.add_any_connection(bridge.ports.mavsdk_url)
        system = await m.first_autopilot(timeout_s=10.0)
        assert system is not None, "MAVSDK discovered no autopilot"
        yield system, TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)


async def until(pred, timeout: float, what: str, every: float = 0.1):
    end = time.monotonic() + timeout
    last = None
    while time.monotonic() < end:
        last = await pred()
        if last:
            return last
        await asyncio.sleep(every)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (last: {last!r})")


async def stream(off, pos_ned, seconds: float, yaw_deg: float = -90.0, hz: float = 20.0):
    for _ in range(int(seconds * hz)):
        await off.set_position_velocity_ned(PositionNedYaw(*pos_ned, yaw_deg), VelocityNedYaw(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(1.0 / hz)


async def start_offboard(off, tel, to_ned):
    """MAVSDK-Python's own offboard example (examples/offboard_position_ned.py): one setpoint,
    start at once, then fly. PX4 accepts that while the setpoint is fresh (COM_OF_LOSS_T)."""
    await off.set_position_ned(PositionNedYaw(*to_ned, -90.0))
    await off.start()
    await until(lambda: _mode_is(tel, FlightMode.OFFBOARD), 3.0, "OFFBOARD")


async def take_off(tel, act, off, to_ned=STAND_NED):
    """Arm on the stand and fly offboard (vision must already be streaming)."""
    await until(lambda: _pos_ok(tel), 5.0, "a valid local position")
    await act.arm()
    await start_offboard(off, tel, to_ned)


async def _pos_ok(tel):
    return (await tel.health()).is_local_position_ok


async def _mode_is(tel, mode):
    return (await tel.flight_mode()) == mode


def test_mavsdk_discovers_reads_telemetry_arms_and_flies_offboard():
    async def main():
        with BridgeProcess() as bridge:
            async with connected(bridge) as (system, tel, act, off):
                assert await system.has_autopilot()
                # before any vision: no local position, arming refused as PX4 would
                await asyncio.sleep(1.2)
                h = await tel.health()
                assert not h.is_local_position_ok and not h.is_armable
                with pytest.raises(ActionError, match="COMMAND_DENIED"):
                    await act.arm()
                vision = await start_vision(CFG, system, bridge.ports.zenoh_endpoint)  # the onboard forwarder
                try:
                    await until(lambda: _pos_ok(tel), 5.0, "a valid local position")
                    pv = await tel.position_velocity_ned()
                    got = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
                    assert got == pytest.approx(STAND_NED, abs=0.01)  # on the stand
                    e = await tel.attitude_euler()
                    assert (e.yaw_deg % 360.0) == pytest.approx(270.0, abs=1.0)  # ENU 180 deg = NED -90 deg
                    assert abs(e.roll_deg) < 1.0 and abs(e.pitch_deg) < 1.0
                    q = await tel.attitude_quaternion()
                    assert abs(math.degrees(2 * math.atan2(q.z, q.w)) % 360.0 - 270.0) < 1.0
                    assert await tel.flight_mode() == FlightMode.HOLD
                    assert not await tel.armed()
                    assert await tel.landed_state() == LandedState.ON_GROUND
                    assert (await tel.health()).is_armable
                    gp = await tel.position()  # GLOBAL_POSITION_INT from the fixed origin
                    assert gp.relative_altitude_m == pytest.approx(0.0, abs=0.01)  # home is the stand
                    assert gp.absolute_altitude_m == pytest.approx(CFG.mavlink.origin_alt_m + 3.15, abs=0.01)
                    assert gp.latitude_deg == pytest.approx(CFG.mavlink.origin_lat_deg, abs=1e-6)  # north 0
                    assert gp.longitude_deg > CFG.mavlink.origin_lon_deg  # 2 m east
                    home = await tel.home()
                    assert home.relative_altitude_m == pytest.approx(0.0, abs=0.01)

                    await act.arm()
                    await until(tel.armed, 2.0, "armed")
                    with pytest.raises(OffboardError, match="NO_SETPOINT_SET"):
                        await off.start()  # MAVSDK's own check
                    target = (0.0, 1.2, -3.4)  # north, east, down: 0.8 m towards the branch, 0.25 m up
                    await start_offboard(off, tel, target)  # one setpoint, start: as PX4 allows
                    await stream(off, target, 4.0)
                    pv = await tel.position_velocity_ned()
                    got = (pv.position.north_m, pv.position.east_m, pv.position.down_m)
                    assert got == pytest.approx(target, abs=0.1), got
                    assert await tel.landed_state() == LandedState.IN_AIR
                    assert "Takeoff detected" in "\n".join(bridge.lines)

                    with pytest.raises(ActionError, match="COMMAND_DENIED"):
                        await act.disarm()  # in the air
                    assert await tel.armed()

                    for _ in range(12):  # 0.6 s of 10 deg right roll
                        await off.set_attitude(Attitude(10.0, 0.0, -90.0, HOVER / math.cos(math.radians(10))))
                        await asyncio.sleep(0.05)
                    e = await tel.attitude_euler()
                    assert e.roll_deg == pytest.approx(10.0, abs=2.5), e
                    assert abs(e.pitch_deg) < 2.5

                    await act.kill()
                    await until(lambda: _not(tel.armed), 2.0, "disarmed by kill")
                    # the bridge's own word for it: its stdout is read on a thread, and on a loaded
                    # machine the line can arrive after MAVSDK's telemetry has the disarm

                    async def killed_in_bridge_log():
                        return "Disarmed forced (kill)" in "\n".join(bridge.lines)

                    await until(killed_in_bridge_log, 2.0, "the bridge's kill line")
                finally:
                    await vision.close()

    asyncio.run(main())


async def _not(f):
    return not await f()


def test_offboard_loss_triggers_the_configured_failsafe():
    async def main():
        with BridgeProcess() as bridge:
            vision = PymavlinkVision(bridge.ports)  # keeps the estimate valid without MAVSDK
            try:
                async with connected(bridge) as (system, tel, act, off):
                    param = ParamAsync(system)
                    assert await param.get_param_int("COM_OBL_RC_ACT") == 0
                    await param.set_param_int("COM_OBL_RC_ACT", 4)  # land
                    assert await param.get_param_int("COM_OBL_RC_ACT") == 4
                    assert await param.get_param_float("MPC_THR_HOVER") == pytest.approx(HOVER, abs=1e-6)
                    await take_off(tel, act, off)
                    await stream(off, STAND_NED, 1.0)
                # MAVSDK is gone: no setpoint any more (its 20 Hz re-sends stop with it)
                line = bridge.wait_for(r"Mode LAND \(failsafe: offboard setpoints lost\)", 5.0)
                assert line
                t_fail = bridge.lines.index(line)
                assert "Disarmed" not in "\n".join(bridge.lines[t_fail:t_fail + 3])
                bridge.wait_for(r"mode=LAND\s+armed=1 landed=0", 3.0)  # descending, still flying
            finally:
                vision.close()

    asyncio.run(main())


def test_vision_loss_invalidates_estimate_and_fails_safe():
    async def main():
        with BridgeProcess() as bridge:
            async with connected(bridge) as (system, tel, act, off):
                vision = await start_vision(CFG, system, bridge.ports.zenoh_endpoint)  # the onboard forwarder
                try:
                    await take_off(tel, act, off)
                    await stream(off, STAND_NED, 0.5)
                    await vision.stop()  # the companion computer's vision stops
                    task = asyncio.ensure_future(stream(off, STAND_NED, 6.0))
                    await until(lambda: _not(lambda: _pos_ok(tel)), 6.0, "local position invalid")
                    assert not (await tel.health()).is_armable
                    await until(lambda: _mode_is(tel, FlightMode.LAND), 6.0, "the failsafe descent")
                    task.cancel()  # MAVSDK itself keeps re-sending the last setpoint at 20 Hz
                    assert "local position estimate invalid" in "\n".join(bridge.lines)
                    assert await tel.armed()
                    with pytest.raises(OffboardError, match="COMMAND_DENIED"):
                        await off.start()  # position setpoints need a position
                    bridge.wait_for(r"Switching to OFFBOARD denied: no valid local position", 2.0)
                    await act.kill()
                finally:
                    await vision.close()

    asyncio.run(main())
