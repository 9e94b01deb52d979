"""Calibrate the world's free tether parameters to the kinematic replays, leave-two-out.

    python -m sim_px4_bridge.training.calibrate [--friction 0.3 0.5] [--drag 1] [--bar-dz 0]
                                                [--kinetic-ratio 1 0.7 0.5 0.3] [--damping 0 5e-4]
                                                [--self-contact 0 1] [--hang-attach 0 1] [--swing-start 0 1]
                                                [--attitude] [--raw-track] [--after 3.0]

The default grid (16 points, 96 replays) runs in about 6 minutes on one busy core.

Why leave-two-out: six flights are few, and a fit on all six could be tuned to six numbers.
For each of the 15 ways to hold out two flights, the grid point with the lowest loss on the
other four is chosen and the two held-out flights are reported with it.

The free parameters (each a grid; everything else is the config's, the tether's length each
flight's own hang, ``replay.flight_config``):

* ``branch.friction``: the cord on the bar (Coulomb, and static by the capstan law); no
  datasheet for a braided cord on this bar, so free in 0..0.5 (a textbook range for
  textile on smooth metal or wood);
* ``drag``: a scale on the textbook drag coefficients, 1.2 for the cord as a cylinder across
  the flow and 0.47 for the weight as a sphere (``[tether]``/``[weight] drag_coefficient``);
* ``bar_dz``: the bar axis's height from the recorded bar markers' centroid (m): the markers sit
  on the bar's surface or a mount, so the axis is not known to a centimetre;
* ``kinetic_ratio``: ``[branch] kinetic_friction_ratio``, the sliding cord's coefficient over the
  static one (below 1 for most pairs; unmeasured for this cord on this bar: docs/world.md);
* ``damping``: ``[tether] axial_damping_s``, the cord's Kelvin-Voigt retardation time.
* ``self_contact``: ``[sim] tether_self_contact`` (0 or 1), the cord's contact with itself and
  the weight's with the cord; not a parameter with a value but a piece of physics the fit may
  take or leave (default grid: 0 only, the world's default).
* ``hang_attach`` and ``swing_start`` (0 or 1 each; default grid 0 only): not the world's physics
  but the replays' two unmeasured inputs, the attach point (the config's below the tracked point,
  or where the hover's hang puts it: ``replay.hover_attach_offset``) and the start (the tether
  hanging at rest, or swinging as recorded: ``replay.recorded_swing``), as choices the fit may make.

The replays take the drone level unless ``--attitude`` (``replay.attach_track``), on the cleaned
tracks (``replay.cleaned_recording``) unless ``--raw-track`` (``--raw-track --kinetic-ratio 1
--damping 0 --friction 0 0.1 0.2 0.3 0.5 --drag 0 0.5 1 --bar-dz -0.01 0 0.01`` is the
calibration of the world before them), each flight once, or over ``replay.ENSEMBLE_SHIFTS_M``'s
nine bar shifts with ``--ensemble`` (an outcome then counts as the rate of its shifts).

Loss of a grid point on a set of flights: mean wrap error (turns) + mean weight RMSE (m) +
one per outcome missed. Prints one line per split (held-out flights, chosen point, their wrap
errors, outcomes and RMSE), the point fitted on all six with its table, and last
``splits=15 heldout_wrap_mae=<turns> heldout_outcomes=<k>/30 heldout_weight_rmse_m=<median>
all_six=<point>``.
"""

from __future__ import annotations

import argparse
import itertools
import math
import sys
from typing import Any, Sequence

import numpy as np

from flightstack.core.overrides import mission_config, parse_sets
from sim_px4_bridge.training import demos
from sim_px4_bridge.training.replay import (AFTER_S, cleaned_recording, flight_config, hover_attach_offset,
                                            kinematic_ensemble, kinematic_replay)
from sim_px4_bridge.world.perching_world import PerchingWorld

__all__ = ["CORD_CD", "WEIGHT_CD", "grid_rows", "loss", "leave_two_out", "main"]

CORD_CD = 1.2  # a circular cylinder across the flow, Re ~ 10^2..10^3 (textbook)
WEIGHT_CD = 0.47  # a sphere, Re ~ 10^3..10^4 (textbook)


