"""``flightstack log LOG [--plot] [--config C [--tracking]]``: what a flight log holds, and the paper's figures from it.

Prints the topics with their message counts, the phase transitions with their reasons, and the
mission's end: after a disarm in the air, whether the mocap that the log kept recording after it
(``Mission._record_after_disarm``) shows a **hang** or a **fall** (``after_disarm``); ``--plot`` writes three PNGs beside the log (or into ``--out-dir``):

* ``<log>_path.png``: drone and weight paths in the x-z plane with the branch (the bridge's
  ground truth when the log has ``/truth``, else the mocap estimates), phase changes marked;
* ``<log>_speed.png``: the drone's path coloured by its speed, as in the paper's figures;
* ``<log>_descent.png``: thrust (x T_hover), commanded and measured tilt, and the estimated
  tension through the descent.

``--tracking`` (with ``--config``): how well the rollout's tracking model predicted the approach
(``flightstack.app.tracking_check``).

Why from the log alone: the log is what comes back from a real flight; the figures must need
nothing else (the branch comes from ``--config`` or, by default, the mocap branch samples).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from flightstack.adapters.flightlog import LogUnreadable, read_log, read_log_salvage
from flightstack.app.tracking_check import approach_tracking
from flightstack.core.config import load_config

__all__ = ["load", "plot", "main", "after_disarm"]

#: below this height (m) the vehicle is on the floor
FLOOR_Z_M = 0.15
#: the tether's reach (m) from the branch when no ``--config`` gives it: the nominal 1 m tether,
#: its 0.025 m attach offset and 0.3 m of slack (as the simulator's hang rule)
DEFAULT_REACH_M = 1.325


def load(path: str | Path) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for topic, rec in read_log(path):
        out.setdefault(topic, []).append(rec)
    return out


def _xyz(recs, key) -> np.ndarray:
    rows = [r[key] for r in recs if r.get(key) is not None and all(v is not None for v in r[key])]
    return np.asarray(rows, float).reshape(-1, 3)


def _times(recs, key) -> np.ndarray:
    return np.asarray([r["t"] for r in recs if r.get(key) is not None and all(v is not None for v in r[key])], float)


def _branch(data, branch_pos) -> tuple[float, float, float] | None:
    if branch_pos is not None:
        return tuple(branch_pos)
    b = [r["position"] for r in data.get("/mocap/branch", []) if r.get("position") and all(v is not None for v in r["position"])]
    return tuple(np.median(np.asarray(b, float), axis=0)) if b else None


def _paths(data):
    """(t, drone xyz, drone vel, weight t, weight xyz, source) from ground truth, else estimates."""
    tr = [r for r in data.get("/truth", []) if not r.get("on_stand", False)]
    if tr:
        keep = [r for r in tr if not r.get("diverged")]  # not physical once diverged
        src = "ground truth" + (" (until the world diverged)" if len(keep) < len(tr) else "")
        return (_times(keep, "drone_pos"), _xyz(keep, "drone_pos"), _xyz(keep, "drone_vel"),
                _times(keep, "weight_pos"), _xyz(keep, "weight_pos"), src)
    d, w = data.get("/estimate/drone", []), data.get("/estimate/weight", [])
    return (_times(d, "position"), _xyz(d, "position"), _xyz(d, "velocity"), _times(w, "position"),
            _xyz(w, "position"), "mocap estimate")


def plot(path: str | Path, out_dir: str | Path | None = None, branch_pos=None, branch_radius: float = 0.01,
         data: dict[str, list[dict[str, Any]]] | None = None) -> list[Path]:
    """The PNGs for the log at ``path``; ``data``: that log already ``load``-ed (not read again)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    out_dir = Path(out_dir) if out_dir else path.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    if data is None:
        data = load(path)
    b = _branch(data, branch_pos)
    td, pd, vd, tw, pw, src = _paths(data)
    phases = [r for r in data.get("/phase", []) if not r.get("ignored") and r.get("from") != r.get("to")]
    written: list[Path] = []
    r_draw = max(branch_radius, 0.02)

    # ---- paths in x-z
    fig, ax = plt.subplots(figsize=(8, 5))
    if len(pd):
        ax.plot(pd[:, 0], pd[:, 2], "-", color="tab:blue", lw=1.5, label="drone")
    if len(pw):
        ax.plot(pw[:, 0], pw[:, 2], "-", color="tab:orange", lw=1.0, label="weight")
    for ph in phases:
        if len(td):
            i = int(np.clip(np.searchsorted(td, ph["t"]), 0, len(td) - 1))
            ax.plot(pd[i, 0], pd[i, 2], "k^", ms=6)
            ax.annotate(ph["to"], (pd[i, 0], pd[i, 2]), textcoords="offset points", xytext=(4, 6), fontsize=8)
    if b is not None:
        ax.add_patch(plt.Circle((b[0], b[2]), r_draw, color="saddlebrown", label="branch"))
    ax.set_xlabel("x [m]"); ax.set_ylabel("z [m]"); ax.set_aspect("equal"); ax.grid(alpha=0.3)
    ax.set_title(f"paths in x-z ({src})"); ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    p = out_dir / f"{path.stem}_path.png"; fig.savefig(p, dpi=110); plt.close(fig); written.append(p)

    # ---- speed heatmap of the path
    fig, ax = plt.subplots(figsize=(8, 5))
    if len(pd):
        sp = np.linalg.norm(vd, axis=1) if len(vd) == len(pd) else np.zeros(len(pd))
        sc = ax.scatter(pd[:, 0], pd[:, 2], c=sp, cmap="jet", s=6)
        fig.colorbar(sc, ax=ax, label="|v| [m/s]")
    if b is not None:
        ax.add_patch(plt.Circle((b[0], b[2]), r_draw, color="saddlebrown"))
    ax.set_xlabel("x [m]"); ax.set_ylabel("z [m]"); ax.set_aspect("equal"); ax.grid(alpha=0.3)
    ax.set_title(f"drone speed along the path ({src})")
    fig.tight_layout()
    p = out_dir / f"{path.stem}_speed.png"; fig.savefig(p, dpi=110); plt.close(fig); written.append(p)

    # ---- descent
    de = data.get("/descent", [])
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    if de:
        t = np.asarray([r["t"] for r in de])
        axes[0].plot(t, [r["thrust_fraction"] for r in de], label="thrust / T_hover")
        axes[0].set_ylabel("thrust [x T_hover]")
        axes[1].plot(t, [math.degrees(r["tilt_cmd"]) for r in de], label="commanded")
        axes[1].plot(t, [math.degrees(r["tilt_meas"]) if r.get("tilt_meas") is not None else np.nan for r in de],
                     label="measured")
        axes[1].set_ylabel("tilt [deg]"); axes[1].legend(fontsize=8)
        axes[2].plot(t, [r["tension_n"] for r in de], label="F = m g - T cos(phi)")
        axes[2].set_ylabel("tension est. [N]"); axes[2].legend(fontsize=8)
    else:
        axes[0].text(0.5, 0.5, "no descent in this log", ha="center", transform=axes[0].transAxes)
    axes[2].set_xlabel("t [s] (mission clock)")
    for a in axes:
        a.grid(alpha=0.3)
    axes[0].set_title("attitude-tension descent")
    fig.tight_layout()
    p = out_dir / f"{path.stem}_descent.png"; fig.savefig(p, dpi=110); plt.close(fig); written.append(p)
    return written


