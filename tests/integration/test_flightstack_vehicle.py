"""The MAVSDK adapter's conversions and threading, with fake native plugins (no MAVLink)."""

from __future__ import annotations

import asyncio
import math
import threading

import pytest

from flightstack.adapters.clock import ManualClock
from flightstack.mission.descent import attitude_for
from flightstack.adapters.vehicle import Vehicle, VehicleError


class FakeOffboard:
    def __init__(self):
        self.calls = []

    def set_position_velocity_ned(self, p, v):
        self.calls.append(("pv", p, v, threading.current_thread().name))

    def set_position_velocity_acceleration_ned(self, p, v, a):
        self.calls.append(("pva", p, v, a, threading.current_thread().name))

    def set_attitude(self, a):
        self.calls.append(("att", a, threading.current_thread().name))

    def start(self):
        raise RuntimeError("COMMAND_DENIED; origin: start()")


class FakeAction:
    def __init__(self):
        self.calls = []

    def kill(self):
        self.calls.append(("kill", threading.current_thread().name))

    def arm_force(self):  # must never be called: in 4.1.0 it sends a kill
        raise AssertionError("arm_force used")


def make():
    v = Vehicle("udpin://127.0.0.1:1", ManualClock())
    v._plugins = {"offboard": FakeOffboard(), "action": FakeAction()}
    return v


def test_position_setpoint_is_ned_with_ned_yaw_on_its_own_thread():
    v = make()

    async def go():
        await v.set_position_velocity((2.0, 0.5, 3.15), (-2.0, 0.1, -0.3), math.pi, (1.0, 2.0, 3.0))
        await v.set_position_velocity((2.0, 0.5, 3.15), (0, 0, 0), math.pi / 2)
        await v.close()

    asyncio.run(go())
    kind, p, vel, a, thread = v._plugins["offboard"].calls[0]
    assert kind == "pva" and thread.startswith("fs-setpoint")
    assert (p.north_m, p.east_m, p.down_m) == (0.5, 2.0, -3.15)
    assert (vel.north_m_s, vel.east_m_s, vel.down_m_s) == (0.1, -2.0, 0.3)
    assert (a.north_m_s2, a.east_m_s2, a.down_m_s2) == (2.0, 1.0, -3.0)
    assert p.yaw_deg == pytest.approx(-90.0)  # ENU yaw 180 (facing -x, west) is NED -90
    assert v._plugins["offboard"].calls[1][1].yaw_deg == pytest.approx(0.0)  # facing +y (north)
    assert v.setpoints_sent == 2


def test_attitude_setpoint_tilt_towards_minus_x_is_pitch_forward_when_facing_minus_x():
    v = make()
    q = attitude_for((-1.0, 0.0, 0.0), math.radians(20), math.pi)

    async def go():
        await v.set_attitude(q, 0.3)
        await v.set_attitude(q, 1.7)  # clamped
        await v.close()

    asyncio.run(go())
    (_, a, thread), (_, a2, _) = v._plugins["offboard"].calls
    assert thread.startswith("fs-setpoint")
    # facing west, thrust leaning west = nose down: PX4 pitch negative, no roll, yaw -90 (NED)
    assert a.pitch_deg == pytest.approx(-20.0, abs=1e-6) and a.roll_deg == pytest.approx(0.0, abs=1e-6)
    assert a.yaw_deg == pytest.approx(-90.0, abs=1e-6) and a.thrust_value == pytest.approx(0.3)
    assert a2.thrust_value == 1.0


def test_commands_run_on_the_command_pool_and_errors_name_the_operation():
    v = make()

    async def go():
        await v.kill()
        with pytest.raises(VehicleError, match="offboard start failed: COMMAND_DENIED"):
            await v.offboard_start()
        await v.close()

    asyncio.run(go())
    assert v._plugins["action"].calls[0][1].startswith("fs-command")


