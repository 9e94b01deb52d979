"""World speed: full world steps (control, motors, physics, wrap counting) against a bare
stepSimulation loop of the same world, measured side by side in one run, plus reset time.

Run: ``python benchmarks/world_speed.py [--config FILE] [--seconds S]``. Last line:
``realtime_factor=<x> ratio_to_bare=<r> reset_ms=<ms>``. One process, so one core.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from flightstack.config import CONFIG_DIR, load_config
from sim_px4_bridge.px4_control import PositionTarget
from sim_px4_bridge.world import PerchingWorld


def _full(world: PerchingWorld, steps: int) -> float:
    world.reset()
    # a moving setpoint, so the controller and the tether both work
    t0 = time.perf_counter()
    for k in range(steps):
        if k % 12 == 0:
            a = k * world.dt
            world.set_target(PositionTarget(position=(2.0 + 0.3 * math.sin(a), 0.0, 3.15), yaw=math.pi))
        world.step()
    return time.perf_counter() - t0


def _bare(world: PerchingWorld, steps: int) -> float:
    world.reset()
    t0 = time.perf_counter()
    for _ in range(steps):
        world.bare_step()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(CONFIG_DIR / "nominal.toml"))
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per repetition")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    cfg = load_config(args.config)
    world = PerchingWorld(cfg)
    steps = int(args.seconds / world.dt)
    full, bare = [], []
    for _ in range(args.repeats):  # interleaved, so both see the same machine load
        full.append(_full(world, steps))
        bare.append(_bare(world, steps))
    resets = []
    for _ in range(20):
        t0 = time.perf_counter()
        world.reset()
        resets.append(time.perf_counter() - t0)
    world.close()
    f, b = min(full), min(bare)
    sim = steps * world.dt
    print(f"config {cfg.source}: step {world.dt * 1e3:.3f} ms, {cfg.sim.substeps} Bullet substeps, "
          f"{cfg.tether.segments} tether segments, {cfg.sim.solver_iterations} solver iterations")
    print(f"full world: {steps / f:.0f} steps/s, {sim / f:.1f} x real time")
    print(f"bare stepSimulation: {steps / b:.0f} steps/s, {sim / b:.1f} x real time")
    print(f"reset: median {statistics.median(resets) * 1e3:.1f} ms")
    print(f"realtime_factor={sim / f:.2f} ratio_to_bare={b / f:.3f} reset_ms={statistics.median(resets) * 1e3:.2f}")


if __name__ == "__main__":
    main()