def after_disarm(data: dict[str, list[dict[str, Any]]], branch_pos=None, reach_m: float = DEFAULT_REACH_M) -> dict[str, Any] | None:
    """What the mocap shows after the stack's disarm (the transition to ``hanging``): None
    without one. ``state``: ``hang`` (below the branch, within the tether's reach, off the floor
    at the log's end), ``fall`` (on the floor, or dropped farther below the branch than the tether
    reaches), ``moving`` (neither yet at the log's end) or ``not recorded`` (no mocap after it)."""
    t_kill = next((r["t"] for r in data.get("/phase", []) if r.get("to") == "hanging" and not r.get("ignored")), None)
    if t_kill is None:
        return None
    after = [r for r in data.get("/estimate/drone", []) if r["t"] >= t_kill and r.get("position")]
    if not after:
        return {"state": "not recorded", "detail": "the log ends at the disarm: no mocap after it"}
    b = _branch(data, branch_pos)
    bz = b[2] if b is not None else None
    z = [r["position"][2] for r in after]
    last = after[-1]
    speed = math.sqrt(sum(v * v for v in last["velocity"]))
    span = last["t"] - after[0]["t"]
    below = None if bz is None else bz - last["position"][2]
    where = "" if below is None else f", {below:.2f} m below the branch"
    if min(z) <= FLOOR_Z_M or (bz is not None and bz - min(z) > reach_m):
        state = "fall"
        detail = (f"FELL after the disarm: the drone dropped to z = {min(z):.2f} m within {span:.1f} s of mocap"
                  + ("" if bz is None else f" ({bz - min(z):.2f} m below the branch, the tether reaches {reach_m:.2f} m)"))
    elif below is not None and 0.0 < below <= reach_m and speed < 0.5:
        state = "hang"
        detail = f"hangs after the disarm: z = {last['position'][2]:.2f} m{where}, {speed:.2f} m/s, {span:.1f} s of mocap"
    else:
        state = "moving"
        detail = (f"still moving {speed:.2f} m/s at z = {last['position'][2]:.2f} m{where} when the log ends "
                  f"{span:.1f} s after the disarm")
    return {"state": state, "detail": detail, "recorded_s": round(span, 3), "final_z_m": last["position"][2],
            "min_z_m": min(z), "final_speed_mps": round(speed, 3)}


