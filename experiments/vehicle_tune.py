"""Does this world's vehicle fly the recorded paths as the real one flew them, and which PX4
position-loop tune makes it?

The six demonstrations were flown by a pilot; a learned path is flown by PX4's offboard position
control (``sim_px4_bridge/px4/kernels.py``), whose horizontal stiffness is two parameters of the
vehicle's tune: ``MPC_XY_P`` (position to velocity) and ``MPC_XY_VEL_P_ACC`` (velocity to
acceleration). For each tune (the mission file's other PX4 values kept) this prints:

* ``step``: a 1 m position step from hover (what ``tests/unit/sim/test_world.py`` checks for
  the file's tune): overshoot, the time to 90 % of the step, the largest swing back below the
  target after the peak;
* ``demos``: the six recordings flown through the env at ``--time-scale`` (default 1.0, their
  recorded speed) as the path action flies them (``sim_px4_bridge.training.demos``): each
  flight's end wraps beside the recorded net wraps, how many end with one turn or more, how many
  match the recorded outcome, and the largest closed-loop tracking error (the stack's abort
  check) and waypoint lag over the six;
* ``flown``: ``perch-replay --flown`` (the recorded track as a PX4 trajectory setpoint): the
  drone's RMSE (median over the six) and the outcomes;
* ``random``: six episodes of uniform random path actions (seeded): the median of each
  episode's highest climb above its start and the time it took (a path whose vertical
  acceleration flips faster than the vehicle can push down is flown upward on average).

Last, one line a tune: ``tune=<P>/<V> step_overshoot_m=.. step_t90_s=.. step_swing_back_m=..
demo_wrapped=<k>/6 demo_outcomes=<k>/6 demo_max_tracking_m=.. demo_max_lag_m=..
flown_drone_rmse_m=.. flown_outcomes=<k>/6 random_climb_m=.. random_climb_s=..``.

    python experiments/vehicle_tune.py                       # PX4's defaults and three stiffer tunes
    python experiments/vehicle_tune.py --tune 1.8 4.0 --time-scale 1.5
"""

from __future__ import annotations

import argparse

import numpy as np

from flightstack.core.overrides import mission_config, parse_sets
from sim_px4_bridge.px4.control import PositionTarget
from sim_px4_bridge.training import demos, replay
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.rollout import rollout
from sim_px4_bridge.world.perching_world import PerchingWorld

#: (MPC_XY_P, MPC_XY_VEL_P_ACC): PX4's defaults, then stiffer tunes inside PX4's ranges
DEFAULT_TUNES = ((0.95, 1.8), (1.4, 3.0), (1.8, 4.0), (2.0, 5.0))


def step_response(cfg) -> tuple[float, float, float]:
    """(overshoot m, time to 90 % s, swing back below the target after the peak m) of a 1 m step."""
    world = PerchingWorld(cfg, seed=0)
    try:
        world.reset(drone_pos=(1.0, 0.0, 3.0), yaw=0.0)
        world.step(int(2.0 / world.dt))
        world.set_target(PositionTarget(position=(2.0, 0.0, 3.0), yaw=0.0))
        xs = np.array([world.step().drone_pos[0] for _ in range(int(8.0 / world.dt))])
    finally:
        world.close()
    peak = int(np.argmax(xs))
    past = np.flatnonzero(xs > 1.9)
    t90 = float(past[0] + 1) * world.dt if past.size else float("nan")
    return float(xs.max() - 2.0), t90, float(max(0.0, 2.0 - xs[peak:].min()))


def demo_flights(cfg, time_scale: float) -> list[dict]:
    """The six recordings through the env at ``time_scale`` (the end state, no descent)."""
    recs = demos.load_all()
    measures = [demos.measure_flight(r) for r in recs]
    env = PerchingEnv(cfg)
    rows = []
    try:
        for r, m in zip(recs, measures):
            wps = demos.demo_waypoints(r, env.config.branch.position_m, env.interval, env.max_steps,
                                       time_scale=time_scale)
            _, s = demos.replay_waypoints(env, wps)
            rows.append({"flight": r.name, "rec_wraps": m.net_wraps, **s})
    finally:
        env.close()
    return rows


def random_climb(cfg, episodes: int = 6, seed: int = 1000) -> tuple[float, float]:
    """(median highest climb above the start, m; median time to it, s) under uniform random actions."""
    env = PerchingEnv(cfg)
    rng = np.random.default_rng(seed)
    climbs, times = [], []
    try:
        for k in range(episodes):
            ep = rollout(env, lambda o: rng.uniform(-1.0, 1.0, 3).astype(np.float32), seed=seed + k)
            z0 = float(ep.first_obs[2])
            zs = [float(st.info["drone_pos"][2]) for st in ep.steps]
            i = int(np.argmax(zs))
            climbs.append(zs[i] - z0)
            times.append((i + 1) * env.interval)
    finally:
        env.close()
    return float(np.median(climbs)), float(np.median(times))


def flown(cfg) -> list[dict]:
    """``perch-replay --flown``'s rows (each flight's own cord length, as the command flies them)."""
    return [replay.flown_replay(r, replay.flight_config(r, cfg)) for r in demos.load_all()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tune", nargs=2, type=float, action="append", metavar=("MPC_XY_P", "MPC_XY_VEL_P_ACC"),
                    help="a tune to measure (repeatable; default: PX4's and three stiffer)")
    ap.add_argument("--time-scale", type=float, default=1.0, help="the demonstrations' speed (1.0: as recorded)")
    ap.add_argument("--config", default=None, help="mission TOML (default nominal)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args(argv)
    lines = []
    for p, v in a.tune or DEFAULT_TUNES:
        cfg = mission_config(a.config, parse_sets(a.set + [f"px4.MPC_XY_P={p}", f"px4.MPC_XY_VEL_P_ACC={v}"]))
        over, t90, back = step_response(cfg)
        rows = demo_flights(cfg, a.time_scale)
        for r in rows:
            print(f"demos tune={p:g}/{v:g} flight={r['flight']} rec_wraps={r['rec_wraps']:+.2f} "
                  f"sim_wraps={r['sim_wraps_end']:+.2f} max_tracking_m={r['max_tracking_error_m']:.2f} "
                  f"max_lag_m={r['max_waypoint_lag_m']:.2f}", flush=True)
        wrapped = sum(r["sim_wraps_end"] >= 1.0 for r in rows)
        matched = sum((r["sim_wraps_end"] >= 1.0) == (r["rec_wraps"] >= 1.0) for r in rows)
        frows = flown(cfg)
        climb, climb_s = random_climb(cfg)
        lines.append(f"tune={p:g}/{v:g} step_overshoot_m={over:.3f} step_t90_s={t90:.2f} step_swing_back_m={back:.3f} "
                     f"demo_wrapped={wrapped}/{len(rows)} demo_outcomes={matched}/{len(rows)} "
                     f"demo_max_tracking_m={max(r['max_tracking_error_m'] for r in rows):.2f} "
                     f"demo_max_lag_m={max(r['max_waypoint_lag_m'] for r in rows):.2f} "
                     f"flown_drone_rmse_m={float(np.median([r['drone_rmse_m'] for r in frows])):.3f} "
                     f"flown_outcomes={sum(bool(r['outcome_ok']) for r in frows)}/{len(frows)} "
                     f"random_climb_m={climb:.2f} random_climb_s={climb_s:.2f}")
        print(lines[-1], flush=True)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
