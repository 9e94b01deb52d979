"""The stack's own MAVLink 2 frames are pymavlink's bytes for the same values."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mav2  # noqa: E402

from flightstack.core.mavlink_wire import (  # noqa: E402
    TYPE_MASK_POS_VEL_ACC_YAW, TYPE_MASK_POS_VEL_YAW, Mav2Frames, crc_x25, mavsdk_attitude_quaternion,
)


def f32(x: float) -> float:
    return float(np.float32(x))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frames_are_pymavlinks_bytes_through_the_sequence_wrap(seed):
    rng = np.random.default_rng(seed)
    ours, ref = Mav2Frames(1, 191), mav2.MAVLink(None, 1, 191)
    for k in range(300):  # the sequence number wraps at 256 (pymavlink's ``pack`` leaves it, ``send`` steps it)
        ref.seq = ours.seq
        t = int(rng.integers(0, 2**32))
        p, v, a = (tuple(f32(x) for x in rng.normal(0, 3, 3)) for _ in range(3))
        yaw = f32(rng.uniform(-math.pi, math.pi))
        zero = (0.0, 0.0, 0.0) if k % 5 == 0 else v  # trailing zero bytes are dropped
        if k % 3 == 0:
            got = ours.position_target(t, (1, 1), p, zero, yaw)
            want = ref.set_position_target_local_ned_encode(t, 1, 1, 1, TYPE_MASK_POS_VEL_YAW, *p, *zero, 0, 0, 0, yaw, 0)
        elif k % 3 == 1:
            got = ours.position_target(t, (1, 1), p, v, yaw, a)
            want = ref.set_position_target_local_ned_encode(t, 1, 1, 1, TYPE_MASK_POS_VEL_ACC_YAW, *p, *v, *a, yaw, 0)
        else:
            q = rng.normal(size=4)
            q = tuple(f32(x) for x in q / np.linalg.norm(q))
            thrust = f32(rng.uniform(0, 1))
            got = ours.attitude_target(t, (1, 1), q, thrust)
            want = ref.set_attitude_target_encode(t, 1, 1, 0x07, list(q), 0, 0, 0, thrust)
        assert got == want.pack(ref), k
        ref.seq = (ref.seq + 1) % 256
        usec = int(rng.integers(0, 2**60))
        assert ours.seq == ref.seq
        got = ours.vision_position(usec, p, *v)
        want = ref.vision_position_estimate_encode(usec, *p, *v, [math.nan] + [0.0] * 20, 0)
        assert got == want.pack(ref), k


def test_crc_is_mavlinks():
    # the check value of CRC-16/MCRF4XX
    assert crc_x25(b"123456789") == 0x6F91


def test_mavsdks_attitude_quaternion_is_the_euler_angles_in_float():
    """``mavsdk_attitude_quaternion``: the attitude of the angles (to float precision), each
    component a float value; MAVSDK's own bytes are compared in
    ``tests/integration/test_mavsdk_attitude_frames.py``."""
    from flightstack.core.frames import euler_to_quat, quat_to_euler

    rng = np.random.default_rng(3)
    for _ in range(500):
        r, p, y = rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(-180, 180)
        q = mavsdk_attitude_quaternion(r, p, y)
        assert all(f32(c) == c for c in q)
        exact = euler_to_quat(*(math.radians(a) for a in (r, p, y)))
        assert max(abs(a - b) for a, b in zip(q, exact)) < 1e-6
        assert quat_to_euler(q) == pytest.approx(tuple(math.radians(a) for a in (r, p, y)), abs=1e-5)
    assert mavsdk_attitude_quaternion(0.0, 0.0, 0.0) == (1.0, 0.0, 0.0, 0.0)
