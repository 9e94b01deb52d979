"""A pymavlink ground station against the bridge: heartbeat, parameters, commands, streams,
unhandled and malformed messages."""

import json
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
from sim_px4_bridge.report import parse_report  # noqa: E402
from gcs import recv  # noqa: E402
from sim_px4_bridge.sitl.bridge_process import BridgeProcess  # noqa: E402

pytestmark = pytest.mark.integration


def as_int(v: float) -> int:
    return struct.unpack("<i", struct.pack("<f", v))[0]


def as_float_bits(i: int) -> float:
    return struct.unpack("<f", struct.pack("<i", i))[0]


def test_ground_station_heartbeat_params_commands_and_bad_input(tmp_path):
    stats = tmp_path / "stats.json"
    with BridgeProcess(extra=["--stats-out", str(stats)]) as bridge:
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{bridge.ports.listen}", source_system=255,
                                       source_component=190)
        c.mav.heartbeat_send(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        hb = recv(c, "HEARTBEAT", cond=lambda m: m.get_srcSystem() == 1)
        assert hb.get_srcComponent() == 1
        assert hb.type == mav2.MAV_TYPE_QUADROTOR and hb.autopilot == mav2.MAV_AUTOPILOT_PX4
        assert hb.base_mode & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
        assert hb.custom_mode == (4 << 16) | (3 << 24)  # AUTO.LOITER = HOLD
        assert hb.system_status == mav2.MAV_STATE_STANDBY

        # parameters: read by name and index, list, set (float and PX4's bytewise int), refuse out of range
        c.mav.param_request_read_send(1, 1, b"MPC_XY_P", -1)
        pv = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "MPC_XY_P")
        assert pv.param_value == pytest.approx(1.8, abs=1e-6) and pv.param_type == mav2.MAV_PARAM_TYPE_REAL32  # nominal's [px4]
        names = sorted(PX4_PARAMS)
        assert pv.param_count == len(names) and pv.param_index == names.index("MPC_XY_P")
        c.mav.param_request_read_send(1, 1, b"", 0)
        assert recv(c, "PARAM_VALUE", cond=lambda m: m.param_index == 0).param_id == names[0]
        c.mav.param_request_list_send(1, 1)
        seen = set()
        end = time.monotonic() + 5.0
        while len(seen) < len(names) and time.monotonic() < end:
            m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is not None:
                seen.add(m.param_id)
        assert seen == set(names)
        c.mav.param_set_send(1, 1, b"MPC_XY_P", 1.2, mav2.MAV_PARAM_TYPE_REAL32)
        pv = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "MPC_XY_P")
        assert pv.param_value == pytest.approx(1.2, abs=1e-6)
        c.mav.param_request_read_send(1, 1, b"COM_OBL_RC_ACT", -1)
        pv = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
        assert pv.param_type == mav2.MAV_PARAM_TYPE_INT32 and as_int(pv.param_value) == 0
        c.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", as_float_bits(5), mav2.MAV_PARAM_TYPE_INT32)
        pv = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
        assert as_int(pv.param_value) == 5
        c.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", float("nan"), mav2.MAV_PARAM_TYPE_REAL32)
        pv = recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "COM_OF_LOSS_T")
        assert pv.param_value == pytest.approx(1.0)  # a non-finite value is refused (PX4 would store it)
        bridge.wait_for(r"param MPC_XY_P = 1.2")

        # commands: every one acked; unknown ones UNSUPPORTED; AUTOPILOT_VERSION on request
        c.mav.command_long_send(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0)
        assert recv(c, "COMMAND_ACK", cond=lambda m: m.command == 31000).result == mav2.MAV_RESULT_UNSUPPORTED
        c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = recv(c, "COMMAND_ACK", cond=lambda m: m.command == mav2.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack.result == mav2.MAV_RESULT_TEMPORARILY_REJECTED  # no vision yet (PX4's answer)
        assert "Arming denied" in recv(c, "STATUSTEXT", cond=lambda m: "Arming" in m.text).text
        c.mav.command_long_send(1, 1, mav2.MAV_CMD_REQUEST_MESSAGE, 0, mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                0, 0, 0, 0, 0, 0)
        av = recv(c, "AUTOPILOT_VERSION")
        assert av.capabilities & mav2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
        assert av.capabilities & mav2.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        # SET_MESSAGE_INTERVAL: ATTITUDE at 10 Hz of simulated time (speed 1)
        c.mav.command_long_send(1, 1, mav2.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mav2.MAVLINK_MSG_ID_ATTITUDE, 100000,
                                0, 0, 0, 0, 0)
        assert recv(c, "COMMAND_ACK", cond=lambda m: m.command == mav2.MAV_CMD_SET_MESSAGE_INTERVAL).result == 0
        time.sleep(0.3)
        c.recv_match(type="ATTITUDE", blocking=False)
        n, end = 0, time.monotonic() + 1.0
        while time.monotonic() < end:
            if c.recv_match(type="ATTITUDE", blocking=True, timeout=0.05) is not None:
                n += 1
        assert 5 <= n <= 13, n  # 10 Hz of simulated time; a loaded machine runs below real time
        # TIMESYNC request answered
        c.mav.timesync_send(0, 123456789)
        ts = recv(c, "TIMESYNC", cond=lambda m: m.ts1 == 123456789)
        assert ts.tc1 > 0
        # EXTENDED_SYS_STATE: on the stand = on ground
        assert recv(c, "EXTENDED_SYS_STATE").landed_state == mav2.MAV_LANDED_STATE_ON_GROUND
        with pytest.raises(AssertionError):  # PX4 sets home at the first valid position estimate
            recv(c, "HOME_POSITION", timeout=2.5)

        # external vision as PX4's EKF2 takes it: MOCAP odometry and ATT_POS_MOCAP are not fused
        nan21 = [float("nan")] + [0.0] * 20
        for _ in range(3):
            c.mav.odometry_send(0, mav2.MAV_FRAME_LOCAL_NED, mav2.MAV_FRAME_BODY_FRD, 0.0, 2.0, -3.15,
                                [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, nan21, nan21, 0, mav2.MAV_ESTIMATOR_TYPE_MOCAP)
            c.mav.att_pos_mocap_send(0, [1, 0, 0, 0], 0.0, 2.0, -3.15)
        bridge.wait_for(r"ODOMETRY\(estimator MOCAP\) is not fused")
        bridge.wait_for(r"ATT_POS_MOCAP is not fused")
        c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = recv(c, "COMMAND_ACK", cond=lambda m: m.command == mav2.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack.result == mav2.MAV_RESULT_TEMPORARILY_REJECTED  # still no position estimate
        for _ in range(3):
            c.mav.odometry_send(0, mav2.MAV_FRAME_LOCAL_NED, mav2.MAV_FRAME_BODY_FRD, 0.0, 2.0, -3.15,
                                [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, nan21, nan21, 0, mav2.MAV_ESTIMATOR_TYPE_VISION)
        c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = recv(c, "COMMAND_ACK", cond=lambda m: m.command == mav2.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack.result == mav2.MAV_RESULT_ACCEPTED  # VISION odometry is fused
        assert recv(c, "HOME_POSITION", timeout=3.0).z == pytest.approx(-3.15, abs=1e-3)  # home is set now
        c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        ack = recv(c, "COMMAND_ACK", cond=lambda m: m.command == mav2.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack.result == mav2.MAV_RESULT_ACCEPTED  # landed on the stand: a plain disarm is fine
        assert bridge.count(r"is not fused") == 2

        # a message the bridge does not handle: logged once, no crash
        for _ in range(3):
            c.mav.manual_control_send(1, 0, 0, 500, 0, 0)
        # malformed: garbage, a frame with a broken CRC, a truncated frame
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        dst = ("127.0.0.1", bridge.ports.listen)
        raw.sendto(b"\x00\x01garbage\xfd\xfd\xfd not mavlink", dst)
        frame = bytearray(mav2.MAVLink_param_request_read_message(1, 1, b"MPC_Z_P", -1).pack(c.mav))
        frame[-1] ^= 0xFF
        raw.sendto(bytes(frame), dst)
        raw.sendto(bytes(frame[:8]), dst)
        raw.close()
        c.mav.param_request_read_send(1, 1, b"MPC_Z_P", -1)  # still alive and answering
        assert recv(c, "PARAM_VALUE", cond=lambda m: m.param_id == "MPC_Z_P").param_value == pytest.approx(1.0)
        bridge.wait_for(r"unhandled message MANUAL_CONTROL")
        time.sleep(0.3)
        assert bridge.count(r"unhandled message MANUAL_CONTROL") == 1
        c.close()
    assert bridge.proc.returncode == 0
    s = json.loads(stats.read_text())
    # at least the bad-CRC frame; the truncated frame waits in its peer's parser for the
    # rest of its bytes, as PX4's byte-stream parser keeps it (a split frame must survive)
    assert s["mavlink"]["rx_bad"] >= 1
    assert s["mavlink"]["unhandled"]["MANUAL_CONTROL"] == 3
    # the last line is the exit report (structured), the human-readable exit line just before it
    assert parse_report(bridge.lines[-1]) == bridge.exit_report and bridge.exit_report is not None
    assert bridge.lines[-2].startswith("sim-px4-bridge: exit t=")
    ready = bridge.ready
    assert ready is not None and ready["mavlink_listen_port"] == bridge.ports.listen
    assert bridge.exit_report["armed"] is False and not bridge.exit_report["diverged"]
    assert bridge.exit_report["pos"] == pytest.approx(ready["stand_m"], abs=1e-4)  # it never left the stand
    assert ready["mavlink_send_port"] == bridge.ports.send and ready["mavsdk_url"] == bridge.ports.mavsdk_url
    assert ready["zenoh_endpoint"] == bridge.ports.zenoh_endpoint and ready["seed"] == 0
