"""Scripted flights in the simulated world: the fly-past that wraps, and the ``perch-demo`` command.

Why scripted: before any policy exists, the world must show that a plain fly-past over the
branch wraps the weight and that the same path shifted away does not. The fly-past is a
straight, level pass over the branch at the speed the real flights had (about 2 to 3 m/s),
then a climb away that pulls the tether over the branch, flown as PX4 offboard position +
velocity setpoints along a piecewise-linear path, then a hold.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Sequence

from flightstack.config import CONFIG_DIR, MissionConfig, load_config
from sim_px4_bridge.px4_control import PositionTarget
from sim_px4_bridge.world import PerchingWorld, WorldState

Point = tuple[float, float, float]


@dataclass(frozen=True)
class FlightResult:
    """What a scripted flight ended with."""

    wraps_final: float
    wraps_peak: float
    max_out_of_plane_m: float  # largest |offset| of the weight along the branch axis from the drone's plane
    final: WorldState


def fly_past_path(cfg: MissionConfig, offset_m: float = 0.0) -> list[Point]:
    """The nominal fly-past, relative to the branch, shifted ``offset_m`` away from it (along +x).

    Level pass 0.45 m above the branch from the start side, over it, then a climb away on
    the far side (the climb pulls the tether over the branch and spins the weight up).
    """
    bx, by, bz = cfg.branch.position_m
    sx = cfg.start.position_m[0] - bx
    side = 1.0 if sx >= 0 else -1.0
    d = offset_m * side
    return [
        (bx + sx + d, by, bz + 0.45),
        (bx + d, by, bz + 0.45),
        (bx - side * 0.6 + d, by, bz + 0.95),
    ]


def fly_path(world: PerchingWorld, points: Sequence[Point], speed_mps: float, hold_s: float = 2.0,
             settle_s: float = 0.5, yaw: float | None = None) -> FlightResult:
    """Fly ``points`` at ``speed_mps`` with position+velocity setpoints, then hold the last point.

    The world is reset with the drone hovering at the first point and settled for ``settle_s``.
    """
    cfg = world.config
    yaw = math.radians(cfg.start.yaw_deg) if yaw is None else yaw
    world.reset(drone_pos=points[0], yaw=yaw)
    world.step(int(round(settle_s / world.dt)))
    axis = world.branch_axis.axis
    out_of_plane = 0.0
    state = world.state()
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, int(round(math.dist(a, b) / speed_mps / world.dt)))
        vel = tuple((b[i] - a[i]) / (n * world.dt) for i in range(3))
        for k in range(1, n + 1):
            f = k / n
            p = tuple(a[i] + (b[i] - a[i]) * f for i in range(3))
            world.set_target(PositionTarget(position=p, velocity=vel, yaw=yaw))  # type: ignore[arg-type]
            state = world.step()
            out_of_plane = max(out_of_plane, _along(axis, state))
    world.set_target(PositionTarget(position=tuple(points[-1]), yaw=yaw))  # type: ignore[arg-type]
    for _ in range(int(round(hold_s / world.dt))):
        state = world.step()
        out_of_plane = max(out_of_plane, _along(axis, state))
    return FlightResult(state.wraps, world.wrap_counter.peak, out_of_plane, state)


def _along(axis: Sequence[float], s: WorldState) -> float:
    d = [s.weight_pos[i] - s.drone_pos[i] for i in range(3)]
    return abs(d[0] * axis[0] + d[1] * axis[1] + d[2] * axis[2])


FLY_PAST_SPEED_MPS = 2.5


def main(argv: Sequence[str] | None = None) -> int:
    """``perch-demo``: fly the scripted fly-past in the world and print the wraps achieved."""
    ap = argparse.ArgumentParser(prog="perch-demo", description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(CONFIG_DIR / "nominal.toml"), help="mission TOML")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--offset", type=float, default=0.0, help="shift the path away from the branch (m)")
    ap.add_argument("--speed", type=float, default=FLY_PAST_SPEED_MPS, help="fly-past speed (m/s)")
    ap.add_argument("--gui", action="store_true", help="show the PyBullet GUI")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config)
    except ValueError as exc:
        print(f"perch-demo: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    with PerchingWorld(cfg, seed=args.seed, gui=args.gui) as world:
        res = fly_path(world, fly_past_path(cfg, args.offset), args.speed)
    wall = time.perf_counter() - t0
    s = res.final
    rel = [round(s.weight_pos[i] - cfg.branch.position_m[i], 3) for i in range(3)]
    print(f"scripted fly-past over the branch ({cfg.name}, offset {args.offset} m, {args.speed} m/s)")
    print(f"  wraps at the end: {res.wraps_final:.2f} (peak {res.wraps_peak:.2f})")
    print(f"  weight relative to the branch: {rel} m; sim {s.t:.2f} s in {wall:.2f} s wall")
    print(json.dumps({"wraps_final": round(res.wraps_final, 3), "wraps_peak": round(res.wraps_peak, 3),
                      "wrapped": res.wraps_final >= 1.0, "sim_time_s": round(s.t, 3), "wall_time_s": round(wall, 3)}))
    return 0 if res.wraps_final >= 1.0 or args.offset != 0.0 else 1


if __name__ == "__main__":
    sys.exit(main())
