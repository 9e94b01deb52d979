"""Wrap counting: how many turns the weight has made about the branch since the tether met it.

The paper defines w(t) as the cumulative signed angle of the weight about the branch axis, over
2 pi, counted from first contact. Its counter only counted while the weight was within 0.5 m of
the branch, so a weight that swung out and back lost turns; this one integrates the unwrapped
angle at every sample whatever the distance, so a swing away and back cancels exactly and turns
are never lost. Sense: positive in the sense the weight itself was turning about the branch at
first contact (the weight passes under the branch while the drone passes over it, so their
senses are opposite; the weight's is the one that wraps), so a perch counts up whichever side it
came from. Both the simulator (with Bullet's contacts) and the flight stack (with mocap, where
contact is inferred from the tether line passing the branch) use this same code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

Vec = Sequence[float]


@dataclass(frozen=True)
class BranchAxis:
    """The branch as a line: a point on it, a unit direction, and an orthonormal basis (u, v)."""

    point: tuple[float, float, float]
    axis: tuple[float, float, float]
    u: tuple[float, float, float]
    v: tuple[float, float, float]

    @staticmethod
    def from_point_axis(point: Vec, axis: Vec) -> "BranchAxis":
        a = _unit(axis)
        # u: world z projected off the axis (or x for a vertical branch); v = a x u, so u x v = a.
        ref = (0.0, 0.0, 1.0) if abs(a[2]) < 0.9 else (1.0, 0.0, 0.0)
        d = _dot(ref, a)
        u = _unit((ref[0] - d * a[0], ref[1] - d * a[1], ref[2] - d * a[2]))
        v = _cross(a, u)
        return BranchAxis(tuple(map(float, point)), a, u, v)  # type: ignore[arg-type]

    def angle_of(self, p: Vec) -> float:
        """Angle (rad) of point p about the axis, from u towards v (right-handed about the axis)."""
        r = (p[0] - self.point[0], p[1] - self.point[1], p[2] - self.point[2])
        return math.atan2(_dot(r, self.v), _dot(r, self.u))

    def distance_to(self, p: Vec) -> float:
        """Distance from point p to the branch's axis line."""
        r = (p[0] - self.point[0], p[1] - self.point[1], p[2] - self.point[2])
        along = _dot(r, self.axis)
        return math.sqrt(max(0.0, _dot(r, r) - along * along))

    def radial(self, p: Vec) -> tuple[float, float, float]:
        """The offset of point p from the axis point nearest it (normal to the axis)."""
        r = (p[0] - self.point[0], p[1] - self.point[1], p[2] - self.point[2])
        along = _dot(r, self.axis)
        return (r[0] - along * self.axis[0], r[1] - along * self.axis[1], r[2] - along * self.axis[2])

    def sweep_sense(self, p: Vec, vel: Vec) -> float:
        """+1 or -1: the sense a body at p moving with vel turns about the axis (+1 if still)."""
        r = (p[0] - self.point[0], p[1] - self.point[1], p[2] - self.point[2])
        s = _dot(_cross(r, vel), self.axis)
        return -1.0 if s < 0.0 else 1.0

    def segment_distance(self, a: Vec, b: Vec) -> float:
        """Shortest distance between the segment a-b (the tether line) and the axis line."""
        # Closest points between a segment and an infinite line, in the plane normal to the axis.
        pa = (_dot(_sub(a, self.point), self.u), _dot(_sub(a, self.point), self.v))
        pb = (_dot(_sub(b, self.point), self.u), _dot(_sub(b, self.point), self.v))
        dx, dy = pb[0] - pa[0], pb[1] - pa[1]
        den = dx * dx + dy * dy
        t = 0.0 if den == 0.0 else max(0.0, min(1.0, -(pa[0] * dx + pa[1] * dy) / den))
        return math.hypot(pa[0] + t * dx, pa[1] + t * dy)


@dataclass
class WrapCounter:
    """Accumulates w(t). Call ``update`` at every sample; ``wraps`` is the signed turn count."""

    branch: BranchAxis
    started: bool = False
    sense: float = 1.0
    _angle: float = 0.0
    _total: float = 0.0
    contact_time: float | None = None
    peak: float = field(default=0.0)

    def reset(self) -> None:
        self.started, self.sense, self._angle, self._total = False, 1.0, 0.0, 0.0
        self.contact_time, self.peak = None, 0.0

    def update(self, weight_pos: Vec, contact: bool, t: float = 0.0, weight_vel: Vec | None = None) -> float:
        """Feed one sample; ``contact`` says whether the tether touches the branch now.

        ``weight_vel`` is needed only at the first contact (it fixes the sense); without it the
        sense stays +1 (right-handed about the branch axis)."""
        angle = self.branch.angle_of(weight_pos)
        if not self.started:
            if not contact:
                return 0.0
            self.started = True
            self.contact_time = t
            if weight_vel is not None:
                self.sense = self.branch.sweep_sense(weight_pos, weight_vel)
            self._angle = angle
            return 0.0
        d = angle - self._angle
        d = (d + math.pi) % (2.0 * math.pi) - math.pi  # unwrap: samples are far closer than pi apart
        self._total += d
        self._angle = angle
        w = self.wraps
        if w > self.peak:
            self.peak = w
        return w

    @property
    def wraps(self) -> float:
        """Turns about the branch since first contact, positive in the weight's sense at contact."""
        return self.sense * self._total / (2.0 * math.pi)


def tether_line_contact(branch: BranchAxis, drone_pos: Vec, weight_pos: Vec, branch_radius: float,
                        margin: float) -> bool:
    """Mocap's view of contact: the straight drone-weight line passes the branch surface.

    A taut tether is that line; when it comes within the branch radius plus a margin of the axis,
    and the branch lies between the drone and the weight along the line, the tether is touching.
    """
    return branch.segment_distance(drone_pos, weight_pos) <= branch_radius + margin


def _dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sub(a: Vec, b: Vec) -> tuple[float, float, float]:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _cross(a: Vec, b: Vec) -> tuple[float, float, float]:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(a: Vec) -> tuple[float, float, float]:
    n = math.sqrt(_dot(a, a))
    if n == 0.0:
        raise ValueError("a zero vector has no direction")
    return (a[0] / n, a[1] / n, a[2] / n)
