"""The velocity optimiser's mean-speed window, measured in this world instead of copied.

Why: the paper's window ([1.90, 2.07] m/s, the mean speeds of its successful real flights) was
read off a 40 m/s^2 racing quad; under this vehicle's own limits (``Limits.from_config``: a_max =
``tilt_accel_margin`` x g tan(MPC_TILTMAX_AIR) = 6.87 m/s^2, v_max = MPC_XY_VEL_MAX) four of the
six demonstrations' approaches cannot be timed that fast (their fastest feasible means are 1.64 to
1.97 m/s), so a window copied from the lab makes the optimiser refuse most of them. What the
window stands for is the paper's kinetic-energy requirement: a path flown too slowly does not give
the weight the energy to swing over the bar and wind on. That requirement is a property of the
world (tether, weight, bar, vehicle), so it is measured here:

* each recorded approach (``demos.demo_approach``: from where the drone leaves its hover, cut
  0.4 m past the bar, ``WAYPOINTS`` points by time as the planner's path has) is timed by the optimiser under the
  vehicle's limits at mean speeds from ``--speeds`` up to its fastest feasible one;
* each timing is flown in the world by the PX4-like controller, as the flight stack flies an
  open-loop plan: position, velocity and acceleration of the trajectory at every control step,
  the approach ending when the wrap count reaches ``[wrapping] target_wraps``, then the stack's
  wrapping hold (braking point, descent entry) and its descent (``descent_check.descent_outcome``),
  judged by the perch definition (``sim_px4_bridge.perch``);
* a tried speed is in the window where at least ``--least`` (4) of the six approaches perch at
  it; the window is the widest run of consecutive such speeds (the paper's own rule is of this
  kind: its window spans the mean speeds of its successful flights). Every approach must be
  timeable inside it: each one's fastest feasible mean is printed.

The scripted stand-in's swoop (``planner.scripted_policy``) is flown at the same speeds and
reported beside them, not counted: the speed a wrap needs depends on the path's geometry (how high
it crosses the bar, how it dips), which is why one window does not serve every path.

Prints a row per approach and speed, then the line ``window_min_mps=<floor> window_max_mps=<ceiling>
perched_in_window=<k>/<n> crossing_min_mps=<the slowest crossing of those that perched>
fastest_feasible_mps=<lo>..<hi> scripted_perches_at_mps=<speeds>``.

    python experiments/speed_window.py [--speeds 1.0 1.1 ...] [--config mission_configs/nominal.toml]
"""

from __future__ import annotations

import argparse
import dataclasses
import math

import numpy as np

from flightstack.core.overrides import NOMINAL_CONFIG, mission_config
from flightstack.core.wraps import WrapCounter
from flightstack.mission.closed_loop import braking_point
from flightstack.mission.phases.wrapping import descent_entry
from flightstack.planning.optimiser import Limits, OptimiserError, optimise
from flightstack.planning import planner
from sim_px4_bridge.perch import PerchTracker
from sim_px4_bridge.px4.control import PositionTarget
from sim_px4_bridge.training import demos
from sim_px4_bridge.world.descent_check import descent_outcome
from sim_px4_bridge.world.perching_world import PerchingWorld

#: the scripted stand-in's row name
SCRIPTED = "scripted"
#: the planner's path: as many waypoints as ``[approach] waypoints`` (20)
WAYPOINTS = 20
#: the approach is cut this far past the bar (m), as the optimiser's demo test cuts it
PAST_BAR_M = 0.4
#: hover at the start this long first, so the tether hangs still (s)
SETTLE_S = 1.5
#: after the path's end, the hold waits this long for the wrap target (s)
END_HOLD_S = 1.5


def approach_path(rec: demos.Recording, cfg) -> np.ndarray:
    """The recorded approach in the world frame (``demos.demo_approach``)."""
    return demos.demo_approach(rec, cfg.branch.position_m, cfg.training.waypoint_interval_s, WAYPOINTS, PAST_BAR_M)


def scripted_path(cfg) -> np.ndarray:
    """The scripted stand-in's path (``planner.scripted_policy``) as the planner rolls it out (the
    closed-loop plan's reference: the rollout, not re-timed)."""
    return np.asarray(planner.make_closed_loop_plan(planner.scripted_policy(cfg), cfg).waypoints, float)


def limits_at(base: Limits, mean_mps: float) -> Limits:
    """``base`` with the window pinned to one mean speed (the optimiser's uniform time scaling)."""
    return dataclasses.replace(base, mean_speed_min=mean_mps, mean_speed_max=mean_mps, mean_speed_target=mean_mps,
                               crossing_speed_min=0.0)


def fastest_mean(path: np.ndarray, base: Limits, cfg) -> float:
    """The fastest feasible mean speed of ``path`` under ``base``'s speed and acceleration limits."""
    lim = dataclasses.replace(base, mean_speed_min=0.01, mean_speed_max=100.0, mean_speed_target=100.0,
                              crossing_speed_min=0.0)
    return optimise(path, lim, (cfg.flight_volume.min_m, cfg.flight_volume.max_m)).mean_speed


