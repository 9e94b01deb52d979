"""MAVLink 2 frames of the messages the stack can stream itself: setpoints and vision. Pure.

Why the stack packs these itself instead of asking MAVSDK (which stays the vehicle interface for
everything else: discovery, telemetry, commands, parameters, offboard start and stop): a setpoint
through MAVSDK is an executor hop, a native call, MAVSDK's own send queue and thread, and a
callback back into Python before the datagram leaves, about 50 times a second, plus a vision
estimate 40 times a second the same way. Where the adapter owns the UDP socket under MAVSDK
(``flightstack.adapters.vehicle``), a frame packed here leaves on the loop thread with one
``sendto``, the same bytes MAVSDK would send for the same values (tested against pymavlink's
encoder). MAVSDK also re-sends its last offboard setpoint at 20 Hz on its own; the adapter drops
those, so PX4's offboard-loss failsafe sees the stack's own stream, and a stack that stops
streaming is a loss PX4 acts on, not a stale setpoint repeated for it.

The frames carry their own component id (``STACK_COMPONENT``, MAV_COMP_ID_ONBOARD_COMPUTER) with
its own sequence numbers, so a receiver's per-component loss count sees two clean streams, MAVSDK's
and the stack's. MAVLink 2 drops trailing zero bytes of the payload (as pymavlink does).

The attitude setpoint's quaternion is MAVSDK's, not the stack's own: MAVSDK's ``set_attitude``
takes Euler angles in degrees (``float``) and derives the quaternion it sends from them
(``OffboardImpl::send_attitude``: degrees to radians in ``float``, the half-angle cosines and
sines and their products in ``double``, each component rounded to ``float``).
``mavsdk_attitude_quaternion`` does the same arithmetic, so the frame carries MAVSDK's bytes for
the same angles (tested against MAVSDK 4.1 itself: ``tests/integration/test_mavsdk_attitude_frames.py``).
Why it matters: the descents and their fault scenarios were measured with that quaternion; the
stack's exact one (before the Euler round trip) turned one partial branch slip's perch into a
fall after the kill.
"""

from __future__ import annotations

import binascii
import math
import struct

__all__ = ["Mav2Frames", "STACK_COMPONENT", "SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET",
           "VISION_POSITION_ESTIMATE", "TYPE_MASK_POS_VEL_YAW", "TYPE_MASK_POS_VEL_ACC_YAW", "crc_x25",
           "mavsdk_attitude_quaternion"]

#: MAV_COMP_ID_ONBOARD_COMPUTER: the stack's stream, beside MAVSDK's own component
STACK_COMPONENT = 191
SET_ATTITUDE_TARGET = 82
SET_POSITION_TARGET_LOCAL_NED = 84
VISION_POSITION_ESTIMATE = 102
#: per message id: (CRC_EXTRA of the message definition, the payload's struct in wire order)
_DEFS: dict[int, tuple[int, struct.Struct]] = {
    # time_boot_ms, x y z vx vy vz afx afy afz yaw yaw_rate, type_mask, target sys/comp, frame
    SET_POSITION_TARGET_LOCAL_NED: (143, struct.Struct("<I11fHBBB")),
    # time_boot_ms, q[4], body roll/pitch/yaw rate, thrust, target sys/comp, type_mask (the
    # thrust_body extension is left out: all zero, MAVLink 2 would drop it)
    SET_ATTITUDE_TARGET: (49, struct.Struct("<I4f4fBBB")),
    # usec, x y z roll pitch yaw, covariance[21], reset_counter
    VISION_POSITION_ESTIMATE: (158, struct.Struct("<Q6f21fB")),
}
#: SET_POSITION_TARGET_LOCAL_NED type masks as MAVSDK sets them: acceleration and yaw rate
#: ignored, or yaw rate only
TYPE_MASK_POS_VEL_YAW = 0x9C0
TYPE_MASK_POS_VEL_ACC_YAW = 0x800
#: SET_ATTITUDE_TARGET: body rates ignored
_ATT_IGNORE_RATES = 0x07
MAV_FRAME_LOCAL_NED = 1
_NAN = float("nan")
_EXTRA_BYTE = tuple(bytes([b]) for b in range(256))
_HEADER = struct.Struct("<BBBBBBBHB")
#: VISION_POSITION_ESTIMATE's varying head (usec, x y z, roll pitch yaw) and its constant rest as
#: sent: the covariance's leading NaN (unknown), the trimmed zeros after it left out
_VISION_HEAD = struct.Struct("<Q6f")
_VISION_TAIL = struct.pack("<f", _NAN)


_F32 = struct.Struct("<f")


def _f32(x: float) -> float:
    """``x`` rounded to the nearest ``float`` (C's ``(float)x``)."""
    return _F32.unpack(_F32.pack(x))[0]


#: MAVSDK's degrees-to-radians factor: ``M_PI / 180`` as a ``float``
_DEG_TO_RAD_F32 = _f32(math.pi / 180.0)


