"""The one place where frames and quaternion conventions are converted.

World and mocap frames are ENU-like (x forward in the lab, z up), as PyBullet and the Vicon
recordings are; PX4 and MAVLink local frames are NED. Quaternions in this project are
(w, x, y, z), body frame FLU in the world (ENU) frame; PX4's are body FRD in NED. PyBullet's
(x, y, z, w) order is converted at PyBullet's edge with ``quat_from_xyzw``/``quat_to_xyzw``.
ROS 2 poses (``geometry_msgs/msg/Pose`` from a lab's mocap driver) are converted with
``pose_from_ros``/``pose_to_ros``. Nothing else in the project flips a sign or reorders a quaternion.
"""

from __future__ import annotations

import math
from typing import Sequence

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

_S = math.sqrt(0.5)
# ENU->NED rotation of the world, and FLU->FRD of the body, as quaternions (w, x, y, z).
_Q_ENU_TO_NED: Quat = (0.0, _S, _S, 0.0)
_Q_FLU_TO_FRD: Quat = (0.0, 1.0, 0.0, 0.0)


def enu_to_ned(v: Sequence[float]) -> Vec3:
    """A position, velocity or acceleration from world ENU to local NED."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def ned_to_enu(v: Sequence[float]) -> Vec3:
    """A position, velocity or acceleration from local NED to world ENU (the map is its own inverse)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def flu_to_frd(v: Sequence[float]) -> Vec3:
    """A body-frame vector (rates, forces) from FLU (ROS/PyBullet body) to FRD (PX4 body)."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


frd_to_flu = flu_to_frd


def quat_mul(a: Sequence[float], b: Sequence[float]) -> Quat:
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_conj(q: Sequence[float]) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def quat_enu_flu_to_ned_frd(q: Sequence[float]) -> Quat:
    """Attitude of an FLU body in ENU, to the same attitude as PX4 states it (FRD body in NED)."""
    return quat_mul(quat_mul(_Q_ENU_TO_NED, q), _Q_FLU_TO_FRD)


def quat_ned_frd_to_enu_flu(q: Sequence[float]) -> Quat:
    """PX4's attitude (FRD in NED) to the project's (FLU in ENU)."""
    return quat_mul(quat_mul(quat_conj(_Q_ENU_TO_NED), q), quat_conj(_Q_FLU_TO_FRD))


def quat_from_xyzw(q: Sequence[float]) -> Quat:
    """PyBullet's (x, y, z, w) to the project's (w, x, y, z)."""
    return (q[3], q[0], q[1], q[2])


def quat_to_xyzw(q: Sequence[float]) -> tuple[float, float, float, float]:
    """The project's (w, x, y, z) to PyBullet's (x, y, z, w)."""
    return (q[1], q[2], q[3], q[0])


def pose_from_ros(position: Sequence[float], orientation_xyzw: Sequence[float]) -> tuple[Vec3, Quat]:
    """A ROS pose (``geometry_msgs/msg/Pose``: point, quaternion x, y, z, w) to the project's
    position and (w, x, y, z) quaternion.

    Why only the order changes: ROS's conventions (REP 103) are this project's, a world frame
    with z up (x east / forward, y north / left) and bodies x forward, y left, z up (FLU). A mocap
    driver states poses in the mocap system's own world frame, so the system must be set to z up
    (Vicon's default; OptiTrack Motive streams y up unless its "Up Axis" is set to Z) and its
    origin is the project's world origin: the mission config's positions are in that frame.
    """
    return (float(position[0]), float(position[1]), float(position[2])), quat_from_xyzw(
        [float(v) for v in orientation_xyzw])


def pose_to_ros(position: Sequence[float], quat: Sequence[float]) -> tuple[Vec3, tuple[float, float, float, float]]:
    """The project's position and (w, x, y, z) quaternion as a ROS pose (point, x, y, z, w)."""
    return (float(position[0]), float(position[1]), float(position[2])), quat_to_xyzw(
        [float(v) for v in quat])


def quat_to_euler(q: Sequence[float]) -> Vec3:
    """Roll, pitch, yaw (rad, intrinsic Z-Y-X) of a (w, x, y, z) quaternion."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sinp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(sinp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return (roll, pitch, yaw)


def euler_to_quat(roll: float, pitch: float, yaw: float) -> Quat:
    """(w, x, y, z) of intrinsic Z-Y-X Euler angles (rad)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def rotate(q: Sequence[float], v: Sequence[float]) -> Vec3:
    """v rotated by the (w, x, y, z) quaternion q (body to world)."""
    w, x, y, z = q
    vx, vy, vz = v
    # t = 2 * (q_vec x v); v' = v + w t + q_vec x t
    tx = 2.0 * (y * vz - z * vy)
    ty = 2.0 * (z * vx - x * vz)
    tz = 2.0 * (x * vy - y * vx)
    return (
        vx + w * tx + (y * tz - z * ty),
        vy + w * ty + (z * tx - x * tz),
        vz + w * tz + (x * ty - y * tx),
    )


def yaw_enu_to_ned(yaw_enu: float) -> float:
    """Heading from ENU (0 = east/+x, counter-clockwise) to NED (0 = north/+x_ned, clockwise)."""
    return wrap_pi(math.pi / 2.0 - yaw_enu)


yaw_ned_to_enu = yaw_enu_to_ned


def wrap_pi(a: float) -> float:
    """An angle into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi
