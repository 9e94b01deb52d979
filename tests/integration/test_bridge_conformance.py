"""The bridge as PX4 v1.14 answers a third-party client (a pymavlink ground station on loopback):
sequence numbers, the mission and protocol-version requests a ground station makes on connect,
message intervals, long status texts, PX4's refusal codes, offboard from one fresh setpoint
(MAVSDK's own examples), take-off to MIS_TAKEOFF_ALT, frames split over datagrams."""

from __future__ import annotations

import os
import socket
import struct
import time

import pytest

pytest.importorskip("pybullet")
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

from flightstack.core.px4_params import PX4_PARAMS  # noqa: E402
from gcs import recv  # noqa: E402
from sim_px4_bridge.sitl.bridge_process import BridgeProcess, PymavlinkVision  # noqa: E402

pytestmark = pytest.mark.integration


def ack_of(c, command: int, timeout: float = 3.0):
    return recv(c, "COMMAND_ACK", timeout, cond=lambda m: m.command == command)


def ground_station(bridge: BridgeProcess):
    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{bridge.ports.listen}", source_system=255,
                                   source_component=190)
    c.mav.heartbeat_send(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    recv(c, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
    return c


def raw_listener(bridge: BridgeProcess) -> socket.socket:
    """A socket that receives what the bridge sends to its peers, byte for byte."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    # one valid heartbeat from this socket makes it a peer the bridge answers
    m = mav2.MAVLink(None, 254, 190)
    s.sendto(m.heartbeat_encode(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(m),
             ("127.0.0.1", bridge.ports.listen))
    return s


@pytest.fixture(scope="module")
def bridge():
    with BridgeProcess() as b:
        yield b


def test_every_packet_advances_the_sequence_number(bridge):
    s = raw_listener(bridge)
    seqs = []
    end = time.monotonic() + 5.0
    while len(seqs) < 60 and time.monotonic() < end:
        try:
            data, _ = s.recvfrom(65535)
        except socket.timeout:
            continue
        if data[0] == 0xFD:  # MAVLink 2: seq is byte 4
            seqs.append(data[4])
    s.close()
    assert len(seqs) >= 60
    steps = {(b - a) % 256 for a, b in zip(seqs, seqs[1:])}
    assert steps == {1}, f"sequence steps {sorted(steps)} (every frame carried seq {seqs[0]}?)"


@pytest.mark.parametrize("mission_type", [mav2.MAV_MISSION_TYPE_MISSION, mav2.MAV_MISSION_TYPE_FENCE,
                                          mav2.MAV_MISSION_TYPE_RALLY])
def test_mission_protocol_reports_an_empty_plan(bridge, mission_type):
    c = ground_station(bridge)
    c.mav.mission_request_list_send(1, 1, mission_type)
    count = recv(c, "MISSION_COUNT")
    assert count.count == 0 and count.mission_type == mission_type
    assert count.target_system == 255 and count.target_component == 190
    c.mav.mission_clear_all_send(1, 1, mission_type)
    ack = recv(c, "MISSION_ACK")
    assert ack.type == mav2.MAV_MISSION_ACCEPTED and ack.mission_type == mission_type
    c.mav.mission_count_send(1, 1, 0, mission_type)  # uploading an empty plan
    assert recv(c, "MISSION_ACK").type == mav2.MAV_MISSION_ACCEPTED
    c.close()


def test_protocol_version_and_message_intervals(bridge):
    c = ground_station(bridge)
    c.mav.command_long_send(1, 1, mav2.MAV_CMD_REQUEST_MESSAGE, 0, 300, 0, 0, 0, 0, 0, 0)
    assert ack_of(c, mav2.MAV_CMD_REQUEST_MESSAGE).result == mav2.MAV_RESULT_ACCEPTED
    c.close()
    # pymavlink's dialect no longer decodes id 300: read the frame itself
    s = raw_listener(bridge)
    m = mav2.MAVLink(None, 254, 190)
    s.sendto(m.command_long_encode(1, 1, mav2.MAV_CMD_REQUEST_MESSAGE, 0, 300, 0, 0, 0, 0, 0, 0).pack(m),
             ("127.0.0.1", bridge.ports.listen))
    payload = None
    end = time.monotonic() + 3.0
    while payload is None and time.monotonic() < end:
        try:
            data, _ = s.recvfrom(65535)
        except socket.timeout:
            continue
        if data[0] == 0xFD and int.from_bytes(data[7:10], "little") == 300:
            payload = data[10:10 + data[1]] + bytes(22 - data[1])
    s.close()
    assert payload is not None, "no PROTOCOL_VERSION frame"
    assert [int.from_bytes(payload[i:i + 2], "little") for i in (0, 2, 4)] == [200, 100, 200]

    c = ground_station(bridge)
    for msg_id, expected in [(mav2.MAVLINK_MSG_ID_HEARTBEAT, 1_000_000), (mav2.MAVLINK_MSG_ID_ATTITUDE, None),
                             (mav2.MAVLINK_MSG_ID_ADSB_VEHICLE, 0)]:
        c.mav.command_long_send(1, 1, mav2.MAV_CMD_GET_MESSAGE_INTERVAL, 0, msg_id, 0, 0, 0, 0, 0, 0)
        got = {}  # PX4 sends MESSAGE_INTERVAL, then the COMMAND_ACK
        end = time.monotonic() + 3.0
        while len(got) < 2 and time.monotonic() < end:
            m = c.recv_match(type=["MESSAGE_INTERVAL", "COMMAND_ACK"], blocking=True, timeout=0.2)
            if m is not None and (m.get_type() == "COMMAND_ACK") == (getattr(m, "command", None)
                                                                    == mav2.MAV_CMD_GET_MESSAGE_INTERVAL):
                if m.get_type() == "COMMAND_ACK" or m.message_id == msg_id:
                    got[m.get_type()] = m
        assert got["COMMAND_ACK"].result == mav2.MAV_RESULT_ACCEPTED
        mi = got["MESSAGE_INTERVAL"]
        if expected is None:
            assert 0 < mi.interval_us <= 100_000
        else:
            assert mi.interval_us == expected
    c.close()


def test_refusals_are_temporarily_rejected_with_a_critical_text(bridge):
    """No vision: arming and OFFBOARD are refused as PX4 refuses them (TEMPORARILY_REJECTED)."""
    c = ground_station(bridge)
    c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    assert ack_of(c, mav2.MAV_CMD_COMPONENT_ARM_DISARM).result == mav2.MAV_RESULT_TEMPORARILY_REJECTED
    txt = recv(c, "STATUSTEXT", cond=lambda m: "Arming denied" in m.text)
    assert txt.severity == mav2.MAV_SEVERITY_CRITICAL
    c.mav.command_long_send(1, 1, mav2.MAV_CMD_DO_SET_MODE, 0, mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0,
                            0, 0, 0, 0)
    assert ack_of(c, mav2.MAV_CMD_DO_SET_MODE).result == mav2.MAV_RESULT_TEMPORARILY_REJECTED
    c.close()


def test_a_long_status_text_arrives_whole_in_chunks(bridge):
    """The arming refusal without an estimate: the failed check and PX4's refusal sentence, both
    longer than one STATUSTEXT's 50 bytes, each in chunks sharing an id."""
    c = ground_station(bridge)
    c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    chunks: dict[int, dict[int, str]] = {}
    whole: list[str] = []
    end = time.monotonic() + 4.0

    def both() -> bool:  # texts of the module's earlier tests may still be on their way: read past them
        return ("Arming denied: Resolve system health failures first" in whole
                and any(t.startswith("Preflight Fail: ") and len(t) > 50 for t in whole))

    while time.monotonic() < end and not both():
        m = c.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if m is None:
            continue
        if m.id == 0:
            assert len(m.text) < 50, m.text  # an unchunked text fits one message
            continue
        parts = chunks.setdefault(m.id, {})
        parts[m.chunk_seq] = m.text
        if len(m.text) < 50:  # the last chunk
            assert sorted(parts) == list(range(len(parts))), parts
            whole.append("".join(parts[i] for i in sorted(parts)))
    assert "Arming denied: Resolve system health failures first" in whole, whole  # PX4's words, 51 bytes
    assert any(t.startswith("Preflight Fail: ") and len(t) > 50 for t in whole), whole
    c.close()


def test_a_frame_split_over_two_datagrams_is_received(bridge):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.5)
    m = mav2.MAVLink(None, 253, 190)
    frame = m.command_long_encode(1, 1, mav2.MAV_CMD_REQUEST_MESSAGE, 0, mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                  0, 0, 0, 0, 0, 0).pack(m)
    s.sendto(frame[:9], ("127.0.0.1", bridge.ports.listen))
    time.sleep(0.05)
    s.sendto(frame[9:], ("127.0.0.1", bridge.ports.listen))
    rx = mav2.MAVLink(None)
    rx.robust_parsing = True
    got = False
    end = time.monotonic() + 3.0
    while not got and time.monotonic() < end:
        try:
            data, _ = s.recvfrom(65535)
        except socket.timeout:
            continue
        for msg in rx.parse_buffer(data) or []:
            if msg.get_type() == "AUTOPILOT_VERSION":
                got = True
                assert any(msg.flight_custom_version), "no firmware hash in AUTOPILOT_VERSION"
    s.close()
    assert got, "the split request got no answer"


def test_offboard_from_one_fresh_setpoint_and_takeoff_altitude():
    """MAVSDK's offboard examples set one setpoint and start offboard at once; PX4 accepts that
    while the setpoint is fresh (COM_OF_LOSS_T). Here with vision streaming from pymavlink."""
    with BridgeProcess() as b:
        vision = PymavlinkVision(b.ports)
        try:
            c = ground_station(b)
            recv(c, "LOCAL_POSITION_NED", timeout=10.0)  # the estimate is valid
            pos = recv(c, "LOCAL_POSITION_NED")
            c.mav.set_position_target_local_ned_send(0, 1, 1, mav2.MAV_FRAME_LOCAL_NED, 0b0000_1111_1111_1000,
                                                     pos.x, pos.y, pos.z, 0, 0, 0, 0, 0, 0, 0, 0)
            c.mav.command_long_send(1, 1, mav2.MAV_CMD_DO_SET_MODE, 0, mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6, 0,
                                    0, 0, 0, 0)
            assert ack_of(c, mav2.MAV_CMD_DO_SET_MODE).result == mav2.MAV_RESULT_ACCEPTED
            # back to HOLD, arm, take off with no altitude: PX4 climbs MIS_TAKEOFF_ALT (2.5 m) above home
            c.mav.command_long_send(1, 1, mav2.MAV_CMD_DO_SET_MODE, 0, mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3,
                                    0, 0, 0, 0)
            assert ack_of(c, mav2.MAV_CMD_DO_SET_MODE).result == mav2.MAV_RESULT_ACCEPTED
            c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            assert ack_of(c, mav2.MAV_CMD_COMPONENT_ARM_DISARM).result == mav2.MAV_RESULT_ACCEPTED
            home = recv(c, "LOCAL_POSITION_NED")
            nan = float("nan")
            c.mav.command_long_send(1, 1, mav2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, nan, nan, nan, nan)
            assert ack_of(c, mav2.MAV_CMD_NAV_TAKEOFF).result == mav2.MAV_RESULT_ACCEPTED
            climbed = 0.0
            end = time.monotonic() + 20.0
            while time.monotonic() < end and climbed < 2.3:
                p = c.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5)
                if p is not None:
                    climbed = home.z - p.z
            assert climbed >= 2.3, f"climbed {climbed:.2f} m of MIS_TAKEOFF_ALT's 2.5 m"
            c.close()
        finally:
            vision.close()