def _sets(friction: float, drag: float, kinetic: float = 1.0, damping: float = 0.0,
          self_contact: int | None = None) -> dict[str, dict[str, Any]]:
    sets: dict[str, dict[str, Any]] = {
        "branch": {"friction": friction, "kinetic_friction_ratio": kinetic},
        "tether": {"drag_coefficient": CORD_CD * drag, "axial_damping_s": damping},
        "weight": {"drag_coefficient": WEIGHT_CD * drag}}
    if self_contact is not None:
        sets["sim"] = {"tether_self_contact": bool(self_contact)}
    return sets


#: friction, drag scale, bar_dz, kinetic ratio, damping, self-contact (0/1; None: the base config's),
#: the hang's attach point (0/1), the recorded start swing (0/1)
Point = tuple[float, float, float, float, float, Any, int, int]


def grid_rows(recs: list[demos.Recording], base: Any, frictions: list[float], drags: list[float],
              dzs: list[float], after_s: float = AFTER_S, kinetics: Sequence[float] = (1.0,),
              dampings: Sequence[float] = (0.0,), attitude: bool = False,
              clean: bool = True, ensemble: bool = False,
              self_contacts: Sequence[Any] = (None,), hang_attaches: Sequence[int] = (0,),
              swing_starts: Sequence[int] = (0,)) -> dict[Point, list[dict[str, Any]]]:
    """Every grid point's kinematic replay rows, one per recording (in ``recs``' order); with
    ``ensemble``, ``replay.kinematic_ensemble``'s rows (``outcome_ok`` a rate over the bar shifts).
    ``hang_attaches`` and ``swing_starts`` (0, 1): the replays' measurement choices as grid
    dimensions (``replay.hover_attach_offset``'s attach point, ``replay.recorded_swing``'s start)."""
    replay = kinematic_ensemble if ensemble else kinematic_replay
    out: dict[Point, list[dict[str, Any]]] = {}
    # the tracks cleaned once, not per grid point (the cord's length is each raw recording's hang, as the replay's)
    tracks = [cleaned_recording(r) for r in recs] if clean else recs
    offsets = [hover_attach_offset(tr, attach_z_m=base.vehicle.tether_attach_m[2]) for tr in tracks] \
        if any(hang_attaches) else [None] * len(recs)
    world = PerchingWorld(base, seed=0)
    try:
        for f, d, dz, kr, dm, sc, ha, ss in itertools.product(frictions, drags, dzs, kinetics, dampings, self_contacts,
                                                              hang_attaches, swing_starts):
            cfg = base.replace(**_sets(f, d, kr, dm, sc))
            kw: dict[str, Any] = {"swing_start": True} if ss else {}
            out[(f, d, dz, kr, dm, sc, ha, ss)] = [
                replay(tr, flight_config(r, cfg), after_s=after_s, world=world, bar_offset_m=(0.0, 0.0, dz),
                       attitude=attitude, clean=False, **kw, **({"attach_offset_m": off} if ha else {}))
                for r, tr, off in zip(recs, tracks, offsets)]
    finally:
        world.close()
    return out


def loss(rows: list[dict[str, Any]]) -> float:
    """Mean wrap error + mean weight RMSE (a missing one counts 1 m) + one per missed outcome (an
    ensemble row's ``outcome_ok`` is a rate: its missed fraction)."""
    rm = [r["weight_rmse_m"] if math.isfinite(r["weight_rmse_m"]) else 1.0 for r in rows]
    return float(np.mean([r["wrap_error"] for r in rows]) + np.mean(rm) + sum(1.0 - float(r["outcome_ok"]) for r in rows))


def leave_two_out(grid: dict[Point, list[dict[str, Any]]], n: int) -> list[dict[str, Any]]:
    """For each held-out pair: the point best on the other flights, and the pair's rows with it."""
    res = []
    for held in itertools.combinations(range(n), 2):
        train = [i for i in range(n) if i not in held]
        best = min(grid, key=lambda k: (loss([grid[k][i] for i in train]), k))
        res.append({"held": held, "point": best, "train_loss": loss([grid[best][i] for i in train]),
                    "rows": [grid[best][i] for i in held]})
    return res


def _sc(sc: Any, base: Any) -> int:
    """A grid point's self-contact as 0/1 (None: the base config's)."""
    return int(base.sim.tether_self_contact if sc is None else sc)


