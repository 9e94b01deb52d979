"""The simulated vehicle's height on the approach, and the collective commanded against the motors'.

Why: on the nominal approach the vehicle flies tenths of a metre above the path it is commanded
(the waypoints descend from 3.15 to 2.75 m, the vehicle rises). One candidate is the world's
mixer (``sim_px4_bridge.px4.kernels._mix``), which keeps roll and pitch authority by moving the
collective (PX4's airmode for roll and pitch; PX4's default ``MC_AIRMODE=0`` does not raise it);
another is the collective the position loop itself commands, which swings from interval to
interval with the path's held acceleration feed-forward. This flies
the bundled policy open loop from the nominal start (``perch-eval --open-loop``'s episode) and
prints, every 0.1 s until the wrap target, the vehicle's height against its waypoint's, the
position loop's collective (``Px4Controller.last_thrust``) and the motors' mean state (what the
mixer made of it, through the motors' first-order lag: step by step the two differ by the lag
too, over the approach the lag averages out), then the line
``max_above_path_m=<m> at_t=<s> largest_raise=<motor mean - command> at_t=<s>
largest_cut=<command - motor mean> at_t=<s> mean_command=<c> mean_motor=<m> hover=<h>``.

    python experiments/approach_collective.py [--policy POLICY.onnx] [--set SECTION.KEY=VALUE ...]

``--set`` changes the world after the policy's task is applied, the same path flown either way:
``sim.px4_thrust_floor=collective`` (PX4's floor on the collective only) and
``training.path_accel_feedforward=false`` (no acceleration feed-forward) are the two causes of
the climb (``docs/world.md``, "Known limits").
"""

from __future__ import annotations

import argparse

import numpy as np

from flightstack.core.overrides import parse_sets
from sim_px4_bridge.sitl.batch import BUNDLED_POLICY
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.evaluate import open_loop
from sim_px4_bridge.training.policies import load_policy
from sim_px4_bridge.training.provenance import policy_world


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=BUNDLED_POLICY)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args(argv)
    cfg = policy_world(a.policy, parse_sets(a.set))
    env = PerchingEnv(cfg, training_overrides={"randomise_start": False, "check_descent": False})
    act = open_loop(load_policy(a.policy, cfg), env)
    obs, _ = env.reset(seed=0)
    world = env.world
    rows: list[tuple[float, float, float, float, float]] = []  # t, z, waypoint z, command, motor mean
    waypoint_z = [float(env.episode_start[2])]
    env.world_step_hook = lambda s: rows.append((s.t, s.drone_pos[2], waypoint_z[0], world.controller.last_thrust,
                                                 float(np.mean(world.motors.u))))
    while True:
        obs, _, terminated, truncated, info = env.step(act(obs))
        if not info["policy_flying"] or terminated or truncated:
            break
        waypoint_z[0] = float(info["waypoint"][2])  # the next interval flies toward this one
    env.close()
    r = np.array(rows)
    r[:, 0] -= r[0, 0] - world.dt
    for row in r[::int(round(0.1 / world.dt))]:
        print(f"t={row[0]:.2f} z={row[1]:.3f} waypoint_z={row[2]:.3f} above={row[1] - row[2]:+.3f} "
              f"command={row[3]:.3f} motor_mean={row[4]:.3f}")
    above, raise_, cut = r[:, 1] - r[:, 2], r[:, 4] - r[:, 3], r[:, 3] - r[:, 4]
    i, j, k = int(np.argmax(above)), int(np.argmax(raise_)), int(np.argmax(cut))
    print(f"max_above_path_m={above[i]:.3f} at_t={r[i, 0]:.2f} largest_raise={raise_[j]:.3f} at_t={r[j, 0]:.2f} "
          f"largest_cut={cut[k]:.3f} at_t={r[k, 0]:.2f} mean_command={r[:, 3].mean():.3f} "
          f"mean_motor={r[:, 4].mean():.3f} hover={cfg.hover_thrust_fraction:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