#: PX4's onboard link mode (``mavlink_main.cpp``, MAVLINK_MODE_ONBOARD), Hz
ONBOARD_RATES_HZ = {"ATTITUDE": 100.0, "HIGHRES_IMU": 50.0, "ATTITUDE_QUATERNION": 50.0, "LOCAL_POSITION_NED": 30.0,
                    "ODOMETRY": 30.0, "GLOBAL_POSITION_INT": 50.0, "TIMESYNC": 10.0, "VFR_HUD": 10.0,
                    "EXTENDED_SYS_STATE": 5.0, "ESTIMATOR_STATUS": 1.0, "BATTERY_STATUS": 0.5}


def test_stream_rates_are_px4_onboard_mode():
    """Counted against simulated time (ATTITUDE's time_boot_ms), so a loaded machine that runs the
    simulation slower than real time does not change the rates."""
    with BridgeProcess() as b:
        vision = PymavlinkVision(b.ports)
        try:
            c = ground_station(b)
            recv(c, "LOCAL_POSITION_NED", timeout=10.0)
            counts = {k: 0 for k in ONBOARD_RATES_HZ}
            first = last = None
            sys_status, wall0 = 0, time.monotonic()
            while last is None or first is None or last - first < 8.0:
                m = c.recv_match(blocking=True, timeout=1.0)
                if m is None:
                    continue
                kind = m.get_type()
                sys_status += kind == "SYS_STATUS"
                if kind == "ATTITUDE":
                    t = m.time_boot_ms / 1000.0
                    first = t if first is None else first
                    last = t
                if first is not None and kind in counts:
                    counts[kind] += 1
            span = last - first
            rates = {k: n / span for k, n in counts.items()}
            off = {k: round(r, 2) for k, r in rates.items()
                   if abs(r - ONBOARD_RATES_HZ[k]) > 0.1 * ONBOARD_RATES_HZ[k] + 1.0 / span}
            assert not off, f"rates off PX4's onboard mode by more than 10 %: {off} over {span:.1f} s"
            wall = time.monotonic() - wall0  # SYS_STATUS runs on the wall clock, as HEARTBEAT
            assert abs(sys_status / wall - 5.0) <= 0.5 + 1.0 / wall, sys_status / wall
            c.close()
        finally:
            vision.close()


