"""The kill's load on the wrap: how hard does the vehicle pull on the cord when its motors stop?

Why: the perch check's capstan count (``perch_check.capstan_turns``) is the static one, the turns
at which friction holds the vehicle's weight ``M g`` against the weight's pull. At the kill the
vehicle, hung from an attach point 2.5 cm below its centre of mass, turns over on the cord (the
attitude loop that held it level is gone), and the cord then carries more than ``M g`` for a
moment. A capstan margin for that jerk is one candidate rule against a kill whose wrap unwinds
afterwards (docs/missions.md, "Robustness": the tether_0.8m case), so this measures the jerk and
what the turns at the kill did under it:

* the six recorded approaches (``speed_window.approach_path``) timed by the optimiser at the
  mean speeds of ``--speeds`` and a policy's rollout (``--policy``), each flown in the
  world as the stack flies an open-loop plan and its descent flown by the stack's own descent
  phase (``speed_window.fly``: the wrapping hold, ``descent_check.descent_outcome``);
* for each flight whose descent ends in the kill: the turns at the kill and 3 s after, the peak
  tension at the attach point over those 3 s (``PerchingWorld.tether_tension``, the chain's solve)
  over ``M g`` (vehicle and tether), and whether the vehicle then hangs.

Prints a row per flight, then the line ``peak_load_mg=<lo>..<hi> median=<m> rigid_turnover_mg=<the
pivot formula's> kill_turns=<lo>..<hi> held=<k>/<n> weight_axis_m=<lo>..<hi> (the weight's distance
from the axis at the kill) capstan_turns_static=<t> capstan_turns_at_median_peak=<t>``.

    python experiments/kill_load.py [--speeds 1.15 1.2 1.25] [--policy POLICY.onnx (default: the bundled policy)]
"""

from __future__ import annotations

import argparse
import statistics

import speed_window as sw
from flightstack.core.overrides import NOMINAL_CONFIG, mission_config
from flightstack.mission.phases.perch_check import capstan_turns
from flightstack.planning import planner
from flightstack.planning.optimiser import Limits, optimise, timed_path
from flightstack.planning.policy import load_policy
from sim_px4_bridge.sitl.batch import BUNDLED_POLICY
from sim_px4_bridge.training import demos
from sim_px4_bridge.world.perching_world import PerchingWorld, WorldState


class KillLoadWorld(PerchingWorld):
    """The world, recording the tether's tension at the attach point from the kill on."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.kill: dict | None = None

    def disarm(self) -> None:
        s = self.state()
        self.kill = {"t": s.t, "wraps": float(s.wraps), "peak_n": 0.0, "wraps_after": float(s.wraps),
                     "weight_axis_m": self.branch_axis.distance_to(s.weight_pos)}
        super().disarm()

    def step(self, n: int = 1) -> WorldState:
        s = super().step(n)
        if self.kill is not None:
            self.kill["peak_n"] = max(self.kill["peak_n"], self.tether_tension())
            self.kill["wraps_after"] = float(s.wraps)
        return s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default=str(NOMINAL_CONFIG))
    ap.add_argument("--speeds", type=float, nargs="+", default=[1.15, 1.2, 1.25])
    ap.add_argument("--policy", default=BUNDLED_POLICY)
    a = ap.parse_args(argv)
    cfg = mission_config(a.config, {})
    vol = (cfg.flight_volume.min_m, cfg.flight_volume.max_m)
    base = Limits.from_config(cfg)
    flights = []
    for rec in demos.load_all():
        path = sw.approach_path(rec, cfg)
        for v in a.speeds:
            flights.append((f"{rec.name} {v:.2f} m/s", lambda p=path, v=v: optimise(
                p, sw.limits_at(base, v), vol, cfg.branch.position_m, cfg.branch.axis)))
    pol = load_policy(a.policy, cfg)
    wps = planner.make_closed_loop_plan(pol, cfg).waypoints
    flights.append((f"policy {a.policy}", lambda: timed_path(wps, pol.contract.waypoint_interval_s, vol,
                                                             cfg.branch.position_m, cfg.branch.axis)))
    mg = (cfg.vehicle.mass_kg + cfg.tether.mass_kg) * cfg.sim.gravity_mps2
    rows = []
    for name, make in flights:
        world = KillLoadWorld(cfg, seed=0)
        try:
            out = sw.fly(world, cfg, make())
        finally:
            world.close()
        k = world.kill
        if k is None:
            print(f"{name}: no kill ({out['why']})", flush=True)
            continue
        r = {"peak_mg": k["peak_n"] / mg, "turns": k["wraps"], "after": k["wraps_after"], "held": bool(out["descends"]),
             "weight_m": k["weight_axis_m"]}
        rows.append(r)
        print(f"{name}: kill at {r['turns']:.2f} turns, {r['after']:.2f} 3 s later, the weight {r['weight_m']:.3f} m "
              f"from the axis; peak tension {r['peak_mg']:.2f} M g; hangs {r['held']}", flush=True)
    if not rows:
        print("no flight ended in a kill")
        return 1
    peaks = [r["peak_mg"] for r in rows]
    med = statistics.median(peaks)
    static = capstan_turns(cfg.vehicle.mass_kg + cfg.tether.mass_kg, cfg.weight.mass_kg, cfg.branch.friction)
    at_peak = capstan_turns(med * (cfg.vehicle.mass_kg + cfg.tether.mass_kg), cfg.weight.mass_kg, cfg.branch.friction)
    turns = [r["turns"] for r in rows]
    weight = [r["weight_m"] for r in rows]
    # a rigid body turning over about a fixed pivot r below its centre: m g 2r = I_p w^2 / 2 at the
    # bottom, where the pivot carries m g + m w^2 r = m g (1 + 4 m r^2 / I_p), I_p = I_xx + m r^2
    m, r_att, ixx = cfg.vehicle.mass_kg, abs(cfg.vehicle.tether_attach_m[2]), cfg.vehicle.inertia_kg_m2[0]
    rigid = 1.0 + 4.0 * m * r_att ** 2 / (ixx + m * r_att ** 2)
    print(f"peak_load_mg={min(peaks):.2f}..{max(peaks):.2f} median={med:.2f} rigid_turnover_mg={rigid:.2f} "
          f"kill_turns={min(turns):.2f}..{max(turns):.2f} held={sum(r['held'] for r in rows)}/{len(rows)} "
          f"weight_axis_m={min(weight):.3f}..{max(weight):.3f} capstan_turns_static={static:.2f} "
          f"capstan_turns_at_median_peak={at_peak:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
