"""ROS 2 mocap on Zenoh: the key expressions a lab's topics travel under, and their CDR poses.

Why this module: a lab's Vicon, OptiTrack or Qualisys system reaches ROS 2 through a driver node
(``vrpn_mocap``, ``motion_capture_tracking``, ``mocap4r2``), and ROS 2 reaches Zenoh through
``rmw_zenoh`` or ``zenoh-bridge-ros2dds``. The flight stack needs no ROS installation for that:
it subscribes to the topics' Zenoh keys and decodes the CDR payload with ``rosbags``' type store
(a maintained pure-Python implementation of the ROS 2 message definitions and CDR), never by hand.

Key expressions (``[mocap] ros2_keys``):

* ``rmw_zenoh`` (``rmw_zenoh_cpp`` 0.2 for Jazzy to 0.10 for Lyrical, ``TopicInfo`` in
  ``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``): ``<domain_id>/<topic>/<type>/<type hash>``,
  the topic without its leading (and any trailing) ``/``, inner ``/`` kept; the type in its DDS
  spelling (``geometry_msgs::msg::dds_::PoseStamped_``); the hash ``RIHS01_<64 hex>`` (REP 2011;
  Humble's rmw_zenoh writes ``TypeHashNotSupported``). The ingest subscribes with ``*`` for the
  hash, so a distro's hash never hides a topic. Every entity also holds a liveliness token
  ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>``
  (names with ``/`` replaced by ``%``, empty ones ``%``): ROS tools list a publisher from it, and
  a rmw_zenoh subscriber drops a sample without the attachment ``(int64 sequence number, int64
  source timestamp ns, 16-byte gid)`` in Zenoh's serialization. The replayer
  (``flightstack.adapters.mocap_replay``) declares both; the ingest needs neither.
* ``zenoh_bridge_ros2dds`` (``zenoh-plugin-ros2dds`` 1.x, ``ros2_name_to_key_expr``): the topic
  name without its leading ``/``, after the bridge's ``namespace`` setting if it has one
  (``namespace: "/lab"`` puts ``/vrpn_mocap/drone/pose`` on ``lab/vrpn_mocap/drone/pose``).

Both carry the DDS serialized payload as is: the 4-byte encapsulation header (CDR, little endian
from every ROS 2 distro on x86 and ARM) and the message.

Messages (``[mocap] ros2_message``): ``PoseStamped`` (``geometry_msgs/msg/PoseStamped``, one topic
per body, as ``vrpn_mocap`` publishes ``/vrpn_mocap/<tracker>/pose``), ``NamedPoseArray``
(``motion_capture_tracking_interfaces/msg/NamedPoseArray`` on ``/poses``, every body by name:
``motion_capture_tracking`` 1.0) and ``RigidBodies`` (``mocap4r2_msgs/msg/RigidBodies`` on
``/rigid_bodies``, by ``rigid_body_name``: the mocap4r2 drivers). The two array types are not in
``rosbags``' stores; their definitions (below, as the packages ship them) are registered here.

Time: ``header.stamp`` is ROS time, the driver's system clock (UNIX epoch). The stack's clock is
the monotonic clock (or the simulation's), so a stamp is mapped by its age: ``t_capture =
now_stack - (now_system - stamp)``, both clocks read together when the sample is picked up
(``to_sample``). That is the codec's ``t_capture`` on the stack's clock, exact when the driver
runs on the companion computer or its machine's clock is synchronised to it (chrony, PTP); an
unsynchronised clock shows as mocap latency (stamps behind) or hides it (stamps ahead: age 0).

Conventions a driver's data brings: an untracked Vicon subject is reported at exactly (0, 0, 0)
(the DataStream SDK's empty translation, passed on by ``mocap4r2_vicon_driver``), which is taken
as "not tracked"; a single-marker body may come without orientation (``motion_capture_tracking``
sends a NaN quaternion), which the weight and the branch do not need (identity), while a drone
sample without orientation is not tracked. Frames: ``flightstack.core.frames.pose_from_ros``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Sequence

from flightstack.core.frames import pose_from_ros, pose_to_ros
from flightstack.core.mocap_codec import MocapSample

__all__ = [
    "prepare",
    "MESSAGES", "POSE_STAMPED", "Ros2DecodeError", "RosPose", "Ros2Route", "dds_type_name", "type_hash",
    "rmw_zenoh_key", "ros2dds_key", "topic_key", "routes", "decode", "encode_pose_stamped", "to_sample",
    "node_token", "publisher_token", "attachment", "RELIABLE_QOS",
]

POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
NAMED_POSE_ARRAY = "motion_capture_tracking_interfaces/msg/NamedPoseArray"
RIGID_BODIES = "mocap4r2_msgs/msg/RigidBodies"
#: ``[mocap] ros2_message`` -> the ROS type
MESSAGES = {"PoseStamped": POSE_STAMPED, "NamedPoseArray": NAMED_POSE_ARRAY, "RigidBodies": RIGID_BODIES}

# The array messages' definitions, as motion_capture_tracking_interfaces 1.0.5 and mocap4r2_msgs
# 0.0.3 ship them (interface definitions: field names and types only).
_EXTRA_MSGS = {
    "motion_capture_tracking_interfaces/msg/NamedPose": "string name\ngeometry_msgs/Pose pose\n",
    NAMED_POSE_ARRAY: "std_msgs/Header header\nNamedPose[] poses\n",
    "mocap4r2_msgs/msg/Marker": ("int8 USE_NAME=0\nint8 USE_INDEX=1\nint8 USE_BOTH=2\n\nint8 id_type\n"
                                 "int32 marker_index\nstring marker_name\ngeometry_msgs/Point translation\n"),
    "mocap4r2_msgs/msg/RigidBody": "string rigid_body_name\nMarker[] markers\ngeometry_msgs/Pose pose\n",
    RIGID_BODIES: "std_msgs/Header header\nuint32 frame_number\nmocap4r2_msgs/RigidBody[] rigidbodies\n",
}


@functools.cache
def _store():
    """rosbags' type store with the extra definitions, built on first use: a mission on the
    project's own mocap codec never imports rosbags (0.1 s of start-up). Whoever decodes or
    encodes on a clock calls ``prepare()`` first, so the build does not stall the first sample."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict = {}
    for name, text in _EXTRA_MSGS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


