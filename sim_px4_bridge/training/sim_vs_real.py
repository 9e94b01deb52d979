"""Sim against real: the paper's error-metric table between a recorded flight and its replay.

    python -m sim_px4_bridge.training.sim_vs_real [--flight 17_20_43] [--waypoints] [--config-length]
                                                  [--out results/sim_vs_real]

Why: the paper validates its simulator with MBE, MAE, RMSE and MSE per axis and in total between
a simulated and a recorded path. By default the recorded flight is flown as PX4 flies an offboard
trajectory (``replay.flown_replay``, the replay ``perch-replay --flown`` prints): in
``PerchingWorld``, the PX4-like controller given at every control step the cleaned recorded
drone track's position with its velocity and acceleration as feed-forward (one Savitzky-Golay
filter, 0.1 s, cubic, on the track resampled at 300 Hz), from rest with the weight hanging 1 s
before the window, the bar where the recording has it, the cord as long as the flight's own hang;
the window 1 s before the drone crosses over the bar to 3 s after; the simulated drone at the end
of every control step is compared with the cleaned recorded track at that instant.

``--waypoints``: the former replay, as the training demonstrations are flown
(``demos.demo_waypoints``: the bar aligned to the env's branch, the drone's path reduced with
Ramer-Douglas-Peucker and resampled at the env's waypoint interval, ``WINDOW_BEFORE_S`` before the
crossing to the converter's window after it), flown by ``PerchingEnv`` (the PX4-like controller
tracking each waypoint for one interval with the env's clipped "reach" feed-forward), compared at
the end of every env step against the recording as it is (interpolated linearly in time).

Metrics per axis with the error ``e = sim - real`` (m): MBE = mean(e), MAE = mean(|e|),
MSE = mean(e^2), RMSE = sqrt(MSE). "total" pools the three axes' samples (the mean over all
3N components; so total MSE is the mean of the axes' MSEs); ``mean_dist_m`` is the mean 3-D
distance. The weight is compared the same way against the recorded payload (cleaned of ghost
markers as ``demos`` does), but only where a clean payload sample lies within 20 ms of the instant.

Samples stop where the replay ends (the window's end; with ``--waypoints`` the env's step limit,
a collision or a fault) or at a diverged world: ``samples`` says how many there were.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from flightstack.core.overrides import mission_config
from sim_px4_bridge.training import demos
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.rollout import EpisodeObserver, Step, rollout
from sim_px4_bridge.world.perching_world import PerchingWorld

__all__ = ["error_metrics", "replay_flight", "compare_flight", "main"]

AXES = ("x", "y", "z")
#: the env this replay flies the recorded waypoints in: the box action with the "reach"
#: feed-forward, which starts a drone at rest on a path already at speed (the offset action's
#: rule starts every path at rest, and this window starts mid-flight)
LEGACY_WAYPOINT_REPLAY = {"action_mode": "box"}
WINDOW_BEFORE_S = 1.0  # replay from this long before the crossing (demos.demo_waypoints' default)


#: a recorded payload sample this close (s) to a simulated instant is compared with it
PAYLOAD_MATCH_S = 0.02


def payload_matches(tp: np.ndarray, ts: np.ndarray, max_dt: float = PAYLOAD_MATCH_S) -> tuple[np.ndarray, np.ndarray]:
    """For each time of ``ts`` the index of the nearest recorded payload sample (times ``tp``, at
    least two, sorted) and whether it lies within ``max_dt`` of it."""
    ts = np.asarray(ts, dtype=np.float64)
    idx = np.clip(np.searchsorted(tp, ts), 1, len(tp) - 1)
    near = np.where(np.abs(tp[idx] - ts) < np.abs(tp[idx - 1] - ts), idx, idx - 1)
    return near, np.abs(tp[near] - ts) <= max_dt


def error_metrics(sim: np.ndarray, real: np.ndarray) -> dict[str, dict[str, float]]:
    """MBE, MAE, RMSE, MSE per axis and pooled ("total"); sim and real are (N, 3) in metres."""
    sim = np.asarray(sim, dtype=np.float64)
    real = np.asarray(real, dtype=np.float64)
    if sim.shape != real.shape or sim.ndim != 2 or sim.shape[1] != 3:
        raise ValueError(f"need two (N, 3) arrays, got {sim.shape} and {real.shape}")
    e = sim - real
    out: dict[str, dict[str, float]] = {}
    for i, ax in enumerate(AXES):
        ei = e[:, i]
        mse = float(np.mean(ei ** 2))
        out[ax] = {"MBE": float(np.mean(ei)), "MAE": float(np.mean(np.abs(ei))), "RMSE": math.sqrt(mse), "MSE": mse}
    mse = float(np.mean(e ** 2))
    out["total"] = {"MBE": float(np.mean(e)), "MAE": float(np.mean(np.abs(e))), "RMSE": math.sqrt(mse), "MSE": mse,
                    "mean_dist_m": float(np.mean(np.linalg.norm(e, axis=1)))}
    return out


class _Track(EpisodeObserver):
    """The simulated drone and weight at the end of every env step, up to a diverged world."""

    def __init__(self) -> None:
        self.drone: list[Any] = []
        self.weight: list[Any] = []
        self.t: list[float] = []
        self.diverged = False

    def on_step(self, env: Any, step: Step) -> None:
        if self.diverged:
            return
        s = env.world.state()
        if s.diverged:
            self.diverged = True
            return
        self.drone.append(s.drone_pos)
        self.weight.append(s.weight_pos)
        self.t.append(len(self.t) + 1)


def replay_flight(env: Any, waypoints: np.ndarray) -> dict[str, Any]:
    """Fly ``waypoints`` (row 0 the start) through the env; sim drone/weight at each step's end.

    The replay stops when the waypoints run out (one env step per row after the start), when the
    env ends the episode, or at a diverged world (that step's state is not physical: not kept)."""
    track = _Track()
    ep = rollout(env, demos.waypoint_actions(env, waypoints), seed=0, options={"start": waypoints[0]},
                 observer=track, max_steps=max(1, len(waypoints) - 1))
    info = ep.info
    t = [k * env.interval for k in track.t]
    return {"t": np.asarray(t), "drone": np.asarray(track.drone), "weight": np.asarray(track.weight),
            "diverged": track.diverged, "final_wraps": float(info.get("wraps", 0.0)),
            "collision": bool(info.get("collision", False))}


def compare_flight(rec: Any, env: Any) -> dict[str, Any]:
    """The error table of one recording (``demos.Recording``) against its replay in ``env``."""
    branch = np.asarray(env.config.branch.position_m, dtype=np.float64)
    wps = demos.demo_waypoints(rec, branch, env.interval, window_before_s=WINDOW_BEFORE_S)
    t_start = demos.crossing_time(rec) - WINDOW_BEFORE_S
    sim = replay_flight(env, wps)
    ts = t_start + sim["t"]
    real = np.stack([np.interp(ts, rec.t_drone, rec.drone[:, k]) for k in range(3)], 1) - rec.bar + branch
    out: dict[str, Any] = {"flight": rec.name, "samples": int(len(ts)), "duration_s": float(sim["t"][-1]) if len(ts) else 0.0,
                           "diverged": sim["diverged"], "sim_final_wraps": sim["final_wraps"],
                           "collision": sim["collision"], "drone": error_metrics(sim["drone"], real) if len(ts) else None}
    tp, pp = demos._clean_payload(rec)  # the converter's own ghost-marker filter
    near, ok = payload_matches(tp, ts)
    out["weight_samples"] = int(ok.sum())
    out["weight"] = error_metrics(sim["weight"][ok], pp[near[ok]] - rec.bar + branch) if ok.sum() else None
    return out


def format_table(rows: Sequence[dict[str, Any]], body: str = "drone") -> str:
    """A markdown table as the paper's: one row per flight and axis."""
    lines = ["| flight | axis | MBE (m) | MAE (m) | RMSE (m) | MSE (m^2) |", "|---|---|---|---|---|---|"]
    for r in rows:
        m = r.get(body)
        if not m:
            continue
        for ax in (*AXES, "total"):
            v = m[ax]
            lines.append(f"| {r['flight']} | {ax} | {v['MBE']:+.4f} | {v['MAE']:.4f} | {v['RMSE']:.4f} | {v['MSE']:.5f} |")
    return "\n".join(lines)


def _summary(r: dict[str, Any]) -> dict[str, Any]:
    keep = ("flight", "samples", "diverged", "rec_wraps", "sim_wraps", "outcome_ok", "weight_rmse_m", "drone_rmse_m")
    out = {k: r[k] for k in keep if k in r}
    out["drone_total"] = r["drone"]["total"] if r.get("drone") else None
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="sim_vs_real", description=__doc__.split("\n")[0])
    ap.add_argument("--flight", action="append", default=None, help="name fragment (e.g. 17_20_43); default all six")
    ap.add_argument("--recordings", default=None, help="directory of recordings (default: the package's copy)")
    ap.add_argument("--config", default=None)
    ap.add_argument("--waypoints", action="store_true",
                    help="the former replay: the env's 20 Hz waypoint actions (default: the trajectory setpoint)")
    ap.add_argument("--config-length", action="store_true",
                    help="the config's tether length (default: each recording's measured hang)")
    ap.add_argument("--out", default=None, help="write sim_vs_real.json and .md here")
    a = ap.parse_args(argv)
    recs = demos.load_all(a.recordings) if a.recordings else demos.load_all()
    if a.flight:
        recs = [r for r in recs if any(f in r.name for f in a.flight)]
        if not recs:
            ap.error(f"no recording matches {a.flight}")
    rows = []
    if a.waypoints:
        env = PerchingEnv(a.config, training_overrides=LEGACY_WAYPOINT_REPLAY)
        try:
            for r in recs:
                rows.append(compare_flight(r, env))
                print(json.dumps(_summary(rows[-1])), flush=True)
        finally:
            env.close()
    else:
        from sim_px4_bridge.training import replay  # deferred: replay imports this module

        cfg = mission_config(a.config, {})
        world = PerchingWorld(cfg, seed=0)
        try:
            for r in recs:
                rows.append(replay.flown_replay(r, replay.flight_config(r, cfg, not a.config_length), world=world))
                print(json.dumps(_summary(rows[-1])), flush=True)
        finally:
            world.close()
    md = "## drone\n\n" + format_table(rows, "drone") + "\n\n## weight (payload)\n\n" + format_table(rows, "weight") + "\n"
    print(md)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "sim_vs_real.json").write_text(json.dumps(rows, indent=1) + "\n")
        (out / "sim_vs_real.md").write_text(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