def main(args) -> int:
    path = Path(args.log)
    if not path.exists():
        print(f"flightstack log: {path}: no such file")
        print(json.dumps({"ok": False, "error": f"{path}: no such file"}))
        return 2
    try:
        records, damage = read_log_salvage(path)
    except (LogUnreadable, OSError) as exc:
        print(f"flightstack log: {path}: {exc}")
        print(json.dumps({"ok": False, "error": f"{path}: {exc}"}))
        return 2
    data: dict[str, list[dict[str, Any]]] = {}
    for topic, rec in records:
        data.setdefault(topic, []).append(rec)
    if damage is not None:  # what a crashed flight leaves: show what was recorded, and say so
        print(f"flightstack log: {path}: the log ends early ({damage}); {len(records)} messages read up to there")
    counts = Counter({k: len(v) for k, v in data.items()})
    for topic, n in sorted(counts.items()):
        print(f"{topic:24s} {n:7d}")
    for r in data.get("/phase", []):
        if not r.get("ignored") and r.get("from") != r.get("to"):
            print(f"[{r['t']:9.3f}] {r.get('from')} -> {r.get('to')}: {r.get('reason')}")
    bp, br, reach = None, 0.01, DEFAULT_REACH_M
    if args.config:
        cfg = load_config(args.config)
        bp, br = cfg.branch.position_m, cfg.branch.radius_m
        reach = cfg.tether.length_m + abs(cfg.vehicle.tether_attach_m[2]) + 0.3
    end = after_disarm(data, bp, reach)
    if end is not None:
        print(end["detail"])
    tracking = None
    if getattr(args, "tracking", False):
        if not args.config:
            print("flightstack log: --tracking needs --config (the flight's vehicle)")
            print(json.dumps({"ok": False, "error": "--tracking needs --config"}))
            return 2
        tracking = approach_tracking(data, cfg)
        print("tracking model: " + (" ".join(f"{k}={v}" for k, v in tracking.items()) if tracking else
                                    "no approach on position setpoints with mocap of the drone in this log"))
    pngs: list[str] = []
    if args.plot:
        pngs = [str(p) for p in plot(path, args.out_dir, bp, br, data=data)]
        for p in pngs:
            print(f"wrote {p}")
    print(json.dumps({"ok": True, "topics": dict(counts), "plots": pngs, "after_disarm": end, "damaged": damage,
                      "tracking_model": tracking}))
    return 0