#: the QoS chunk of a liveliness token for rmw_zenoh's default profile (it writes only the
#: components that differ from its default, so every component is empty)
RELIABLE_QOS = "::,:,:,:,,"


class Ros2DecodeError(ValueError):
    """A payload that is not a CDR message of the configured type."""


@dataclass(frozen=True)
class RosPose:
    """One body's pose from a ROS 2 message, already in the project's frames."""

    name: str | None  # the body's name in an array message (None: a PoseStamped topic)
    stamp_ns: int  # header.stamp, ns since the UNIX epoch (the driver's ROS time)
    position: tuple[float, float, float]
    quat: tuple[float, float, float, float]  # (w, x, y, z)


@dataclass(frozen=True)
class Ros2Route:
    """One subscription: its Zenoh key expression, topic, message and the bodies it carries
    (body name in the message -> the stack's body; ``None`` for a PoseStamped topic)."""

    key: str
    topic: str
    message: str
    bodies: dict[str | None, str]


# ----------------------------------------------------------------------------- key expressions
def prepare() -> None:
    """Build the type store now (imports rosbags): before a replay's timing starts, before a
    subscription's first sample."""
    _store()


def dds_type_name(ros_type: str) -> str:
    """``pkg/msg/Name`` in its DDS spelling ``pkg::msg::dds_::Name_`` (rmw's type-support name)."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def type_hash(ros_type: str) -> str:
    """The type's ``RIHS01_...`` hash (REP 2011), as a Jazzy-or-later publisher puts in its key."""
    return _store().hash_rihs01(ros_type)


def _strip_slashes(name: str) -> str:
    # rmw_zenoh's strip_slashes: one leading and one trailing "/"
    start = 1 if name.startswith("/") else 0
    end = len(name) - 1 if name.endswith("/") and len(name) > 1 else len(name)
    return name[start:end]


def rmw_zenoh_key(domain_id: int, topic: str, ros_type: str, hash_: str = "*") -> str:
    """``<domain_id>/<topic>/<type>/<hash>`` (``*``: any hash, what a subscriber should use)."""
    return f"{int(domain_id)}/{_strip_slashes(topic)}/{dds_type_name(ros_type)}/{hash_}"


def ros2dds_key(topic: str, namespace: str = "/") -> str:
    """zenoh-bridge-ros2dds's key: ``[<namespace>/]<topic>`` without the leading ``/``."""
    name = topic[1:] if topic.startswith("/") else topic
    return name if namespace in ("", "/") else f"{namespace.strip('/')}/{name}"


def topic_key(mocap_cfg, topic: str, ros_type: str) -> str:
    """The key a subscriber of ``topic`` uses under ``[mocap] ros2_keys``."""
    if mocap_cfg.ros2_keys == "rmw_zenoh":
        return rmw_zenoh_key(mocap_cfg.ros2_domain_id, topic, ros_type)
    return ros2dds_key(topic, mocap_cfg.ros2_namespace)


def routes(mocap_cfg, bodies: Sequence[str]) -> list[Ros2Route]:
    """The subscriptions for ``bodies`` (one per distinct topic), from the ``[mocap]`` section."""
    message = mocap_cfg.ros2_message
    ros_type = MESSAGES[message]
    by_topic: dict[str, dict[str | None, str]] = {}
    for body in bodies:
        topic = getattr(mocap_cfg, f"ros2_{body}_topic")
        name = None if message == "PoseStamped" else getattr(mocap_cfg, f"ros2_{body}_name")
        by_topic.setdefault(topic, {})[name] = body
    return [Ros2Route(topic_key(mocap_cfg, t, ros_type), t, message, b) for t, b in by_topic.items()]


