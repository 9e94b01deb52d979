"""Energy audit of the world: how much mechanical energy appears that nothing put in.

For the drone, every tether segment and the weight: E = kinetic (translation and rotation about
each centre of mass) + m g z. The work put in each step is the applied force and torque on the
drone (thrust, rotor drag, any disturbance: ``PerchingWorld.last_wrench``) times the drone's
mid-step velocity. Contacts, friction and the ground can only take energy out, so the residual
E(t) - E(0) - W(t) should stay at or below zero up to integration error; a residual that climbs is
energy the integrator made (docs/world.md: the whirl that lifted the drone, the blow-ups).

Flies the tether grid's 24 fly-passes (``scripted.fly_pass_grid``, as experiments/tether_grid.py) with a hold, and prints per pass
the largest residual up to the world's divergence flag (J) and when, when the residual first
passed 0.05 J, and whether and when the world's speed-based flag (weight > 30 m/s) fired.
Last line: ``passes=<n> max_residual_j=<x> passes_over_0p05j=<k> diverged=<d>``.

    python experiments/tether_energy.py [--hold 3.0]
"""

from __future__ import annotations

import argparse
import math

import pybullet as pb

from flightstack.core.config import CONFIG_DIR, load_config
from flightstack.core.frames import quat_from_xyzw, quat_conj, rotate
from sim_px4_bridge.world.scripted import StraightPass, fly_pass, fly_pass_grid
from sim_px4_bridge.world.perching_world import PerchingWorld

#: a residual above this (J) is reported as energy made by the integrator: 0.05 J lifts the
#: 230 g drone 2 cm, far above the integration error of a smooth flight (measured below 0.01 J)
MADE_ENERGY_J = 0.05


class EnergyAudit:
    """Mechanical energy of one world (the drone and every tether segment or node and the weight)
    and the work done on it, step by step; either tether model."""

    def __init__(self, world: PerchingWorld) -> None:
        self.world = world
        self._cid, self._body = world.client_id, world.body_id
        self._g = world.config.sim.gravity_mps2
        self._links = [] if world.chain else list(range(world.n_links))
        info = [pb.getDynamicsInfo(self._body, j, physicsClientId=self._cid) for j in [-1] + self._links]
        self._mass = [i[0] for i in info]
        self._inertia = [i[2] for i in info]
        self.work = 0.0
        self.e0 = self.energy()
        self._v_prev, self._w_prev = pb.getBaseVelocity(self._body, physicsClientId=self._cid)

    @staticmethod
    def _ke(m: float, inertia, v, w, q_xyzw) -> float:
        wb = rotate(quat_conj(quat_from_xyzw(q_xyzw)), w)  # angular velocity in the inertial frame
        return 0.5 * m * sum(x * x for x in v) + 0.5 * sum(i * x * x for i, x in zip(inertia, wb))

    def energy(self) -> float:
        cid, body = self._cid, self._body
        p, q = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
        v, w = pb.getBaseVelocity(body, physicsClientId=cid)
        e = self._ke(self._mass[0], self._inertia[0], v, w, q) + self._mass[0] * self._g * p[2]
        for k, ls in enumerate(pb.getLinkStates(body, self._links, computeLinkVelocity=1, physicsClientId=cid), 1):
            e += self._ke(self._mass[k], self._inertia[k], ls[6], ls[7], ls[1]) + self._mass[k] * self._g * ls[0][2]
        if self.world.chain:  # point masses: node 0 is the drone's attach point (mass 0 here)
            x, vel, m = self.world.tether_nodes()
            e += float((0.5 * m * (vel * vel).sum(axis=1)).sum() + (m * self._g * x[:, 2]).sum())
        return e

    def step(self) -> float:
        """Call after each world step: the residual E - E0 - W (J)."""
        f, tau = self.world.last_wrench
        v, w = pb.getBaseVelocity(self._body, physicsClientId=self._cid)
        vm = [(a + b) / 2.0 for a, b in zip(v, self._v_prev)]
        wm = [(a + b) / 2.0 for a, b in zip(w, self._w_prev)]
        self.work += self.world.dt * (sum(a * b for a, b in zip(f, vm)) + sum(a * b for a, b in zip(tau, wm)))
        self._v_prev, self._w_prev = v, w
        return self.energy() - self.e0 - self.work


def audit_pass(world: PerchingWorld, path: StraightPass, hold_s: float) -> dict:
    """Fly ``path`` with ``scripted.fly_pass``, auditing every step up to the divergence flag
    (energy counted from the end of the settle)."""
    audit: EnergyAudit | None = None
    t0 = 0.0
    out = {"max_residual_j": -math.inf, "at_s": 0.0, "diverged_at_s": None, "energy_made_at_s": None}

    def on_step(s) -> bool:
        nonlocal audit, t0
        if audit is None:  # first step of the pass: the world as settled is the reference
            audit, t0 = EnergyAudit(world), s.t - world.dt
        t = s.t - t0
        if s.diverged:
            out["diverged_at_s"] = t
            return True
        r = audit.step()
        if out["energy_made_at_s"] is None and r > MADE_ENERGY_J:
            out["energy_made_at_s"] = t
        if r > out["max_residual_j"]:
            out["max_residual_j"], out["at_s"] = r, t
        return False

    res = fly_pass(world, path, hold_s=hold_s, on_step=on_step)
    out["wraps"] = res.wraps_final
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(CONFIG_DIR / "nominal.toml"))
    ap.add_argument("--hold", type=float, default=3.0, help="hold after the pass (s)")
    args = ap.parse_args()
    cfg = load_config(args.config)
    rows = []
    with PerchingWorld(cfg) as world:
        for (h, v, a, stop), path in fly_pass_grid(cfg):
            r = audit_pass(world, path, args.hold)
            rows.append(r)
            div = "no" if r["diverged_at_s"] is None else f"at {r['diverged_at_s']:.3f} s"
            made = "never" if r["energy_made_at_s"] is None else f"{r['energy_made_at_s']:.3f} s"
            print(f"height {h:.2f} speed {v:.1f} decel {a:.0f} stop {stop:.1f}: residual max {r['max_residual_j']:+.4f} J "
                  f"at {r['at_s']:.2f} s, over {MADE_ENERGY_J} J from {made}, wraps {r['wraps']:+.2f}, diverged {div}", flush=True)
    worst = max(r["max_residual_j"] for r in rows)
    over = sum(r["max_residual_j"] > MADE_ENERGY_J for r in rows)
    div = sum(r["diverged_at_s"] is not None for r in rows)
    leads = [r["diverged_at_s"] - r["energy_made_at_s"] for r in rows
             if r["diverged_at_s"] is not None and r["energy_made_at_s"] is not None]
    made_only = sum(r["diverged_at_s"] is None and r["energy_made_at_s"] is not None for r in rows)
    print(f"energy made before the speed flag by {min(leads, default=0):.3f} to {max(leads, default=0):.3f} s; "
          f"passes with energy made and no speed flag: {made_only}")
    print(f"passes={len(rows)} max_residual_j={worst:.4f} passes_over_0p05j={over} diverged={div}")


if __name__ == "__main__":
    main()
