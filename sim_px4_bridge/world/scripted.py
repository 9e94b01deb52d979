"""Scripted flights in the simulated world: the fly-past that wraps, and the ``perch-demo`` command.

Why scripted: before any policy exists, the world must show that a plain fly-past over the
branch wraps the weight and that the same path shifted away does not. The fly-past is a
straight, level pass over the branch at the speed the real flights had (about 2 to 3 m/s) that
stops a little past it, flown as PX4 offboard position + velocity setpoints with a trapezoidal
speed profile, then a hold: the weight, trailing below, swings under the branch and winds round it.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Callable, Sequence

from flightstack.core.config import CONFIG_DIR, MissionConfig, load_config
from sim_px4_bridge.px4.control import PositionTarget
from sim_px4_bridge.world.perching_world import PerchingWorld, WorldState

Point = tuple[float, float, float]


@dataclass(frozen=True)
class FlightResult:
    """What a scripted flight ended with."""

    wraps_final: float
    wraps_peak: float
    max_out_of_plane_m: float  # largest |offset| of the weight along the branch axis from the drone's plane
    final: WorldState


@dataclass(frozen=True)
class StraightPass:
    """A level straight pass from ``start`` to ``end`` with a trapezoidal speed profile."""

    start: Point
    end: Point
    speed_mps: float
    accel_mps2: float

    @property
    def length_m(self) -> float:
        return math.dist(self.start, self.end)

    @property
    def duration_s(self) -> float:
        v, a, d = self.speed_mps, self.accel_mps2, self.length_m
        if v * v / a >= d:  # never reaches cruise speed
            return 2.0 * math.sqrt(d / a)
        return d / v + v / a

    def sample(self, t: float) -> tuple[Point, Point]:
        """Position and velocity at time t (clamped to the ends)."""
        v, a, d, T = self.speed_mps, self.accel_mps2, self.length_m, self.duration_s
        vmax = min(v, math.sqrt(a * d))
        ta = vmax / a
        t = min(max(t, 0.0), T)
        if t < ta:
            s, sp = 0.5 * a * t * t, a * t
        elif t <= T - ta:
            s, sp = 0.5 * a * ta * ta + vmax * (t - ta), vmax
        else:
            r = T - t
            s, sp = d - 0.5 * a * r * r, a * r
        u = [(self.end[i] - self.start[i]) / d for i in range(3)]
        return (tuple(self.start[i] + u[i] * s for i in range(3)),  # type: ignore[return-value]
                tuple(u[i] * sp for i in range(3)))


#: The nominal fly-past, relative to the branch: 0.5 m above it (the real flights passed 0.45
#: to 0.6 m above), 2.8 m/s (they peaked at 2.1 to 3.0), 8 m/s^2, stopping 0.4 m past it. Every
#: cell of a grid around it (height 0.5, speed 2.8 and 3.2, deceleration 8 and 12, stop 0.2
#: and 0.4 past) wrapped at least once without divergence: docs/world.md.
FLY_PAST_HEIGHT_M = 0.5
FLY_PAST_SPEED_MPS = 2.8
FLY_PAST_ACCEL_MPS2 = 8.0
FLY_PAST_OVERRUN_M = 0.4


def fly_past(cfg: MissionConfig, offset_m: float = 0.0, speed_mps: float = FLY_PAST_SPEED_MPS) -> StraightPass:
    """The scripted fly-past from the config's start side over the branch, shifted ``offset_m``
    up, away from the branch (0.5 m up, the hanging weight clears the branch)."""
    bx, by, bz = cfg.branch.position_m
    sx = cfg.start.position_m[0] - bx
    side = 1.0 if sx >= 0 else -1.0
    z = bz + FLY_PAST_HEIGHT_M + offset_m
    return StraightPass((bx + sx, by, z), (bx - side * FLY_PAST_OVERRUN_M, by, z), speed_mps, FLY_PAST_ACCEL_MPS2)


def fly_pass_grid(cfg: MissionConfig) -> list[tuple[tuple[float, float, float, float], StraightPass]]:
    """The 24 straight passes the tether settings were chosen on (experiments/tether_grid.py,
    tether_energy.py), each with its (height over the branch, speed, deceleration, stop past the
    branch): 0.35 to 0.55 m over, 2.2 and 2.8 m/s, 8 and 12 m/s^2, stopping 0.2 or 0.4 m past."""
    bx, _, bz = cfg.branch.position_m
    return [((h, v, a, stop), StraightPass((bx + 2.0, 0.0, bz + h), (bx - stop, 0.0, bz + h), v, a))
            for h, v, a, stop in itertools.product((0.35, 0.45, 0.55), (2.2, 2.8), (8.0, 12.0), (0.2, 0.4))]


def fly_pass(world: PerchingWorld, path: StraightPass, hold_s: float = 2.0, settle_s: float = 0.5,
             yaw: float | None = None, on_step: Callable[[WorldState], bool] | None = None) -> FlightResult:
    """Fly ``path`` with PX4 offboard position+velocity setpoints, then hold its end.

    The world is reset with the drone hovering at the path's start and settled for ``settle_s``.
    ``on_step``, if given, sees the state after every step of the pass and hold (not the settle);
    returning True ends the flight there (a probe that has seen what it wanted).
    """
    cfg = world.config
    yaw = math.radians(cfg.start.yaw_deg) if yaw is None else yaw
    world.reset(drone_pos=path.start, yaw=yaw)
    world.step(int(round(settle_s / world.dt)))
    axis = world.branch_axis.axis
    out_of_plane = 0.0
    state = world.state()
    n = int(round((path.duration_s + hold_s) / world.dt))
    for k in range(1, n + 1):
        p, v = path.sample(k * world.dt)
        world.set_target(PositionTarget(position=p, velocity=v, yaw=yaw))
        state = world.step()
        out_of_plane = max(out_of_plane, _along(axis, state))
        if on_step is not None and on_step(state):
            break
    return FlightResult(state.wraps, world.wrap_counter.peak, out_of_plane, state)


def _along(axis: Sequence[float], s: WorldState) -> float:
    d = [s.weight_pos[i] - s.drone_pos[i] for i in range(3)]
    return abs(d[0] * axis[0] + d[1] * axis[1] + d[2] * axis[2])


def main(argv: Sequence[str] | None = None) -> int:
    """``perch-demo``: fly the scripted fly-past in the world and print the wraps achieved."""
    ap = argparse.ArgumentParser(prog="perch-demo", description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(CONFIG_DIR / "nominal.toml"), help="mission TOML")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--offset", type=float, default=0.0, help="shift the path up, away from the branch (m)")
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
        res = fly_pass(world, fly_past(cfg, args.offset, args.speed))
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
