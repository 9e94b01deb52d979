"""Demonstrations from the six real Vicon recordings, as transitions of ``PerchingEnv``.

Why convert rather than use the paper's ``training_json``: those transitions hold the states of
the authors' simulator, not ours, so their states and rewards would not match this env. Here:

1. load a recording (mm, lab frame; rows interleave drone and payload updates at ~300 Hz each,
   so each body keeps only the rows where its own columns changed);
2. align the bar to the env's branch (the bar's median position; recordings 1 and 2 have no bar
   columns and take the mean of the others' bars, which agree within 2 mm);
3. cut the approach window around the crossing (``window_before_s`` before the drone passes over
   the bar, ``window_after_s`` after), reduce the drone's path to waypoints with
   Ramer-Douglas-Peucker (``rdp_epsilon_m``), and re-time it: the kept vertices keep their
   recorded times and the polyline is resampled at the env's waypoint interval (linear in
   time between vertices; the paper re-timed with TOPP-RA, the human's own timing is kept here);
4. replay the waypoints through the env to get the env's own observations, rewards and
   terminations. With the ``"box"`` action the actions are exactly the waypoints; with
   ``"offset"`` each action is the step to the next recorded waypoint from the one flown, and
   where a recorded corner is sharper than the step rule allows (``flightstack.core.waypoint_step``)
   the env flies the rule's nearest step: every demonstration step is a valid action, and the
   replay's ``max_path_deviation_m`` says how far the flown path came from the recording. An
   episode shorter than ``max_steps`` holds its last waypoint to the end.

The approach window starts where the drone leaves its hover before the crossing (every env
episode starts at rest) and lasts ``max_steps`` waypoints. ``time_scale`` (perch-train's
``--demo-time-scale``, default 1.5) flies the recorded path that much faster: in this world the
recorded paths at their own speed wrap in none of the six replays, at 1.5x in five
(``python -m sim_px4_bridge.training.demos --time-scale 1.5``), which is what makes them
demonstrations of a perch here; docs/world.md has why the world needs the extra energy.

Labels (the paper's sets: A two optimal, A- three sub-optimal, F one failed) by a measured
criterion, printed per flight by ``python -m sim_px4_bridge.training.demos``:

* ``jumps``: mocap tracking jumps of the drone (sample-to-sample steps > ``JUMP_M``), an erratic
  flight; the flight with the most jumps is F;
* of the other five, the two with the highest net payload wraps (``flightstack.core.wraps`` on the
  real payload track cleaned of ghost markers, contact inferred from the tether line as the
  flight stack does or from the drone-bar-payload path no longer than the tether, read at the
  end of the recording) are A, provided they have at least one net wrap; the other three, which
  touched the bar without a lasting full wrap, are A-.

Source data: ``data/recordings/*.csv.gz`` (see ``data/PROVENANCE.md``).
"""

from __future__ import annotations

import argparse
import gzip
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from flightstack.core.overrides import mission_config, parse_sets
from flightstack.core.waypoint_step import path_extremes
from flightstack.core.wraps import BranchAxis, WrapCounter, tether_line_contact
from sim_px4_bridge.training.env import PerchingEnv
from sim_px4_bridge.training.rollout import Act, rollout, tracking

__all__ = [
    "RECORDINGS_DIR", "Recording", "FlightMeasures", "load_recording", "load_all", "measure_flight",
    "label_flights", "rdp", "demo_waypoints", "DEMO_TIME_SCALE", "waypoint_actions", "replay_waypoints", "DemoSet", "build_demos",
]

RECORDINGS_DIR = Path(__file__).resolve().parent / "data" / "recordings"
#: how much faster than recorded the demonstrations are flown (module doc: at 1.0 none of the six
#: wraps in this world, at 1.5 five do)
DEMO_TIME_SCALE = 1.5
JUMP_M = 0.05  # a drone mocap step this large between ~300 Hz samples (15 m/s) is a tracking jump
CONTACT_MARGIN_M = 0.02  # tether-line contact margin (mocap's inference)
TETHER_LENGTH_M = 1.0  # the real tether
MAX_PAYLOAD_SPEED_MPS = 25.0  # faster payload "motion" between samples is a ghost marker


