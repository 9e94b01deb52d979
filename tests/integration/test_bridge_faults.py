"""``--faults`` scenarios end to end: mocap stop, branch moved, arming and offboard denied,
MAVLink packet loss."""

import json
import os
import time

import pytest

pytest.importorskip("pybullet")
os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

from flightstack.core.mocap_codec import decode  # noqa: E402
from flightstack.core.zenoh_config import connect_config, open_session  # noqa: E402
from sim_px4_bridge import faults  # noqa: E402
from sim_px4_bridge.sitl import mission as sim_mission  # noqa: E402
from sim_px4_bridge.sitl.bridge_process import BridgeProcess  # noqa: E402

pytestmark = pytest.mark.integration

SCENARIO = """
[[fault]]
kind = "mocap_stop"
body = "drone"
start_s = 1.0

[[fault]]
kind = "branch_moved"
offset_m = [0.2, 0.0, -0.1]

[[fault]]
kind = "arming_denied"
duration_s = 60.0

[[fault]]
kind = "mavlink_drop"
percent = 50
"""


def test_fault_scenario_end_to_end(tmp_path):
    scenario = tmp_path / "faults.toml"
    scenario.write_text(SCENARIO)
    stats = tmp_path / "stats.json"
    with BridgeProcess(speed=2, faults=scenario, extra=["--stats-out", str(stats)]) as bridge:
        assert "mocap_stop@1s" in "\n".join(bridge.lines)
        z = open_session(connect_config(bridge.ports.zenoh_endpoint))
        got: dict[str, list] = {}
        sub = z.declare_subscriber("mocap/*/pose", lambda s: got.setdefault(str(s.key_expr), []).append(
            decode(s.payload.to_bytes())))
        c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{bridge.ports.listen}", source_system=255,
                                       source_component=190)
        try:
            acks = []
            # half the packets are lost each way (a try succeeds 1 in 4): retry long enough that
            # a loaded CI machine still gets tens of tries (3 s failed once in a clean CI run)
            end = time.monotonic() + 15.0
            while time.monotonic() < end and not acks:
                c.mav.command_long_send(1, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
                m = c.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.3)
                if m is not None:
                    acks.append(m)
            assert acks and acks[0].result == mav2.MAV_RESULT_TEMPORARILY_REJECTED
            bridge.wait_for(r"Preflight Fail: preflight check failed \(fault scenario\)")
            time.sleep(1.5)  # past t = 1 s of simulated time at 2x
        finally:
            sub.undeclare()
            z.close()
            c.close()
    drone = got["mocap/drone/pose"]
    assert drone and max(s.t_capture for s in drone) < 1.0
    assert max(s.t_capture for s in got["mocap/weight/pose"]) > 1.4  # the weight is still tracked
    assert got["mocap/branch/pose"][0].position == pytest.approx((0.2, 0.0, 2.6), abs=0.005)
    s = json.loads(stats.read_text())
    assert s["mavlink"]["dropped"] > 0.3 * (s["mavlink"]["tx_messages"] + s["mavlink"]["rx_packets"]) * 0.5


def test_stack_side_kinds_have_one_definition():
    """The bridge's parser accepts exactly the kinds ``sim-mission`` carries out, and
    sim-mission finds them in a file the bridge validated (one tuple, defined in ``faults.py``)."""
    assert faults.STACK_KINDS is sim_mission.STACK_KINDS
    text = "".join(f'[[fault]]\nkind = "{k}"\nphase = "approach"\n' for k in sim_mission.STACK_KINDS)
    sched = faults.parse_faults(__import__("tomllib").loads(text), "stack.toml")
    assert [f.kind for f in sched.faults] == list(sim_mission.STACK_KINDS)
    with pytest.raises(faults.FaultError, match="only for bridge_kill, sigterm, policy_out_of_volume"):
        faults.parse_faults({"fault": [{"kind": "mocap_stop", "phase": "approach"}]}, "bad.toml")