def mavsdk_attitude_quaternion(roll_deg: float, pitch_deg: float, yaw_deg: float) -> tuple[float, float, float, float]:
    """The (w, x, y, z) quaternion MAVSDK 4.1 sends in SET_ATTITUDE_TARGET for these Euler
    angles (degrees, as ``Offboard.Attitude`` takes them), each component a ``float`` value.

    The angles become ``float`` (MAVSDK's ``Attitude`` holds floats), then radians in ``float``
    (the exact product of two floats is a double, so rounding it once is the float product), then
    half-angle cosines and sines in ``double`` (the same C library functions as MAVSDK's) and the
    products in MAVSDK's order, rounded to ``float`` last."""
    k = _DEG_TO_RAD_F32
    r, p, y = _f32(_f32(roll_deg) * k), _f32(_f32(pitch_deg) * k), _f32(_f32(yaw_deg) * k)
    cr, sr = math.cos(r / 2.0), math.sin(r / 2.0)
    cp, sp = math.cos(p / 2.0), math.sin(p / 2.0)
    cy, sy = math.cos(y / 2.0), math.sin(y / 2.0)
    return (_f32(cr * cp * cy + sr * sp * sy), _f32(sr * cp * cy - cr * sp * sy),
            _f32(cr * sp * cy + sr * cp * sy), _f32(cr * cp * sy - sr * sp * cy))


#: each byte value with its bits in reverse order (``bytes.translate`` table)
_REV8 = bytes(int(f"{b:08b}"[::-1], 2) for b in range(256))


def crc_x25(data: bytes, crc: int = 0xFFFF) -> int:
    """MAVLink's CRC-16/MCRF4XX over ``data``.

    Why not a table step per byte in Python (what it was, about 5 us a frame): MCRF4XX is the
    bit-reflected form of the CRC-CCITT that ``binascii.crc_hqx`` computes in C, so the CRC of
    ``data`` is the reflected ``crc_hqx`` of ``data`` with each byte's bits reversed (and the
    register reversed going in and out). The same value for every input (tested against the
    table form and pymavlink)."""
    rev = _REV8
    r = binascii.crc_hqx(data.translate(rev), (rev[crc & 0xFF] << 8) | rev[crc >> 8])
    return (rev[r & 0xFF] << 8) | rev[r >> 8]


class Mav2Frames:
    """Packs the stack's frames as ``sysid``/``compid`` with one sequence counter."""

    def __init__(self, sysid: int, compid: int = STACK_COMPONENT) -> None:
        self.sysid = sysid
        self.compid = compid
        self.seq = 0

    def frame(self, msgid: int, *fields) -> bytes:
        return self._framed(msgid, _DEFS[msgid][1].pack(*fields).rstrip(b"\0") or b"\0")

    def _framed(self, msgid: int, payload: bytes) -> bytes:
        """A MAVLink 2 frame around ``payload`` (its trailing zeros already trimmed)."""
        header = _HEADER.pack(0xFD, len(payload), 0, 0, self.seq, self.sysid, self.compid, msgid & 0xFFFF, msgid >> 16)
        self.seq = (self.seq + 1) & 0xFF
        crc = crc_x25(header[1:] + payload + _EXTRA_BYTE[_DEFS[msgid][0]])
        return header + payload + crc.to_bytes(2, "little")

    def position_target(self, time_boot_ms: int, target: tuple[int, int], pos_ned, vel_ned, yaw_rad: float,
                        acc_ned=None) -> bytes:
        """SET_POSITION_TARGET_LOCAL_NED: position, velocity (and acceleration) and yaw, NED."""
        a = acc_ned if acc_ned is not None else (0.0, 0.0, 0.0)
        mask = TYPE_MASK_POS_VEL_YAW if acc_ned is None else TYPE_MASK_POS_VEL_ACC_YAW
        return self.frame(SET_POSITION_TARGET_LOCAL_NED, time_boot_ms & 0xFFFFFFFF, *pos_ned, *vel_ned, *a,
                          yaw_rad, 0.0, mask, target[0], target[1], MAV_FRAME_LOCAL_NED)

    def attitude_target(self, time_boot_ms: int, target: tuple[int, int], q_ned_frd, thrust: float) -> bytes:
        """SET_ATTITUDE_TARGET: attitude quaternion (w, x, y, z; NED to FRD) and thrust 0..1."""
        return self.frame(SET_ATTITUDE_TARGET, time_boot_ms & 0xFFFFFFFF, *q_ned_frd, 0.0, 0.0, 0.0, thrust,
                          target[0], target[1], _ATT_IGNORE_RATES)

    def vision_position(self, usec: int, pos_ned, roll: float, pitch: float, yaw: float) -> bytes:
        """VISION_POSITION_ESTIMATE with an unknown covariance (NaN first: PX4 then takes its
        EKF2_EV noise parameters), as MAVSDK sends it."""
        # the payload always ends with the covariance's NaN (the 20 zeros after it and the reset
        # counter are MAVLink 2's trimmed zeros): packed once, only the head per estimate
        payload = _VISION_HEAD.pack(usec, *pos_ned, roll, pitch, yaw) + _VISION_TAIL
        return self._framed(VISION_POSITION_ESTIMATE, payload)