@dataclass
class Recording:
    """One real flight: per-body tracks in metres (lab frame), the bar if tracked."""

    name: str
    t_drone: np.ndarray
    drone: np.ndarray
    t_payload: np.ndarray
    payload: np.ndarray
    bar: np.ndarray | None  # metres, or None where the recording has no bar columns


@dataclass
class FlightMeasures:
    name: str
    net_wraps: float  # at the end of the recording
    peak_wraps: float
    contact: bool
    contact_s: float  # time with the tether line on the bar
    jumps: int  # drone tracking jumps
    peak_speed_mps: float  # drone, 50 ms differences
    label: str = ""


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt") as f:  # type: ignore[operator]
        header = f.readline().strip().split(",")
        data = np.loadtxt(f, delimiter=",", dtype=np.float64)
    return header, data


def _changed_rows(x: np.ndarray) -> np.ndarray:
    return np.r_[True, np.any(np.diff(x, axis=0) != 0.0, axis=1)]


def load_recording(path: str | Path) -> Recording:
    """Read one recording (csv or csv.gz), split the interleaved bodies, mm -> m."""
    path = Path(path)
    header, d = _read_csv(path)
    col = {h: i for i, h in enumerate(header)}
    t = d[:, col["Normalized Timestamp"]]
    drone = d[:, [col["drone_x"], col["drone_y"], col["drone_z"]]] / 1000.0
    payload = d[:, [col["payload_x"], col["payload_y"], col["payload_z"]]] / 1000.0
    bar_xyz = d[:, [col["round_bar_x"], col["round_bar_y"], col["round_bar_z"]]] / 1000.0
    md, mp = _changed_rows(drone), _changed_rows(payload)
    nz = np.any(bar_xyz != 0.0, axis=1)
    bar = np.median(bar_xyz[nz], axis=0) if nz.mean() > 0.5 else None
    name = path.name.split(".")[0].replace("_filtered_normalized", "").replace("rosbag2_", "")
    return Recording(name, t[md], drone[md], t[mp], payload[mp], bar)


def load_all(directory: str | Path = RECORDINGS_DIR) -> list[Recording]:
    """The six recordings in time order, each with a bar (missing bars: the others' mean)."""
    files = sorted(Path(directory).glob("*.csv*"))
    recs = [load_recording(f) for f in files]
    bars = [r.bar for r in recs if r.bar is not None]
    if not bars:
        raise ValueError(f"no recording in {directory} tracks the bar")
    mean_bar = np.mean(bars, axis=0)
    for r in recs:
        if r.bar is None:
            r.bar = mean_bar.copy()
    return recs


