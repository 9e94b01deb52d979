"""The ROS 2 mocap source: CDR poses against messages encoded by rosbags, the rmw_zenoh and
zenoh-bridge-ros2dds key expressions, the stamp's mapping onto the stack's clock, and the ingest's
ROS 2 path (no Zenoh: the handler's loop-side half on a manual clock)."""

from __future__ import annotations

import math
import struct
import time

import pytest
from rosbags.typesys import Stores, get_typestore

from flightstack.adapters import ros2_mocap as r2
from flightstack.adapters.clock import ManualClock
from flightstack.adapters.mocap_ingest import MocapIngest
from flightstack.core.config import CONFIG_DIR, load_config

STORE = get_typestore(Stores.ROS2_JAZZY)
T = STORE.types


def pose_stamped(sec: int, nsec: int, xyz, xyzw, frame="world"):
    return T[r2.POSE_STAMPED](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame),
        pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=xyz[0], y=xyz[1], z=xyz[2]),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=xyzw[0], y=xyzw[1], z=xyzw[2],
                                                                                       w=xyzw[3])))


def test_pose_stamped_round_trip_against_rosbags():
    # a message encoded by the library decodes to the project's frames (quaternion w, x, y, z)
    raw = bytes(STORE.serialize_cdr(pose_stamped(1716394865, 975130293, (0.931, -0.060, 2.028), (0.1, 0.2, 0.3, 0.9)),
                                    r2.POSE_STAMPED))
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little endian, as rmw_zenoh and the ros2dds bridge carry it
    (p,) = r2.decode(raw, "PoseStamped")
    assert p.name is None and p.stamp_ns == 1716394865_975130293
    assert p.position == (0.931, -0.060, 2.028) and p.quat == (0.9, 0.1, 0.2, 0.3)
    # and ours decodes in the library as the same message
    ours = r2.encode_pose_stamped(p.stamp_ns, p.position, p.quat, frame_id="world")
    assert ours == raw
    back = STORE.deserialize_cdr(ours, r2.POSE_STAMPED)
    assert (back.header.stamp.sec, back.header.stamp.nanosec) == (1716394865, 975130293)
    assert (back.pose.orientation.w, back.pose.orientation.x) == (0.9, 0.1)