def _mangle(name: str) -> str:
    return name.replace("/", "%") if name else "%"


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = "") -> str:
    """rmw_zenoh's liveliness token of a node (entity id = node id, kind ``NN``)."""
    return f"@ros2_lv/{int(domain_id)}/{zid}/{node_id}/{node_id}/NN/{_mangle(enclave)}/{_mangle(namespace)}/{node}"


def publisher_token(domain_id: int, zid: str, node_id: int, entity_id: int, namespace: str, node: str,
                    topic: str, ros_type: str, qos: str = RELIABLE_QOS, enclave: str = "") -> str:
    """rmw_zenoh's liveliness token of a publisher (kind ``MP``) of ``topic``."""
    return (f"@ros2_lv/{int(domain_id)}/{zid}/{node_id}/{entity_id}/MP/{_mangle(enclave)}/{_mangle(namespace)}/"
            f"{node}/{_mangle(topic)}/{dds_type_name(ros_type)}/{type_hash(ros_type)}/{qos}")


def attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """rmw_zenoh's per-sample attachment: int64, int64, 16 bytes, in Zenoh's serialization."""
    from zenoh import ext  # zenoh is imported where it is used (the replayer), not by the decoder's users

    if len(gid) != 16:
        raise ValueError("a rmw gid is 16 bytes")
    return ext.z_serialize((ext.Int64(int(sequence_number)), ext.Int64(int(source_timestamp_ns)),
                            [ext.UInt8(b) for b in gid])).to_bytes()


# ----------------------------------------------------------------------------- payloads
def _stamp_ns(header) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _pose(name: str | None, stamp_ns: int, pose) -> RosPose:
    p, o = pose.position, pose.orientation
    position, quat = pose_from_ros((p.x, p.y, p.z), (o.x, o.y, o.z, o.w))
    return RosPose(name, stamp_ns, position, quat)


def decode(raw: bytes | bytearray | memoryview, message: str) -> list[RosPose]:
    """The poses of one CDR payload of ``message`` (``[mocap] ros2_message``); raises
    ``Ros2DecodeError`` on anything that is not such a message."""
    ros_type = MESSAGES[message]
    try:
        msg = _store().deserialize_cdr(bytes(raw), ros_type)
    except Exception as exc:  # rosbags raises struct, index and its own errors on foreign bytes
        raise Ros2DecodeError(f"not a CDR {ros_type} ({len(raw)} bytes): {exc}") from None
    if message == "PoseStamped":
        return [_pose(None, _stamp_ns(msg.header), msg.pose)]
    stamp = _stamp_ns(msg.header)
    if message == "NamedPoseArray":
        return [_pose(p.name, stamp, p.pose) for p in msg.poses]
    return [_pose(b.rigid_body_name, stamp, b.pose) for b in msg.rigidbodies]


def encode_pose_stamped(stamp_ns: int, position: Sequence[float], quat: Sequence[float],
                        frame_id: str = "world") -> bytes:
    """A ``geometry_msgs/msg/PoseStamped`` as CDR (with its encapsulation header), from the
    project's position and (w, x, y, z) quaternion; what a driver publishes for one body."""
    t = _store().types
    (px, py, pz), (qx, qy, qz, qw) = pose_to_ros(position, quat)
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    msg = t[POSE_STAMPED](
        header=t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id),
        pose=t["geometry_msgs/msg/Pose"](position=t["geometry_msgs/msg/Point"](x=px, y=py, z=pz),
                                         orientation=t["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))
    return bytes(_store().serialize_cdr(msg, POSE_STAMPED))


def to_sample(pose: RosPose, now_stack: float, now_system_ns: int, seq: int, body: str) -> MocapSample:
    """A ``MocapSample`` on the stack's clock: ``t_capture = now_stack - (now_system - stamp)``
    (the two clocks read together, when the sample is picked up; see the module docstring)."""
    age_s = (int(now_system_ns) - pose.stamp_ns) * 1e-9
    quat = pose.quat
    if body != "drone" and not all(math.isfinite(v) for v in quat):
        quat = (1.0, 0.0, 0.0, 0.0)  # a marker ball or a bar: its position is what the stack uses
    tracked = pose.position != (0.0, 0.0, 0.0)  # the Vicon SDK's "not tracked" (module docstring)
    return MocapSample(t_capture=now_stack - age_s, position=pose.position if tracked else (math.nan,) * 3,
                       quat=quat, seq=seq & 0xFFFFFFFF, valid=tracked)