def _clean_payload(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """Payload samples that are physically possible: within the tether of the drone and no jump."""
    dr = np.stack([np.interp(rec.t_payload, rec.t_drone, rec.drone[:, k]) for k in range(3)], 1)
    ok = np.linalg.norm(rec.payload - dr, axis=1) <= TETHER_LENGTH_M + 0.15
    keep = np.zeros(len(ok), dtype=bool)
    last = None
    for i in np.flatnonzero(ok):
        dt = rec.t_payload[i] - rec.t_payload[last] if last is not None else 0.0
        if last is None or np.linalg.norm(rec.payload[i] - rec.payload[last]) < MAX_PAYLOAD_SPEED_MPS * dt + 0.02:
            keep[i] = True
            last = i
    return rec.t_payload[keep], rec.payload[keep]


def measure_flight(rec: Recording, bar_radius_m: float = 0.01) -> FlightMeasures:
    """The labelling criterion's numbers for one flight (see the module docstring)."""
    assert rec.bar is not None
    axis = BranchAxis.from_point_axis(rec.bar, (0.0, 1.0, 0.0))
    wc = WrapCounter(axis)
    tp, pp = _clean_payload(rec)
    dr = np.stack([np.interp(tp, rec.t_drone, rec.drone[:, k]) for k in range(3)], 1)
    contact_s = 0.0
    any_contact = False
    for i in range(len(tp)):
        # Contact as mocap sees it: the straight tether line on the bar, or (a tether bent over
        # the bar) the path drone -> bar -> payload no longer than the tether.
        via = axis.distance_to(dr[i]) + axis.distance_to(pp[i])
        c = tether_line_contact(axis, dr[i], pp[i], bar_radius_m, CONTACT_MARGIN_M) or via <= TETHER_LENGTH_M
        if c:
            any_contact = True
            if i > 0:
                contact_s += tp[i] - tp[i - 1]
        wc.update(pp[i], c)  # sense +1 (right-handed about +y); magnitudes are reported
    net = abs(wc.wraps)
    peak = _peak_abs(wc)
    steps = np.linalg.norm(np.diff(rec.drone, axis=0), axis=1)
    jumps = int(np.sum(steps > JUMP_M))
    idx = np.searchsorted(rec.t_drone, np.arange(rec.t_drone[0], rec.t_drone[-1], 0.05))
    idx = np.clip(idx, 0, len(rec.t_drone) - 1)
    sp = np.linalg.norm(np.diff(rec.drone[idx], axis=0), axis=1) / np.maximum(np.diff(rec.t_drone[idx]), 1e-6)
    sp = sp[np.isfinite(sp)]
    return FlightMeasures(rec.name, float(net), float(peak), any_contact, float(contact_s), jumps,
                          float(np.percentile(sp, 99.5)) if len(sp) else 0.0)


def _peak_abs(wc: WrapCounter) -> float:
    # WrapCounter.peak tracks the positive side only; the sense here is fixed at +1, so report
    # whichever side the weight went the furthest.
    return max(abs(wc.peak), abs(wc.wraps))


def label_flights(measures: Sequence[FlightMeasures]) -> dict[str, str]:
    """A / A- / F by the stated criterion (mutates and returns ``{name: label}``)."""
    ms = list(measures)
    f = max(ms, key=lambda m: (m.jumps, -m.net_wraps))
    rest = sorted((m for m in ms if m is not f), key=lambda m: -m.net_wraps)
    labels = {f.name: "F"}
    for i, m in enumerate(rest):
        labels[m.name] = "A" if i < 2 and m.net_wraps >= 1.0 else "A-"
    for m in ms:
        m.label = labels[m.name]
    return labels


def rdp(points: np.ndarray, epsilon: float) -> np.ndarray:
    """Indices of the Ramer-Douglas-Peucker reduction of a polyline (first and last kept)."""
    n = len(points)
    if n < 3:
        return np.arange(n)
    keep = np.zeros(n, dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, n - 1)]
    while stack:
        a, b = stack.pop()
        if b <= a + 1:
            continue
        seg = points[b] - points[a]
        L = np.linalg.norm(seg)
        rel = points[a + 1:b] - points[a]
        if L == 0.0:
            d = np.linalg.norm(rel, axis=1)
        else:
            d = np.linalg.norm(np.cross(rel, seg / L), axis=1)
        i = int(np.argmax(d))
        if d[i] > epsilon:
            k = a + 1 + i
            keep[k] = True
            stack.append((a, k))
            stack.append((k, b))
    return np.flatnonzero(keep)


def crossing_time(rec: Recording) -> float:
    """When the drone passes over the bar (x relative to the bar changes sign, above it)."""
    assert rec.bar is not None
    rel = rec.drone - rec.bar
    above = rel[:, 2] > 0.2
    s = np.sign(rel[:, 0])
    idx = np.flatnonzero((s[:-1] > 0) & (s[1:] <= 0) & above[1:])
    if len(idx) == 0:
        raise ValueError(f"{rec.name}: the drone never passes over the bar")
    return float(rec.t_drone[idx[0] + 1])