def _ok(v: Any) -> str:
    if isinstance(v, bool):
        return "ok" if v else "MISS"
    return f"ok_rate={v:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--friction", type=float, nargs="+", default=[0.3, 0.5])
    ap.add_argument("--drag", type=float, nargs="+", default=[1.0])
    ap.add_argument("--bar-dz", type=float, nargs="+", default=[0.0])
    ap.add_argument("--kinetic-ratio", type=float, nargs="+", default=[1.0, 0.7, 0.5, 0.3],
                    help="[branch] kinetic_friction_ratio grid")
    ap.add_argument("--damping", type=float, nargs="+", default=[0.0, 5e-4],
                    help="[tether] axial_damping_s grid (s)")
    ap.add_argument("--self-contact", type=int, nargs="+", choices=(0, 1), default=None,
                    help="[sim] tether_self_contact grid (0 1: the fit may take it; default: the config's)")
    ap.add_argument("--hang-attach", type=int, nargs="+", choices=(0, 1), default=[0],
                    help="the replays' attach point: 0 the config's, 1 where the hover's hang puts it "
                         "(replay.hover_attach_offset); 0 1: the fit may choose")
    ap.add_argument("--swing-start", type=int, nargs="+", choices=(0, 1), default=[0],
                    help="the replays' start: 0 hanging at rest, 1 swinging as recorded (replay.recorded_swing)")
    ap.add_argument("--attitude", action="store_true",
                    help="the replays with the attach point tilted with the thrust axis (default: level)")
    ap.add_argument("--raw-track", action="store_true",
                    help="the replays on the recorded tracks as they are (default: replay.cleaned_recording)")
    ap.add_argument("--ensemble", action="store_true",
                    help="each flight over replay.ENSEMBLE_SHIFTS_M's bar shifts (9 replays a flight): outcomes as rates")
    ap.add_argument("--after", type=float, default=AFTER_S)
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args(argv)
    base = mission_config(None, parse_sets(a.set))
    recs = demos.load_all()
    grid = grid_rows(recs, base, a.friction, a.drag, a.bar_dz, a.after, a.kinetic_ratio, a.damping, a.attitude,
                     not a.raw_track, a.ensemble, a.self_contact or (None,), a.hang_attach, a.swing_start)
    extra = a.hang_attach != [0] or a.swing_start != [0]

    def _more(p: Point) -> str:
        return f" hang_attach={p[6]} swing_start={p[7]}" if extra else ""

    def _more_all(p: Point) -> str:
        return f",hang_attach:{p[6]},swing_start:{p[7]}" if extra else ""
    splits = leave_two_out(grid, len(recs))
    short = [r.name.split("-", 1)[1] for r in recs]
    held_rows = []
    for sp in splits:
        f, d, dz, kr, dm, sc = sp["point"][:6]
        held_rows += sp["rows"]
        cells = " ".join(f"{short[i]}:err={r['wrap_error']:.2f},{_ok(r['outcome_ok'])},"
                         f"rmse={r['weight_rmse_m']:.3f}" for i, r in zip(sp["held"], sp["rows"]))
        print(f"held_out={short[sp['held'][0]]},{short[sp['held'][1]]} friction={f} drag={d} bar_dz={dz:+.3f} "
              f"kinetic_ratio={kr} damping_s={dm:g} self_contact={_sc(sc, base)}{_more(sp['point'])} "
              f"train_loss={sp['train_loss']:.3f} {cells}", flush=True)
    best = min(grid, key=lambda k: (loss(grid[k]), k))
    print(f"all_six: friction={best[0]} drag={best[1]} bar_dz={best[2]:+.3f} kinetic_ratio={best[3]} "
          f"damping_s={best[4]:g} self_contact={_sc(best[5], base)}{_more(best)} loss={loss(grid[best]):.3f}")
    for r in grid[best]:
        print(f"  {r['flight']} rec_wraps={r['rec_wraps']:+.2f} sim_wraps={r['sim_wraps']:+.2f} "
              f"outcome={_ok(r['outcome_ok'])} weight_rmse_m={r['weight_rmse_m']:.3f}")
    mae = float(np.mean([r["wrap_error"] for r in held_rows]))
    ok = sum(float(r["outcome_ok"]) for r in held_rows)
    med = float(np.nanmedian([r["weight_rmse_m"] for r in held_rows]))
    print(f"splits={len(splits)} heldout_wrap_mae={mae:.3f} heldout_outcomes={ok:g}/{len(held_rows)} "
          f"heldout_weight_rmse_m={med:.3f} all_six=friction:{best[0]},drag:{best[1]},bar_dz:{best[2]:+.3f},"
          f"kinetic_ratio:{best[3]},damping_s:{best[4]:g},self_contact:{_sc(best[5], base)}{_more_all(best)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
