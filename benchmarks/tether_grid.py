"""Tether-model grid: how often scripted fly-pasts wrap, and how often the tether diverges, for a
choice of segment count, Bullet substeps, collision radius and friction.

This is the measurement behind the world's tether settings (docs/world.md). Run e.g.:

    python benchmarks/tether_grid.py                       # the nominal settings
    python benchmarks/tether_grid.py --segments 20 --substeps 4 --radius 0.0015 --friction 0.3

Last line: ``cells=<n> wrapped=<k> diverged=<d>``.
"""

from __future__ import annotations

import argparse

from flightstack.config import CONFIG_DIR, load_config
from sim_px4_bridge.scripted import fly_pass, fly_pass_grid
from sim_px4_bridge.world import PerchingWorld


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(CONFIG_DIR / "nominal.toml"))
    ap.add_argument("--segments", type=int)
    ap.add_argument("--substeps", type=int)
    ap.add_argument("--radius", type=float, help="tether collision radius (m)")
    ap.add_argument("--friction", type=float, help="tether-branch friction coefficient")
    ap.add_argument("--max-joint-rate", type=float, help="tether joint-rate clamp (rad/s)")
    ap.add_argument("--hold", type=float, default=3.0, help="hold after the pass (s)")
    args = ap.parse_args()
    cfg = load_config(args.config)
    tether, sim, branch = {}, {}, {}
    if args.segments:
        tether["segments"] = args.segments
    if args.radius:
        tether["radius_m"] = args.radius
    if args.substeps:
        sim["substeps"] = args.substeps
    if args.max_joint_rate:
        sim["tether_max_joint_rate_radps"] = args.max_joint_rate
    if args.friction is not None:
        branch["friction"] = args.friction
    cfg = cfg.replace(tether=tether, sim=sim, branch=branch)
    wrapped = diverged = cells = 0
    with PerchingWorld(cfg) as world:
        for (h, v, a, stop), path in fly_pass_grid(cfg):
            res = fly_pass(world, path, hold_s=args.hold)
            cells += 1
            diverged += res.final.diverged
            ok = res.wraps_final >= 1.0 and not res.final.diverged
            wrapped += ok
            print(f"height {h:.2f} speed {v:.1f} decel {a:.0f} stop {stop:.1f} past: wraps {res.wraps_final:5.2f} "
                  f"peak {res.wraps_peak:5.2f} diverged {res.final.diverged}", flush=True)
    print(f"segments {cfg.tether.segments}, substeps {cfg.sim.substeps}, radius {cfg.tether.radius_m} m, "
          f"friction {cfg.branch.friction}, joint-rate clamp {cfg.sim.tether_max_joint_rate_radps} rad/s, hold {args.hold} s")
    print(f"cells={cells} wrapped={wrapped} diverged={diverged}")


if __name__ == "__main__":
    main()