def demo_waypoints(rec: Recording, branch_m: Sequence[float], interval_s: float, n_waypoints: int = 60, *,
                   time_scale: float = 1.0, search_before_s: float = 3.0, departure_speed_mps: float = 0.25,
                   window_before_s: float | None = None, rdp_epsilon_m: float = 0.01) -> np.ndarray:
    """The recording's approach as env waypoints (world frame), first row the start point.

    The approach starts where the drone leaves its hover (the path's speed first above
    ``departure_speed_mps`` in the ``search_before_s`` before the crossing, two waypoints
    earlier), so that it begins at rest as every env episode does, and runs for ``n_waypoints``
    intervals. ``time_scale`` > 1 flies the recorded path that much faster (waypoint k is the
    recorded position at ``k * interval_s * time_scale``). ``window_before_s`` starts it that long
    before the crossing instead, wherever the drone is (the flown replay's window, which starts the
    simulated drone with the recorded one's speed)."""
    assert rec.bar is not None
    tc = crossing_time(rec)
    dt_rec = interval_s * time_scale
    t0 = tc - search_before_s
    m = (rec.t_drone >= t0 - 0.1) & (rec.t_drone <= t0 + (n_waypoints + 4) * dt_rec + search_before_s + 0.1)
    t, p = rec.t_drone[m], rec.drone[m] - rec.bar + np.asarray(branch_m)
    # tracking jumps would survive the RDP as vertices: drop samples that jump
    good = np.r_[True, np.linalg.norm(np.diff(p, axis=0), axis=1) <= JUMP_M]
    t, p = t[good], p[good]
    keep = rdp(p, rdp_epsilon_m)
    tk, pk = t[keep], p[keep]
    ts = t0 + dt_rec * np.arange(int(round(search_before_s / dt_rec)) + n_waypoints + 1)
    path = np.stack([np.interp(ts, tk, pk[:, k]) for k in range(3)], 1)
    moving = np.flatnonzero(np.linalg.norm(np.diff(path, axis=0), axis=1) > departure_speed_mps * interval_s)
    if len(moving) == 0:
        raise ValueError(f"{rec.name}: the drone never leaves its hover in the {search_before_s} s before the crossing")
    k0 = max(0, int(moving[0]) - 2)
    if window_before_s is not None:
        k0 = max(0, int(round((search_before_s - window_before_s) / dt_rec)))
    return path[k0:k0 + n_waypoints + 1]


def demo_approach(rec: Recording, branch_m: Sequence[float], interval_s: float, n_points: int = 20,
                  past_bar_m: float = 0.4) -> np.ndarray:
    """The recorded approach as a path to be timed (the velocity optimiser's input, world frame):
    from where the drone leaves its hover (``demo_waypoints``) to ``past_bar_m`` past the bar,
    ``n_points`` points equally spaced in recorded time."""
    branch = np.asarray(branch_m, dtype=np.float64)
    path = demo_waypoints(rec, branch, interval_s, 80)
    past = np.flatnonzero(path[:, 0] < branch[0] - past_bar_m)
    end = int(past[0]) if len(past) else len(path) - 1
    return path[np.linspace(0, end, n_points).round().astype(int)]


@dataclass
class DemoSet:
    """Flat transition arrays (SB3 replay-buffer order) and per-flight summaries."""

    obs: np.ndarray
    next_obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray  # terminated (not truncated): the bootstrap mask
    timeouts: np.ndarray  # truncated
    flights: list[dict[str, Any]] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.rewards)


def waypoint_actions(env: Any, waypoints: np.ndarray) -> Act:
    """The actions that replay ``waypoints`` (row 0 the start): env step k (from 0) flies to row
    k + 1, the last row held once the rows run out. Stateful: one episode per call."""
    k = 0

    def act(obs: np.ndarray) -> np.ndarray:
        nonlocal k
        k += 1
        return env.waypoint_to_action(waypoints[min(k, len(waypoints) - 1)])

    return act


