"""Probe the tether's blow-up after a kill with the tether wrapped (docs/world.md, "the hang").

Flies the scripted fly-past, holds 1 s, disarms, and prints every ``every_s`` (and every step once
diverged) the drone and weight positions (x, z), the fastest tether link, and each branch contact
as (link, signed distance mm, normal force N). Arguments, applied before the kill:

* ``section.key=value``: a mission-config value, as ``perch-train --set`` (e.g.
  ``branch.friction=0.8 tether.segments=20 sim.tether_max_joint_rate_radps=100``);
* ``eng_<name>=value``: a ``pybullet.setPhysicsEngineParameter`` (e.g. ``eng_contactERP=0.8``);
* ``contact_k=K contact_c=C``: a soft contact (stiffness N/m, damping N s/m) on every tether link;
* ``offset=M``: the fly-past shifted M metres up;
* ``every_s=S``: print every S seconds before a divergence (default 0.1; one step is 1/240 s).

    python experiments/hang_probe.py branch.friction=0.8 eng_numSolverIterations=200
    python experiments/hang_probe.py contact_k=1000 contact_c=1
"""

from __future__ import annotations

import sys

import numpy as np
import pybullet as pb

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.core.overrides import parse_sets
from sim_px4_bridge.world.scripted import fly_pass, fly_past
from sim_px4_bridge.world.perching_world import PerchingWorld

INT_ENGINE_KEYS = ("numSolverIterations", "numSubSteps", "constraintSolverType")


def main(argv: list[str]) -> int:
    over = dict(a.split("=", 1) for a in argv)
    cfg = load_config(CONFIG_DIR / "nominal.toml")
    sections = parse_sets([a for a in argv if "." in a.split("=", 1)[0]])
    if sections:
        cfg = cfg.replace(**sections)
    engine = {k[4:]: float(v) for k, v in over.items() if k.startswith("eng_")}
    for k in INT_ENGINE_KEYS:
        if k in engine:
            engine[k] = int(engine[k])
    world = PerchingWorld(cfg, seed=0)
    r = fly_pass(world, fly_past(cfg, float(over.get("offset", 0.0))), hold_s=1.0)
    print(f"after the pass: wraps {r.wraps_final:+.2f}, diverged {world.diverged}")
    cid, body = world.client_id, world.body_id
    if engine:
        pb.setPhysicsEngineParameter(physicsClientId=cid, **engine)
    if "contact_k" in over:
        for j in range(world.n_links):
            pb.changeDynamics(body, j, contactStiffness=float(over["contact_k"]),
                              contactDamping=float(over.get("contact_c", 1.0)), physicsClientId=cid)
    world.disarm()
    every = max(1, int(round(float(over.get("every_s", 0.1)) / world.dt)))
    for k in range(int(3.0 / world.dt)):
        s = world.step()
        pts = pb.getContactPoints(body, world.branch_id, physicsClientId=cid)
        contacts = sorted({(c[3], round(c[8] * 1000, 1), round(c[9], 2)) for c in pts})
        links = pb.getLinkStates(body, list(range(world.n_links)), computeLinkVelocity=1, physicsClientId=cid)
        vmax = max(float(np.linalg.norm(link[6])) for link in links)
        if k % every == 0 or world.diverged:
            print(f"t={s.t:.3f} drone=({s.drone_pos[0]:+.2f},{s.drone_pos[2]:+.2f}) "
                  f"weight=({s.weight_pos[0]:+.3f},{s.weight_pos[2]:+.3f}) vmax={vmax:8.2f} "
                  f"wraps={s.wraps:+.2f} contacts={contacts}")
        if world.diverged:
            print(f"diverged {s.t - r.final.t:.3f} s after the kill")
            return 1
    print("held 3 s without diverging")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