def fly(world: PerchingWorld, cfg, tr) -> dict:
    """One timed path flown as the stack flies an open-loop plan; the perch definition's verdict."""
    yaw = math.radians(cfg.start.yaw_deg)
    start = tuple(float(c) for c in tr.grid_pos[0])
    world.reset(drone_pos=start, yaw=yaw, armed=True, hold=True)
    s = world.state()
    t_begin = s.t
    while s.t - t_begin < SETTLE_S:
        world.set_target(PositionTarget(position=start, yaw=yaw))
        s = world.step()
    counter = WrapCounter(world.branch_axis)
    perch = PerchTracker.for_config(cfg)
    t0 = s.t
    collided = False
    target = cfg.wrapping.target_wraps
    while True:
        t = s.t - t0
        if t > tr.duration + END_HOLD_S or s.diverged:
            break
        p, v, a = tr.setpoint(t)  # the stack's own command (a timed path as the env flies it)
        world.set_target(PositionTarget(position=tuple(p), velocity=tuple(v), acceleration=tuple(a), yaw=yaw))
        s = world.step()
        collided = collided or s.drone_contact
        counter.update(s.weight_pos, s.tether_contact)
        perch.observe(s.drone_pos, s.weight_pos, world.tether_points())
        if counter.wraps >= target:
            break
    wraps = float(counter.wraps)
    kw = {"collision": collided, "physics_fault": False, "diverged": bool(s.diverged)}
    if wraps < target or s.diverged:
        v = perch.verdict(wraps, world.tether_points(), s.weight_pos, descends=False, **kw)
        return {"wraps": wraps, "perched": False, "why": "no wrap" if not s.diverged else "diverged", **v.to_dict()}
    fv = cfg.flight_volume
    hold_from = np.clip(braking_point(s.drone_pos, s.drone_vel, cfg.wrapping.hold_brake_mps2), fv.min_m, fv.max_m)
    entry = descent_entry(cfg, world.branch_axis, hold_from, tuple(tr.grid_pos[-1] - tr.grid_pos[0]), tuple(s.weight_pos))
    hangs, why = descent_outcome(world, yaw, (hold_from, entry, float(s.t)))
    s = world.state()
    v = perch.verdict(wraps, world.tether_points(), s.weight_pos, descends=hangs, **kw)
    return {"wraps": wraps, "perched": bool(v.success), "why": why, **v.to_dict()}


def window(rows: list[dict], flights: list[str], least: int) -> tuple[float | None, float | None]:
    """(floor, ceiling) of the widest run of consecutive tried speeds at each of which at least
    ``least`` of ``flights`` perch (None, None where no speed does)."""
    speeds = sorted({r["speed"] for r in rows})
    ok = {v: sum(any(r["flight"] == f and r["speed"] == v and r["perched"] for r in rows) for f in flights) >= least
          for v in speeds}
    best: tuple[float | None, float | None] = (None, None)
    run: list[float] = []
    for v in speeds + [math.inf]:
        if ok.get(v):
            run.append(v)
            continue
        if run and (best[0] is None or run[-1] - run[0] > best[1] - best[0]):
            best = (run[0], run[-1])
        run = []
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(NOMINAL_CONFIG))
    ap.add_argument("--least", type=int, default=4,
                    help="a speed is in the window where at least this many of the six approaches perch (the lab's "
                         "own record: four of its six flights wrapped)")
    ap.add_argument("--speeds", type=float, nargs="+", default=[round(1.0 + 0.05 * k, 2) for k in range(21)])
    a = ap.parse_args(argv)
    cfg = mission_config(a.config, {})
    base = Limits.from_config(cfg)
    print(f"vehicle limits: v_max {base.max_speed:.2f} m/s, a_max {base.max_accel:.2f} m/s^2")
    world = PerchingWorld(cfg, seed=0)
    rows, fastest = [], {}
    try:
        approaches = [(rec.name, approach_path(rec, cfg)) for rec in demos.load_all()]
        scripted = scripted_path(cfg)
        for name, path in [*approaches, (SCRIPTED, scripted)]:
            fastest[name] = vmax = fastest_mean(path, base, cfg)
            for v in [x for x in a.speeds if x <= vmax]:
                try:
                    tr = optimise(path, limits_at(base, v), (cfg.flight_volume.min_m, cfg.flight_volume.max_m),
                                  cfg.branch.position_m, cfg.branch.axis)
                except OptimiserError as exc:
                    print(f"{name} {v:.2f}: {exc}")
                    continue
                r = {"flight": name, "speed": round(v, 3), **fly(world, cfg, tr),
                     "crossing_mps": tr.crossing_speed, "peak_mps": tr.peak_speed}
                rows.append(r)
                print(f"{name} mean {v:.2f} m/s (crossing {tr.crossing_speed or 0:.2f}, peak {tr.peak_speed:.2f}): "
                      f"wraps {r['wraps']:.2f} on_bar {r['on_bar']} clearance {r['clearance']} no_fouling "
                      f"{r['no_fouling']} descends {r['descends']} perched {r['perched']} ({r['why']})", flush=True)
    finally:
        world.close()
    demo_names = [n for n, _ in approaches]
    floor, ceiling = window(rows, demo_names, a.least)
    inside = [r for r in rows if floor is not None and floor <= r["speed"] <= ceiling]
    crossing = min((r["crossing_mps"] for r in inside if r["flight"] in demo_names and r["perched"]), default=None)
    script = [r["speed"] for r in rows if r["flight"] == SCRIPTED and r["perched"]]
    demo_fast = [fastest[n] for n in demo_names]
    n_in = sum(r["perched"] for r in inside if r["flight"] in demo_names)
    n_all = sum(1 for r in inside if r["flight"] in demo_names)
    print(f"window_min_mps={floor} window_max_mps={ceiling} perched_in_window={n_in}/{n_all} "
          f"crossing_min_mps={None if crossing is None else round(crossing, 3)} "
          f"fastest_feasible_mps={min(demo_fast):.3f}..{max(demo_fast):.3f} "
          f"scripted_perches_at_mps={','.join(f'{v:g}' for v in script) or 'none'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