def test_parameters_as_px4_serves_and_sets_them(bridge):
    """The list ends with _HASH_CHECK; a ground station's connect-time parameters exist with
    PX4's types; a value sent with the wrong type is ignored with a status text; a value outside
    the documented range is stored, as PX4 stores it."""
    c = ground_station(bridge)
    c.mav.param_request_list_send(1, 1)
    seen, hash_msg = {}, None
    end = time.monotonic() + 6.0
    while hash_msg is None and time.monotonic() < end:
        m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
        if m is None:
            continue
        if m.param_id == "_HASH_CHECK":
            hash_msg = m
        else:
            seen[m.param_id] = m
    assert hash_msg is not None and hash_msg.param_type == mav2.MAV_PARAM_TYPE_UINT32
    assert hash_msg.param_count == len(PX4_PARAMS) and hash_msg.param_index == 65535
    assert set(seen) == set(PX4_PARAMS)
    for name in ("SYS_AUTOSTART", "CAL_ACC0_ID", "BAT1_N_CELLS", "COM_RC_IN_MODE", "NAV_DLL_ACT", "COM_POS_FS_DELAY"):
        assert seen[name].param_type == mav2.MAV_PARAM_TYPE_INT32, name
    assert seen["BAT1_V_EMPTY"].param_type == mav2.MAV_PARAM_TYPE_REAL32

    c.mav.param_set_send(1, 1, b"COM_POS_FS_DELAY", 5.0, mav2.MAV_PARAM_TYPE_REAL32)  # INT32 in PX4
    txt = recv(c, "STATUSTEXT", cond=lambda m: "param types mismatch" in m.text)
    assert "COM_POS_FS_DELAY" in txt.text
    c.mav.param_request_read_send(1, 1, b"COM_POS_FS_DELAY", -1)
    pv = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "COM_POS_FS_DELAY")
    assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 1  # unchanged

    c.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 25.0, mav2.MAV_PARAM_TYPE_REAL32)  # documented max 20
    pv = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "MPC_XY_VEL_MAX")
    assert pv.param_value == pytest.approx(25.0)
    c.mav.param_request_read_send(1, 1, b"_HASH_CHECK", -1)
    changed = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "_HASH_CHECK")
    assert changed.param_value != hash_msg.param_value  # the hash follows the values
    c.mav.param_set_send(1, 1, b"MPC_XY_VEL_MAX", 12.0, mav2.MAV_PARAM_TYPE_REAL32)
    recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "MPC_XY_VEL_MAX")
    c.close()
