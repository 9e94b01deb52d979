"""The ONE definition of the mocap payload on Zenoh (``mocap/<body>/pose``), shared by the
sim bridge (publisher) and the flight stack's mocap ingest (subscriber).

Why binary and why here: a Vicon-like stream at 100 Hz per body must be cheap to encode and
decode on the companion computer, carry its own capture time (the consumer must know how old a
pose is, with or without latency faults) and a version so that a flight stack and a bridge
that disagree fail loudly instead of misreading bytes. Pure: no zenoh, no numpy.

Wire format, version 1 (little-endian, 80 bytes, ``struct`` format ``<2sBBIdd3d4d``):

=========  ======  ==========================================================================
field      type    meaning
=========  ======  ==========================================================================
magic      2s      ``b"MC"``
version    u8      ``1`` (``MOCAP_VERSION``); a decoder rejects any other value
flags      u8      bit 0 ``FLAG_VALID``: the body was tracked (clear = occluded; pose is NaN)
seq        u32     per-body sample counter (gaps = dropped samples), wraps at 2**32
t_capture  f64     when the sample was captured, s, on the publisher's clock (the sim clock
                   in simulation, ``sim/clock``; the monotonic clock on the real rig)
t_publish  f64     when it was sent (t_publish - t_capture = the system's latency), s
position   3 f64   metres, world/mocap frame ENU (z up), as ``flightstack.core.frames`` defines it
quat       4 f64   (w, x, y, z), the body's FLU frame in ENU
=========  ======  ==========================================================================

Bodies: ``drone`` (FLU body at its centre), ``weight`` (orientation identity, a marker ball),
``branch`` (centre of the bar; its body **+y** axis runs along the branch, so the identity
quaternion is a branch along world +y as in ``mission_configs/nominal.toml``). A sample may be
published with NaN values and FLAG_VALID set (a faulty sensor): consumers check ``is_finite``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = ["MOCAP_VERSION", "FLAG_VALID", "MocapSample", "encode", "decode", "MocapDecodeError",
           "branch_axis_of", "quat_for_branch_axis"]

MOCAP_VERSION = 1
FLAG_VALID = 0x01
_MAGIC = b"MC"
_FMT = struct.Struct("<2sBBIdd3d4d")
SIZE = _FMT.size  # 80


class MocapDecodeError(ValueError):
    """A payload that is not a mocap sample of this version."""


@dataclass(frozen=True)
class MocapSample:
    """One pose of one tracked body (see the module docstring for frames and units)."""

    t_capture: float
    position: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    seq: int = 0
    t_publish: float = math.nan
    valid: bool = True

    @property
    def is_finite(self) -> bool:
        """Tracked and every number finite: the only samples an estimator should use."""
        return self.valid and all(math.isfinite(v) for v in (*self.position, *self.quat, self.t_capture))


def encode(s: MocapSample) -> bytes:
    """The wire bytes of a sample (80 bytes)."""
    flags = FLAG_VALID if s.valid else 0
    t_pub = s.t_publish if math.isfinite(s.t_publish) else s.t_capture
    return _FMT.pack(_MAGIC, MOCAP_VERSION, flags, s.seq & 0xFFFFFFFF, s.t_capture, t_pub,
                     *s.position, *s.quat)


def decode(data: bytes | bytearray | memoryview) -> MocapSample:
    """A sample from wire bytes; raises ``MocapDecodeError`` on a wrong size, magic or version."""
    b = bytes(data)
    if len(b) != SIZE:
        if len(b) >= 3 and b[:2] == _MAGIC and b[2] != MOCAP_VERSION:
            raise MocapDecodeError(f"mocap payload version {b[2]}, this decoder reads {MOCAP_VERSION}")
        raise MocapDecodeError(f"mocap payload of {len(b)} bytes, expected {SIZE}")
    magic, ver, flags, seq, t_cap, t_pub, px, py, pz, qw, qx, qy, qz = _FMT.unpack(b)
    if magic != _MAGIC:
        raise MocapDecodeError(f"mocap payload magic {magic!r}, expected {_MAGIC!r}")
    if ver != MOCAP_VERSION:
        raise MocapDecodeError(f"mocap payload version {ver}, this decoder reads {MOCAP_VERSION}")
    return MocapSample(t_capture=t_cap, position=(px, py, pz), quat=(qw, qx, qy, qz), seq=seq,
                       t_publish=t_pub, valid=bool(flags & FLAG_VALID))


def branch_axis_of(quat: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """The branch direction (unit, ENU) of a branch sample's quaternion: its body +y axis."""
    w, x, y, z = quat
    return (2.0 * (x * y - w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z + w * x))


def quat_for_branch_axis(axis: tuple[float, float, float] | list[float]) -> tuple[float, float, float, float]:
    """A quaternion whose body +y is ``axis`` (unit): the shortest rotation from +y."""
    ax, ay, az = (float(a) for a in axis)
    n = math.sqrt(ax * ax + ay * ay + az * az)
    ax, ay, az = ax / n, ay / n, az / n
    c = ay  # dot(+y, axis)
    if c < -0.999999:
        return (0.0, 0.0, 0.0, 1.0)  # half turn about z
    # cross(+y, axis) = (az, 0, -ax)
    w, x, y, z = 1.0 + c, az, 0.0, -ax
    m = math.sqrt(w * w + x * x + y * y + z * z)
    return (w / m, x / m, y / m, z / m)
