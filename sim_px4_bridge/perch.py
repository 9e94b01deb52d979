"""What counts as a perch: the one definition the env, evaluation, sweeps and missions all apply.

Why one pure module (no torch, no stable-baselines3, no pybullet): the training env, perch-eval,
perch-sweep, its tests and the software-in-the-loop mission harness must judge an outcome by
exactly the same rule, and a rule is only trustworthy if it can be checked on hand-made outcomes.
The mission harness imports this module, so it stays free of anything heavier than numbers.

* ``perched`` (the episode-end test ``PerchingEnv`` reports as ``info["success"]``, and
  perch-eval's success rate): the final wrap count is >= 1 (the weight is still wrapped at the
  end, not merely once went round: the final w, not its peak), the drone's body never hit the
  branch or the ground, no physics fault (the env's drone-speed blow-up check) and the world
  never flagged ``diverged`` (the tether's integration blew up: the state is not physical, so
  nothing after it counts, see docs/world.md). The same test with a target of 2 is the env's
  ``info["two_wraps"]``.
* ``strict_success`` (the sweeps' strict criterion, the one the promising range is read from):
  ``perched`` applied to an ``EpisodeOutcome``.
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
* ``hangs_from_the_branch`` (a simulated mission's ground-truth verdict after the disarm): the
  drone at rest hangs below the bar, within the tether's reach of it, and off the floor.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Sequence

from flightstack.core.frames import quat_conj, rotate

__all__ = ["WRAP_TARGET", "TWO_WRAPS", "SKIP_SEGMENTS", "FLOOR_CLEARANCE_M", "perched", "EpisodeOutcome",
           "strict_success", "loose_success", "weight_hits_tether", "weight_hits_drone", "hangs_from_the_branch"]

WRAP_TARGET = 1.0  # one full wrap
TWO_WRAPS = 2.0  # the env's ``two_wraps``
SKIP_SEGMENTS = 2  # the weight cannot meet the two segments next to it without folding the chain
#: a drone lower than this (m) after a perch lies on the floor: it is not hanging
FLOOR_CLEARANCE_M = 0.15


def perched(final_wraps: float, *, collision: bool, physics_fault: bool, diverged: bool,
            target: float = WRAP_TARGET) -> bool:
    """The weight is still wrapped ``target`` times at the episode's end, and the episode is clean:
    no drone collision, no physics fault, no divergence. A non-finite count is no perch."""
    clean = not (collision or physics_fault or diverged)
    return clean and math.isfinite(final_wraps) and final_wraps >= target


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
    """w >= 1 at the end, still wrapped, no collision, fault or divergence (``perched``)."""
    return perched(o.final_wraps, collision=o.collision, physics_fault=o.physics_fault, diverged=o.diverged)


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


def hangs_from_the_branch(pos: Any, cfg: Any) -> bool:
    """A drone at rest at ``pos`` hangs from the branch: below the bar, no farther from it than the
    tether reaches (plus the vehicle's attach offset and 0.3 m of slack), and off the floor."""
    b = cfg.branch.position_m
    reach = cfg.tether.length_m + abs(cfg.vehicle.tether_attach_m[2]) + 0.3
    return (pos[2] > FLOOR_CLEARANCE_M and pos[2] < b[2]
            and math.dist((pos[0], pos[2]), (b[0], b[2])) <= reach)
