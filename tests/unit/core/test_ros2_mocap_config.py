"""A lab's ROS 2 mocap in the core: the pose conversion (frames.py) and the [mocap] ros2 schema."""

import math
from pathlib import Path

import pytest

from flightstack.core import frames
from flightstack.core.config import CONFIG_DIR, ConfigError, load_config


def test_ros_pose_reorders_the_quaternion_only():
    # ROS (REP 103) is ENU / FLU like the project: the position passes, x, y, z, w -> w, x, y, z
    p, q = frames.pose_from_ros((1.0, -2.0, 3.0), (0.1, 0.2, 0.3, 0.9))
    assert p == (1.0, -2.0, 3.0) and q == (0.9, 0.1, 0.2, 0.3)
    assert frames.pose_to_ros(p, q) == ((1.0, -2.0, 3.0), (0.1, 0.2, 0.3, 0.9))
    # a body yawed +90 deg in ROS (nose along +y, north) is yawed +90 deg in the project's ENU
    s = math.sqrt(0.5)
    _, q = frames.pose_from_ros((0, 0, 0), (0.0, 0.0, s, s))
    assert frames.quat_to_euler(q) == pytest.approx((0.0, 0.0, math.pi / 2))
    assert frames.rotate(q, (1.0, 0.0, 0.0)) == pytest.approx((0.0, 1.0, 0.0))


def test_lab_config_loads_as_ros2():
    lab = load_config(CONFIG_DIR / "lab_vicon.toml")
    m = lab.mocap
    assert (m.format, m.ros2_keys, m.ros2_message) == ("ros2", "rmw_zenoh", "PoseStamped")
    assert m.ros2_weight_topic == "/vrpn_mocap/payload/pose"
    assert lab.branch.position_m == [-0.705, 0.052, 1.576]
    nominal = load_config(CONFIG_DIR / "nominal.toml")
    assert nominal.mocap.format == "codec"  # the project's codec stays the default


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "lab.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "mocap, fragments",
    [
        ('format = "ros1"', ["lab.toml", "[mocap] format", "allowed values are codec, ros2"]),
        ('ros2_keys = "dds"', ["[mocap] ros2_keys", "rmw_zenoh, zenoh_bridge_ros2dds"]),
        ('ros2_message = "Odometry"', ["[mocap] ros2_message", "PoseStamped, NamedPoseArray, RigidBodies"]),
        ("ros2_domain_id = 300", ["[mocap] ros2_domain_id", "[0, 232]"]),
        ('format = "ros2"\nros2_drone_topic = "vrpn_mocap/drone/pose"', ["[mocap] ros2_drone_topic",
                                                                          "fully qualified ROS 2 topic"]),
        ('format = "ros2"\nros2_weight_topic = "/vrpn_mocap/1weight/pose"', ["[mocap] ros2_weight_topic"]),
        ('format = "ros2"\nros2_branch_topic = "/a//b"', ["[mocap] ros2_branch_topic"]),
        ('format = "ros2"\nros2_namespace = "lab/"', ["[mocap] ros2_namespace", "\"/lab\""]),
        ('format = "ros2"\nros2_weight_topic = "/vrpn_mocap/drone/pose"', ["ros2_message = \"PoseStamped\"",
                                                                            "one body per topic"]),
        ('format = "ros2"\nros2_message = "NamedPoseArray"\nros2_drone_topic = "/poses"\nros2_weight_topic = "/poses"\n'
         'ros2_branch_topic = "/poses"\nros2_weight_name = "drone"', ["ros2_drone_name = ros2_weight_name", "'/poses'"]),
    ],
)
def test_bad_ros2_values_name_file_key_and_allowed_values(tmp_path, mocap, fragments):
    with pytest.raises(ConfigError) as err:
        load_config(_write(tmp_path, f"[mocap]\n{mocap}\n"))
    for fragment in fragments:
        assert fragment in str(err.value)


def test_array_messages_share_one_topic(tmp_path):
    cfg = load_config(_write(tmp_path, '[mocap]\nformat = "ros2"\nros2_message = "NamedPoseArray"\n'
                                       'ros2_drone_topic = "/poses"\nros2_weight_topic = "/poses"\n'
                                       'ros2_branch_topic = "/poses"\nros2_drone_name = "cf1"\n'))
    assert cfg.mocap.ros2_drone_name == "cf1" and cfg.mocap.ros2_weight_name == "weight"