def test_big_endian_cdr_decodes_too():
    # a big-endian publisher's payload (encapsulation 0x0000): the library reads either byte order
    msg = pose_stamped(3, 4, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
    le = bytes(STORE.serialize_cdr(msg, r2.POSE_STAMPED))
    be = bytes(STORE.serialize_cdr(msg, r2.POSE_STAMPED, little_endian=False))
    assert be[:2] == b"\x00\x00" and be != le
    assert r2.decode(be, "PoseStamped") == r2.decode(le, "PoseStamped")


def test_array_messages_decode_by_name():
    st = r2._store()  # the two array types are registered there (not in rosbags' stores)
    tt = st.types
    hdr = tt["std_msgs/msg/Header"](stamp=tt["builtin_interfaces/msg/Time"](sec=7, nanosec=8), frame_id="world")

    def pose(x, q):
        return tt["geometry_msgs/msg/Pose"](position=tt["geometry_msgs/msg/Point"](x=x, y=0.0, z=1.0),
                                           orientation=tt["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))

    named = tt[r2.NAMED_POSE_ARRAY](header=hdr, poses=[
        tt["motion_capture_tracking_interfaces/msg/NamedPose"](name="cf1", pose=pose(1.0, (0, 0, 0, 1.0))),
        tt["motion_capture_tracking_interfaces/msg/NamedPose"](name="ball", pose=pose(2.0, (math.nan,) * 4))])
    got = r2.decode(bytes(st.serialize_cdr(named, r2.NAMED_POSE_ARRAY)), "NamedPoseArray")
    assert [(p.name, p.stamp_ns, p.position[0]) for p in got] == [("cf1", 7_000_000_008, 1.0), ("ball", 7_000_000_008, 2.0)]
    marker = tt["mocap4r2_msgs/msg/Marker"](id_type=0, marker_index=0, marker_name="m1",
                                            translation=tt["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0))
    bodies = tt[r2.RIGID_BODIES](header=hdr, frame_number=12, rigidbodies=[
        tt["mocap4r2_msgs/msg/RigidBody"](rigid_body_name="drone.drone", markers=[marker], pose=pose(3.0, (0, 0, 0, 1.0)))])
    (p,) = r2.decode(bytes(st.serialize_cdr(bodies, r2.RIGID_BODIES)), "RigidBodies")
    assert p.name == "drone.drone" and p.position == (3.0, 0.0, 1.0) and p.quat == (1.0, 0.0, 0.0, 0.0)


def test_garbage_is_a_decode_error():
    with pytest.raises(r2.Ros2DecodeError, match="PoseStamped"):
        r2.decode(b"\x00\x01\x00\x00\x01", "PoseStamped")


def test_rmw_zenoh_keys_and_tokens_follow_rmw_zenoh():
    # rmw_zenoh's design.md example, and the same function for the mocap topic
    assert r2.rmw_zenoh_key(0, "/chatter", "std_msgs/msg/String", r2.type_hash("std_msgs/msg/String")) == (
        "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")
    assert r2.rmw_zenoh_key(2, "/robot1/chatter", "std_msgs/msg/String").startswith("2/robot1/chatter/std_msgs::msg::dds_")
    assert r2.rmw_zenoh_key(0, "/vrpn_mocap/drone/pose", r2.POSE_STAMPED) == (
        "0/vrpn_mocap/drone/pose/geometry_msgs::msg::dds_::PoseStamped_/*")
    assert r2.type_hash(r2.POSE_STAMPED) == "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
    # design.md's publisher token (talker on /chatter, QoS depth 7), rebuilt
    tok = r2.publisher_token(0, "8b20917502ee955ac4476e0266340d5c", 0, 10, "/", "talker", "/chatter",
                             "std_msgs/msg/String", qos="::,7:,:,:,,")
    assert tok == ("@ros2_lv/0/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::dds_::String_/"
                   "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")
    assert r2.node_token(0, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener") == (
        "@ros2_lv/0/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener")


def test_ros2dds_keys():
    assert r2.ros2dds_key("/vrpn_mocap/drone/pose") == "vrpn_mocap/drone/pose"
    assert r2.ros2dds_key("/vrpn_mocap/drone/pose", "/lab") == "lab/vrpn_mocap/drone/pose"


def test_attachment_is_rmw_zenohs_layout():
    gid = bytes(range(16))
    a = r2.attachment(5, 1_700_000_000_000_000_123, gid)
    # int64 LE, int64 LE, then the 16-byte array as a sequence: LEB128 length 16 and the bytes
    assert a == struct.pack("<qq", 5, 1_700_000_000_000_000_123) + bytes([16]) + gid


def test_routes_one_subscription_per_topic():
    lab = load_config(CONFIG_DIR / "lab_vicon.toml")
    rs = r2.routes(lab.mocap, ("drone", "weight", "branch"))
    assert [r.bodies for r in rs] == [{None: "drone"}, {None: "weight"}, {None: "branch"}]
    assert rs[1].key == "0/vrpn_mocap/payload/pose/geometry_msgs::msg::dds_::PoseStamped_/*"
    arr = lab.replace(mocap={"ros2_message": "NamedPoseArray", "ros2_keys": "zenoh_bridge_ros2dds", "ros2_namespace": "/lab",
                             "ros2_drone_topic": "/poses", "ros2_weight_topic": "/poses", "ros2_branch_topic": "/bar",
                             "ros2_drone_name": "cf1", "ros2_weight_name": "ball"})
    rs = r2.routes(arr.mocap, ("drone", "weight", "branch"))
    assert [(r.key, r.bodies) for r in rs] == [("lab/poses", {"cf1": "drone", "ball": "weight"}),
                                               ("lab/bar", {"branch": "branch"})]


def test_stamp_maps_onto_the_stack_clock_by_its_age():
    p = r2.RosPose(None, 1_000_000_000_000, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0))
    # picked up 12 ms after its stamp (system clock) at stack time 50.0: captured at 49.988
    s = r2.to_sample(p, 50.0, 1_000_012_000_000, seq=3, body="drone")
    assert s.t_capture == pytest.approx(49.988, abs=1e-9) and s.is_finite and s.seq == 3
    # exactly (0, 0, 0): the Vicon's untracked body
    s = r2.to_sample(r2.RosPose(None, 0, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)), 1.0, 0, 1, "weight")
    assert not s.valid and not s.is_finite
    # a marker without orientation (NaN): fine for the weight, not tracked for the drone
    nanq = r2.RosPose("ball", 0, (1.0, 0.0, 1.0), (math.nan,) * 4)
    assert r2.to_sample(nanq, 1.0, 0, 1, "weight").is_finite
    assert not r2.to_sample(nanq, 1.0, 0, 1, "drone").is_finite


def test_ingest_ros2_path_feeds_the_estimators():
    lab = load_config(CONFIG_DIR / "lab_vicon.toml")
    clock = ManualClock(100.0)
    ing = MocapIngest(lab, clock)
    assert ing.keys["weight"] == "0/vrpn_mocap/payload/pose/geometry_msgs::msg::dds_::PoseStamped_/*"
    routes = {r.topic: r for r in ing.routes}
    seen = []
    ing.listeners.append(lambda body, est, ok, perf: seen.append((body, ok)))
    for k in range(20):
        clock.set(100.0 + 0.01 * k)
        stamp = time.time_ns() - 2_000_000  # captured 2 ms before it is picked up
        raw = r2.encode_pose_stamped(stamp, (0.5 + 0.01 * k, 0.0, 2.0), (1.0, 0.0, 0.0, 0.0))
        ing._on_ros2(routes["/vrpn_mocap/drone/pose"], raw, 0.0)
    e = ing.est["drone"].estimate(clock.now())
    assert ing.est["drone"].accepted == 20 and e.velocity[0] == pytest.approx(1.0, abs=0.05)
    assert e.age_s == pytest.approx(0.002, abs=0.001)  # the stamp's age survived the mapping
    ing._on_ros2(routes["/vrpn_mocap/payload/pose"], b"not cdr", 0.0)
    assert ing.est["weight"].rejected["decode"] == 1 and "weight" in ing.est["weight"].last_reject
    assert seen[-1] == ("weight", False) and seen.count(("drone", True)) == 20
