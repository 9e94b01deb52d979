"""Success criteria of a perching episode, as pure functions of its outcome (issue 8).

Why pure functions on a small record: the sweep, its tests and any later analysis must apply
exactly the same rule, and a rule is only trustworthy if it can be checked on hand-made episodes.

* ``strict_success`` (the training issue's, the one the promising range is read from): the final
  wrap count is >= 1 (the weight is still wrapped at the end, not merely once went round: the
  final w, not its peak), the drone's body never hit the branch or the ground, no physics fault
  (the env's drone-speed blow-up check) and the world never flagged ``diverged`` (the tether's
  integration blew up: the state is not physical, so nothing after it counts, see docs/world.md).
  This is ``PerchingEnv``'s own ``info["success"]`` plus the ``diverged`` flag, which the env does
  not check.
* ``loose_success`` (the paper's simulation criterion): strict, or a failed wrap *caused by the
  weight hitting its tether or the drone*. In this world that collision cannot happen: links of
  one multibody do not collide, so the weight passes through its own tether and the drone
  (docs/world.md). It is therefore detected geometrically: after the tether first touched the
  branch, the weight's centre came within ``weight radius + tether radius`` of a tether segment
  that is not one of the last ``SKIP_SEGMENTS`` next to the weight (``weight_hits_tether``), or
  within the weight radius of the drone's collision box (``weight_hits_drone``), at any control
  step; the episode must still be free of drone collision, physics fault and divergence. In the
  paper's simulator such a hit stopped the wrap; here the weight passes through and the wrap
  may go on, so an episode that wraps anyway is already a strict success.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence

from flightstack.core.frames import quat_conj, rotate

__all__ = ["EpisodeOutcome", "strict_success", "loose_success", "weight_hits_tether", "weight_hits_drone",
           "SKIP_SEGMENTS", "WRAP_TARGET"]

WRAP_TARGET = 1.0  # one full wrap (issue 3)
SKIP_SEGMENTS = 2  # the weight cannot meet the two segments next to it without folding the chain


@dataclass(frozen=True)
class EpisodeOutcome:
    """What the criteria need to know about one finished episode."""

    final_wraps: float  # w at the episode's end (or at divergence)
    peak_wraps: float
    tether_contact: bool  # the tether touched the branch at some step
    collision: bool  # the drone's body hit the branch or the ground
    physics_fault: bool  # the env's blow-up check (drone speed / non-finite)
    diverged: bool  # PerchingWorld.diverged at any step
    weight_hit_tether: bool = False  # after first contact (see weight_hits_tether)
    weight_hit_drone: bool = False  # after first contact (see weight_hits_drone)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _clean(o: EpisodeOutcome) -> bool:
    return not (o.collision or o.physics_fault or o.diverged)


def strict_success(o: EpisodeOutcome) -> bool:
    """w >= 1 at the end, still wrapped, no collision, fault or divergence."""
    return _clean(o) and math.isfinite(o.final_wraps) and o.final_wraps >= WRAP_TARGET


def loose_success(o: EpisodeOutcome) -> bool:
    """The paper's: strict, or a failed wrap caused by the weight hitting its tether or the drone."""
    if strict_success(o):
        return True
    return _clean(o) and o.tether_contact and (o.weight_hit_tether or o.weight_hit_drone)


def _seg_dist(p: Sequence[float], a: Sequence[float], b: Sequence[float]) -> float:
    ab = [b[i] - a[i] for i in range(3)]
    ap = [p[i] - a[i] for i in range(3)]
    L2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
    t = 0.0 if L2 <= 0.0 else max(0.0, min(1.0, (ap[0] * ab[0] + ap[1] * ab[1] + ap[2] * ab[2]) / L2))
    return math.hypot(*(ap[i] - t * ab[i] for i in range(3)))


def weight_hits_tether(weight: Sequence[float], joints: Sequence[Sequence[float]], weight_radius_m: float,
                       tether_radius_m: float, skip_segments: int = SKIP_SEGMENTS) -> bool:
    """The weight overlaps a tether segment it could really collide with.

    ``joints``: the tether's joint positions, drone attach point first, the weight's own point
    last (``PerchingWorld.tether_points()``); segment i runs joints[i] -> joints[i + 1]. The last
    ``skip_segments`` segments (the ones the weight hangs from) are ignored.
    """
    n_seg = len(joints) - 1
    lim = weight_radius_m + tether_radius_m
    return any(_seg_dist(weight, joints[i], joints[i + 1]) < lim for i in range(max(0, n_seg - skip_segments)))


def weight_hits_drone(weight: Sequence[float], drone_pos: Sequence[float], drone_quat_wxyz: Sequence[float],
                      half_extents_m: Sequence[float], weight_radius_m: float) -> bool:
    """The weight's sphere overlaps the drone's collision box (box in the body frame)."""
    d = tuple(weight[i] - drone_pos[i] for i in range(3))
    b = rotate(quat_conj(tuple(drone_quat_wxyz)), d)  # world offset in the body frame
    q = [max(abs(b[i]) - half_extents_m[i], 0.0) for i in range(3)]
    return math.hypot(*q) < weight_radius_m
