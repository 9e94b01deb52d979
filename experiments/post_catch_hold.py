"""After the cord catches the vehicle: the real flights against the simulated demonstrations.

Question: why do the simulated demonstrations, flown as the mission flies (the episode ends at
the hand-over, the flight stack's wrapping hold and descent follow: ``training.hand_over_ends_episode``),
not descend to a hang, while the real flights did? This prints, per flight:

* **real** (the Vicon recordings): the vehicle's distance from the bar's axis when the cord
  caught it (the largest in the 0.8 s after it crossed over the bar), how fast it then came back
  toward the axis (the recoil: the largest inward radial speed in the 1.5 s after the catch), and
  its distance from the axis 1 to 3 s after the crossing (median, and lowest to highest; the
  pilot's hold in the real flights, the stack's hold and the descent's start in the sim): whether
  the cord stayed taut.
* **sim** (the same flight as a demonstration through ``PerchingEnv``, ``--time-scale`` times as
  fast, the waypoint acceleration bounded by ``--accel``): the same three numbers about the
  hand-over, the mean cord tension at the attach point over the stack's hold, and how the
  descent ended (``sim_px4_bridge.world.descent_check``, the stack's own words).

    python experiments/post_catch_hold.py [--time-scale 2.0] [--accel 9.8] [--set SECTION.KEY=VALUE ...]

Last line: ``real_taut=<k>/<n> sim_taut=<k>/<n> sim_descended=<k>/<n>`` (taut: the distance from
the axis over the hold never below 0.85 x the catch distance).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from flightstack.core.overrides import mission_config, parse_sets  # noqa: E402
from sim_px4_bridge.training import demos as D  # noqa: E402
from sim_px4_bridge.training.env import PerchingEnv  # noqa: E402

TAUT_FRACTION = 0.85


def _axis_distance(rel: np.ndarray) -> np.ndarray:
    """Distance from the bar's axis (along y) of positions relative to a point on it."""
    return np.hypot(rel[:, 0], rel[:, 2])


def _catch_and_after(t: np.ndarray, r: np.ndarray, t_cross: float) -> dict[str, float]:
    """Catch distance, recoil speed and the distances 1 to 3 s after the crossing."""
    w = (t >= t_cross) & (t <= t_cross + 0.8)
    k = int(np.flatnonzero(w)[np.argmax(r[w])])
    t_catch, r_catch = float(t[k]), float(r[k])
    after = (t > t_catch) & (t <= t_catch + 1.5)
    dr = np.gradient(r, t)
    recoil = float(max(0.0, -np.min(dr[after]))) if after.any() else math.nan
    hold = (t >= t_cross + 1.0) & (t <= t_cross + 3.0)
    rh = r[hold]
    if not rh.size:  # the flight ended (or its log did) before the window: nothing to say of the hold
        return {"t_catch": t_catch, "r_catch": r_catch, "recoil_mps": recoil,
                "r_hold_med": math.nan, "r_hold_min": math.nan, "r_hold_max": math.nan}
    return {"t_catch": t_catch, "r_catch": r_catch, "recoil_mps": recoil,
            "r_hold_med": float(np.median(rh)), "r_hold_min": float(np.min(rh)), "r_hold_max": float(np.max(rh))}


def real_flight(rec: D.Recording) -> dict[str, float]:
    # the track on a 100 Hz grid (the rows repeat a body's last sample between its updates), then
    # a 50 ms moving mean: the recorded positions jitter by millimetres, which a derivative amplifies
    t_raw, i = np.unique(rec.t_drone, return_index=True)
    t = np.arange(t_raw[0], t_raw[-1], 0.01)
    rel = np.stack([np.interp(t, t_raw, rec.drone[i, k] - rec.bar[k]) for k in range(3)], 1)
    r = np.convolve(_axis_distance(rel), np.ones(5) / 5, mode="same")
    return _catch_and_after(t, r, D.crossing_time(rec))


def sim_flight(env: PerchingEnv, rec: D.Recording, time_scale: float) -> dict[str, float | str | bool]:
    """The flight as a demonstration; the states of every world step through the hold and descent."""
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    branch = np.asarray(base.config.branch.position_m)
    wps = D.demo_waypoints(rec, branch, base.interval, base.max_steps, time_scale=time_scale)
    log: list[tuple[float, np.ndarray, float]] = []
    step = base.world.step

    def logged(n: int = 1):
        s = step(n)
        log.append((s.t, np.asarray(s.drone_pos) - branch, base.world.tether_tension()))
        return s

    base.world.step = logged
    try:
        _, summ = D.replay_waypoints(base, wps)
    finally:
        base.world.step = step
    t = np.array([x[0] for x in log])
    rel = np.array([x[1] for x in log])
    tension = np.array([x[2] for x in log])
    r = _axis_distance(rel)
    # the crossing: the first step past the bar (x below the axis's), where the hold's clock starts
    cross = int(np.flatnonzero(rel[:, 0] < 0.0)[0]) if (rel[:, 0] < 0.0).any() else 0
    out: dict[str, float | str | bool] = dict(_catch_and_after(t, r, float(t[cross])))
    hold = base._hold
    if hold is not None:
        h = (t >= hold[2]) & (t <= hold[2] + base.config.wrapping.settle_s)
        out["tension_hold_n"] = float(np.mean(tension[h])) if h.any() else math.nan
    out["descended"] = bool(summ["sim_success"])
    out["descent_end"] = str(summ["descent_end"] or "")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time-scale", type=float, default=2.0, help="the demonstrations flown this much faster")
    ap.add_argument("--accel", type=float, default=9.8, help="[training] waypoint_accel_max_mps2 (9.8 = g tan 45 deg)")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    a = ap.parse_args(argv)
    cfg = mission_config(None, parse_sets(a.set))
    env = PerchingEnv(cfg, training_overrides={"waypoint_accel_max_mps2": a.accel, "hand_over_ends_episode": True,
                                               "check_descent": True})
    n = real_taut = sim_taut = sim_desc = 0
    print("flight    | real: catch r (m), recoil (m/s), r 1-3 s after the crossing: median [min, max] | "
          "sim: the same | hold tension (N) | descent")
    for rec in D.load_all():
        n += 1
        re_ = real_flight(rec)
        si = sim_flight(env, rec, a.time_scale)
        rt = re_["r_hold_min"] >= TAUT_FRACTION * re_["r_catch"]
        st = si["r_hold_min"] >= TAUT_FRACTION * si["r_catch"]
        real_taut += rt
        sim_taut += st
        sim_desc += bool(si["descended"])
        print(f"{rec.name[-8:]} | {re_['r_catch']:.2f}, {re_['recoil_mps']:.2f}, {re_['r_hold_med']:.2f} "
              f"[{re_['r_hold_min']:.2f}, {re_['r_hold_max']:.2f}] {'taut' if rt else 'SLACK'} | "
              f"{si['r_catch']:.2f}, {si['recoil_mps']:.2f}, {si['r_hold_med']:.2f} "
              f"[{si['r_hold_min']:.2f}, {si['r_hold_max']:.2f}] {'taut' if st else 'SLACK'} | "
              f"{si.get('tension_hold_n', math.nan):.2f} | {'hangs' if si['descended'] else 'no: ' + si['descent_end'][:70]}")
    env.close()
    print(f"real_taut={real_taut}/{n} sim_taut={sim_taut}/{n} sim_descended={sim_desc}/{n}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
