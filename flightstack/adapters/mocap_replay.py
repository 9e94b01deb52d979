"""A recorded mocap stream put back on Zenoh at its recorded timing, as a lab's mocap would
publish it: the live stack (``flightstack monitor``, ``flightstack check``, the live wrap check)
runs on real data without a lab.

Formats: ``codec`` (the project's payload on ``[mocap] *_key``, ``t_capture`` on the monotonic
clock the stack shares on this machine; an untracked frame is sent with FLAG_VALID clear) or
``ros2`` (``geometry_msgs/msg/PoseStamped`` per body on ``[mocap] ros2_*_topic``, CDR by
``rosbags``, ``header.stamp`` on the system clock as a driver's ROS time; an untracked frame is
sent at (0, 0, 0) as a Vicon driver does), under ``rmw_zenoh`` keys (with the node's and the
publishers' liveliness tokens and rmw_zenoh's per-sample attachment, so ROS 2 tools on the same
Zenoh see a publisher) or ``zenoh-bridge-ros2dds`` keys (``flightstack.adapters.ros2_mocap``).

Why the replayer listens and the stack connects: that is the bridge's arrangement
(``flightstack.core.zenoh_config``: loopback only, peers, no scouting), so the stack's command
line is the same against the simulator, a replay, or a relay on the companion computer.

Timing: frame ``k`` goes out at ``start + (t_k - t_0) / speed`` on the monotonic clock and is
stamped with that instant (``codec``: monotonic; ``ros2``: the system clock read at the same
start), so the stack measures the replay's own lateness as mocap latency. ``speed`` above 1
compresses time: the stream's rate and its speeds scale with it (the stack's rate check and its
jump gate see a faster world).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field

import numpy as np

from flightstack.adapters import ros2_mocap
from flightstack.adapters.mocap_recording import Frame, MocapRecording
from flightstack.core.mocap_codec import MocapSample, encode
from flightstack.core.zenoh_config import listen_config, open_session

__all__ = ["ReplayPublisher", "ReplayStats", "replay", "FORMATS", "ROS2_KEYS", "NODE_NAME"]

FORMATS = ("codec", "ros2")
ROS2_KEYS = ("rmw_zenoh", "zenoh_bridge_ros2dds")
#: the replayer's ROS 2 node name in its rmw_zenoh liveliness token
NODE_NAME = "flightstack_mocap_replay"
_NAN3 = (math.nan, math.nan, math.nan)


@dataclass
class ReplayStats:
    frames: int = 0
    per_body: dict[str, int] = field(default_factory=dict)
    lateness_s: list[float] = field(default_factory=list)  # publish time - scheduled time
    wall_s: float = 0.0

    def summary(self) -> dict:
        late = np.asarray(self.lateness_s) if self.lateness_s else np.zeros(1)
        return {"frames": self.frames, "per_body": self.per_body, "wall_s": round(self.wall_s, 3),
                "lateness_ms": {"median": round(float(np.median(late)) * 1e3, 3),
                                "p95": round(float(np.percentile(late, 95)) * 1e3, 3),
                                "max": round(float(late.max()) * 1e3, 3)}}


class ReplayPublisher:
    """One Zenoh session listening on ``endpoint`` and a publisher per body, in one format."""

    def __init__(self, cfg, fmt: str, endpoint: str, ros2_keys: str | None = None) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"format {fmt!r}: expected one of {', '.join(FORMATS)}")
        m = cfg.mocap
        if ros2_keys is not None:
            if ros2_keys not in ROS2_KEYS:
                raise ValueError(f"ros2 keys {ros2_keys!r}: expected one of {', '.join(ROS2_KEYS)}")
            cfg = cfg.replace(mocap={"ros2_keys": ros2_keys})
            m = cfg.mocap
        if fmt == "ros2":
            ros2_mocap.prepare()  # the type store now, not in the first frame's time slot
        if fmt == "ros2" and m.ros2_message != "PoseStamped":
            raise ValueError(f"{cfg.source}: [mocap] ros2_message = {m.ros2_message!r}: the replayer publishes "
                             "PoseStamped (one topic per body); replay against a config with ros2_message = \"PoseStamped\"")
        self.cfg, self.fmt, self.endpoint = cfg, fmt, endpoint
        self.keys: dict[str, str] = {}
        self._session = None
        self._pubs: dict[str, object] = {}
        self._tokens: list = []
        self._seq: dict[str, int] = {}
        self._gid: dict[str, bytes] = {}

    def open(self) -> None:
        m = self.cfg.mocap
        self._session = open_session(listen_config(self.endpoint))
        for body in ("drone", "weight", "branch"):
            if self.fmt == "codec":
                key = getattr(m, f"{body}_key")
            elif m.ros2_keys == "rmw_zenoh":
                key = ros2_mocap.rmw_zenoh_key(m.ros2_domain_id, getattr(m, f"ros2_{body}_topic"), ros2_mocap.POSE_STAMPED,
                                               ros2_mocap.type_hash(ros2_mocap.POSE_STAMPED))
            else:
                key = ros2_mocap.ros2dds_key(getattr(m, f"ros2_{body}_topic"), m.ros2_namespace)
            self.keys[body] = key
            self._pubs[body] = self._session.declare_publisher(key)
            self._seq[body] = 0
            self._gid[body] = os.urandom(16)
        if self.fmt == "ros2" and m.ros2_keys == "rmw_zenoh":
            zid = str(self._session.zid())
            lv = self._session.liveliness()
            self._tokens.append(lv.declare_token(ros2_mocap.node_token(m.ros2_domain_id, zid, 0, "/", NODE_NAME)))
            for i, body in enumerate(("drone", "weight", "branch")):
                self._tokens.append(lv.declare_token(ros2_mocap.publisher_token(
                    m.ros2_domain_id, zid, 0, 10 + i, "/", NODE_NAME, getattr(m, f"ros2_{body}_topic"),
                    ros2_mocap.POSE_STAMPED)))

    def matched(self) -> bool:
        """Whether every body's publisher has a subscriber (the stack is listening)."""
        return all(p.matching_status.matching for p in self._pubs.values())

    def publish(self, frame: Frame, t_mono: float, t_system_ns: int) -> None:
        """``frame`` stamped as captured at ``t_mono`` (monotonic) = ``t_system_ns`` (system clock)."""
        body = frame.body
        self._seq[body] += 1
        tracked = frame.position is not None
        if self.fmt == "codec":
            data = encode(MocapSample(t_capture=t_mono, position=frame.position if tracked else _NAN3,
                                      quat=frame.quat, seq=self._seq[body], t_publish=time.monotonic(), valid=tracked))
            self._pubs[body].put(data)
            return
        data = ros2_mocap.encode_pose_stamped(t_system_ns, frame.position if tracked else (0.0, 0.0, 0.0), frame.quat)
        if self.cfg.mocap.ros2_keys == "rmw_zenoh":
            self._pubs[body].put(data, attachment=ros2_mocap.attachment(self._seq[body], time.time_ns(), self._gid[body]))
        else:
            self._pubs[body].put(data)

    def close(self) -> None:
        for t in self._tokens:
            try:
                t.undeclare()
            except Exception:
                pass
        for p in self._pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
        self._tokens.clear()
        self._pubs.clear()
        if self._session is not None:
            self._session.close()
            self._session = None


def _sleep_until(target: float) -> None:
    while (d := target - time.monotonic()) > 0:
        time.sleep(min(d, 0.002))


def replay(recording: MocapRecording, pub: ReplayPublisher, speed: float = 1.0, lead_s: float = 0.05) -> ReplayStats:
    """Publish every frame at its recorded time (scaled by ``1/speed``), from ``lead_s`` from now."""
    if not speed > 0:
        raise ValueError("speed must be > 0")
    stats = ReplayStats(per_body={b: 0 for b in ("drone", "weight", "branch")})
    if not recording.frames:
        return stats
    t_first = recording.frames[0].t
    start = time.monotonic() + lead_s
    sys0 = time.time_ns() + int(round((start - time.monotonic()) * 1e9))  # the system clock at ``start``
    w0 = time.monotonic()
    for f in recording.frames:
        offset = (f.t - t_first) / speed
        target = start + offset
        _sleep_until(target)
        stats.lateness_s.append(time.monotonic() - target)
        pub.publish(f, target, sys0 + int(round(offset * 1e9)))
        stats.frames += 1
        stats.per_body[f.body] = stats.per_body.get(f.body, 0) + 1
    stats.wall_s = time.monotonic() - w0
    return stats