def test_no_vehicle_is_a_named_error():
    from sim_px4_bridge.sitl.bridge_process import free_ports

    (port,) = free_ports(1)
    v = Vehicle(f"udpin://127.0.0.1:{port}", ManualClock())

    async def go():
        try:
            with pytest.raises(VehicleError, match=f"no vehicle answered on udpin://127.0.0.1:{port} within 0.5 s"):
                await v.connect(0.5)
        finally:
            await v.close()

    asyncio.run(go())


def test_connecting_prints_no_mavsdk_send_error():
    """Every mission printed ``mavsdk error: Sending message failed``: MAVSDK sent its first
    heartbeat as the ``raw://`` connection was added, before the adapter subscribed to the bytes
    it sends (a race: about 4 connects in 5 printed it). Real MAVSDK, in a process of its own,
    connected several times to a port where nothing answers: stderr holds only our own words."""
    import subprocess
    import sys
    import textwrap

    from sim_px4_bridge.sitl.ports import free_ports

    (port,) = free_ports(1)
    script = textwrap.dedent(f"""
        import asyncio
        from flightstack.adapters.clock import ManualClock
        from flightstack.adapters.vehicle import Vehicle, VehicleError
        async def main():
            for _ in range(6):
                v = Vehicle("udpin://127.0.0.1:{port}", ManualClock())
                try:
                    await v.connect(0.3)
                except VehicleError as exc:
                    print(exc, flush=True)
                finally:
                    await v.close()
        asyncio.run(main())
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert r.stdout.count(f"no vehicle answered on udpin://127.0.0.1:{port}") == 6
    assert "mavsdk" not in r.stderr, r.stderr


def test_a_setpoint_call_returns_once_its_datagram_left_and_the_match_reads_the_wire_format():
    """The adapter's own socket under MAVSDK: the matcher finds *this* setpoint's values in the
    bytes MAVSDK hands out (MAVLink 2, trailing zeros trimmed), not an older re-send."""
    import os
    import socket
    import struct

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mav2

    from sim_px4_bridge.sitl.ports import free_ports
    from flightstack.adapters.vehicle import _RawUdpLink
    from flightstack.core.mavlink_wire import SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED

    port, peer_port = free_ports(2)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", peer_port))
    peer.settimeout(1.0)
    link = _RawUdpLink("127.0.0.1", port)
    link.peer = ("127.0.0.1", peer_port)
    mav = mav2.MAVLink(None, 245, 190)
    old = mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0x9C0, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0).pack(mav)
    new = mav.set_position_target_local_ned_encode(0, 1, 1, 1, 0x9C0, 1.5, 2.0, -3.0, 0.5, 0.0, 0.0, 0, 0, 0, 0, 0).pack(mav)
    want = struct.pack("<6f", 1.5, 2.0, -3.0, 0.5, 0.0, 0.0)
    att = mav.set_attitude_target_encode(0, 1, 1, 0x07, [0.9, 0.0, -0.2, 0.1], 0.0, 0.0, 0.0, 0.35).pack(mav)

    async def go():
        fut = link.expect(SET_POSITION_TARGET_LOCAL_NED, lambda p: p[4:28] == want)
        link.send(old)  # MAVSDK's re-send of the previous value: not this setpoint
        await asyncio.sleep(0.01)
        assert not fut.done()
        link.send(new)
        assert await asyncio.wait_for(fut, 1.0)
        fut = link.expect(SET_ATTITUDE_TARGET, lambda p: p[32:36] == struct.pack("<f", 0.35)
                          and struct.unpack_from("<4f", p, 4)[2] == struct.unpack("<f", struct.pack("<f", -0.2))[0])
        link.send(att)
        assert await asyncio.wait_for(fut, 1.0)

    try:
        asyncio.run(go())
        got = [peer.recv(1024) for _ in range(3)]
        assert got == [old, new, att]  # every datagram went out, in order
    finally:
        link.close()
        peer.close()


def test_what_came_before_the_link_started_is_dropped_but_its_sender_hears_mavsdk_at_once():
    """A socket bound early (``Vehicle.open``) keeps what the autopilot sent before ``connect``:
    the link drops it (MAVSDK sees what it would have seen with the socket bound at ``connect``),
    keeps its sender as the peer and sends MAVSDK's held heartbeat there as it starts, so an
    autopilot that greets a new peer is discovered at once."""
    import socket
    import threading

    from flightstack.adapters.vehicle import _RawUdpLink
    from sim_px4_bridge.sitl.ports import free_ports

    port, ap_port = free_ports(2)
    autopilot = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    autopilot.bind(("127.0.0.1", ap_port))
    autopilot.settimeout(1.0)
    link = _RawUdpLink("127.0.0.1", port)
    delivered: list[bytes] = []
    got_new = threading.Event()
    try:
        link.send(b"mavsdk heartbeat")  # no peer yet: held
        for k in range(3):
            autopilot.sendto(b"early %d" % k, ("127.0.0.1", port))
        link.start(lambda data: (delivered.append(data), got_new.set()))
        assert link.peer == ("127.0.0.1", ap_port)
        assert autopilot.recv(1024) == b"mavsdk heartbeat"
        autopilot.sendto(b"after the start", ("127.0.0.1", port))
        assert got_new.wait(1.0)
        assert delivered == [b"after the start"]
    finally:
        link.close()
        autopilot.close()


def test_close_waits_for_a_command_in_flight_and_a_stuck_one_cannot_keep_the_process_alive(tmp_path):
    """The offboard_denied hang: a MAVSDK call in flight when MAVSDK is destroyed never returns,
    and a ThreadPoolExecutor worker blocked in it was joined at exit, for ever."""
    import subprocess
    import sys
    import textwrap
    import time

    script = textwrap.dedent("""
        import asyncio, threading, time
        from flightstack.adapters.clock import ManualClock
        from flightstack.adapters.vehicle import Vehicle, VehicleError
        order = []
        class SlowOffboard:
            def stop(self):
                time.sleep(0.5); order.append("stop returned")
        class StuckAction:
            def disarm(self):
                threading.Event().wait()  # never returns, like a call in flight at destroy()
        class FakeMavsdk:
            def destroy(self):
                order.append("destroy")
        async def main():
            v = Vehicle("udpin://127.0.0.1:1", ManualClock())
            v._plugins = {"offboard": SlowOffboard(), "action": StuckAction()}
            v._mavsdk = FakeMavsdk()
            t = asyncio.create_task(v.offboard_stop())
            await asyncio.sleep(0.05)
            t.cancel()  # the mission moved on: the native call still runs
            try:
                await v._command("disarm", v._plugins["action"].disarm, timeout_s=0.3)
            except VehicleError as exc:
                order.append(str(exc))
            await v.close()
            print(order, flush=True)
        asyncio.run(main())
    """)
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert time.monotonic() - t0 < 30
    out = r.stdout.strip().splitlines()[-1]
    assert "no answer within 0.3 s" in out
    assert out.index("stop returned") < out.index("destroy")  # close() waited for the call in flight


def test_the_streams_nobody_reads_are_turned_off_on_a_real_bridge():
    """PX4's onboard link sends ATTITUDE at 100 Hz, HIGHRES_IMU and GLOBAL_POSITION_INT at 50,
    ODOMETRY at 30, VFR_HUD at 10 (the bridge as PX4): counted through MAVSDK's own subscriptions
    before and after ``stop_unread_streams``, with vision on so the position streams flow; the
    streams the stack reads keep coming, and LOCAL_POSITION_NED stops after
    ``stop_preflight_streams``."""
    from pathlib import Path

    from flightstack.adapters.clock import MonotonicClock
    from flightstack.adapters.mocap_ingest import MocapIngest, VisionForwarder
    from flightstack.adapters.vehicle import UNREAD_STREAMS
    from flightstack.core.config import CONFIG_DIR, load_config
    from sim_px4_bridge.sitl.bridge_process import BridgeProcess

    names = {"ATTITUDE": "attitude_euler", "HIGHRES_IMU": "imu", "GLOBAL_POSITION_INT": "position",
             "ODOMETRY": "odometry", "VFR_HUD": "fixedwing_metrics", "read: ATTITUDE_QUATERNION": "attitude_quaternion",
             "read: LOCAL_POSITION_NED": "position_velocity_ned"}
    assert set(UNREAD_STREAMS) == {k for k in names if not k.startswith("read")}

    async def go(br) -> tuple[dict, dict, list]:
        cfg = load_config(CONFIG_DIR / "nominal.toml").replace(mocap={"zenoh_endpoint": br.ports.zenoh_endpoint})
        clock = MonotonicClock()
        ingest = MocapIngest(cfg, clock, bodies=("drone",))
        await ingest.start()
        v = Vehicle(br.ports.mavsdk_url, clock)
        await v.connect(10.0)
        fwd = VisionForwarder(ingest, v, cfg.approach.vision_hz)
        task = asyncio.create_task(fwd.run())
        tel = v._plugins["telemetry"]
        n = dict.fromkeys(names, 0)
        handles = [(key, getattr(tel, f"subscribe_{sub}")(lambda d, u=None, k=key: n.__setitem__(k, n[k] + 1)))
                   for key, sub in names.items()]
        try:
            await asyncio.sleep(2.0)  # vision fused: the position streams flow
            before = dict(n)
            refused = await v.stop_unread_streams()
            await asyncio.sleep(0.3)  # what was already on its way
            n.update(dict.fromkeys(n, 0))
            await asyncio.sleep(1.0)
            after = dict(n)
            refused += await v.stop_preflight_streams()  # what the preflight does after its checks
            await asyncio.sleep(0.3)
            n.update(dict.fromkeys(n, 0))
            await asyncio.sleep(1.0)
            return before, after, dict(n), refused
        finally:
            for key, h in handles:
                getattr(tel, f"unsubscribe_{names[key]}")(h)
            task.cancel()
            await v.close()
            await ingest.close()

    with BridgeProcess(config=Path("mission_configs/nominal.toml").resolve(), quiet=True, extra=["--no-lockstep"]) as br:
        before, after, flying, refused = asyncio.run(go(br))
    assert refused == []  # TIMESYNC's MAV_CMD_SET_MESSAGE_INTERVAL (no MAVSDK stream to count) accepted too
    assert all(before[k] > 5 for k in names), before
    assert all(after[k] == 0 for k in UNREAD_STREAMS), after
    assert after["read: ATTITUDE_QUATERNION"] >= 40 and after["read: LOCAL_POSITION_NED"] >= 20, after
    # after the preflight's checks: PX4's local position off too, the link's attitude stream on
    assert flying["read: LOCAL_POSITION_NED"] == 0 and flying["read: ATTITUDE_QUATERNION"] >= 40, flying


def test_a_heartbeat_is_there_when_asked_for():
    """Armed state and flight mode come only with HEARTBEATs (1 Hz): MAV_CMD_REQUEST_MESSAGE 0
    through MAVSDK's MAVLink-direct plugin is accepted by the bridge as by PX4, and the state
    it brings is in the adapter's snapshot within the command's round trip."""
    import time
    from pathlib import Path

    from flightstack.adapters.clock import MonotonicClock
    from sim_px4_bridge.sitl.bridge_process import BridgeProcess

    async def go(br):
        v = Vehicle(br.ports.mavsdk_url, MonotonicClock())
        await v.connect(10.0)
        try:
            v.state.armed, v.state.flight_mode = None, "UNKNOWN"  # forget what discovery brought
            w0 = time.monotonic()
            ok = await v.request_heartbeat()
            while v.state.armed is None and time.monotonic() - w0 < 0.5:
                await asyncio.sleep(0.005)
            return ok, v.state.armed, v.state.flight_mode
        finally:
            await v.close()

    with BridgeProcess(config=Path("mission_configs/nominal.toml").resolve(), quiet=True, extra=["--no-lockstep"]) as br:
        ok, armed, mode = asyncio.run(go(br))
    assert ok and armed is False and mode == "HOLD"
