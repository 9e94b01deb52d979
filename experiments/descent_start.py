"""Where the descent starts: from the hold above the bar, or from the descent entry level with it.

The measurement behind ``[wrapping] settle_s`` and the descent entry (``flightstack/mission/descent.py``):
12 scripted fly-passes (offset 0, +0.05, -0.05 m; 2.5 and 3.0 m/s; settle 0.5 and 1.0 s after
the first full wrap). In each, once the weight has wrapped once, the drone either keeps its hold
0.5 m above the bar ("above") or moves at ``entry_speed_mps`` to the descent entry ("entry");
after the settle the flight stack's own ``DescentController`` flies the descent (mocap-free: the
world's state), the drone is killed when it ends, and 3 s later the drone must hang below the
branch, off the floor. Prints each pass and, last,
``passes=<n> above_hung=<k> entry_hung=<k> above_peak_n=<lo>..<hi> entry_peak_n=<lo>..<hi>``.

    python experiments/descent_start.py
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.mission.descent import DescentController, descent_entry_point
from flightstack.mission.phases.motion import move_toward
from flightstack.mission.phases.wrapping import entry_distance_m
from sim_px4_bridge.px4.control import AttitudeTarget, PositionTarget
from sim_px4_bridge.world.scripted import fly_pass, fly_past
from sim_px4_bridge.world.perching_world import PerchingWorld


def one_pass(world: PerchingWorld, offset: float, speed: float, settle_s: float, entry: bool) -> tuple[bool, float]:
    """(hangs 3 s after the kill, peak tether tension from the settle on, N)."""
    cfg = world.config
    yaw = math.radians(cfg.start.yaw_deg)
    fly_pass(world, fly_past(cfg, offset, speed), hold_s=5.0, on_step=lambda s: s.wraps >= cfg.wrapping.target_wraps)
    s = world.state()
    start = np.asarray(s.drone_pos)
    end = start
    if entry:
        end = np.asarray(descent_entry_point(world.branch_axis, start, entry_distance_m(cfg), (-1, 0, 0)))
    move_s = float(np.linalg.norm(end - start)) / cfg.wrapping.entry_speed_mps
    t0, peak = s.t, 0.0
    while s.t - t0 < max(settle_s, move_s):
        world.set_target(PositionTarget(position=tuple(move_toward(start, end, cfg.wrapping.entry_speed_mps,
                                                                   s.t - t0)), yaw=yaw))
        s = world.step()
        peak = max(peak, world.tether_tension())
    dc = DescentController(cfg, cfg.hover_thrust_fraction, yaw, (-1.0, 0.0, 0.0))
    dc.start(s.t)
    for _ in range(int(cfg.descent.timeout_s / world.dt)):
        o = dc.update(s.t, s.drone_pos, None, s.drone_vel)
        if o.done:
            break
        world.set_target(AttitudeTarget(o.attitude, o.thrust))
        s = world.step()
        peak = max(peak, world.tether_tension())
    world.disarm()
    for _ in range(int(3.0 / world.dt)):
        s = world.step()
        peak = max(peak, world.tether_tension())
    hangs = 0.3 < s.drone_pos[2] < cfg.branch.position_m[2]
    return hangs, peak


def main() -> int:
    cfg = load_config(CONFIG_DIR / "nominal.toml")
    world = PerchingWorld(cfg, seed=0)
    res: dict[str, list[tuple[bool, float]]] = {"above": [], "entry": []}
    for off, speed, settle in itertools.product((0.0, 0.05, -0.05), (2.5, 3.0), (0.5, 1.0)):
        for name in res:
            hangs, peak = one_pass(world, off, speed, settle, name == "entry")
            res[name].append((hangs, peak))
            print(f"offset {off:+.2f} m, {speed} m/s, settle {settle} s, from {name}: "
                  f"{'hangs' if hangs else 'falls'}, peak tension {peak:.1f} N", flush=True)
    world.close()

    def rng(name: str) -> str:
        p = [x[1] for x in res[name]]
        return f"{min(p):.0f}..{max(p):.0f}"

    print(f"passes={len(res['entry'])} above_hung={sum(h for h, _ in res['above'])} "
          f"entry_hung={sum(h for h, _ in res['entry'])} above_peak_n={rng('above')} entry_peak_n={rng('entry')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