def replay_waypoints(env: Any, waypoints: np.ndarray) -> tuple[list[tuple], dict[str, Any]]:
    """Fly the waypoints through the env; transitions ``(obs, act, r, next_obs, term, trunc)``."""
    ep = rollout(env, waypoint_actions(env, waypoints), seed=0, options={"start": waypoints[0]})
    out = [(st.obs, st.action, st.reward, st.next_obs, st.terminated, st.truncated) for st in ep.steps]
    info = ep.info
    # with the offset action a recorded corner sharper than the step rule allows is flown as the
    # rule's nearest path (every step a valid action); how far that is from the recording:
    # (up to the hand-over: the stack's hold after it is not the recording's to follow)
    flown = np.array([st.info["waypoint"] for st in ep.steps if st.info.get("policy_flying", True)]).reshape(-1, 3)
    rec = np.asarray(waypoints)[1:len(flown) + 1]
    err, lag = tracking(ep)
    summary = {"transitions": len(out), "return": float(sum(t[2] for t in out)),
               "max_path_deviation_m": float(np.max(np.linalg.norm(flown[:len(rec)] - rec, axis=1))) if len(rec) else 0.0,
               # what the recorded path asks of a vehicle at this interval (the offset action's bounds)
               **dict(zip(("max_step_m", "max_implied_accel_mps2"), path_extremes(waypoints, env.interval))),
               # how far behind the path the vehicle flew (perch-eval's, the stack's closed-loop check)
               "max_tracking_error_m": err, "max_waypoint_lag_m": lag,
               "sim_wraps_end": info.get("wraps", 0.0), "sim_peak_wraps": info.get("peak_wraps", 0.0),
               "sim_success": bool(info.get("success", False)), "descent_end": info.get("descent_end"),
               "collision": bool(info.get("collision", False)),
               "diverged": bool(info.get("diverged", False))}
    return out, summary


def build_demos(sets: Sequence[str], env: Any = None, recordings: list[Recording] | None = None,
                time_scale: float = DEMO_TIME_SCALE) -> DemoSet:
    """Transitions of the flights labelled in ``sets`` (e.g. ``("A", "A-")``), replayed in ``env``."""
    own = env is None
    env = env if env is not None else PerchingEnv()
    base = env.unwrapped if hasattr(env, "unwrapped") else env
    recs = recordings if recordings is not None else load_all()
    measures = [measure_flight(r) for r in recs]
    labels = label_flights(measures)
    rows: list[tuple] = []
    flights = []
    for r, m in zip(recs, measures):
        if labels[r.name] not in sets:
            continue
        wps = demo_waypoints(r, base.config.branch.position_m, base.interval, base.max_steps, time_scale=time_scale)
        tr, summ = replay_waypoints(base, wps)
        rows.extend(tr)
        flights.append({"name": r.name, "label": labels[r.name], **summ})
    if own:
        env.close()
    if not rows:
        raise ValueError(f"no flight is labelled {sets}")
    obs, act, rew, nobs, term, trunc = zip(*rows)
    return DemoSet(np.array(obs, np.float32), np.array(nobs, np.float32), np.array(act, np.float32),
                   np.array(rew, np.float32), np.array(term, np.float32), np.array(trunc, np.float32), flights)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Label the real flights and replay them through the env.")
    ap.add_argument("--config", default=None, help="mission TOML (default nominal)")
    ap.add_argument("--no-replay", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="change a mission-config value for the replay (repeatable), as perch-train's --set")
    ap.add_argument("--descent", action="store_true",
                    help="fly the stack's descent from each replay's end state (the whole perch definition, as perch-eval)")
    ap.add_argument("--time-scale", type=float, default=DEMO_TIME_SCALE,
                    help=f"fly the recorded paths this much faster (default {DEMO_TIME_SCALE}, as perch-train)")
    a = ap.parse_args(argv)
    recs = load_all()
    ms = [measure_flight(r) for r in recs]
    label_flights(ms)
    print(f"{'flight':<22}{'label':<6}{'net_w':>7}{'peak_w':>8}{'contact_s':>10}{'jumps':>7}{'v99.5':>7}")
    for m in ms:
        print(f"{m.name:<22}{m.label:<6}{m.net_wraps:7.2f}{m.peak_wraps:8.2f}{m.contact_s:10.2f}{m.jumps:7d}"
              f"{m.peak_speed_mps:7.2f}")
    if not a.no_replay:
        env = PerchingEnv(mission_config(a.config, parse_sets(a.set)), training_overrides={"check_descent": a.descent})
        for r, m in zip(recs, ms):
            wps = demo_waypoints(r, env.config.branch.position_m, env.interval, env.max_steps, time_scale=a.time_scale)
            _, s = replay_waypoints(env, wps)
            print(json.dumps({"flight": r.name, "label": m.label, "waypoints": len(wps), **s}))
        env.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
